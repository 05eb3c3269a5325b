"""Named presets: per model an architecture config and a TrainConfig. ``paper`` is Table I."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Final

from mtcm_model.configuration_classic import ClassicConfig
from mtcm_model.configuration_ctx import MTCMCtxConfig
from mtcm_model.configuration_gan import MTCMGANConfig
from mtcm_model.configuration_mtcm import MTCMConfig
from mtcm_model.configuration_train import TrainConfig
from mtcm_model.registry import MODEL_TYPES, ModelConfig


@dataclass(frozen=True)
class Preset:
    """A named set of configs: ``model_config("mtcm-gan")``, ``train_config("mtcm-gan")``."""

    name: str
    models: Mapping[str, ModelConfig]
    train: Mapping[str, TrainConfig]

    def model_config(self, model_type: str) -> ModelConfig:
        return self.models[_known(model_type)]

    def train_config(self, model_type: str) -> TrainConfig:
        return self.train[_known(model_type)]


def _known(model_type: str) -> str:
    if model_type not in MODEL_TYPES:
        raise ValueError(f"model must be one of {', '.join(MODEL_TYPES)}, got {model_type!r}")
    return model_type


# not in the paper, in both presets and the demo's MTCM: each crop's RGB histogram (8 levels per channel, 512 bins,
# square-rooted) after its CNN features. The ImageNet encoders confuse near colours: of mtcm-ctx's absent misses on
# the 400-image grid's seed 23 (trained without it), "the orange ball" went to a brown ball, "the yellow mug" to an
# orange mug, "the black bottle" to a purple one; a nearest-centroid colour reading of the same histograms names
# the colour word of 100 % of that split's validation objects (4 levels: 98 %). Chosen on the early-stopping split
# (carved from training): MTCM there 0.0533 against 0.0566 log-loss without (seed 23, both at epoch 13)
COLOUR = 8
# not in the paper: the same small setting in both presets. "None of these" in J_list and a quarter of the
# instructions also trained as a copy without their target, as MTCM's demo preset: at PFN-PIC size (bins, seed 0,
# both stopped on the calibration split) the calibration split's NLL 0.0205 against 0.0211 without them, its
# `ambiguous` ceiling 72.8 against 58.8, and on held-out images absent P / R 84 / 100 against 62 / 70
# (bench/RESULTS.md as of 91453fd); on the demo-sized data (80 images) NLL 0.0722 against 0.0767, top-1 the same. They were left
# out while the preset trained a fixed 6 epochs: on the demo data they slowed its training (73 % top-1 without)
CTX = MTCMCtxConfig(
    named_source=True, neighbours=3, superlatives=True, superlative_words=True, list_none=True, colour_bins=COLOUR
)
# 14 epochs, every one (patience 0: nothing stops early, so the whole held-out split calibrates). The held-out
# log-loss has fallen to epoch 12-14 wherever it was followed: at PFN-PIC size on the bins (seed 0) and WRS (seeds
# 0, 1); on the demo-sized data (0.0722 at 13, 0.0696 at 14, bench/RESULTS.md as of 91453fd); at 400 images with
# colour (seed 23: 0.0466 at epoch 4, 0.0451-0.0468 at 5-7, then 0.0393 at 8 and 0.0345 at 14). A patience of 3
# stopped that run at epoch 7 and kept epoch 4, on a plateau of its half of the split (0.0479 -> 0.0483)
CTX_TRAIN = TrainConfig(
    lr=5e-4, betas=(0.9, 0.999), batch_size=256, epochs=14, negatives="all", absent_copies=0.25, patience=0
)


def _preset(name: str, mtcm: MTCMConfig, gan: MTCMGANConfig, train: TrainConfig, gan_batch_size: int) -> Preset:
    """MTCM-GAN composes this MTCM; Classic shares its backbone widths; only G / D's batch differs.
    mtcm-ctx has no paper setting: both presets give it ``CTX`` / ``CTX_TRAIN``."""
    return Preset(
        name,
        {
            "mtcm": mtcm,
            "mtcm-gan": gan.replace(mtcm=mtcm),
            "classic": ClassicConfig(**mtcm.to_dict()),
            "mtcm-ctx": CTX,
        },
        {
            "mtcm": train,
            "mtcm-gan": train.replace(batch_size=gan_batch_size),
            "classic": train,
            "mtcm-ctx": CTX_TRAIN,
        },
    )


PAPER: Final = _preset("paper", MTCMConfig(), MTCMGANConfig(), TrainConfig(), gan_batch_size=64)  # Table I

DEMO: Final = _preset(  # small enough to train on 2 CPU cores in a few minutes, with the best recipe
    "demo",
    MTCMConfig(
        lstm_layers=1,
        lstm_hidden=128,
        mlp_i=(256, 256),
        mlp_v=(256, 256),
        mlp_s=(256, 64),
        targ_hidden=256,
        dropout=0.1,
        fusion="product",  # recipe (the paper is silent on how o_I and o_V meet)
        lambda_list=1.0,  # recipe: J_list
        list_none=True,  # recipe: "none of these" in J_list (absent targets, target-removed copies)
        named_source=True,  # recipe: the source the words name, for triage's wrong_source
        colour_bins=COLOUR,  # recipe: each crop's colour histogram read with its CNN features
    ),
    # D as small as G and MTCM here; D also sees o_I * o_V (chosen on the calibration split, bench/gan_stability.py:
    # top-1 41.9 vs 37.4 %, seed spread of region-wise gamma = 1 0.8 vs 2.3 points, 10 % of s11, 3 seeds)
    MTCMGANConfig(g_hidden=(128, 128, 128, 128), d_hidden=(128, 128, 256, 256), d_fusion="product"),
    TrainConfig(
        lr=1e-3,
        betas=(0.9, 0.999),
        batch_size=64,
        epochs=25,
        gamma=2,
        gan_lr=5e-4,
        negatives="all",
        absent_copies=0.25,
        patience=3,  # MTCM memorises the demo-sized training scenes (95.6 vs 78.9 % top-1, trained-on vs calibration)
    ),
    gan_batch_size=64,
)

PRESETS: Final = {"paper": PAPER, "demo": DEMO}
