"""`mtcm-viz audit`: the label errors of a training split, found out of sample."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from cli.common import progress_bars, user_errors
from cli.options import CacheOpt, DataArg, Device, DeviceOpt, ImageEncOpt, Lang, LangOpt, TextEncOpt, TextLayerOpt
from cli.train import ModelName, Preset
from mtcm_viz.defaults import AUDIT_FOLDS, AUDIT_TOP


def audit(
    data: DataArg,
    out: Annotated[Path, typer.Option(help="Folder for the fold models, suspects.csv and audit.rrd.")],
    folds: Annotated[int, typer.Option(min=2, metavar="K", help="Folds of the training images.")] = AUDIT_FOLDS,
    model: Annotated[ModelName, typer.Option(help="Which model.")] = ModelName.mtcm,
    preset: Annotated[Preset, typer.Option(help="paper: Table I; demo: small, CPU.")] = Preset.demo,
    seed: Annotated[int, typer.Option(help="Random seed (the folds, and each fold's training).")] = 0,
    epochs: Annotated[Optional[int], typer.Option(min=1, metavar="N", help="Epochs (default: the preset's).")] = None,
    top: Annotated[int, typer.Option(min=1, metavar="N", help="Suspects in audit.rrd.")] = AUDIT_TOP,
    resume: Annotated[bool, typer.Option("--resume", help="Continue a stopped audit in --out.")] = False,
    text_encoder: TextEncOpt = "minilm",
    image_encoder: ImageEncOpt = "efficientnet-lite0",
    text_layer: TextLayerOpt = None,
    lang: LangOpt = Lang.en,
    device: DeviceOpt = Device.cpu,
    cache_dir: CacheOpt = None,
) -> None:
    """Find the label errors of a training split, out of sample.

    Splits the training images into K folds, trains on K-1 and predicts the held-out one, until every training
    instruction has a prediction from a model that never saw its scene; writes OUT/suspects.csv (every
    instruction, most suspect first, an empty action column to fill with keep / drop / relabel) and
    OUT/audit.rrd (the top suspects, for the viewer and triage). Then `mtcm-viz dataset fix`.

    Examples:

    \b
      mtcm-viz audit DATA --out audit --folds 3
      mtcm-viz audit DATA --out audit --resume
      mtcm-viz dataset fix DATA audit/suspects.csv --out DATA-fixed
    """
    from cli.options import encoder_spec
    from mtcm_viz.training.trainer import TrainOptions
    from mtcm_viz.triage.audit import RECORDING, SUSPECTS, audit_recording
    from mtcm_viz.triage.audit import audit as run_audit

    with user_errors():
        opts = TrainOptions(
            model=model.value,
            preset=preset.value,
            train_overrides={"seed": seed, **({"epochs": epochs} if epochs else {})},
            encoders=encoder_spec(text_encoder, image_encoder, text_layer),
            device=device.value,
            lang=lang.value,
            cache_dir=cache_dir,
        )

        def on_fold(done: int, k: int, seconds: float, eta: float | None) -> None:
            left = f", about {eta / 60:.0f} min left" if eta is not None and done < k else ""
            typer.echo(f"fold {done} of {k} done ({seconds / 60:.1f} min in{left})")

        with progress_bars() as progress:
            res = run_audit(data, out, opts, folds=folds, resume=resume, on_fold=on_fold, progress=progress)
        audit_recording(res, data, out / RECORDING, top=top, cache_dir=cache_dir)
    kinds = {}
    for r in res.rows:
        kinds[r["kind"]] = kinds.get(r["kind"], 0) + 1
    typer.echo(
        f"{len(res.rows)} training instructions audited in {res.seconds / 60:.1f} min ({res.resumed} folds resumed): "
        + ", ".join(f"{k} {n}" for k, n in sorted(kinds.items(), key=lambda kv: -kv[1]))
    )
    if res.resumed and res.folds_seconds is not None:
        typer.echo(f"the {res.folds} folds took {res.folds_seconds / 60:.1f} min in all, the resumed ones included")
    typer.echo(f"suspects: {out / SUSPECTS} (most suspect first); recording: {out / RECORDING}")
