"""Architecture of mtcm-ctx: a transformer over the instruction's tokens and every candidate of the scene."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Final

from mtcm_model.configuration_mtcm import TEXT_LAYERS, TEXT_MODES
from mtcm_model.configuration_utils import MAX_DEPTH, ConfigMixin, check_non_negative, check_positive_ints

NEAREST: Final = 3  # nearest-neighbour ranks the geometry knows (1st / 2nd / 3rd)


@dataclass
class MTCMCtxConfig(ConfigMixin):
    """mtcm-ctx: token and region embeddings, ``n_layers`` of self-attention, per-region target and source heads.

    Not in the paper: the scene-context model in the spirit of MTCM-AB (a context branch around each
    candidate) and Target-dependent UNITER (attention over all regions), trained with MTCM's losses.
    """

    model_type: ClassVar[str] = "mtcm-ctx"
    # attention over every candidate of a scene is quadratic in them: 10,000 boxes took 6.5 GB; 1,000 take
    # about 0.1 GB a layer
    max_scene_candidates: ClassVar[int] = 1000

    # --- inputs (set from the feature extractor by ``build_inputs``), as MTCM's ---
    text_dim: int = 384
    img_dim: int = 1280
    rel_dim: int = 5
    n_sources: int = 4
    text_mode: str = "subword"
    vocab_size: int = 0
    word_dim: int = 128
    text_finetune: bool = False
    text_layer: str = TEXT_LAYERS[0]

    # --- the context encoder ---
    d_model: int = 192  # token and region width
    n_layers: int = 3  # self-attention layers over [tokens; regions]
    n_heads: int = 4
    ff_dim: int = 384  # feed-forward width in each layer
    dropout: float = 0.1
    warmup_steps: int = 50  # linear learning-rate warm-up
    clip_norm: float = 1.0  # gradient norm clipping (0: none)
    source_head: bool = True  # per-region source distribution and J_src
    named_source: bool = False  # the source the words name, from the words alone (triage: wrong_source)
    superlatives: bool = False  # "the leftmost / larger one": counts of fitting others by direction and size
    neighbours: int = 0  # relationship module ("next to the cup") over each region's n nearest others (0: none)

    # --- loss: J = lambda1 J_targ + lambda_list J_list + lambda2 J_src, as MTCM's recipe ---
    lambda1: float = 1.0
    lambda2: float = 0.7
    lambda_list: float = 1.0
    list_none: bool = False  # J_list also offers "none of these" (logit 0); absent targets choose it

    def __post_init__(self) -> None:
        if self.text_mode not in TEXT_MODES:
            raise ValueError(f"text_mode must be one of {', '.join(TEXT_MODES)}, got {self.text_mode!r}")
        if self.text_layer not in TEXT_LAYERS:
            raise ValueError(f"text_layer must be contextual or embeddings, got {self.text_layer!r}")
        check_positive_ints(self, "text_dim", "img_dim", "n_sources", "word_dim", "d_model", "ff_dim")
        check_positive_ints(self, "n_layers", "n_heads", most=MAX_DEPTH)
        check_non_negative(
            self, "rel_dim", "neighbours", "lambda1", "lambda2", "lambda_list", "warmup_steps", "clip_norm"
        )
        if self.neighbours > NEAREST:
            raise ValueError(f"neighbours must be at most {NEAREST}, got {self.neighbours}")
        if self.d_model % self.n_heads:
            raise ValueError(f"d_model ({self.d_model}) must be a multiple of n_heads ({self.n_heads})")
        if self.text_finetune and self.text_mode != "subword":
            raise ValueError("text_finetune needs text_mode 'subword'")
        if self.text_mode == "word" and self.vocab_size < 2:
            raise ValueError(f"vocab_size must be >= 2 for word-level text, got {self.vocab_size}")
        if not 0 <= self.dropout < 1:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout}")

    @property
    def backbone_config(self) -> MTCMCtxConfig:
        """The part that reads the inputs: this config itself."""
        return self
