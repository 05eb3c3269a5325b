"""`mtcm-viz features`: compute and cache text and image features."""

from __future__ import annotations

from typing import Annotated, Optional

import typer

from cli import options as opt
from cli.common import progress_bars, user_errors

app = typer.Typer(no_args_is_help=True, rich_markup_mode=None, help="Compute and cache encoder features.")


@app.command()
def extract(
    data: opt.DataArg,
    split: Annotated[Optional[list[str]], typer.Option(help="Split(s); default: all present.")] = None,
    text_encoder: opt.TextEncOpt = "minilm",
    image_encoder: opt.ImageEncOpt = "efficientnet-lite0",
    text_layer: opt.TextLayerOpt = None,
    lang: opt.LangOpt = opt.Lang.en,
    device: opt.DeviceOpt = opt.Device.cpu,
    batch_size: Annotated[int, typer.Option(min=1, help="Encoder batch size.")] = 64,
    cache_dir: opt.CacheOpt = None,
) -> None:
    """Compute and cache the encoder features of a data set.

    Keyed by the data's content and the encoder config; train, evaluate and predict reuse them.

    Examples:

    \b
      mtcm-viz features extract DATA
      mtcm-viz features extract DATA --text-encoder bert-large-uncased \\
        --image-encoder vgg16
    """
    from mtcm_viz.features.cache import extract_splits
    from mtcm_viz.inference import check_device

    with user_errors():
        check_device(device.value)
        with progress_bars() as progress:
            done = extract_splits(
                data,
                opt.encoder_spec(text_encoder, image_encoder, text_layer),
                splits=split,
                lang=lang.value,
                device=device.value,
                batch_size=batch_size,
                cache_dir=cache_dir,
                progress=progress,
            )
    for d in done:
        typer.echo(
            f"{d.split}: {d.instructions} instructions, {d.candidates} candidates -> {d.path} ({d.seconds:.1f} s)"
        )
