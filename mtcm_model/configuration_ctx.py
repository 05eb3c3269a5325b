"""Architecture of mtcm-ctx: a transformer over the instruction's tokens and every candidate of the scene."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Final

from mtcm_model.configuration_mtcm import InputsConfig
from mtcm_model.configuration_utils import MAX_DEPTH, check_non_negative, check_positive_ints

NEAREST: Final = 3  # nearest-neighbour ranks the geometry knows (1st / 2nd / 3rd)


@dataclass
class MTCMCtxConfig(InputsConfig):
    """mtcm-ctx: token and region embeddings, ``n_layers`` of self-attention, per-region target and source heads.

    Not in the paper: the scene-context model in the spirit of MTCM-AB (a context branch around each
    candidate) and Target-dependent UNITER (attention over all regions), trained with MTCM's losses.
    """

    model_type: ClassVar[str] = "mtcm-ctx"
    # attention over every candidate of a scene is quadratic in them: 10,000 boxes took 6.5 GB; 1,000 take
    # about 0.1 GB a layer
    max_scene_candidates: ClassVar[int] = 1000

    # inputs: InputsConfig's (set from the feature extractor by ``build_inputs``)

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
    superlative_words: bool = False  # its weights read a word-attention phrase, not the mean token feature
    neighbours: int = 0  # relationship module ("next to the cup") over each region's n nearest others (0: none)

    # --- loss: J = lambda1 J_targ + lambda_list J_list + lambda2 J_src, as MTCM's recipe ---
    lambda1: float = 1.0
    lambda2: float = 0.7
    lambda_list: float = 1.0
    list_none: bool = False  # J_list also offers "none of these" (logit 0); absent targets choose it

    def __post_init__(self) -> None:
        self.check_inputs()
        check_positive_ints(self, "d_model", "ff_dim")
        check_positive_ints(self, "n_layers", "n_heads", most=MAX_DEPTH)
        check_non_negative(self, "neighbours", "lambda1", "lambda2", "lambda_list", "warmup_steps", "clip_norm")
        if self.neighbours > NEAREST:
            raise ValueError(f"neighbours must be at most {NEAREST}, got {self.neighbours}")
        if self.d_model % self.n_heads:
            raise ValueError(f"d_model ({self.d_model}) must be a multiple of n_heads ({self.n_heads})")
        if not 0 <= self.dropout < 1:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout}")
        if self.superlative_words and not self.superlatives:
            raise ValueError("superlative_words needs superlatives (it sets how the superlative module reads)")

    @property
    def backbone_config(self) -> MTCMCtxConfig:
        """The part that reads the inputs: this config itself."""
        return self
