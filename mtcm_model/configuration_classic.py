"""Architecture of the Classic baseline (appendix): MTCM's backbone as g1 / g2, hinge loss J_sim."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from mtcm_model.configuration_mtcm import MTCMConfig
from mtcm_model.configuration_utils import check_non_negative


@dataclass
class ClassicConfig(MTCMConfig):
    """MTCM's fields (mlp_i is g1, mlp_v is g2; ``targ_hidden`` and ``lambda1`` unused) plus the margin."""

    model_type: ClassVar[str] = "classic"

    margin: float = 0.1  # lambda_M of the hinge loss J_sim

    def __post_init__(self) -> None:
        super().__post_init__()
        check_non_negative(self, "margin")
        if self.mlp_i[-1] != self.mlp_v[-1]:
            raise ValueError(
                f"classic needs equal output widths of g1 and g2 (mlp_i[-1] == mlp_v[-1]), "
                f"got {self.mlp_i[-1]} and {self.mlp_v[-1]}"
            )
