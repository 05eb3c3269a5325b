"""Load a checkpoint and a split, check they fit, and score every pair."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

from mtcm_viz.checkpoint import Checkpoint, load_checkpoint
from mtcm_viz.data import load_split
from mtcm_viz.data.schema import Dataset
from mtcm_viz.errors import UserError
from mtcm_viz.features.cache import get_features
from mtcm_viz.scoring import Scores, score_all
from mtcm_viz.training.pairs import FeatureSet, build_feature_set


@dataclass
class Inference:
    ck: Checkpoint
    ds: Dataset
    fs: FeatureSet
    model: torch.nn.Module
    device: str

    def score(self) -> Scores:
        return score_all(self.model, self.fs, device=self.device)


def check_device(device: str) -> str:
    if device not in ("cpu", "cuda") and not device.startswith("cuda:"):
        raise UserError(f"--device must be cpu or cuda, got {device!r}")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise UserError("--device cuda: no CUDA device is available on this machine")
    return device


def prepare_inference(checkpoint: Path | Checkpoint, data: Path, *, split: str = "validation",
                      lang: str = "en", device: str = "cpu", cache_dir: Path | None = None,
                      progress=None, skip_invalid: bool = False, limit: int | None = None) -> Inference:
    device = check_device(device)
    ck = checkpoint if isinstance(checkpoint, Checkpoint) else load_checkpoint(checkpoint)
    ds = load_split(data, split, lang=lang, skip_invalid=skip_invalid)
    if limit is not None:
        ds = _limit(ds, limit)
    cfg = ck.model_config
    tok = None
    if cfg.text_finetune:
        from mtcm_viz.features.encoders import load_text_encoder

        tok = load_text_encoder(ck.encoders.text_encoder)[0]
    feats = get_features(ds, ck.encoders, cache_dir=cache_dir, device=device, progress=progress,
                         with_text=tok is None)
    fs = build_feature_set(ds, feats, source_context=ck.source_context, vocab=ck.vocab, tokenizer=tok,
                           max_tokens=ck.encoders.max_tokens)
    where = f"checkpoint {ck.path} does not fit {data} ({split})"
    if fs.text_kind == "features" and fs.text[0].shape[-1] != cfg.text_dim:
        raise UserError(f"{where}: text features are {fs.text[0].shape[-1]}-d, the model expects {cfg.text_dim}-d")
    if fs.img.shape[1] != cfg.img_dim:
        raise UserError(f"{where}: image features are {fs.img.shape[1]}-d, the model expects {cfg.img_dim}-d")
    if fs.rel.shape[1] != cfg.rel_dim:
        raise UserError(f"{where}: relational features are {fs.rel.shape[1]}-d, the model expects {cfg.rel_dim}-d")
    if fs.n_sources > cfg.n_sources:
        raise UserError(f"{where}: scenes have up to {fs.n_sources} sources, the model knows {cfg.n_sources}")
    return Inference(ck, ds, fs, ck.build(device), device)


def _limit(ds: Dataset, limit: int) -> Dataset:
    """The first ``limit`` samples (and the scenes they use)."""
    if limit < 1:
        raise UserError(f"--limit must be >= 1, got {limit}")
    samples = ds.samples[:limit]
    keep = {id(s.scene) for s in samples}
    scenes = [sc for sc in ds.scenes if id(sc) in keep]
    return Dataset(ds.root, ds.split, ds.lang, scenes, samples, ds.skipped,
                   f"{ds.content_hash}-first{limit}")
