"""Re-deciding a recording's categories without the model: at another threshold, coverage or absent error, from the
likelihoods and the conformal scores the recording stores; the threshold sweep."""

from __future__ import annotations

import dataclasses
from collections import Counter
from typing import Any, Final

import numpy as np

from mtcm_viz.defaults import DEFAULT_COVERAGE, DEFAULT_THRESHOLD
from mtcm_viz.errors import UserError
from mtcm_viz.metrics import accuracy, f1
from mtcm_viz.reliability.calibration import threshold_option
from mtcm_viz.reliability.conformal import Conformal, absent_error_option, coverage_option
from mtcm_viz.reliability.lookalikes import parsed
from mtcm_viz.triage.samples import CATEGORIES, candidate_sets, categorize
from mtcm_viz.viz.readback import RunRecord
from mtcm_viz.words.facets import untold_lookalike

SWEEP: Final = tuple(round(0.05 * k, 2) for k in range(1, 20))  # thresholds of --sweep


def recorded_floats(s: str) -> np.ndarray:
    """A comma-joined column of the recording (likelihoods, source reader) as floats."""
    return np.array([float(x) for x in s.split(",")], dtype=np.float64) if s else np.zeros(0)


def _reader_options(rec: RunRecord) -> dict[str, Any]:
    """How predict read the sources: the recorded calibration's choice (none recorded: not read)."""
    return rec.calibration.triage_options() if rec.calibration else {"read_sources": False, "source_confidence": None}


def recorded_conformal(rec: RunRecord) -> Conformal | None:
    """The candidate sets' calibration a recording carries (None: written by a checkpoint without one)."""
    return rec.calibration.sets if rec.calibration else None


def retriage(
    rec: RunRecord,
    *,
    threshold: float | None = None,
    coverage: float | None = None,
    absent_error: float | None = None,
) -> RunRecord:
    """The recording's samples re-triaged from their stored likelihoods (no model): at ``threshold`` (likely /
    unlikely boxes; the candidate sets too for a recording without a conformal calibration), with the
    candidate sets at ``coverage`` and the absent test at ``absent_error``; each defaults to the recorded one."""
    if threshold is not None:
        threshold_option(threshold)
    conformal = recorded_conformal(rec)
    absent_error = absent_error_option(absent_error)
    for name, given in (("--coverage", coverage), ("--absent-error", absent_error)):
        if given is not None and conformal is None:
            raise UserError(
                f"{rec.path}: recorded without candidate sets (its checkpoint has no conformal calibration); "
                f"{name} needs a checkpoint trained with them"
            )
    if coverage is not None:
        coverage = coverage_option(coverage)
    if absent_error is None and conformal is not None:
        absent_error = recorded_absent_error(rec)
    th = threshold if threshold is not None else recorded_float(rec, "threshold", DEFAULT_THRESHOLD)
    cover = coverage if coverage is not None else recorded_float(rec, "coverage", DEFAULT_COVERAGE)
    liks = [recorded_floats(s["likelihoods"]) for s in rec.samples]
    if any(not len(lik) for lik in liks):
        raise UserError(f"{rec.path}: written before likelihoods were stored per candidate; run predict again")
    read = [recorded_words(s, len(lik)) for s, lik in zip(rec.samples, liks)]
    groups = recorded_groups(read, liks) if conformal is not None and conformal.groups else None
    sets = candidate_sets(liks, th, conformal, cover, absent_error, groups)
    opts = _reader_options(rec)
    out = []
    for s, lik, members, words in zip(rec.samples, liks, sets, read):
        reader = recorded_floats(s["source_reader"])
        t = categorize(
            lik,
            None if s["target"] < 0 else s["target"],
            th,
            named_source=reader if len(reader) else None,
            members=members,
            **words,
            **opts,
        )
        out.append(
            {
                **s,
                "category": t.category,
                "correct": t.category in ("correct", "correct_reject"),
                "set_size": len(t.set_candidates),
                "target_in_set": t.target_in_set,
                "set_members": ",".join(str(k) for k in t.members),
            }
        )
    run = {**rec.run, "threshold": th}
    if conformal is not None:
        run["coverage"] = cover
        if conformal.present:
            run["absent_error"] = absent_error if absent_error is not None else conformal.absent_error
    return dataclasses.replace(rec, samples=out, run=run)


