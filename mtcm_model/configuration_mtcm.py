"""Configuration of MTCM, MTCM-GAN and the Classic baseline, with the paper's Table I as a preset."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Final

MODELS: Final = ("mtcm", "mtcm-gan", "classic")
TEXT_MODES: Final = ("subword", "word")


@dataclass
class MTCMConfig:
    """Everything that shapes a model and its training; input dims are filled from the features."""

    model: str = "mtcm"  # mtcm | mtcm-gan | classic

    # --- inputs (set from the feature extractor) ---
    text_dim: int = 1024  # BERT-large embedding size (paper §V-A)
    img_dim: int = 4096  # VGG16 FC7 (paper §V-A)
    rel_dim: int = 5  # x_rel = [x/W, y/H, w/W, h/H, wh/(WH)] (paper §V-B)
    n_sources: int = 4  # PFN-PIC: four bins
    text_mode: str = "subword"  # subword: BERT features; word: word-level tokens + learned embedding
    vocab_size: int = 0  # word-level vocabulary size (text_mode == "word")
    word_dim: int = 300  # word-level embedding size
    text_finetune: bool = False  # fine-tune the sub-word encoder with the model (paper §IV-C)
    text_layer: str = "contextual"  # with text_finetune: contextual outputs or the input-embedding table

    # --- text encoder ---
    lstm_layers: int = 3  # Bi-LSTM layers, Table I
    lstm_hidden: int = 1024  # Bi-LSTM cells, Table I

    # --- MLPs ---
    mlp_i: tuple[int, ...] = (1024, 1024, 1024)  # MLP-I widths, BN + ReLU each, Table I
    mlp_v: tuple[int, ...] = (1024, 1024, 1024)  # MLP-V widths, BN + ReLU each, Table I
    mlp_s: tuple[int, ...] = (1024, 128)  # MLP-S after its 2048-d input, ReLU, then softmax, Table I
    targ_hidden: int = 1024  # target head on (o_I, o_V)
    source_head: bool = True  # MLP-S and J_src (ablation: "Classic" has none)
    dropout: float = 0.0  # dropout in MLP-I / MLP-V

    # --- MTCM loss and optimiser ---
    lambda1: float = 1.0  # weight of J_targ, Table I
    lambda2: float = 0.7  # weight of J_src, Table I
    lr: float = 2e-5  # Adam, Table I
    betas: tuple[float, float] = (0.99, 0.9)  # Adam (beta1, beta2) as printed in Table I
    batch_size: int = 128  # MTCM batch, Table I
    epochs: int = 30
    gamma: int = 1  # incorrect pairs per correct pair in training

    # --- MTCM-GAN ---
    conditioning: bool = True  # G sees (z, o_V); False: G sees z only
    z_dim: int = 100  # dim of z ~ N(0, 1)
    g_hidden: tuple[int, ...] = (100, 100, 100, 100)  # G widths, BN + ReLU, Table I
    d_hidden: tuple[int, ...] = (100, 200, 400, 1000)  # D widths, BN + ReLU, Table I
    gan_lambda: float = 0.2  # J_D = J_S + lambda * J, Table I
    gan_lr: float = 2e-4  # Adam for G and D, Table I
    gan_betas: tuple[float, float] = (0.5, 0.9)  # Table I
    gan_batch_size: int = 64  # batch for G and D, Table I

    # --- Classic (similarity-based, appendix) ---
    margin: float = 0.1  # lambda_M of the hinge loss J_sim

    preset: str = "paper"
    extra: dict[str, Any] = field(default_factory=dict)  # free-form provenance (not used by models)

    def __post_init__(self) -> None:
        for name in ("mlp_i", "mlp_v", "mlp_s", "g_hidden", "d_hidden", "betas", "gan_betas"):
            setattr(self, name, tuple(getattr(self, name)))
        if self.model not in MODELS:
            raise ValueError(f"model must be one of {', '.join(MODELS)}, got {self.model!r}")
        if self.text_mode not in TEXT_MODES:
            raise ValueError(f"text_mode must be one of {', '.join(TEXT_MODES)}, got {self.text_mode!r}")
        for name in ("text_dim", "img_dim", "lstm_layers", "lstm_hidden", "n_sources", "batch_size",
                     "gan_batch_size", "z_dim", "targ_hidden", "word_dim"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        if self.rel_dim < 0:
            raise ValueError(f"rel_dim must be >= 0, got {self.rel_dim}")
        if self.epochs < 0:
            raise ValueError(f"epochs must be >= 0, got {self.epochs}")
        if self.gamma < 1:
            raise ValueError(f"gamma must be >= 1, got {self.gamma}")
        if self.text_finetune and self.text_mode != "subword":
            raise ValueError("text_finetune needs text_mode 'subword'")
        if self.text_layer not in ("contextual", "embeddings"):
            raise ValueError(f"text_layer must be contextual or embeddings, got {self.text_layer!r}")
        if self.text_mode == "word" and self.vocab_size < 2:
            raise ValueError(f"vocab_size must be >= 2 for word-level text, got {self.vocab_size}")
        for name in ("mlp_i", "mlp_v", "mlp_s", "g_hidden", "d_hidden"):
            dims = getattr(self, name)
            if not dims or any((not isinstance(d, int)) or d < 1 for d in dims):
                raise ValueError(f"{name} must be a non-empty list of widths >= 1, got {dims!r}")
        for name in ("lr", "gan_lr"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("betas", "gan_betas"):
            b = getattr(self, name)
            if len(b) != 2 or not all(0 <= x < 1 for x in b):
                raise ValueError(f"{name} must be two values in [0, 1), got {b!r}")
        for name in ("lambda1", "lambda2", "gan_lambda", "margin"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not 0 <= self.dropout < 1:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout}")
        if self.model == "classic" and self.mlp_i[-1] != self.mlp_v[-1]:
            raise ValueError(f"classic needs equal output widths of g1 and g2 (mlp_i[-1] == mlp_v[-1]), "
                             f"got {self.mlp_i[-1]} and {self.mlp_v[-1]}")

    @property
    def o_dim(self) -> int:
        """dim(o_I) + dim(o_V): the size of a (o_I, o_V) pair, G's output."""
        return self.mlp_i[-1] + self.mlp_v[-1]

    def replace(self, **changes: Any) -> MTCMConfig:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> MTCMConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown config field(s): {', '.join(unknown)}")
        return cls(**d)


PAPER: Final = MTCMConfig(preset="paper")  # Table I of the paper

DEMO: Final = MTCMConfig(  # small enough to train on 2 CPU cores in a few minutes
    preset="demo",
    lstm_layers=1,
    lstm_hidden=128,
    mlp_i=(256, 256),
    mlp_v=(256, 256),
    mlp_s=(256, 64),
    targ_hidden=256,
    dropout=0.1,
    lr=1e-3,
    betas=(0.9, 0.999),
    batch_size=64,
    epochs=25,
    gamma=2,
    g_hidden=(128, 128, 128, 128),
    gan_lr=5e-4,
    gan_batch_size=64,
)

PRESETS: Final = {"paper": PAPER, "demo": DEMO}
