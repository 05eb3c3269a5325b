"""Training loop for MTCM, MTCM-GAN and Classic; single process or DistributedDataParallel."""

from __future__ import annotations

import contextlib
import copy
import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from mtcm_model import PRESETS, build_model
from mtcm_viz.checkpoint import OPTIM_FILE, load_checkpoint, load_optimizers, save_checkpoint
from mtcm_viz.data import load_split
from mtcm_viz.data.schema import BIN_NAMES, Dataset
from mtcm_viz.data.synth import read_manifest
from mtcm_viz.errors import UserError
from mtcm_viz.features.cache import get_features
from mtcm_viz.features.encoders import EncoderSpec, build_vocab, load_text_encoder
from mtcm_viz.io import atomic_path
from mtcm_viz.metrics import accuracy, region_pairs, source_accuracy, top1
from mtcm_viz.scoring import score_all
from mtcm_viz.training.pairs import (
    FeatureSet,
    build_feature_set,
    make_batch,
    training_pairs,
)

log = logging.getLogger(__name__)


@dataclass
class TrainOptions:
    model: str = "mtcm"
    preset: str = "demo"
    seed: int = 0
    epochs: int | None = None  # None: the preset's
    gamma: int | None = None  # None: the preset's
    train_fraction: float = 1.0
    device: str = "cpu"
    resume: bool = False
    rrd: Path | None = None
    encoders: EncoderSpec = field(default_factory=EncoderSpec)
    source_head: bool = True
    conditioning: bool = True
    text_finetune: bool = False  # fine-tune the sub-word encoder (features are not cached then)
    lang: str = "en"
    cache_dir: Path | None = None
    overrides: dict[str, Any] = field(default_factory=dict)  # extra MTCMConfig fields


@dataclass
class TrainResult:
    out: Path
    epochs: int
    steps: int
    seconds: float
    history: list[dict[str, float]]
    data_seconds: float = 0.0  # time spent building batches (for the speed ratio)
    model_seconds: float = 0.0  # time spent in forward / backward / step


def has_explicit_sources(ds: Dataset) -> bool:
    return any([s.name for s in sc.sources] != list(BIN_NAMES) for sc in ds.scenes)


def prepare(ds: Dataset, opts: TrainOptions, *, vocab=None, source_context=None, tokenizer=None,
            progress=None) -> tuple[FeatureSet, bool]:
    """A split's (cached) features as a FeatureSet; source context when the scenes name sources."""
    feats = get_features(ds, opts.encoders, cache_dir=opts.cache_dir, device=opts.device, progress=progress,
                         with_text=tokenizer is None)
    sc = has_explicit_sources(ds) if source_context is None else source_context
    return build_feature_set(ds, feats, source_context=sc, vocab=vocab, tokenizer=tokenizer,
                             max_tokens=opts.encoders.max_tokens), sc


def quick_metrics(model: torch.nn.Module, fs: FeatureSet, ds: Dataset, device: str) -> dict[str, float]:
    """Validation numbers logged during training: top-1, region-wise (gamma = 1), source accuracy."""
    sc = score_all(model, fs, device=device)
    targets = [s.target for s in ds.samples]
    scores, labels = region_pairs(sc.likelihood, targets, 1, np.random.default_rng(0))
    return {"top1": top1(sc.likelihood, targets), "region_g1": accuracy(scores, labels),
            "source_acc": source_accuracy(sc.source, targets, [s.target_source for s in ds.samples])}


