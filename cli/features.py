"""`mtcm-viz features`: compute and cache text and image features."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from cli.common import Lang, progress_bars, user_errors
from cli.train import CacheOpt, Device, ImageEncOpt, TextEncOpt, TextLayerOpt, spec

app = typer.Typer(no_args_is_help=True, rich_markup_mode=None, help="Compute and cache encoder features.")


@app.command()
def extract(
    data: Annotated[Path, typer.Argument(help="Data set folder (PFN-PIC layout).")],
    split: Annotated[Optional[list[str]], typer.Option(help="Split(s); default: all present.")] = None,
    text_encoder: TextEncOpt = "minilm",
    image_encoder: ImageEncOpt = "efficientnet-lite0",
    text_layer: TextLayerOpt = "contextual",
    lang: Annotated[Lang, typer.Option(help="Instruction language.")] = Lang.en,
    device: Annotated[Device, typer.Option(help="cpu or cuda.")] = Device.cpu,
    batch_size: Annotated[int, typer.Option(min=1, help="Encoder batch size.")] = 64,
    cache_dir: CacheOpt = None,
) -> None:
    """Extract features once (keyed by data content + encoder config); later runs reuse them.

    Example: mtcm-viz features extract data/synth
    """
    import time

    from mtcm_viz.data import load_split
    from mtcm_viz.data.pfnpic import available_splits
    from mtcm_viz.features.cache import cache_key, default_cache_dir, get_features
    from mtcm_viz.inference import check_device

    with user_errors():
        check_device(device.value)
        s = spec(text_encoder, image_encoder, text_layer)
        for sp in split or available_splits(data, lang.value):
            ds = load_split(data, sp, lang=lang.value)
            t0 = time.perf_counter()
            with progress_bars(f"{sp}: ") as progress:
                get_features(ds, s, cache_dir=cache_dir, device=device.value, batch_size=batch_size,
                             progress=progress)
            where = (cache_dir or default_cache_dir()) / "features" / f"{cache_key(ds, s)}.safetensors"
            typer.echo(f"{sp}: {len(ds.samples)} instructions, {sum(x.n_candidates for x in ds.scenes)} "
                       f"candidates -> {where} ({time.perf_counter() - t0:.1f} s)")
