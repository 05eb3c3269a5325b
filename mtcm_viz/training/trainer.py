"""Training loop for every model, single process or DistributedDataParallel (torchvision reference shape).

``train`` resolves the configs, builds the inputs and the model, then runs ``train_one_epoch`` and
``validate`` per epoch and writes the checkpoint. The model owns its optimisers and its training
step (MTCM-GAN: D then G), so nothing here depends on which model it is.
"""

from __future__ import annotations

import contextlib
import copy
import logging
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Final

import numpy as np
import torch

from mtcm_model import PRESETS, ModelConfig, TrainConfig, build_model
from mtcm_viz.checkpoint import (
    CONFIG_FILE,
    MODEL_FILE,
    OPTIM_FILE,
    Checkpoint,
    load_checkpoint,
    load_optimizers,
    save_checkpoint,
)
from mtcm_viz.data import load_split
from mtcm_viz.data.schema import IMAGE_KEY, Dataset
from mtcm_viz.data.synth import read_manifest
from mtcm_viz.defaults import REGION_TRIALS
from mtcm_viz.errors import UserError
from mtcm_viz.features.cache import ProgressFactory
from mtcm_viz.features.encoders import EncoderSpec, build_vocab, load_text_encoder
from mtcm_viz.inference import check_device, check_scene_sizes, final_calibration, held_out, held_out_calibrations
from mtcm_viz.inputs import FeatureSet, build_inputs, make_batch, score_all
from mtcm_viz.io import FolderLock
from mtcm_viz.metrics import accuracy, region_draws, source_accuracy, top1
from mtcm_viz.reliability.calibration import IDENTITY
from mtcm_viz.training.pairs import absent_copy_pairs, training_pairs
from mtcm_viz.viz.curves import TrainingCurves, training_curves
from mtcm_viz.words.wording import LANGS as WORD_LANGS
from mtcm_viz.words.wording import training_vocabulary

log = logging.getLogger(__name__)


@dataclass
class TrainOptions:
    """How to run training; what is trained is the preset's configs with the overrides applied."""

    model: str = "mtcm"
    preset: str = "demo"
    train_overrides: dict[str, Any] = field(default_factory=dict)  # TrainConfig fields: seed, epochs, gamma, ...
    model_overrides: dict[str, Any] = field(default_factory=dict)  # architecture fields: source_head, ...
    encoders: EncoderSpec = field(default_factory=EncoderSpec)
    device: str = "cpu"
    resume: bool = False
    overwrite: bool = False  # replace a checkpoint already in the run folder
    rrd: Path | None = None  # training curves recording
    lang: str = "en"
    cache_dir: Path | None = None
    exclude_scenes: tuple[int, ...] = ()  # training-split scenes (by index) neither trained nor calibrated on


@dataclass
class TrainResult:
    """What a training run did (the checkpoint is in ``out``)."""

    out: Path
    epochs: int
    steps: int
    seconds: float
    history: list[dict[str, float]]
    data_seconds: float = 0.0  # time spent building batches (for the speed ratio)
    model_seconds: float = 0.0  # time spent in forward / backward / step
    stopped_early: int | None = None  # the epoch training stopped at when the checkpoint holds an earlier, best
    # epoch (early stopping; also at the last epoch, ``epochs``, when an earlier one was better)
    best_epoch: int | None = None


def resolve_configs(opts: TrainOptions) -> tuple[ModelConfig, TrainConfig]:
    """The preset's model and train configs with the options' overrides (input dims not yet set)."""
    if opts.preset not in PRESETS:
        raise UserError(f"unknown preset {opts.preset!r} (choose from {', '.join(PRESETS)})")
    preset = PRESETS[opts.preset]
    try:
        model_cfg = preset.model_config(opts.model).replace(**opts.model_overrides)
        train_cfg = preset.train_config(opts.model).replace(**opts.train_overrides)
    except ValueError as e:
        raise UserError(f"--model {opts.model} --preset {opts.preset}: {e}") from None
    if opts.model == "mtcm-ctx" and train_cfg.negatives != "all":
        raise UserError("--model mtcm-ctx reads every candidate of a scene: --negatives must be all")
    return model_cfg, train_cfg


