"""Options shared by several commands: choices, encoders, device, cache, language."""

from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import Annotated, Optional

import typer

from mtcm_viz.defaults import ABSENT_ERROR, DEFAULT_COVERAGE, DEFAULT_THRESHOLD


class Lang(str, Enum):
    """Instruction languages of PFN-PIC."""

    en = "en"
    ja = "ja"


class Device(str, Enum):
    """Where models and encoders run."""

    cpu = "cpu"
    cuda = "cuda"


DataArg = Annotated[Path, typer.Argument(metavar="DATA", help="Data set folder (PFN-PIC layout).")]
LangOpt = Annotated[Lang, typer.Option(help="Instruction language.")]
DeviceOpt = Annotated[Device, typer.Option(help="cpu or cuda.")]
TextEncOpt = Annotated[
    str,
    typer.Option(
        help="minilm (offline default), any Hugging Face model name or folder (bert-large-uncased "
        "is the paper's), or word (word-level tokens, the paper's Classic)."
    ),
]
ImageEncOpt = Annotated[
    str, typer.Option(help="efficientnet-lite0 (offline default) or vgg16 (the paper's; torch hub cache).")
]
TextLayerOpt = Annotated[
    Optional[str], typer.Option(help="contextual (last hidden states, the default) or embeddings (input table).")
]
CacheOpt = Annotated[Optional[Path], typer.Option(help="Feature cache folder (default ~/.cache/mtcm-viz).")]
ThresholdOpt = Annotated[
    Optional[float],
    typer.Option(
        metavar="P",
        help=f"Likely when likelihood >= threshold (default: the checkpoint's calibrated one, else {DEFAULT_THRESHOLD}).",
    ),
]
CoverageOpt = Annotated[
    Optional[float],
    typer.Option(
        metavar="P",
        help="Candidate sets hold the target for this share of instructions (conformal; default: the coverage the "
        f"checkpoint chose at training, {DEFAULT_COVERAGE} for checkpoints that chose none).",
    ),
]
AbsentErrorOpt = Annotated[
    Optional[float],
    typer.Option(
        metavar="P",
        help="Share of instructions with a target the sets may call target absent (default: the calibrated one, "
        f"{ABSENT_ERROR}).",
    ),
]
SkipOpt = Annotated[bool, typer.Option("--skip-invalid", help="Skip malformed lines, report them.")]


def encoder_spec(text_encoder: str, image_encoder: str, text_layer: str | None):
    """The EncoderSpec of the encoder options (a bad value is a UserError)."""
    from mtcm_viz.errors import UserError
    from mtcm_viz.features.encoders import EncoderSpec

    try:
        layer = {} if text_layer is None else {"text_layer": text_layer}  # None: EncoderSpec's default
        return EncoderSpec(text_encoder=text_encoder, image_encoder=image_encoder, **layer)
    except ValueError as e:
        raise UserError(str(e)) from None
