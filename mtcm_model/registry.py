"""The explicit registry: model type -> config class and model class (imported when built)."""

from __future__ import annotations

import importlib
from typing import Final, Union

from mtcm_model.configuration_classic import ClassicConfig
from mtcm_model.configuration_ctx import MTCMCtxConfig
from mtcm_model.configuration_gan import MTCMGANConfig
from mtcm_model.configuration_mtcm import MTCMConfig

ModelConfig = Union[MTCMConfig, MTCMGANConfig, ClassicConfig, MTCMCtxConfig]

CONFIGS: Final = {
    "mtcm": MTCMConfig,
    "mtcm-gan": MTCMGANConfig,
    "classic": ClassicConfig,
    "mtcm-ctx": MTCMCtxConfig,
}
MODELS: Final = {  # module, class: torch is imported only when a model is built
    "mtcm": ("mtcm_model.modeling_mtcm", "MTCM"),
    "mtcm-gan": ("mtcm_model.modeling_gan", "MTCMGAN"),
    "classic": ("mtcm_model.modeling_classic", "Classic"),
    "mtcm-ctx": ("mtcm_model.modeling_ctx", "MTCMCtx"),
}
MODEL_TYPES: Final = tuple(CONFIGS)


def config_class(model_type: str) -> type:
    """The config class of a model type."""
    if model_type not in CONFIGS:
        raise ValueError(f"model must be one of {', '.join(MODEL_TYPES)}, got {model_type!r}")
    return CONFIGS[model_type]


def build_model(cfg: ModelConfig):
    """The model a config describes (randomly initialised)."""
    module, name = MODELS[cfg.model_type]
    return getattr(importlib.import_module(module), name)(cfg)
