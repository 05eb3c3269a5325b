"""`evaluate`: the paper's protocol (Table II shape) on one split, mean +- sample std over trials."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from mtcm_viz.defaults import REGION_TRIALS
from mtcm_viz.errors import UserError
from mtcm_viz.inference import Inference, prepare_inference, resolve_threshold, scored_split_checks
from mtcm_viz.inputs import FeatureSet, Scores, make_batch, pair_batches
from mtcm_viz.io import write_text_atomic
from mtcm_viz.metrics import (
    absent_rejection,
    accuracy,
    brier,
    ece,
    f1,
    frechet_distance,
    mean_std,
    region_draws,
    roc_auc,
    source_accuracy,
    top1,
    top1_by_tag,
)
from mtcm_viz.reliability.calibration import REGION_GAMMAS, pairs_of
from mtcm_viz.reliability.conformal import absent_error_option, candidates_of, coverage_option, coverage_report


def evaluate_scores(
    sc: Scores,
    targets: list,
    sources: list,
    *,
    gammas: list[int],
    trials: int,
    threshold: float,
    region_thresholds: dict[str, float] | None = None,
) -> dict:
    """Metrics from likelihood tables; each trial samples the incorrect pairs with its own seed.

    ``region`` is region-wise accuracy at ``threshold``; ``region_gamma_threshold`` (gammas with a threshold in
    ``region_thresholds``, the calibration's) at the threshold chosen for that gamma on the calibration
    split, with the same draws."""
    if trials < 1:
        raise UserError(f"--trials must be >= 1, got {trials}")
    if any(g < 1 for g in gammas):
        raise UserError(f"--gammas must be >= 1, got {gammas}")
    res: dict = {
        "top1": top1(sc.likelihood, targets),
        "source_accuracy": source_accuracy(sc.source, targets, sources),
        "absent_rejection": absent_rejection(sc.likelihood, targets, threshold),
        "threshold": threshold,
        "trials": trials,
        "region": {},
        "region_gamma_threshold": {},
        "f1": {},
        "auc": {},
    }
    for g in gammas:
        own = (region_thresholds or {}).get(str(g))
        accs, owns, f1s, aucs = [], [], [], []
        for scores, labels in region_draws(sc.likelihood, targets, g, trials):
            accs.append(accuracy(scores, labels, threshold))
            if own is not None:
                owns.append(accuracy(scores, labels, own))
            f1s.append(f1(scores, labels, threshold))
            aucs.append(roc_auc(scores, labels))
        for key, vals in (("region", accs), ("f1", f1s), ("auc", aucs)):
            m, s = mean_std(vals)
            res[key][str(g)] = {"mean": m, "std": s, "values": vals}
        if own is not None:
            m, s = mean_std(owns)
            res["region_gamma_threshold"][str(g)] = {"mean": m, "std": s, "values": owns, "threshold": own}
    return _no_nan(res)


def generator_frechet_distance(model, fs: FeatureSet, *, device: str = "cpu", max_pairs: int = 4096) -> float | None:
    """MTCM-GAN: the Frechet distance between the split's real (o_I, o_V) pairs and the pairs G generates for
    their o_V (the paper reports 11.64 at the end of its training); None for a model without a generator.
    G's noise is seeded, so the number is the same on every run."""
    if not hasattr(model, "real_and_generated"):
        return None
    model.eval()
    reals, fakes = [], []
    with torch.random.fork_rng(devices=[]), torch.inference_mode():
        torch.manual_seed(0)
        for ps, pc, _ in pair_batches(list(range(fs.n_samples)), fs.scene_candidates, max_pairs):
            if len(ps):
                real, fake = model.real_and_generated(make_batch(fs, ps, pc, device=device))
                reals.append(real.double().cpu().numpy())
                fakes.append(fake.double().cpu().numpy())
    if sum(len(r) for r in reals) < 2:
        return None
    return frechet_distance(np.concatenate(reals), np.concatenate(fakes))


def _without_scores(cal: dict) -> dict:
    """The calibration without the conformal score lists (thousands of numbers; they are in config.json)."""
    if not cal.get("conformal"):
        return cal
    return {**cal, "conformal": {k: v for k, v in cal["conformal"].items() if not k.endswith("scores")}}


def _no_nan(x):
    """NaN (a metric that does not apply, e.g. no source head) becomes null in JSON."""
    if isinstance(x, dict):
        return {k: _no_nan(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_no_nan(v) for v in x]
    return None if isinstance(x, float) and x != x else x


def evaluate(
    run_dir: Path | list[Path],
    data: Path,
    *,
    split: str = "validation",
    lang: str = "en",
    gammas: list[int] | None = None,
    trials: int = REGION_TRIALS,
    threshold: float | None = None,
    coverage: float | None = None,
    absent_error: float | None = None,
    device: str = "cpu",
    cache_dir: Path | None = None,
    progress=None,
    inference: Inference | None = None,
    json_out: Path | None = None,
) -> dict:
    """The paper's protocol for a checkpoint (several: a deep ensemble) on one split (also as JSON when asked).

    Likelihoods are calibrated with the checkpoint's calibration and ``threshold`` defaults to its
    threshold; ECE (15 bins) and Brier over all pairs are reported before and after calibration,
    and top-1 per data set tag.
    """
    inf = inference or prepare_inference(
        run_dir, data, split=split, lang=lang, device=device, cache_dir=cache_dir, progress=progress
    )
    threshold = resolve_threshold(threshold, inf.calibration)
    coverage = inf.calibration.coverage if coverage is None else coverage_option(coverage)
    absent_error = absent_error_option(absent_error)
    raw = inf.score(calibrated=False)
    sc = inf.calibrated(raw)  # the relation reading (where fitted), then Platt
    ds = inf.ds
    targets = [s.target for s in ds.samples]
    res = evaluate_scores(
        sc,
        targets,
        [s.target_source for s in ds.samples],
        gammas=list(REGION_GAMMAS if gammas is None else gammas),
        trials=trials,
        threshold=threshold,
        region_thresholds=inf.calibration.region_thresholds,
    )
    sets = inf.calibration.sets
    members = inf.candidate_sets(sc, coverage, absent_error=absent_error) if sets is not None else None
    p_raw, y = pairs_of(raw.likelihood, targets)
    p_cal, _ = pairs_of(sc.likelihood, targets)
    res.update(
        ece=ece(p_cal, y),
        ece_uncalibrated=ece(p_raw, y),
        brier=brier(p_cal, y),
        brier_uncalibrated=brier(p_raw, y),
        calibration=_without_scores(inf.calibration.to_dict()),
        candidate_sets=coverage_report(sc.likelihood, targets, sets, coverage, absent_error, members)
        if sets is not None
        else None,
        top1_by_tag=top1_by_tag(sc.likelihood, targets, [s.tags for s in ds.samples]),
        top1_model=top1(raw.likelihood, targets),  # without the relation reading
        top1_model_by_tag=top1_by_tag(raw.likelihood, targets, [s.tags for s in ds.samples]),
        top1_similarity=top1(raw.similarity, targets) if raw.similarity is not None else None,
        frechet_distance=generator_frechet_distance(inf.model, inf.fs, device=inf.device),
    )
    res.update(
        checkpoint=inf.checkpoint_label,
        model=inf.model_label,
        preset=inf.ck.preset,
        data=str(data),
        split=split,
        lang=lang,
        data_hash=ds.content_hash,
        samples=len(ds.samples),
        targets=sum(s.target is not None for s in ds.samples),
    )
    in_set = None if members is None else [t in candidates_of(m) for m, t in zip(members, targets)]  # as reported
    res["shift"] = scored_split_checks(sc, targets, in_set, coverage if sets is not None else None, inf.calibration)
    res = _no_nan(res)
    if json_out:
        write_text_atomic(json_out, json.dumps(res, indent=2))
    return res
