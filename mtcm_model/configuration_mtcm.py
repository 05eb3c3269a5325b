"""Architecture of MTCM (paper §IV-C, Table I); its input dims are filled from the features."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Final

from mtcm_model.configuration_utils import (
    MAX_DEPTH,
    ConfigMixin,
    as_tuples,
    check_int_range,
    check_non_negative,
    check_positive_ints,
    check_widths,
)

TEXT_MODES: Final = ("subword", "word")
TEXT_LAYERS: Final = ("contextual", "embeddings")
FUSIONS: Final = ("concat", "product")
MAX_COLOUR_BINS: Final = 16  # 16 ** 3 histogram bins at most


@dataclass
class InputsConfig(ConfigMixin):
    """What a model reads, shared by MTCM (and so MTCM-GAN, Classic) and mtcm-ctx: set from the feature
    extractor by ``build_inputs``; the defaults are the paper's encoders."""

    text_dim: int = 1024  # BERT-large embedding size (paper §V-A)
    img_dim: int = 4096  # VGG16 FC7 (paper §V-A)
    rel_dim: int = 5  # x_rel = [x/W, y/H, w/W, h/H, wh/(WH)] (paper §V-B)
    n_sources: int = 4  # PFN-PIC: four bins
    text_mode: str = "subword"  # subword: BERT features; word: word-level tokens + learned embedding
    vocab_size: int = 0  # word-level vocabulary size (text_mode == "word")
    word_dim: int = 300  # word-level embedding size
    text_finetune: bool = False  # fine-tune the sub-word encoder with the model (paper §IV-C)
    text_layer: str = TEXT_LAYERS[0]  # with text_finetune: contextual outputs or the input-embedding table
    colour_bins: int = 0  # levels per channel of an RGB histogram of each candidate's crop, appended to its
    # image features (part of img_dim); 0: none. Not in the paper: pretrained encoders see shape better than colour

    def check_inputs(self) -> None:
        """ValueError naming the first input field that is wrong."""
        if self.text_mode not in TEXT_MODES:
            raise ValueError(f"text_mode must be one of {', '.join(TEXT_MODES)}, got {self.text_mode!r}")
        if self.text_layer not in TEXT_LAYERS:
            raise ValueError(f"text_layer must be one of {', '.join(TEXT_LAYERS)}, got {self.text_layer!r}")
        check_positive_ints(self, "text_dim", "img_dim", "n_sources", "word_dim")
        check_non_negative(self, "rel_dim")
        check_int_range(self, "colour_bins", least=0, most=MAX_COLOUR_BINS)
        if self.text_finetune and self.text_mode != "subword":
            raise ValueError("text_finetune needs text_mode 'subword'")
        if self.text_mode == "word" and self.vocab_size < 2:
            raise ValueError(f"vocab_size must be >= 2 for word-level text, got {self.vocab_size}")


@dataclass
class MTCMConfig(InputsConfig):
    """MTCM: Bi-LSTM text encoder, MLP-I, MLP-V, the target head and MLP-S; J_MTCM's weights."""

    model_type: ClassVar[str] = "mtcm"

    # --- text encoder ---
    lstm_layers: int = 3  # Bi-LSTM layers, Table I
    lstm_hidden: int = 1024  # Bi-LSTM cells, Table I

    # --- MLPs ---
    mlp_i: tuple[int, ...] = (1024, 1024, 1024)  # MLP-I widths, BN + ReLU each, Table I
    mlp_v: tuple[int, ...] = (1024, 1024, 1024)  # MLP-V widths, BN + ReLU each, Table I
    mlp_s: tuple[int, ...] = (1024, 128)  # MLP-S after its 2048-d input, ReLU, then softmax, Table I
    targ_hidden: int = 1024  # target head on (o_I, o_V)
    fusion: str = "concat"  # target head input: concat (o_I, o_V); product (o_I, o_V, o_I * o_V) (recipe)
    source_head: bool = True  # MLP-S and J_src (ablation: "Classic" has none)
    named_source: bool = False  # recipe: a head that reads the named source from the words alone (triage)
    dropout: float = 0.0  # dropout in MLP-I / MLP-V

    # --- loss ---
    lambda1: float = 1.0  # weight of J_targ, Table I
    lambda2: float = 0.7  # weight of J_src, Table I
    lambda_list: float = 0.0  # recipe: weight of J_list, softmax over each instruction's candidates (0: paper)
    list_none: bool = False  # recipe: J_list also offers "none of these" (logit 0); absent targets choose it

    def __post_init__(self) -> None:
        as_tuples(self, "mlp_i", "mlp_v", "mlp_s")
        self.check_inputs()
        check_positive_ints(self, "lstm_hidden", "targ_hidden")
        check_positive_ints(self, "lstm_layers", most=MAX_DEPTH)
        check_widths(self, "mlp_i", "mlp_v", "mlp_s")
        check_non_negative(self, "lambda1", "lambda2", "lambda_list")
        if self.fusion not in FUSIONS:
            raise ValueError(f"fusion must be one of {', '.join(FUSIONS)}, got {self.fusion!r}")
        if self.fusion == "product" and self.mlp_i[-1] != self.mlp_v[-1]:
            raise ValueError(f"fusion 'product' needs mlp_i[-1] == mlp_v[-1], got {self.mlp_i[-1]}, {self.mlp_v[-1]}")
        if not 0 <= self.dropout < 1:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout}")

    @property
    def o_dim(self) -> int:
        """dim(o_I) + dim(o_V): the size of a (o_I, o_V) pair."""
        return self.mlp_i[-1] + self.mlp_v[-1]

    @property
    def backbone_config(self) -> MTCMConfig:
        """The part that reads the inputs (text encoder, MLP-I, MLP-V): this config itself."""
        return self
