"""The defaults a user meets, defined once: the library's modules and the CLI read them from here.

A checkpoint trained by this version stores its own (the candidate sets' coverage chosen on its early-stopping
split, the calibrated threshold, the absent test's error rate); these apply where a checkpoint has none.
"""

from __future__ import annotations

from typing import Final

DEFAULT_COVERAGE: Final = 0.9  # the candidate sets' coverage where a checkpoint chose none (calibrated before)
COVERAGES: Final = (0.9, 0.95, 0.98)  # the default coverages training chooses from (``conformal.default_coverage``)
ABSENT_ERROR: Final = 0.01  # share of instructions with a target that the absent test may call "target absent"
LOOKALIKE_SHARE: Final = 0.9  # candidates look alike when closer than this share of a scene's pairs (lookalikes)
DEFAULT_THRESHOLD: Final = 0.5  # "likely" threshold of checkpoints without a calibration
AUDIT_FOLDS: Final = 5  # `audit`: folds of the training images
AUDIT_TOP: Final = 200  # `audit`: suspects in its recording
WEAK_TOP1: Final = 0.5  # below this top-1 on its calibration split, predict and triage warn: the sets are the model's
# doubt (the categories' measured precision, README, is of models right on 62-95 % of their calibration split)
REGION_TRIALS: Final = 5  # draws of the region-wise protocol's incorrect pairs (`evaluate --trials`, the epoch line)
