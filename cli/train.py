"""`mtcm-viz train`: train MTCM, MTCM-GAN or Classic on a data set."""

from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import Annotated, Optional

import typer

from cli.common import check_outputs, echo_fit, progress_bars, user_errors
from cli.options import (
    CacheOpt,
    DataArg,
    Device,
    DeviceOpt,
    ImageEncOpt,
    Lang,
    LangOpt,
    TextEncOpt,
    TextLayerOpt,
    encoder_spec,
)
from mtcm_model.configuration_gan import D_FUSIONS
from mtcm_model.configuration_train import NEGATIVES
from mtcm_model.presets import PRESETS
from mtcm_model.registry import MODEL_TYPES
from mtcm_viz.io import CONFIG_FILE


def choices(name: str, values) -> type[Enum]:
    """A typer choice enum of ``values`` (members named as the values, "-" as "_")."""
    return Enum(name, {v.replace("-", "_"): v for v in values}, type=str)


# the choices come from mtcm_model (its registry, presets and TrainConfig's negatives): importing it costs a few
# ms, paid only when `train` is run or its help shown (the top-level --help does not import this module)
ModelName = choices("ModelName", MODEL_TYPES)
Negatives = choices("Negatives", NEGATIVES)
Preset = choices("Preset", PRESETS)
DFusion = choices("DFusion", D_FUSIONS)


def on_disk(out: Path) -> str:
    """What an interrupted training run left in its run folder."""
    import json

    try:
        epoch = json.loads((out / CONFIG_FILE).read_text(encoding="utf-8"))["info"]["epoch"]
    except (OSError, ValueError, KeyError, TypeError):
        return f"no checkpoint in {out}"
    return f"{out} holds the complete checkpoint of epoch {epoch} (continue with --resume)"


def epoch_line(row: dict) -> str:
    """One epoch of the training history, as train prints it."""
    pct = lambda k: "-" if row.get(k) is None or row[k] != row[k] else f"{100 * row[k]:.1f} %"
    line = (
        f"epoch {row['epoch']}: loss {row.get('loss', float('nan')):.4f}, validation top-1 {pct('val_top1')}, "
        f"region-wise (γ=1, calibrated) {pct('val_region_g1')}, source at the target {pct('val_source_acc')}"
    )
    if row.get("stop_nll") is not None:  # what early stopping (patience) reads, on its own split
        line += f", early-stopping log-loss {row['stop_nll']:.4f}"
    elif row.get("calibration_nll") is not None:
        line += f", calibration log-loss {row['calibration_nll']:.4f}"
    # numbers with a folder in their name (MTCM-GAN's discriminator/real_accuracy): "discriminator real accuracy"
    extra = [f"{k.replace('/', ' ').replace('_', ' ')} {pct(k)}" for k in row if "/" in k]
    return "; ".join([line, *extra])


