"""How a model is trained (optimiser, epochs, batch, gamma, data share, seed), apart from what it is."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

from mtcm_model.configuration_utils import ConfigMixin, as_tuples, check_betas, check_positive_ints

NEGATIVES: Final = ("random", "all")


@dataclass
class TrainConfig(ConfigMixin):
    """The training loop and the optimisers; the paper's values are Table I."""

    # --- loop ---
    epochs: int = 30  # passes over the training samples
    batch_size: int = 128  # pairs per step: 128 for MTCM, 64 for MTCM-GAN's G and D (Table I)
    gamma: int = 1  # incorrect pairs per correct pair in training (negatives "random")
    negatives: str = "random"  # random: gamma random other candidates (paper); all: every other candidate
    train_fraction: float = 1.0  # share of the training samples used (seeded subset)
    seed: int = 0  # model initialisation, subset, shuffling, negative sampling, calibration split
    split_seed: int | None = None  # the calibration split and the subset from this seed instead (None: seed):
    # models of an ensemble differ in seed and share split_seed, so that none has trained on its calibration split
    calibration_fraction: float = 0.1  # share of training scenes held out to calibrate (0: none)
    patience: int = 0  # recipe: stop once the early-stopping split's NLL has not improved for this many epochs and
    # keep the best epoch's weights (early stopping against memorised training scenes; 0: every epoch, paper)
    stop_share: float = 0.5  # with patience: share of the held-out scenes that early stopping reads; the rest
    # calibrates, so the sets' coverage is measured on scenes the model was not selected on (0: one split does
    # both, as checkpoints stored before this field)
    absent_copies: float = 0.0  # recipe: share of instructions also trained as a copy without their target
    # (all its pairs incorrect; "none" in J_list), so that any data teaches "none fits" (0: paper)

    # --- Adam: the MTCM part (and Classic) ---
    lr: float = 2e-5  # Table I
    betas: tuple[float, float] = (0.99, 0.9)  # (beta1, beta2) as printed in Table I

    # --- Adam: G and D of MTCM-GAN ---
    gan_lr: float = 2e-4  # Table I
    gan_betas: tuple[float, float] = (0.5, 0.9)  # Table I
    g_lr: float | None = None  # G's own learning rate (TTUR, Heusel et al., 2017); None: gan_lr, as Table I
    # the fine-tuned text encoder's learning rate (text_finetune): Table I's 2e-5, whatever ``lr`` the rest has;
    # the demo presets' 5e-4 / 1e-3 on MiniLM wiped out what it knew (mtcm-ctx: 15 % top-1 after 3 epochs)
    text_lr: float = 2e-5

    @property
    def stops_on_own_split(self) -> bool:
        """Whether early stopping reads a split of its own (patience and a stop_share), apart from calibration."""
        return self.patience > 0 and self.stop_share > 0 and self.calibration_fraction > 0

    @property
    def data_seed(self) -> int:
        """The seed of the calibration split and of the ``train_fraction`` subset."""
        return self.seed if self.split_seed is None else self.split_seed

    def __post_init__(self) -> None:
        as_tuples(self, "betas", "gan_betas")
        check_positive_ints(self, "batch_size", "gamma")
        if not isinstance(self.epochs, int) or self.epochs < 0:
            raise ValueError(f"epochs must be an integer >= 0, got {self.epochs!r}")
        for name in ("seed", *(("split_seed",) if self.split_seed is not None else ())):
            if isinstance(getattr(self, name), bool) or not isinstance(getattr(self, name), int):
                raise ValueError(f"{name} must be an integer, got {getattr(self, name)!r}")
        if not 0 < self.train_fraction <= 1:
            raise ValueError(f"train_fraction must be in (0, 1], got {self.train_fraction}")
        if self.negatives not in NEGATIVES:
            raise ValueError(f"negatives must be one of {', '.join(NEGATIVES)}, got {self.negatives!r}")
        if not isinstance(self.patience, int) or isinstance(self.patience, bool) or self.patience < 0:
            raise ValueError(f"patience must be an integer >= 0, got {self.patience!r}")
        if not isinstance(self.absent_copies, (int, float)) or not 0 <= self.absent_copies <= 1:
            raise ValueError(f"absent_copies must be in [0, 1], got {self.absent_copies!r}")
        if not isinstance(self.stop_share, (int, float)) or not 0 <= self.stop_share < 1:
            raise ValueError(f"stop_share must be in [0, 1), got {self.stop_share!r}")
        if not 0 <= self.calibration_fraction < 1:
            raise ValueError(f"calibration_fraction must be in [0, 1), got {self.calibration_fraction}")

        for name in ("lr", "gan_lr", "text_lr", *(("g_lr",) if self.g_lr is not None else ())):
            if isinstance(getattr(self, name), bool) or not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        check_betas(self, "betas", "gan_betas")
