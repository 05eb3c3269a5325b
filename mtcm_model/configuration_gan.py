"""Architecture of MTCM-GAN (paper §IV-D, Table I): an MTCM plus a generator G and a discriminator D."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, ClassVar, Final

from mtcm_model.configuration_mtcm import MTCMConfig
from mtcm_model.configuration_utils import (
    ConfigMixin,
    as_tuples,
    check_non_negative,
    check_positive_ints,
    check_widths,
    field_names,
)

D_FUSIONS: Final = ("concat", "product")


@dataclass
class MTCMGANConfig(ConfigMixin):
    """The MTCM it trains (``mtcm``) and G / D; ``replace`` routes MTCM's fields to ``mtcm``."""

    model_type: ClassVar[str] = "mtcm-gan"

    mtcm: MTCMConfig = field(default_factory=MTCMConfig)  # the MTCM part, trained with J_MTCM

    # --- G and D ---
    conditioning: bool = True  # G sees (z, o_V); False: G sees z only
    z_dim: int = 100  # dim of z ~ N(0, 1)
    g_hidden: tuple[int, ...] = (100, 100, 100, 100)  # G widths, BN + ReLU, Table I
    d_hidden: tuple[int, ...] = (100, 200, 400, 1000)  # D widths, BN + ReLU, Table I
    gan_lambda: float = 0.2  # J_D = J_S + lambda * J, Table I
    # pairs per step in the adversarial terms (J_S's real and fake halves, J_G): the paper's G / D batch of 64.
    # D's J (the target likelihoods) still sees every pair; with every other candidate as a negative a step holds
    # ~400 pairs, and running G and D over all of them made an epoch 2 x MTCM's
    adversarial_pairs: int = 64
    # --- stabilisers (none in the paper) ---
    spectral_norm: bool = False  # D's linear layers spectrally normalised, no BN in D (Miyato et al., ICLR 2018)
    real_label: float = 1.0  # J_S's target for real pairs; 0.9 is one-sided label smoothing (Salimans et al., 2016)
    # D's input: concat, the pair (o_I, o_V) as Table I; product, also o_I * o_V (the MTCM recipe's fusion, here
    # inside D, for real and generated pairs alike: an MLP on the concatenation must learn the match itself)
    d_fusion: str = "concat"
    # D's J (and J_list) on real pairs also trains the MTCM part that makes them (True, the paper's J_D); False: D
    # learns on detached real pairs and the MTCM part only from J_MTCM, so D's noisy early gradients cannot slow it
    d_trains_mtcm: bool = True

    def __post_init__(self) -> None:
        as_tuples(self, "g_hidden", "d_hidden")
        if not isinstance(self.mtcm, MTCMConfig):
            raise ValueError(f"mtcm must be an MTCM config, got {type(self.mtcm).__name__}")
        check_positive_ints(self, "z_dim", "adversarial_pairs")
        check_widths(self, "g_hidden", "d_hidden")
        check_non_negative(self, "gan_lambda")
        if isinstance(self.real_label, bool) or not isinstance(self.real_label, (int, float)):
            raise ValueError(f"real_label must be a number in (0.5, 1], got {self.real_label!r}")
        if not 0.5 < self.real_label <= 1:
            raise ValueError(f"real_label must be in (0.5, 1], got {self.real_label}")
        if self.d_fusion not in D_FUSIONS:
            raise ValueError(f"d_fusion must be one of {', '.join(D_FUSIONS)}, got {self.d_fusion!r}")
        if self.d_fusion == "product" and self.mtcm.mlp_i[-1] != self.mtcm.mlp_v[-1]:
            raise ValueError(
                f"d_fusion 'product' needs mlp_i[-1] == mlp_v[-1], got {self.mtcm.mlp_i[-1]}, {self.mtcm.mlp_v[-1]}"
            )
        for name in ("spectral_norm", "d_trains_mtcm"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be true or false, got {getattr(self, name)!r}")

    @property
    def o_dim(self) -> int:
        """dim(o_I) + dim(o_V): the size of a (o_I, o_V) pair, G's output."""
        return self.mtcm.o_dim

    @property
    def backbone_config(self) -> MTCMConfig:
        """The part that reads the inputs: the MTCM's config."""
        return self.mtcm

    def replace(self, **changes: Any) -> MTCMGANConfig:
        """A copy with some fields changed; fields of the MTCM part (``lstm_hidden`` ...) go to ``mtcm``."""
        own = field_names(type(self))
        inner = {k: v for k, v in changes.items() if k not in own}
        outer = {k: v for k, v in changes.items() if k in own}
        if inner:
            outer["mtcm"] = outer.get("mtcm", self.mtcm).replace(**inner)
        return dataclasses.replace(self, **outer)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> MTCMGANConfig:
        """The config from ``to_dict``'s output (``mtcm`` nested)."""
        if not isinstance(d, dict) or not isinstance(d.get("mtcm"), dict):
            raise ValueError("mtcm-gan config needs an object 'mtcm' (its MTCM part)")
        return super().from_dict({**d, "mtcm": MTCMConfig.from_dict(d["mtcm"])})
