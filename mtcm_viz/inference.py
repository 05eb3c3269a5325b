"""Load a checkpoint and a split, check that they fit, and build the model for scoring."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from mtcm_viz.calibration import IDENTITY, Calibration, threshold_option
from mtcm_viz.checkpoint import Checkpoint, load_checkpoint
from mtcm_viz.data import load_split
from mtcm_viz.data.schema import Dataset
from mtcm_viz.errors import UserError
from mtcm_viz.inputs import FeatureSet, Scores, build_inputs, score_all


@dataclass
class Inference:
    """A trained model and the split it scores."""

    ck: Checkpoint
    ds: Dataset
    fs: FeatureSet
    model: torch.nn.Module
    device: str

    @property
    def calibration(self) -> Calibration:
        """The checkpoint's calibration (the identity, threshold 0.5, for checkpoints without one)."""
        return self.ck.calibration or IDENTITY

    def score(self, *, calibrated: bool = True) -> Scores:
        """Likelihoods (calibrated by default) and source probabilities of every (instruction, candidate) pair."""
        raw = score_all(self.model, self.fs, device=self.device)
        bad = next((i for i, lik in enumerate(raw.likelihood) if not np.isfinite(lik).all()), None)
        if bad is not None:
            raise UserError(
                f"{self.ck.path}: the model gives non-finite likelihoods (sample {bad} of {self.ds.split}); refused"
            )
        return calibrate_scores(raw, self.calibration) if calibrated else raw


def calibrate_scores(sc: Scores, cal: Calibration) -> Scores:
    """The same scores with calibrated target likelihoods."""
    return dataclasses.replace(sc, likelihood=[cal.apply(lik) for lik in sc.likelihood])


def resolve_threshold(threshold: float | None, cal: Calibration) -> float:
    """``--threshold`` when given (checked), else the calibrated one."""
    return cal.threshold if threshold is None else threshold_option(threshold)


def check_device(device: str) -> str:
    """The device, or a one-line error when it is not there."""
    if device not in ("cpu", "cuda") and not device.startswith("cuda:"):
        raise UserError(f"--device must be cpu or cuda, got {device!r}")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise UserError("--device cuda: no CUDA device is available on this machine")
    return device


def prepare_inference(
    checkpoint: Path | Checkpoint,
    data: Path,
    *,
    split: str = "validation",
    lang: str = "en",
    device: str = "cpu",
    cache_dir: Path | None = None,
    progress=None,
    skip_invalid: bool = False,
    limit: int | None = None,
) -> Inference:
    """The checkpoint's model and the split's inputs, checked to fit each other."""
    device = check_device(device)
    ck = checkpoint if isinstance(checkpoint, Checkpoint) else load_checkpoint(checkpoint)
    ds = load_split(data, split, lang=lang, skip_invalid=skip_invalid)
    if limit is not None:
        ds = _limit(ds, limit)
    check_scene_sizes(ds, ck.model_config)  # before any feature is extracted
    fs, dims = build_inputs(
        ds,
        ck.encoders,
        vocab=ck.vocab,
        source_context=ck.source_context,
        finetune=ck.model_config.backbone_config.text_finetune,
        cache_dir=cache_dir,
        device=device,
        progress=progress,
    )
    dims.check_fits(ck.model_config, f"checkpoint {ck.path} does not fit {data} ({split})")
    return Inference(ck, ds, fs, ck.build(device), device)


def check_scene_sizes(ds: Dataset, cfg) -> None:
    """A model that attends over every candidate of a scene (mtcm-ctx) refuses scenes with more candidates
    than it can afford (``max_scene_candidates``), naming the scene, before anything is scored."""
    most = getattr(cfg.backbone_config, "max_scene_candidates", None)
    big = next((sc for sc in ds.scenes if most is not None and len(sc.candidates) > most), None)
    if big is not None:
        raise UserError(
            f"{ds.root} ({ds.split}): scene {big.scene_id} has {len(big.candidates):,} candidates; "
            f"{cfg.model_type} attends over every candidate of a scene and takes at most {most:,} "
            "(MTCM scores each pair on its own and has no such limit)"
        )


def _limit(ds: Dataset, limit: int) -> Dataset:
    """The first ``limit`` samples (and the scenes they use)."""
    if limit < 1:
        raise UserError(f"--limit must be >= 1, got {limit}")
    samples = ds.samples[:limit]
    keep = {id(s.scene) for s in samples}
    scenes = [sc for sc in ds.scenes if id(sc) in keep]
    return Dataset(ds.root, ds.split, ds.lang, scenes, samples, ds.skipped, f"{ds.content_hash}-first{limit}")
