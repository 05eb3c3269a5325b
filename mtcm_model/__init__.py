"""PyTorch models of Magassouba et al.: MTCM, MTCM-GAN, the Classic baseline and the scene-context mtcm-ctx, with their configs."""

from __future__ import annotations

from mtcm_model.configuration_classic import ClassicConfig
from mtcm_model.configuration_ctx import MTCMCtxConfig
from mtcm_model.configuration_gan import MTCMGANConfig
from mtcm_model.configuration_mtcm import MTCMConfig
from mtcm_model.configuration_train import TrainConfig
from mtcm_model.presets import DEMO, PAPER, PRESETS, Preset
from mtcm_model.registry import MODEL_TYPES, ModelConfig, build_model, config_class

__all__ = [
    "DEMO",
    "MODEL_TYPES",
    "PAPER",
    "PRESETS",
    "ClassicConfig",
    "MTCMCtxConfig",
    "MTCMConfig",
    "MTCMGANConfig",
    "ModelConfig",
    "Preset",
    "TrainConfig",
    "build_model",
    "config_class",
]