def _dist() -> tuple[int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not torch.distributed.is_initialized():
        backend = "nccl" if torch.cuda.is_available() and os.environ.get("MTCM_VIZ_DEVICE", "") == "cuda" else "gloo"
        torch.distributed.init_process_group(backend=backend)
    rank = torch.distributed.get_rank() if world > 1 else 0
    return rank, world


def train(data: Path, out: Path, opts: TrainOptions,
          progress: Callable[[str, int], Callable[[int], None]] | None = None) -> TrainResult:
    """Train a model on DATA's train split, validate on its validation split, write a checkpoint."""
    t_start = time.perf_counter()
    if opts.device == "cuda" and not torch.cuda.is_available():
        raise UserError("--device cuda: no CUDA device is available on this machine")
    if not 0 < opts.train_fraction <= 1:
        raise UserError(f"--train-fraction must be in (0, 1], got {opts.train_fraction}")
    if opts.preset not in PRESETS:
        raise UserError(f"unknown preset {opts.preset!r} (choose from {', '.join(PRESETS)})")
    os.environ["MTCM_VIZ_DEVICE"] = opts.device
    rank, world = _dist()
    device = opts.device
    if device == "cuda" and world > 1:
        device = f"cuda:{int(os.environ.get('LOCAL_RANK', '0'))}"
        torch.cuda.set_device(device)
    # rank 0 extracts features first; the others then read them from the cache
    if rank != 0:
        torch.distributed.barrier()
    word = opts.encoders.text_encoder == "word"
    if word and opts.text_finetune:
        raise UserError("--finetune-text needs a sub-word text encoder, not --text-encoder word")
    train_ds = load_split(data, "train", lang=opts.lang)
    vocab = build_vocab([s.instruction for s in train_ds.samples]) if word else None
    tok = bert = None
    if opts.text_finetune:
        tok, shared = load_text_encoder(opts.encoders.text_encoder)
        bert = copy.deepcopy(shared).train()  # the cached encoder stays pristine
    val_ds = load_split(data, "validation", lang=opts.lang)
    fs, source_context = prepare(train_ds, opts, vocab=vocab, tokenizer=tok, progress=progress if rank == 0 else None)
    val_fs, _ = prepare(val_ds, opts, vocab=vocab, source_context=source_context, tokenizer=tok,
                        progress=progress if rank == 0 else None)
    if rank == 0 and world > 1:
        torch.distributed.barrier()

    base = PRESETS[opts.preset]
    cfg = base.replace(
        model=opts.model,
        text_dim=1 if word else int(bert.config.hidden_size) if bert is not None else int(fs.text[0].shape[-1]),
        text_finetune=opts.text_finetune, text_layer=opts.encoders.text_layer,
        img_dim=int(fs.img.shape[1]), rel_dim=int(fs.rel.shape[1]), n_sources=fs.n_sources,
        text_mode="word" if word else "subword", vocab_size=len(vocab) if vocab else 0,
        source_head=opts.source_head, conditioning=opts.conditioning,
        epochs=opts.epochs if opts.epochs is not None else base.epochs,
        gamma=opts.gamma if opts.gamma is not None else base.gamma, **opts.overrides)
    torch.manual_seed(opts.seed)
    model = build_model(cfg)
    if bert is not None:
        model.backbone.text.attach_bert(bert)
    model = model.to(device)
    optimizers = _optimizers(model, cfg)
    start_epoch, history = 0, []
    if opts.resume:
        start_epoch, history = _resume(out, model, optimizers, cfg, opts)
    net = model
    if world > 1:
        net = torch.nn.parallel.DistributedDataParallel(
            model, find_unused_parameters=cfg.model == "mtcm-gan")

    rng_sub = np.random.default_rng(opts.seed)
    train_idx = np.arange(fs.n_samples)
    if opts.train_fraction < 1:
        n = max(1, int(round(opts.train_fraction * fs.n_samples)))
        train_idx = np.sort(rng_sub.choice(train_idx, size=n, replace=False))
    batch_pairs = cfg.gan_batch_size if cfg.model == "mtcm-gan" else cfg.batch_size
    per_batch = max(1, batch_pairs // (cfg.gamma + 1))
    steps = 0
    data_s = model_s = 0.0
    info = {"seed": opts.seed, "train_hash": train_ds.content_hash, "validation_hash": val_ds.content_hash,
            "data": str(data), "train_samples": int(len(train_idx)), "world_size": world, "lang": opts.lang,
            "synth": read_manifest(data), "preset": cfg.preset, "model": cfg.model}
    rec_ctx = _recording(opts.rrd, cfg) if (opts.rrd and rank == 0) else contextlib.nullcontext(None)
    with rec_ctx as rec:
        n_batches = len(range(0, len(train_idx), per_batch)) // world
        bar = progress("training", (cfg.epochs - start_epoch) * n_batches) if (progress and rank == 0) else None
        for epoch in range(start_epoch, cfg.epochs):
            rng = np.random.default_rng([opts.seed, epoch])
            order = rng.permutation(train_idx)
            chunks = [order[i:i + per_batch] for i in range(0, len(order), per_batch)]
            chunks = chunks[rank::world][:n_batches]  # every rank takes the same number of steps
            rng_rank = np.random.default_rng([opts.seed, epoch, rank])
            net.train()
            losses: dict[str, list[float]] = {}
            for chunk in chunks:
                t0 = time.perf_counter()
                ps, pc, yt, ys, trip = training_pairs(fs, chunk, cfg.gamma, rng_rank, classic=cfg.model == "classic")
                if len(ps) < 2:
                    continue
                batch = make_batch(fs, ps, pc, y_targ=yt, y_src=ys, triplets=trip, device=device)
                t1 = time.perf_counter()
                for k, v in _step(net, model, cfg, batch, optimizers).items():
                    losses.setdefault(k, []).append(v)
                if device.startswith("cuda"):
                    torch.cuda.synchronize()
                t2 = time.perf_counter()
                data_s += t1 - t0
                model_s += t2 - t1
                steps += 1
                if rec is not None:
                    import rerun as rr

                    rec.set_time("step", sequence=steps)
                    for k in losses:
                        rec.log(f"train/{k}", rr.Scalars(losses[k][-1]))
                if bar:
                    bar(1)
            entry = {"epoch": epoch + 1, **{k: float(np.mean(v)) for k, v in losses.items()}}
            if rank == 0:
                entry.update({f"val_{k}": v for k, v in quick_metrics(model, val_fs, val_ds, device).items()})
                history.append(entry)
                log.info("epoch %d: %s", epoch + 1, entry)
                if rec is not None:
                    import rerun as rr

                    rec.set_time("step", sequence=steps)
                    for k, v in entry.items():
                        if k.startswith("val_"):
                            rec.log(f"validation/{k[4:]}", rr.Scalars(v))
                save_checkpoint(out, model, cfg, opts.encoders, source_context=source_context, vocab=vocab,
                                info={**info, "epoch": epoch + 1, "history": history}, optimizers=optimizers)
    if cfg.epochs == start_epoch and rank == 0:
        save_checkpoint(out, model, cfg, opts.encoders, source_context=source_context, vocab=vocab,
                        info={**info, "epoch": start_epoch, "history": history}, optimizers=optimizers)
    if world > 1:
        torch.distributed.barrier()
        torch.distributed.destroy_process_group()
    return TrainResult(out, cfg.epochs, steps, time.perf_counter() - t_start, history, data_s, model_s)


def _optimizers(model: torch.nn.Module, cfg) -> dict[str, torch.optim.Optimizer]:
    if cfg.model != "mtcm-gan":
        return {"model": torch.optim.Adam(model.parameters(), lr=cfg.lr, betas=cfg.betas)}
    backbone = [p for n, p in model.named_parameters() if n.startswith(("backbone.", "src_head.", "targ_head."))]
    return {
        "d": torch.optim.Adam([{"params": backbone, "lr": cfg.lr, "betas": cfg.betas},
                               {"params": list(model.D.parameters()), "lr": cfg.gan_lr, "betas": cfg.gan_betas}]),
        "g": torch.optim.Adam(model.G.parameters(), lr=cfg.gan_lr, betas=cfg.gan_betas),
    }


def _step(net, model, cfg, batch, optimizers) -> dict[str, float]:
    if cfg.model != "mtcm-gan":
        opt = optimizers["model"]
        opt.zero_grad(set_to_none=True)
        out = net(batch)
        out.loss.backward()
        opt.step()
        return out.losses
    opt_d, opt_g = optimizers["d"], optimizers["g"]
    opt_d.zero_grad(set_to_none=True)
    out = net(batch)  # J_D (+ lambda2 J_src for the backbone)
    out.loss.backward()
    opt_d.step()
    opt_g.zero_grad(set_to_none=True)
    out_g = net(batch, phase="g")  # J_G
    out_g.loss.backward()
    opt_g.step()
    return {**out.losses, **out_g.losses}


def _resume(out: Path, model, optimizers, cfg, opts: TrainOptions) -> tuple[int, list]:
    ck = load_checkpoint(out)
    if {**ck.model_config.to_dict(), "epochs": 0} != {**cfg.to_dict(), "epochs": 0}:
        raise UserError(f"{out}: --resume with another model / preset / data than the checkpoint's")
    from safetensors.torch import load_file

    model.load_state_dict(load_file(str(out / "model.safetensors")))
    if (out / OPTIM_FILE).is_file():
        load_optimizers(out, optimizers)
    return int(ck.info.get("epoch", 0)), list(ck.info.get("history", []))


@contextlib.contextmanager
def _recording(path: Path, cfg):
    import rerun as rr
    import rerun.blueprint as rrb

    bp = rrb.Blueprint(rrb.Vertical(rrb.TimeSeriesView(name="losses", origin="train"),
                                    rrb.TimeSeriesView(name="validation", origin="validation")),
                       collapse_panels=True)
    with atomic_path(path) as tmp:
        rec = rr.RecordingStream("mtcm-viz-train")
        rec.save(tmp, default_blueprint=bp)
        rec.send_property("config", rr.AnyValues(model=cfg.model, preset=cfg.preset))
        yield rec
        rec.flush()
        rec.disconnect()


__all__ = ["TrainOptions", "TrainResult", "train", "prepare", "quick_metrics"]