def recorded_words(sample: dict, n: int) -> dict[str, Any]:
    """What triage reads of a recorded sample beside its scores (``categorize``'s keyword arguments): the
    words, the candidates' sources and boxes, their look-alikes and the landmarks."""
    marks = sample.get("phrase_landmarks")
    return {
        "words": sample["instruction"],
        "candidate_sources": [int(x) for x in sample["candidate_sources"].split(",")],
        "candidate_boxes": recorded_boxes(sample),
        "lookalikes": parsed(sample.get("candidate_lookalikes") or "", n),
        "landmarks": [int(k) for k in marks.split(",")] if marks else None,
    }


def recorded_groups(read: list[dict[str, Any]], liks: list[np.ndarray]) -> list[int] | None:
    """Each recorded sample's group for the candidate sets (``inference.untold_groups``, from what the recording
    stores); None where a sample has no look-alikes recorded."""
    if any(w["lookalikes"] is None for w in read):
        return None
    out = []
    for w, lik in zip(read, liks):
        top = int(np.argmax(lik))
        las = w["lookalikes"][top]
        out.append(
            int(untold_lookalike(w["words"], w["candidate_sources"], w["candidate_boxes"], top, las, w["landmarks"]))
        )
    return out


def recorded_boxes(sample: dict) -> list[list[float]] | None:
    """A sample's candidate boxes (x, y, w, h each) as recorded; None for a recording written before them."""
    flat = recorded_floats(sample.get("candidate_boxes") or "")
    return [list(flat[k : k + 4]) for k in range(0, len(flat), 4)] if len(flat) else None


def recorded_float(rec: RunRecord, key: str, default: float) -> float:
    """A number among the run's properties (``default`` where it is missing); a garbled one is a user error."""
    try:
        v = float(rec.run.get(key) or default)
    except (TypeError, ValueError):
        raise UserError(f"{rec.path}: run property {key} is {rec.run.get(key)!r}, not a number") from None
    if not 0 < v < 1:
        raise UserError(f"{rec.path}: run property {key} is {v}, not in (0, 1)")
    return v


def is_top_only(rec: RunRecord) -> bool:
    """Whether the sets at the recorded coverage can hold only the most likely candidate: the model's top-1
    on the calibration split already reaches the coverage (q = 0), so no set is ``ambiguous``."""
    conformal = recorded_conformal(rec)
    if conformal is None or not rec.run.get("coverage"):
        return False
    return conformal.top_only(recorded_float(rec, "coverage", DEFAULT_COVERAGE), recorded_absent_error(rec))


def recorded_absent_error(rec: RunRecord) -> float | None:
    """The absent test's error rate the recording was written (or re-triaged) with; None: not recorded."""
    return recorded_float(rec, "absent_error", 0.0) if rec.run.get("absent_error") else None


def sweep(rec: RunRecord, thresholds: tuple[float, ...] = SWEEP) -> list[dict[str, Any]]:
    """Per threshold: the categories and the region-wise numbers over every pair (likely vs target)."""
    rows = []
    for th in thresholds:
        r = retriage(rec, threshold=th)
        cats = Counter(s["category"] for s in r.samples)
        scores, labels = [], []
        for s in rec.samples:
            lik = recorded_floats(s["likelihoods"])
            scores.append(lik)
            labels.append(np.arange(len(lik)) == s["target"])
        p, y = np.concatenate(scores), np.concatenate(labels).astype(np.int64)
        rows.append(
            {
                "threshold": th,
                "categories": {c: cats.get(c, 0) for c in CATEGORIES},
                "region_accuracy": accuracy(p, y, th),
                "f1": f1(p, y, th),
                "top1": float(np.mean([s["top_candidate"] == s["target"] for s in rec.samples if s["target"] >= 0])),
            }
        )
    return rows
