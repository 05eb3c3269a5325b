"""PyTorch models of Magassouba et al.: MTCM, MTCM-GAN and the Classic baseline."""

from __future__ import annotations

from mtcm_model.configuration_mtcm import DEMO, MODELS, PAPER, PRESETS, MTCMConfig


def build_model(cfg: MTCMConfig):
    """The model a config names (an explicit registry)."""
    from mtcm_model.modeling_classic import Classic
    from mtcm_model.modeling_gan import MTCMGAN
    from mtcm_model.modeling_mtcm import MTCM

    registry = {"mtcm": MTCM, "mtcm-gan": MTCMGAN, "classic": Classic}
    return registry[cfg.model](cfg)


__all__ = ["DEMO", "MODELS", "PAPER", "PRESETS", "MTCMConfig", "build_model"]