# --- distributed -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Dist:
    """This process's place in the run: rank, world size and its device."""

    rank: int
    world: int
    device: str

    @property
    def main(self) -> bool:
        return self.rank == 0

    def barrier(self) -> None:
        if self.world > 1:
            torch.distributed.barrier()


def setup_distributed(device: str) -> Dist:
    """torchrun's environment -> a process group (NCCL on CUDA, gloo on CPU) and this rank's device."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world == 1:
        return Dist(0, 1, device)
    if not torch.distributed.is_initialized():
        torch.distributed.init_process_group(backend="nccl" if device == "cuda" else "gloo")
    if device == "cuda":
        device = f"cuda:{int(os.environ.get('LOCAL_RANK', '0'))}"
        torch.cuda.set_device(device)
    return Dist(torch.distributed.get_rank(), world, device)


def teardown_distributed(dist: Dist) -> None:
    """Wait for every rank, then close the process group."""
    if dist.world > 1:
        torch.distributed.barrier()
        torch.distributed.destroy_process_group()


# --- one epoch ---------------------------------------------------------------------------------


def epoch_chunks(n: int, per_batch: int) -> list[slice]:
    """Batches of ``per_batch`` samples over ``n``; a last batch of one instruction joins the one before
    (batch normalisation over one instruction fails: MLP-I's BatchNorm1d)."""
    starts = list(range(0, n, per_batch))
    if len(starts) > 1 and n - starts[-1] == 1:
        starts.pop()
    return [slice(a, b) for a, b in zip(starts, [*starts[1:], n], strict=True)]


def batches_per_epoch(n_train: int, cfg: TrainConfig, world: int) -> int:
    """Steps every rank takes per epoch (the same number on every rank)."""
    per_batch = max(1, cfg.batch_size // (cfg.gamma + 1))
    return len(epoch_chunks(n_train, per_batch)) // world


@dataclass
class EpochStats:
    """What one epoch of training did."""

    losses: dict[str, float]  # mean of each loss part over the epoch's steps
    steps: int
    data_seconds: float
    model_seconds: float


def train_one_epoch(
    model: torch.nn.Module,
    forward: Callable,
    optimizers: dict,
    fs: FeatureSet,
    train_idx: np.ndarray,
    *,
    cfg: TrainConfig,
    epoch: int,
    dist: Dist,
    curves: TrainingCurves | None = None,
    first_step: int = 0,
    advance: Callable[[int], None] | None = None,
) -> EpochStats:
    """One pass over this rank's share of the training samples, in seeded random order."""
    per_batch = max(1, cfg.batch_size // (cfg.gamma + 1))
    order = np.random.default_rng([cfg.seed, epoch]).permutation(train_idx)
    chunks = [order[c] for c in epoch_chunks(len(order), per_batch)]
    chunks = chunks[dist.rank :: dist.world][: batches_per_epoch(len(train_idx), cfg, dist.world)]
    rng = np.random.default_rng([cfg.seed, epoch, dist.rank])
    triplets = model.pair_sampling == "triplets"
    negatives = cfg.negatives  # mtcm-ctx ("scene" sampling) has "all": resolve_configs refuses anything else
    model.train()
    sums: dict[str, torch.Tensor] = {}
    steps, data_s, model_s = 0, 0.0, 0.0
    for chunk in chunks:
        t0 = time.perf_counter()
        ps, pc, yt, ys, trip = training_pairs(fs, chunk, cfg.gamma, rng, triplets=triplets, negatives=negatives)
        copy = None
        if cfg.absent_copies > 0 and not triplets:  # Classic's triplets need a target
            extra = absent_copy_pairs(fs, chunk, cfg.absent_copies, rng)
            copy = np.r_[np.zeros(len(ps), dtype=np.int64), np.ones(len(extra[0]), dtype=np.int64)]
            ps, pc, yt, ys = (np.r_[a, b] for a, b in zip((ps, pc, yt, ys), extra))

        if len(ps) < 2:
            continue
        batch = make_batch(fs, ps, pc, y_targ=yt, y_src=ys, triplets=trip, pair_copy=copy, device=dist.device)
        t1 = time.perf_counter()
        losses = model.training_step(forward, batch, optimizers)
        for k, v in losses.items():
            sums[k] = sums[k] + v if k in sums else v
        if dist.device.startswith("cuda"):
            torch.cuda.synchronize()
        t2 = time.perf_counter()
        data_s, model_s, steps = data_s + t1 - t0, model_s + t2 - t1, steps + 1
        if curves is not None:  # one transfer for all loss parts of the step
            curves.log_losses(first_step + steps, _floats(losses))
        if advance:
            advance(1)
    means = {k: v / steps for k, v in _floats(sums).items()} if steps else {}
    return EpochStats(means, steps, data_s, model_s)


def _floats(tensors: dict[str, torch.Tensor]) -> dict[str, float]:
    if not tensors:
        return {}
    return dict(zip(tensors, torch.stack([t.float() for t in tensors.values()]).tolist()))


NLL_KEY: Final = {True: "stop_nll", False: "calibration_nll"}  # a history row's early-stopping log-loss: on its
# own split (stop_share), or on the calibration split where one split does both


def training_images(ds: Dataset, excluded: tuple[int, ...] = ()) -> list[str]:
    """The hashes (IMAGE_KEY hex digits) of the images trained on: the split's scenes but ``excluded``."""
    out = set(excluded)
    return sorted({sc.image_hash[:IMAGE_KEY] for k, sc in enumerate(ds.scenes) if k not in out and sc.image_hash})


class EarlyStopping:
    """Stop once the early-stopping split's NLL has not improved for ``patience`` epochs, remembering the best
    epoch's weights, optimiser state and calibration (``patience`` 0: never stop): a run resumed from the best
    epoch goes on with that epoch's optimiser moments and step count."""

    def __init__(self, patience: int) -> None:
        self.patience = patience
        self.best = float("inf")
        self.best_epoch = 0
        self.state: dict | None = None
        self.optimizers: dict | None = None
        self.calibration = None

    def stop(
        self,
        epoch: int,
        nll: float | None,
        calibration,
        model: torch.nn.Module,
        dist: Dist,
        optimizers: dict | None = None,
    ) -> bool:
        """Whether to stop after ``epoch``, whose early-stopping NLL is ``nll`` (None: not measured) and whose
        checkpoint holds ``calibration``."""
        decision = False
        if self.patience > 0 and dist.main and nll is not None:
            if nll < self.best - 1e-5:
                self.best, self.best_epoch, self.calibration = nll, epoch, calibration
                self.state = {k: v.detach().clone() for k, v in model.state_dict().items()}
                self.optimizers = {n: _on_cpu(o.state_dict()) for n, o in (optimizers or {}).items()}
            decision = self.state is not None and epoch - self.best_epoch >= self.patience
        if self.patience > 0 and dist.world > 1:  # every rank stops with the main one
            flag = [decision]
            torch.distributed.broadcast_object_list(flag, src=0)
            decision = bool(flag[0])
        return decision


def _on_cpu(state: Any) -> Any:
    """A copy of an optimiser's state dict with its tensors on the CPU (loading it puts them back on the
    parameters' device), so that the best epoch's Adam moments take no accelerator memory."""
    if torch.is_tensor(state):
        return state.detach().to("cpu", copy=True)
    if isinstance(state, dict):
        return {k: _on_cpu(v) for k, v in state.items()}
    if isinstance(state, (list, tuple)):
        return type(state)(_on_cpu(v) for v in state)
    return copy.deepcopy(state)


def validate(model: torch.nn.Module, fs: FeatureSet, ds: Dataset, device: str, calibration=None) -> dict[str, float]:
    """Validation numbers logged during training: top-1, region-wise at gamma = 1 as ``evaluate`` reports it for
    this epoch's checkpoint (its calibrated likelihoods at its calibrated threshold, the mean over the same
    ``REGION_TRIALS`` draws), source accuracy."""
    sc = score_all(model, fs, device=device)
    targets = [s.target for s in ds.samples]
    cal = calibration or IDENTITY
    liks = [cal.apply(lik) for lik in sc.likelihood]
    draws = region_draws(liks, targets, 1, REGION_TRIALS)
    return {
        "top1": top1(sc.likelihood, targets),
        "region_g1": float(np.mean([accuracy(s, y, cal.threshold) for s, y in draws])),
        "source_acc": source_accuracy(sc.source, targets, [s.target_source for s in ds.samples]),
    }


# --- the run -----------------------------------------------------------------------------------


def train(
    data: Path,
    out: Path,
    opts: TrainOptions,
    progress: ProgressFactory | None = None,
    on_epoch: Callable[[dict[str, Any]], None] | None = None,
) -> TrainResult:
    """Train a model on DATA's train split, validate on its validation split, write a checkpoint;
    ``on_epoch(row)`` gets each epoch's history row (losses, validation numbers) as it ends. The run folder
    is locked while it trains, and released however training ends (an error, in a notebook, leaves it
    free for the next call; a folder created for a run that failed before writing anything is removed)."""
    t_start = time.perf_counter()
    check_device(opts.device)
    model_cfg, train_cfg = resolve_configs(opts)
    check_run_folder(out, resume=opts.resume, overwrite=opts.overwrite)
    existed = out.exists()
    lock = FolderLock(out, "mtcm-viz train") if int(os.environ.get("RANK", "0")) == 0 else None  # held to the end
    try:
        return _train_locked(data, out, opts, model_cfg, train_cfg, t_start, progress, on_epoch)
    finally:
        if lock is not None:
            lock.release()
            if not existed and out.is_dir() and not any(out.iterdir()):  # is_dir: a folder removed meanwhile
                out.rmdir()


def _train_locked(
    data: Path,
    out: Path,
    opts: TrainOptions,
    model_cfg: ModelConfig,
    train_cfg: TrainConfig,
    t_start: float,
    progress: ProgressFactory | None,
    on_epoch: Callable[[dict[str, Any]], None] | None,
) -> TrainResult:
    """``train``'s body, with the run folder locked: the inputs, the model, the held-out split, the epochs."""
    word = opts.encoders.text_encoder == "word"
    if word and model_cfg.backbone_config.text_finetune:
        raise UserError("--finetune-text needs a sub-word text encoder, not --text-encoder word")
    dist = setup_distributed(opts.device)
    progress = progress if dist.main else None
    train_ds, val_ds, vocab, fs, val_fs, dims = _load_inputs(data, opts, model_cfg, dist, progress)
    model_cfg = dims.configure(model_cfg.replace(text_layer=opts.encoders.text_layer))
    model, forward, optimizers = _build(opts, model_cfg, train_cfg, dist)
    ck = Checkpoint(out, model_cfg, train_cfg, opts.preset, opts.encoders, fs.source_context, vocab)
    start_epoch, history = _resume(ck, model, optimizers, train_ds.content_hash) if opts.resume else (0, [])
    if start_epoch > train_cfg.epochs:
        raise UserError(
            f"{out}: holds epoch {start_epoch}, beyond --epochs {train_cfg.epochs}: nothing to train (raise --epochs)"
        )
    split = held_out(fs, len(train_ds.scenes), train_cfg).without(np.asarray(opts.exclude_scenes), fs.sample_scene)
    ck = ck.with_info(**_run_info(data, opts, train_cfg, model_cfg, train_ds, val_ds, split, dist))
    loop = _Loop(model, forward, optimizers, fs, val_fs, val_ds, split, dist, train_cfg, ck, history, train_ds)
    curves_ctx = (
        training_curves(opts.rrd, model_type=model_cfg.model_type, preset=opts.preset)
        if opts.rrd and dist.main
        else contextlib.nullcontext(None)
    )
    with curves_ctx as curves:
        stopper, stopped_at = _epochs(loop, start_epoch, curves, progress, on_epoch)
    if train_cfg.epochs == start_epoch and dist.main:  # nothing left to train: calibrate what is there
        loop.ck = replace(
            loop.ck, calibration=_final_calibration(loop, held_out_calibrations(model, fs, split, dist.device)[1])
        )
        save_checkpoint(loop.ck.with_info(epoch=start_epoch, history=history), model, optimizers)
    teardown_distributed(dist)
    return TrainResult(
        out,
        train_cfg.epochs,
        loop.steps,
        time.perf_counter() - t_start,
        history,
        loop.data_s,
        loop.model_s,
        stopped_early=stopped_at,
        best_epoch=stopper.best_epoch if stopped_at else None,
    )


def _load_inputs(data: Path, opts: TrainOptions, model_cfg: ModelConfig, dist: Dist, progress):
    """Both splits and their features (rank 0 extracts them first; the other ranks then read the cache): the
    train and validation datasets, the word vocabulary (``--text-encoder word``), both feature sets, the dims."""
    if not dist.main:
        dist.barrier()
    train_ds = load_split(data, "train", lang=opts.lang)
    val_ds = load_split(data, "validation", lang=opts.lang)
    for ds in (train_ds, val_ds):  # before any feature is extracted
        check_scene_sizes(ds, model_cfg)
    word = opts.encoders.text_encoder == "word"
    vocab = build_vocab([s.instruction for s in train_ds.samples]) if word else None
    finetune = model_cfg.backbone_config.text_finetune
    inputs = dict(
        vocab=vocab,
        finetune=finetune,
        colour_bins=model_cfg.backbone_config.colour_bins,
        cache_dir=opts.cache_dir,
        device=dist.device,
        progress=progress,
    )
    fs, dims = build_inputs(train_ds, opts.encoders, **inputs)
    val_fs, _ = build_inputs(val_ds, opts.encoders, source_context=fs.source_context, **inputs)
    if dist.main:
        dist.barrier()
    return train_ds, val_ds, vocab, fs, val_fs, dims


def _build(opts: TrainOptions, model_cfg: ModelConfig, train_cfg: TrainConfig, dist: Dist):
    """The seeded model on its device (with a private copy of the text encoder when it is fine-tuned), what
    the steps call (DDP's wrapper with several processes) and its optimisers."""
    torch.manual_seed(train_cfg.seed)
    model = build_model(model_cfg)
    if model_cfg.backbone_config.text_finetune:  # a private copy: the cached encoder stays pristine
        model.attach_text_encoder(copy.deepcopy(load_text_encoder(opts.encoders.text_encoder)[1]).train())
    model = model.to(dist.device)
    optimizers = model.configure_optimizers(train_cfg)
    forward = model
    if dist.world > 1:
        forward = torch.nn.parallel.DistributedDataParallel(
            model, find_unused_parameters=model.ddp_find_unused_parameters
        )
    return model, forward, optimizers


def _run_info(data, opts: TrainOptions, train_cfg, model_cfg, train_ds, val_ds, split, dist: Dist) -> dict:
    """What the checkpoint records about its run: seed, data hashes, the held-out split's sizes, the training
    images and words (for the overlap and unseen-words checks), the world size."""
    train_idx, calib_idx = split.train, split.calib
    words = (
        training_vocabulary(
            (train_ds.samples[i].instruction for i in train_idx), [train_ds.samples[i].instruction for i in calib_idx]
        )
        if opts.lang in WORD_LANGS
        else {}
    )
    return dict(
        seed=train_cfg.seed,
        train_hash=train_ds.content_hash,
        validation_hash=val_ds.content_hash,
        data=str(data),
        train_samples=int(len(train_idx)),
        calibration_samples=int(len(calib_idx)),
        stopping_samples=int(len(split.stop)) if split.stops_apart else 0,
        **({"excluded_scenes": len(opts.exclude_scenes)} if opts.exclude_scenes else {}),
        world_size=dist.world,
        lang=opts.lang,
        synth=read_manifest(data),
        training_images=training_images(train_ds, opts.exclude_scenes),
        preset=opts.preset,
        model=model_cfg.model_type,
        **words,
    )


@dataclass
class _Loop:
    """What the epochs share: the model and its optimisers, both feature sets, the held-out split, the
    checkpoint being written and its history, and the running step and time counts."""

    model: torch.nn.Module
    forward: torch.nn.Module
    optimizers: dict
    fs: FeatureSet
    val_fs: FeatureSet
    val_ds: Dataset
    split: Any  # inference.HeldOut
    dist: Dist
    cfg: TrainConfig
    ck: Checkpoint
    history: list
    train_ds: Dataset
    steps: int = 0
    data_s: float = 0.0
    model_s: float = 0.0


def _epochs(loop: _Loop, start_epoch: int, curves, progress, on_epoch) -> tuple[EarlyStopping, int | None]:
    """The epochs from ``start_epoch``, each ended by ``_end_epoch``, until the last or an early stop; then the
    best epoch's weights and calibration become the checkpoint (``_keep_best``). The stopper, and the epoch
    after which training stopped before its last (None: it ran them all)."""
    cfg, dist = loop.cfg, loop.dist
    n_steps = (cfg.epochs - start_epoch) * batches_per_epoch(len(loop.split.train), cfg, dist.world)
    advance = progress("training", n_steps) if progress else None
    stopper, stopped_at, nll = EarlyStopping(cfg.patience), None, None
    for epoch in range(start_epoch, cfg.epochs):
        stats = train_one_epoch(
            loop.model,
            loop.forward,
            loop.optimizers,
            loop.fs,
            loop.split.train,
            cfg=cfg,
            epoch=epoch,
            dist=dist,
            curves=curves,
            first_step=loop.steps,
            advance=advance,
        )
        loop.steps, loop.data_s, loop.model_s = (
            loop.steps + stats.steps,
            loop.data_s + stats.data_seconds,
            loop.model_s + stats.model_seconds,
        )
        if dist.main:
            nll = _end_epoch(loop, epoch, stats, curves, on_epoch)
        last = epoch + 1
        if stopper.stop(last, nll if dist.main else None, loop.ck.calibration, loop.model, dist, loop.optimizers):
            stopped_at = last  # on every rank (the decision is broadcast); the best epoch is the main rank's
            break
    else:
        last = None if start_epoch == cfg.epochs else cfg.epochs
    # the best epoch's weights and calibration as the run's checkpoint: after an early stop, and also when
    # training reached its last epoch (the cap) with a better epoch before it
    if last is not None and stopper.best_epoch and stopper.best_epoch < last:
        if dist.main:
            _keep_best(loop, stopper, last)
        stopped_at = last
    elif last is not None and dist.main:  # the last epoch's checkpoint stays: its sets grouped too
        loop.ck = replace(loop.ck, calibration=_final_calibration(loop, loop.ck.calibration))
        save_checkpoint(loop.ck.with_info(epoch=last, history=loop.history), loop.model, loop.optimizers)
    return stopper, stopped_at


def _end_epoch(loop: _Loop, epoch: int, stats: EpochStats, curves, on_epoch) -> float | None:
    """After an epoch (main rank): calibrate on the held-out split, validate, log the history row, write the
    checkpoint. The early-stopping NLL (None: no early-stopping split)."""
    model, dist = loop.model, loop.dist
    nll, calibration = held_out_calibrations(model, loop.fs, loop.split, dist.device)
    metrics = validate(model, loop.val_fs, loop.val_ds, dist.device, calibration)
    loop.ck = replace(loop.ck, calibration=calibration)
    cal = {NLL_KEY[loop.split.stops_apart]: nll} if nll is not None else {}  # what early stopping reads
    loop.history.append({"epoch": epoch + 1, **stats.losses, **{f"val_{k}": v for k, v in metrics.items()}, **cal})
    log.info("epoch %d: %s", epoch + 1, loop.history[-1])
    if on_epoch:
        on_epoch(loop.history[-1])
    if curves is not None:
        curves.log_validation(loop.steps, metrics)
    save_checkpoint(loop.ck.with_info(epoch=epoch + 1, history=loop.history), model, loop.optimizers)
    return nll


def _keep_best(loop: _Loop, stopper: EarlyStopping, last: int) -> None:
    """The best epoch's weights, optimiser state and calibration back in the model, written as the checkpoint
    (``stopped_early`` records the epoch training got to)."""
    loop.model.load_state_dict(stopper.state)
    for name, opt in loop.optimizers.items():
        opt.load_state_dict(stopper.optimizers[name])
    loop.ck = replace(loop.ck, calibration=_final_calibration(loop, stopper.calibration))
    info = dict(epoch=stopper.best_epoch, stopped_early=last, history=loop.history)
    save_checkpoint(loop.ck.with_info(**info), loop.model, loop.optimizers)
    log.info("stopped at epoch %d: best early-stopping NLL at epoch %d", last, stopper.best_epoch)


def _final_calibration(loop: _Loop, calibration):
    """The checkpoint's calibration with its relation reading and its candidate sets' groups
    (``inference.final_calibration``): once, for the weights the checkpoint keeps, since it reads every landmark
    phrase of the held-out split."""
    return final_calibration(calibration, loop.ck, loop.model, loop.train_ds, loop.fs, loop.split, loop.dist.device)


def check_run_folder(out: Path, *, resume: bool, overwrite: bool) -> None:
    """Refuse to write over a run folder's checkpoint unless asked: ``--resume`` continues it,
    ``--overwrite`` replaces it; ``--resume`` needs one."""
    if resume and overwrite:
        raise UserError("--resume continues the checkpoint in --out, --overwrite replaces it: choose one")
    if out.exists() and not out.is_dir():
        raise UserError(f"{out}: exists and is not a folder; --out must be a run folder")
    held = [n for n in (CONFIG_FILE, MODEL_FILE, OPTIM_FILE) if (out / n).exists()]
    if resume and CONFIG_FILE not in held:
        raise UserError(f"{out}: no checkpoint to resume (no {CONFIG_FILE})")
    if held and not resume and not overwrite:
        raise UserError(
            f"{out}: already holds {', '.join(held)}; pass --resume to continue it or --overwrite to replace it"
        )


def _resume(ck: Checkpoint, model: torch.nn.Module, optimizers: dict, train_hash: str) -> tuple[int, list]:
    """Weights, optimiser state, epoch and history of the checkpoint in ``ck.path`` (same configs, same
    training data)."""
    saved = load_checkpoint(ck.path)
    if saved.info.get("train_hash") not in (None, train_hash):
        raise UserError(
            f"{ck.path}: --resume on other training data than the checkpoint's ({saved.info.get('data')}); "
            "its history would mix both: train into another --out"
        )
    # when to stop (epochs, patience) may change on resume; what is trained may not
    if saved.model_type != ck.model_type:
        raise UserError(f"{ck.path}: --resume with another model than the checkpoint's ({saved.model_type})")
    differ = _differences(saved.model_config.to_dict(), ck.model_config.to_dict())
    differ += _differences(saved.train_config.to_dict(), ck.train_config.to_dict(), skip=("epochs", "patience"))
    if differ:
        raise UserError(
            f"{ck.path}: --resume with another model / preset / data than the checkpoint's: {'; '.join(differ)}"
            " (pass the checkpoint's values, e.g. a preset that has changed since)"
        )
    saved.load_weights(model)
    if (ck.path / OPTIM_FILE).is_file():
        saved.verify(OPTIM_FILE)
        load_optimizers(ck.path, optimizers)
    epoch = int(saved.info.get("epoch", 0))  # an early-stopped run holds its best epoch: later rows are superseded
    return epoch, [h for h in saved.info.get("history", []) if h.get("epoch", 0) <= epoch]


def _differences(saved: dict, now: dict, skip: tuple[str, ...] = ()) -> list[str]:
    """What differs between a checkpoint's config and the one asked for now, a phrase per field."""
    keys = [k for k in {**saved, **now} if k not in skip and saved.get(k) != now.get(k)]
    return [f"{k} {saved.get(k)!r} in the checkpoint, {now.get(k)!r} now" for k in keys]


__all__ = [
    "TrainOptions",
    "TrainResult",
    "resolve_configs",
    "setup_distributed",
    "train",
    "train_one_epoch",
    "validate",
]
