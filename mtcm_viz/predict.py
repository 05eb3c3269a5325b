"""`predict`: score a split with a checkpoint and log everything to one Rerun recording."""

from __future__ import annotations

import contextlib
import dataclasses
import tempfile
from pathlib import Path
from typing import Final

from mtcm_viz.checkpoint import load_checkpoint
from mtcm_viz.errors import UserError
from mtcm_viz.inference import Inference, prepare_inference, resolve_threshold, scored_split_checks
from mtcm_viz.reliability.calibration import IDENTITY, weak_model_warning
from mtcm_viz.reliability.conformal import TOP_ONLY_NOTE, coverage_option
from mtcm_viz.reliability.shift import warnings
from mtcm_viz.triage.samples import triage_samples
from mtcm_viz.viz.predict_log import PredictSummary, log_predictions
from mtcm_viz.viz.stream import Sink
from mtcm_viz.words.wording import LANGS as WORD_LANGS

DEMO_DIR: Final = Path(__file__).parent / "demo"


def demo_checkpoint_path() -> Path:
    """The checkpoint shipped in the package."""
    return DEMO_DIR


@contextlib.contextmanager
def demo_data(ck_info: dict):
    """The synthetic benchmark the demo checkpoint was trained on, generated on the fly."""
    from mtcm_viz.data.synth import generate

    synth = ck_info.get("synth") or {"scenes": 80, "val_scenes": 10, "seed": 0, "layout": "bins"}
    synth = {"streams": "after", **synth}  # recorded before the splits drew apart: one stream
    with tempfile.TemporaryDirectory(prefix="mtcm-viz-demo-") as tmp:
        generate(tmp, **synth)
        yield Path(tmp)


def predict(
    *,
    checkpoint: Path | list[Path] | None,
    data: Path | None,
    sink: Sink,
    split: str = "validation",
    lang: str = "en",
    threshold: float | None = None,
    coverage: float | None = None,
    limit: int | None = None,
    only_errors: bool = False,
    device: str = "cpu",
    cache_dir: Path | None = None,
    progress=None,
) -> PredictSummary:
    """Score a split (default: the embedded demo on its regenerated split) and log it to ``sink``; candidate
    sets at ``coverage`` (default: the one the checkpoint chose at training) from the checkpoint's conformal
    calibration (the likely candidates without one). Several
    checkpoints are scored as a deep ensemble (``prepare_inference``)."""
    if threshold is not None:
        resolve_threshold(threshold, IDENTITY)  # a bad value fails before anything is loaded
    coverage = None if coverage is None else coverage_option(coverage)

    given = checkpoint if isinstance(checkpoint, list) else [checkpoint] if checkpoint else []
    cks = [load_checkpoint(c) for c in given] or [load_checkpoint(demo_checkpoint_path())]
    ck = cks[0]
    if ck.calibration is not None and ck.calibration.sets is not None:  # before any feature is extracted
        ck.calibration.sets.check_reachable(ck.calibration.coverage if coverage is None else coverage)
    props = {"embedded_demo": str(not given)}
    if data is None and given:
        saved = ck.info.get("data")
        if not saved or not Path(saved).is_dir():
            raise UserError(f"--data is required: the data set of {ck.path} ({saved}) is not here")
        data = Path(saved)
    ctx = demo_data(ck.info) if data is None else contextlib.nullcontext(data)
    with ctx as root:
        inf = prepare_inference(
            cks, root, split=split, lang=lang, device=device, cache_dir=cache_dir, progress=progress, limit=limit
        )
        scores = inf.score()
        threshold = resolve_threshold(threshold, inf.calibration)
        if data is None:
            props["dataset_note"] = "synthetic demo split, generated on the fly"
        conformal = inf.calibration.sets
        coverage = inf.calibration.coverage if coverage is None else coverage
        sets = inf.candidate_sets(scores, coverage, threshold)
        props["set_rule"] = "conformal" if conformal else "threshold"
        top_only = bool(conformal) and conformal.top_only(coverage)
        if conformal:
            props["coverage"] = str(coverage)
            props["top_only"] = str(top_only)  # every set is the top candidate alone: the label says so
            if conformal.present:  # the absent test (older checkpoints: empty when nothing reaches the cut)
                props["absent_error"] = str(conformal.absent_error)
        tri = triage_samples(inf.ds.samples, scores, threshold, sets=sets, **inf.triage_options())
        carried, said = _warnings(inf, scores, tri, coverage)
        props.update(carried)
        words = inf.training_words if inf.ds.lang in WORD_LANGS else None
        if words is not None:  # what triage needs to count the unseen words against
            props["training_words"] = str(len(words))
            share = inf.ck.info.get("calibration_unseen_share")
            props["calibration_unseen_share"] = "none" if share is None else str(share)
        summary = log_predictions(
            inf.ds,
            scores,
            tri,
            sink,
            run=run_properties(inf, threshold=threshold, only_errors=only_errors, **props),
            threshold=threshold,
            only_errors=only_errors,
            calibration=inf.calibration,
            training_words=words,
            progress=progress,
            raises=inf.relation_raises(),
        )
        return dataclasses.replace(summary, warnings=said, notes=(TOP_ONLY_NOTE,) if top_only else ())


def _warnings(inf: Inference, scores, tri: list, coverage: float) -> tuple[dict[str, str], tuple[str, ...]]:
    """(the run properties that carry them, predict's warning lines): the split holds images the checkpoint
    trained on, the model is too weak for the categories, the data are unlike the calibration split."""
    conformal = inf.calibration.sets
    in_set = [t.target_in_set for t in tri] if conformal else None
    targets = [s.target for s in inf.ds.samples]
    checks = scored_split_checks(scores, targets, in_set, coverage if conformal else None, inf.calibration)
    unlike = tuple(warnings(checks))
    weak, overlap = weak_model_warning(inf.calibration), inf.overlap_warning()
    props = {"model_warning": weak, "overlap_warning": overlap}  # triage prints them (the first from the calibration)
    props = {k: v for k, v in props.items() if v}
    props["warnings"] = " | ".join(unlike) or "none"
    return props, tuple(w for w in (overlap, weak) if w) + unlike


def run_properties(inf: Inference, *, threshold: float, only_errors: bool, **extra: str) -> dict[str, str]:
    """What a recording says about its run: checkpoint, model, data set, split, data hash, threshold."""
    return {
        "checkpoint": inf.checkpoint_label,
        "model": inf.model_label,
        "dataset": str(inf.ds.root),
        "split": inf.ds.split,
        "lang": inf.ds.lang,
        "data_hash": inf.ds.content_hash,
        "threshold": str(threshold),
        "only_errors": str(only_errors),
        **extra,
    }