def train(
    data: DataArg,
    out: Annotated[Path, typer.Option(help="Run folder for the checkpoint.")],
    model: Annotated[ModelName, typer.Option(help="Which model.")] = ModelName.mtcm,
    preset: Annotated[Preset, typer.Option(help="paper: Table I; demo: small, CPU.")] = Preset.demo,
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
    split_seed: Annotated[
        Optional[int],
        typer.Option(help="Seed of the calibration split (default: --seed); one for all members of an ensemble."),
    ] = None,
    epochs: Annotated[Optional[int], typer.Option(min=0, help="Epochs (default: the preset's).")] = None,
    patience: Annotated[
        Optional[int],
        typer.Option(
            min=0,
            help="Stop once the early-stopping split's log-loss (half of the held-out scenes) has not improved for "
            "this many epochs, keeping the best epoch (0: every epoch; default: the preset's).",
        ),
    ] = None,
    gamma: Annotated[Optional[int], typer.Option(min=1, help="Incorrect pairs per correct pair.")] = None,
    negatives: Annotated[
        Optional[Negatives], typer.Option(help="random: gamma random others (paper); all: every other candidate.")
    ] = None,
    train_fraction: Annotated[float, typer.Option(help="Use this share of the training samples.")] = 1.0,
    absent_copies: Annotated[
        Optional[float],
        typer.Option(min=0.0, max=1.0, help="Share of instructions also trained without their target (none fits)."),
    ] = None,
    list_none: Annotated[
        Optional[bool], typer.Option("--list-none/--no-list-none", help='"None of these" in J_list.')
    ] = None,
    colour_bins: Annotated[
        Optional[int],
        typer.Option(
            min=0,
            max=16,
            metavar="N",
            help="Levels per channel of each crop's colour histogram (0: none; default: the preset's).",
        ),
    ] = None,
    device: DeviceOpt = Device.cpu,
    resume: Annotated[bool, typer.Option("--resume", help="Continue from the checkpoint in --out.")] = False,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Replace a checkpoint already in --out (refused otherwise).")
    ] = False,
    rrd: Annotated[Optional[Path], typer.Option(help="Log losses and validation metrics to this .rrd.")] = None,
    text_encoder: TextEncOpt = "minilm",
    image_encoder: ImageEncOpt = "efficientnet-lite0",
    text_layer: TextLayerOpt = None,
    no_source_head: Annotated[bool, typer.Option("--no-source-head", help="Ablation: no MLP-S / J_src.")] = False,
    no_conditioning: Annotated[bool, typer.Option("--no-conditioning", help="MTCM-GAN: G sees z only.")] = False,
    spectral_norm: Annotated[
        Optional[bool], typer.Option("--spectral-norm/--no-spectral-norm", help="MTCM-GAN: spectral norm in D.")
    ] = None,
    real_label: Annotated[
        Optional[float],
        typer.Option(help="MTCM-GAN: J_S's target for real pairs (below 1: one-sided label smoothing)."),
    ] = None,
    g_lr: Annotated[Optional[float], typer.Option(help="MTCM-GAN: G's learning rate (default: D's).")] = None,
    text_lr: Annotated[
        Optional[float], typer.Option(help="With --finetune-text: the text encoder's learning rate (default 2e-5).")
    ] = None,
    d_fusion: Annotated[
        Optional[DFusion], typer.Option(help="MTCM-GAN: D sees the pair (concat) or also o_I * o_V (product).")
    ] = None,
    d_trains_mtcm: Annotated[
        Optional[bool],
        typer.Option(
            "--d-trains-mtcm/--no-d-trains-mtcm",
            help="MTCM-GAN: D's target loss also trains the MTCM part (the paper) or D learns on detached pairs.",
        ),
    ] = None,
    finetune_text: Annotated[bool, typer.Option("--finetune-text", help="Fine-tune the sub-word encoder too.")] = False,
    lang: LangOpt = Lang.en,
    cache_dir: CacheOpt = None,
) -> None:
    """Train a model on a data set's train split.

    Writes model.safetensors, optimizer.safetensors and config.json to --out; validates on the
    validation split every epoch.

    Examples:

    \b
      mtcm-viz train DATA --out runs/ctx --model mtcm-ctx
      mtcm-viz train DATA --out runs/gan --model mtcm-gan --epochs 10
      torchrun --nproc-per-node 2 --no-python mtcm-viz train DATA --out runs/ddp
    """
    from mtcm_viz.training.trainer import TrainOptions
    from mtcm_viz.training.trainer import train as run_train

    given = lambda **kw: {k: v for k, v in kw.items() if v is not None}
    check_outputs([data, out], rrd=rrd)
    with user_errors(on_interrupt=lambda: on_disk(out)):
        opts = TrainOptions(
            model=model.value,
            preset=preset.value,
            train_overrides=given(
                seed=seed,
                split_seed=split_seed,
                epochs=epochs,
                patience=patience,
                gamma=gamma,
                train_fraction=train_fraction,
                absent_copies=absent_copies,
                negatives=negatives.value if negatives else None,
                g_lr=g_lr,
                text_lr=text_lr,
            ),
            model_overrides=given(
                source_head=False if no_source_head else None,
                conditioning=False if no_conditioning else None,
                text_finetune=True if finetune_text else None,
                list_none=list_none,
                colour_bins=colour_bins,
                spectral_norm=spectral_norm,
                real_label=real_label,
                d_fusion=d_fusion.value if d_fusion else None,
                d_trains_mtcm=d_trains_mtcm,
            ),
            encoders=encoder_spec(text_encoder, image_encoder, text_layer),
            device=device.value,
            resume=resume,
            overwrite=overwrite,
            rrd=rrd,
            lang=lang.value,
            cache_dir=cache_dir,
        )
        with progress_bars() as progress:
            res = run_train(data, out, opts, progress=progress, on_epoch=lambda row: echo_fit(epoch_line(row)))
    if res.stopped_early:
        ended = (
            f"stopped early at epoch {res.stopped_early}" if res.stopped_early < res.epochs else "last epoch trained"
        )
        echo_fit(
            f"{ended}: the early-stopping split's NLL was best at epoch {res.best_epoch}, whose weights the checkpoint "
            "keeps"
        )
    echo_fit(f"checkpoint: {out} ({res.steps} steps, {res.seconds:.0f} s)")
