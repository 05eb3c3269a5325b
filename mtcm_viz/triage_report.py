"""Triage reports from recordings: counts per category and tag, cross-tab, agreement, run comparison."""

from __future__ import annotations

import csv
import dataclasses
import io
import json
from collections import Counter
from pathlib import Path
from typing import Any, Final

import numpy as np

from mtcm_viz.calibration import threshold_option, weak_model_warning
from mtcm_viz.conformal import Conformal, absent_error_option, coverage_option
from mtcm_viz.defaults import DEFAULT_COVERAGE, DEFAULT_THRESHOLD
from mtcm_viz.errors import UserError
from mtcm_viz.facets import FACETS
from mtcm_viz.io import write_text_atomic
from mtcm_viz.metrics import accuracy, f1
from mtcm_viz.shift import data_checks
from mtcm_viz.triage import CATEGORIES, SUSPECT_MARGIN, agreement, candidate_sets, categorize, suspect_margin
from mtcm_viz.viz.readback import RunRecord, read_run
from mtcm_viz.viz.schema import REPORT_FIELDS as ROW_FIELDS
from mtcm_viz.wording import unseen_summary

LIST_FIELDS: Final = ("tags", "facets", "unseen_words")  # joined by commas in the report's rows

AGREEMENT: Final = (
    ("ambiguous", "ambiguous"),
    ("wrong_source", "wrong_source"),
    (("none_likely", "correct_reject"), "absent"),
)
NO_TAG: Final = "(no tag)"


def triage_recording(
    path: Path,
    *,
    category: str | None = None,
    json_out: Path | None = None,
    csv_out: Path | None = None,
    n_suspects: int | None = None,
    threshold: float | None = None,
    coverage: float | None = None,
    absent_error: float | None = None,
    with_sweep: bool = False,
) -> TriageReport:
    """The triage report of a predict recording (see ``report``), also written as JSON / CSV when asked;
    ``threshold`` / ``coverage`` / ``absent_error``: re-triaged at that threshold / with the candidate sets at
    that coverage / with the absent test at that error rate, from the stored likelihoods; ``with_sweep``: the
    categories and region-wise numbers over thresholds (key ``sweep``)."""
    rec = read_run(path)
    if threshold is not None or coverage is not None or absent_error is not None:
        rec = retriage(rec, threshold=threshold, coverage=coverage, absent_error=absent_error)
    rep = report(rec, category=category, n_suspects=n_suspects)
    if with_sweep:
        rep.sweep = sweep(rec)
    if json_out:
        write_text_atomic(json_out, json.dumps(rep.to_dict(), indent=2, ensure_ascii=False))
    if csv_out:
        write_text_atomic(csv_out, to_csv(rep))
    return rep


def compare_recordings(
    a: Path, b: Path, *, json_out: Path | None = None, moved: tuple[str | None, str | None] = (None, None)
) -> dict[str, Any]:
    """Two predict recordings of the same split compared (see ``compare``), also written as JSON when asked;
    ``moved`` = (from, to): only the moved samples from that category of A (None: any) to that one of B."""
    for name, c in zip(("--from", "--to"), moved):
        if c is not None and c not in CATEGORIES:
            raise UserError(f"{name}: unknown category {c!r} (choose from {', '.join(CATEGORIES)})")
    cmp = compare(read_run(a), read_run(b))
    cmp["moved"] = [
        r
        for r in cmp["moved"]
        if (moved[0] is None or r["category_a"] == moved[0]) and (moved[1] is None or r["category_b"] == moved[1])
    ]
    if json_out:
        write_text_atomic(json_out, json.dumps(cmp, indent=2, ensure_ascii=False))
    return cmp


SWEEP: Final = tuple(round(0.05 * k, 2) for k in range(1, 20))  # thresholds of --sweep


def _floats(s: str) -> np.ndarray:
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
        absent_error = _recorded_absent_error(rec)
    th = threshold if threshold is not None else _recorded_float(rec, "threshold", DEFAULT_THRESHOLD)
    cover = coverage if coverage is not None else _recorded_float(rec, "coverage", DEFAULT_COVERAGE)
    liks = [_floats(s["likelihoods"]) for s in rec.samples]
    if any(not len(lik) for lik in liks):
        raise UserError(f"{rec.path}: written before likelihoods were stored per candidate; run predict again")
    sets = candidate_sets(liks, th, conformal, cover, absent_error)
    opts = _reader_options(rec)
    out = []
    for s, lik, members in zip(rec.samples, liks, sets):
        reader = _floats(s["source_reader"])
        t = categorize(
            lik,
            None if s["target"] < 0 else s["target"],
            th,
            candidate_sources=[int(x) for x in s["candidate_sources"].split(",")],
            named_source=reader if len(reader) else None,
            members=members,
            words=s["instruction"],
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


def _recorded_float(rec: RunRecord, key: str, default: float) -> float:
    try:
        v = float(rec.run.get(key) or default)
    except (TypeError, ValueError):
        raise UserError(f"{rec.path}: run property {key} is {rec.run.get(key)!r}, not a number") from None
    if not 0 < v < 1:
        raise UserError(f"{rec.path}: run property {key} is {v}, not in (0, 1)")
    return v


def set_summary(rec: RunRecord) -> dict[str, Any] | None:
    """What the candidate sets did over the recording: the coverage asked for and the one measured (share of
    samples with a target whose set holds it), mean set size (all, and on samples not tagged ambiguous when
    the data has tags), N_acc / T_acc (GREC: absent targets with an empty set, targets with a non-empty one).
    None for a recording written before sets."""
    samples = [s for s in rec.samples if s["set_size"] >= 0]
    if not samples:
        return None
    with_t = [s for s in samples if s["target"] >= 0]
    absent = [s for s in samples if s["target"] < 0]
    mean = lambda xs: float(np.mean(xs)) if len(xs) else None
    tagged = any(s["tags"] for s in samples)
    single = [s["set_size"] for s in with_t if "ambiguous" not in s["tags"]] if tagged else []
    conformal = recorded_conformal(rec)
    return {
        "rule": rec.run.get("set_rule", "conformal" if conformal else "threshold"),
        "score": conformal.score if conformal is not None else None,  # a candidate's score: ratio | likelihood
        "nominal": float(rec.run["coverage"]) if rec.run.get("coverage") else None,
        "absent_error": _recorded_absent_error(rec),
        "empirical": mean([s["target_in_set"] for s in with_t]),
        "mean_set_size": mean([s["set_size"] for s in with_t]),
        "mean_set_size_untagged_ambiguous": mean(single) if tagged else None,
        "empty_sets": mean([s["set_size"] == 0 for s in samples]),
        "n_acc": mean([s["set_size"] == 0 for s in absent]),
        "t_acc": mean([s["set_size"] > 0 for s in with_t]),
        "top_only": _top_only(rec),
    }


ASKS: Final = ("ambiguous", "unsure")  # the categories at which a robot asks which object is meant


def ask_metrics(rec: RunRecord, tag: str = "ambiguous") -> dict[str, Any] | None:
    """When the robot would ask, scored as the ambiguity literature scores it (KnowNo, Ren et al. 2023; IntroPlan,
    Liang et al. 2024; AmbiK 2025) against the data's ``tag`` (the words fit several). ``help_rate``: the share of
    instructions with a target it asks about (category in ``ASKS``); ``over_ask``: of those the words fit one, the
    share it asks about; ``over_step``: of those tagged, the share it does not ask about; ``set_size_correct``: the
    share whose set is what the words fit, the target alone (one fits), the target and at least one other
    (tagged: the tag does not say which others). None without tags or a sample with a target."""
    with_t = [s for s in rec.samples if s["target"] >= 0]
    if not with_t or not any(s["tags"] for s in rec.samples):
        return None
    asks = [s["category"] in ASKS for s in with_t]
    fits_several = [tag in s["tags"] for s in with_t]
    one = [a for a, f in zip(asks, fits_several) if not f]
    several = [a for a, f in zip(asks, fits_several) if f]
    right = [
        s["target_in_set"] and (s["set_size"] > 1 if f else s["set_size"] == 1) for s, f in zip(with_t, fits_several)
    ]
    mean = lambda xs: float(np.mean(xs)) if xs else None
    return {
        "tag": tag,
        "asks_at": list(ASKS),
        "n": len(with_t),
        "n_tagged": len(several),
        "help_rate": mean(asks),
        "over_ask": mean(one),
        "over_step": mean([not a for a in several]),
        "set_size_correct": mean(right),
    }


def shift_checks(rec: RunRecord) -> dict[str, Any]:
    """Whether the recording's data behave like the calibration split (``mtcm_viz.shift.data_checks``):
    ``coverage``, the targets in their sets against the coverage asked for; ``source_reader``, the share of sure
    source readings against the calibration split's. Each None where the recording cannot tell (no sets, no
    annotated targets, no calibrated reader, or only the errors recorded: ``predict`` checked all samples then,
    and its warnings are the run property ``warnings``)."""
    if rec.run.get("only_errors") == "True":
        return {"coverage": None, "source_reader": None}
    with_t = [s for s in rec.samples if s["target"] >= 0]
    conformal, cal = recorded_conformal(rec), rec.calibration
    covered = [bool(s["target_in_set"]) for s in with_t if s["set_size"] >= 0]
    nominal = _recorded_float(rec, "coverage", DEFAULT_COVERAGE) if rec.run.get("coverage") else None
    readers = [r for r in (_floats(s["source_reader"]) for s in with_t) if len(r)]
    return data_checks(
        covered if conformal is not None else None,
        nominal,
        [float(r.max()) for r in readers],
        cal.named_source_confidence if cal else None,
        cal.named_source_share if cal else None,
        len(conformal.scores) if conformal else None,
    )


def unseen_word_summary(rec: RunRecord) -> dict[str, Any] | None:
    """How many samples use a word that no training instruction uses, per category, the words seen most often,
    and that share on the calibration split (``mtcm_viz.wording``). None when the recording's checkpoint
    stores no training words."""
    if "training_words" not in rec.run:
        return None
    share = rec.run.get("calibration_unseen_share", "none")
    try:
        calibration_share = None if share == "none" else float(share)
    except ValueError:
        raise UserError(f"{rec.path}: run property calibration_unseen_share is {share!r}, not a number") from None
    return unseen_summary([(s["category"], s["unseen_words"]) for s in rec.samples], calibration_share)


def _top_only(rec: RunRecord) -> bool:
    """Whether the sets at the recorded coverage can hold only the most likely candidate: the model's top-1
    on the calibration split already reaches the coverage (q = 0), so no set is ``ambiguous``."""
    conformal = recorded_conformal(rec)
    if conformal is None or not rec.run.get("coverage"):
        return False
    return conformal.top_only(_recorded_float(rec, "coverage", DEFAULT_COVERAGE), _recorded_absent_error(rec))


def _recorded_absent_error(rec: RunRecord) -> float | None:
    """The absent test's error rate the recording was written (or re-triaged) with; None: not recorded."""
    return _recorded_float(rec, "absent_error", 0.0) if rec.run.get("absent_error") else None


def sweep(rec: RunRecord, thresholds: tuple[float, ...] = SWEEP) -> list[dict[str, Any]]:
    """Per threshold: the categories and the region-wise numbers over every pair (likely vs target)."""
    rows = []
    for th in thresholds:
        r = retriage(rec, threshold=th)
        cats = Counter(s["category"] for s in r.samples)
        scores, labels = [], []
        for s in rec.samples:
            lik = _floats(s["likelihoods"])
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


def suspects(samples: list[dict[str, Any]], n: int | None = None) -> list[dict[str, Any]]:
    """Samples whose label the model most confidently disputes: it prefers another candidate over the
    annotated one, ranked by the margin (preferred − annotated likelihood, calibrated), as cleanlab
    ranks label issues by self-confidence. The first ``n`` (all when None)."""
    rows = []
    for s in samples:
        margin = suspect_margin(s["target"], s["target_likelihood"], s["top_candidate"], s["top_likelihood"])
        if margin is None:
            continue
        rows.append(
            {
                "step": s["step"],
                "index": s["index"],
                "scene": s["scene"],
                "instruction": s["instruction"],
                "annotated": s["target"],
                "preferred": s["top_candidate"],
                "annotated_likelihood": s["target_likelihood"],
                "preferred_likelihood": s["top_likelihood"],
                "margin": margin,
                "in_viewer_tab": margin >= SUSPECT_MARGIN,  # the recording's suspects tab holds these
                "tags": s["tags"],
            }
        )
    rows.sort(key=lambda r: (-r["margin"], r["index"]))
    return rows if n is None else rows[:n]


def suspects_precision(samples: list[dict[str, Any]], tag: str = "label_noise") -> dict[str, Any] | None:
    """Precision@K of the suspects against a tag, K = the number of samples tagged (None if none is)."""
    k = sum(tag in s["tags"] for s in samples)
    if not k:
        return None
    top = suspects(samples, k)
    hits = sum(tag in r["tags"] for r in top)
    return {"tag": tag, "k": k, "hits": hits, "precision_at_k": hits / k}


@dataclasses.dataclass
class TriageReport:
    """What ``triage`` reports on a recording: the CLI renders it, ``to_dict`` is its JSON."""

    recording: str
    run: dict[str, Any]
    samples: int
    coverage: dict[str, Any] | None  # the candidate sets: nominal and measured coverage, set sizes, N_acc / T_acc
    categories: dict[str, dict[str, float]]  # category -> count, share
    tags: dict[str, dict[str, float]]  # data set tag -> count, share
    crosstab: dict[str, dict[str, int]]  # category -> tag -> samples
    facets: dict[str, dict[str, float]]  # facet (from the words) -> count, share
    facet_crosstab: dict[str, dict[str, int]]  # category -> facet -> samples
    agreement: dict[str, dict[str, Any]]  # "category vs tag T" -> precision, recall, counts
    rows: list[dict[str, Any]]  # one per sample (REPORT_FIELDS)
    shift: dict[str, Any] | None = None  # whether these data behave like the calibration split (``shift_checks``)
    model_warning: str | None = None  # the model too weak for the categories (``calibration.weak_model_warning``)
    asking: dict[str, Any] | None = None  # when the robot would ask, against the tags (``ask_metrics``)
    unseen_words: dict[str, Any] | None = None  # words no training instruction uses (``unseen_word_summary``)
    suspects: list[dict[str, Any]] | None = None  # --suspects N
    suspects_precision: dict[str, Any] | None = None
    selected: dict[str, Any] | None = None  # --category C: its samples
    sweep: list[dict[str, Any]] | None = None  # --sweep

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        for k in ("selected", "sweep"):  # only when asked for
            if d[k] is None:
                del d[k]
        if d["suspects"] is None:
            del d["suspects"], d["suspects_precision"]
        return d


def report(rec: RunRecord, *, category: str | None = None, n_suspects: int | None = None) -> TriageReport:
    """Counts and shares per category and tag, the category x tag table, tag agreement, one row per sample."""
    samples = rec.samples
    if category is not None and category not in CATEGORIES:
        raise UserError(f"--category: unknown category {category!r} (choose from {', '.join(CATEGORIES)})")
    n = len(samples)
    cats = Counter(s["category"] for s in samples)
    tags = Counter(t for s in samples for t in s["tags"])
    facet_counts = Counter(f for s in samples for f in s["facets"])
    by_facet: dict[str, dict[str, int]] = {}
    for s in samples:
        for f in s["facets"] or ["(none)"]:
            by_facet.setdefault(s["category"], {}).setdefault(f, 0)
            by_facet[s["category"]][f] += 1
    cross: dict[str, dict[str, int]] = {}
    for s in samples:
        for t in s["tags"] or [NO_TAG]:
            cross.setdefault(s["category"], {}).setdefault(t, 0)
            cross[s["category"]][t] += 1
    share = lambda c: c / n if n else 0.0
    selected = None
    if category is not None:
        selected = {
            "category": category,
            "samples": [
                {
                    "step": s["step"],
                    "index": s["index"],
                    "instruction": s["instruction"],
                    "target": s["target"],
                    "set": set_of(s),
                }
                for s in samples
                if s["category"] == category
            ],
        }
    return TriageReport(
        recording=str(rec.path),
        run=rec.run,
        samples=n,
        coverage=set_summary(rec),
        shift=shift_checks(rec),
        model_warning=weak_model_warning(rec.calibration),
        asking=ask_metrics(rec),
        unseen_words=unseen_word_summary(rec),
        categories={c: {"count": cats.get(c, 0), "share": share(cats.get(c, 0))} for c in CATEGORIES},
        tags={t: {"count": c, "share": share(c)} for t, c in sorted(tags.items())},
        crosstab={c: dict(sorted(cross[c].items())) for c in CATEGORIES if c in cross},
        facets={f: {"count": facet_counts.get(f, 0), "share": share(facet_counts.get(f, 0))} for f in FACETS},
        facet_crosstab={c: by_facet[c] for c in CATEGORIES if c in by_facet},
        agreement=agreement_table([s["category"] for s in samples], [tuple(s["tags"]) for s in samples]),
        rows=[
            {**{f: (",".join(s[f]) if f in LIST_FIELDS else s[f]) for f in ROW_FIELDS}, "set_members": set_cell(s)}
            for s in samples
        ],
        suspects=None if n_suspects is None else suspects(samples, n_suspects),
        suspects_precision=None if n_suspects is None else suspects_precision(samples),
        selected=selected,
    )


CSV_FIELDS: Final = (*ROW_FIELDS, "set_members")


def to_csv(rep: TriageReport) -> str:
    """One row per sample (``CSV_FIELDS``, one set of columns with one type each); the summaries (categories,
    tags, cross tables) are in the JSON report."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(CSV_FIELDS), lineterminator="\n")
    w.writeheader()
    for r in rep.rows:
        w.writerow(r)
    return buf.getvalue()


def agreement_table(categories: list[str], tags: list[tuple[str, ...]]) -> dict[str, dict]:
    """Precision and recall of each triage category against the data set tag it should find (AGREEMENT)."""
    return {
        f"{'+'.join(c) if isinstance(c, tuple) else c} vs tag {t}": agreement(categories, tags, c, t)
        for c, t in AGREEMENT
    }


def compare(a: RunRecord, b: RunRecord) -> dict[str, Any]:
    """Categories side by side and the samples fixed / broken from run A to run B."""
    for key in ("data_hash", "split"):
        if a.run.get(key) != b.run.get(key):
            raise UserError(
                f"{a.path} and {b.path} are over different data ({key}: "
                f"{a.run.get(key)} vs {b.run.get(key)}); compare runs on the same split"
            )
    ia = {s["index"]: s for s in a.samples}
    ib = {s["index"]: s for s in b.samples}
    if set(ia) != set(ib):
        raise UserError(f"{a.path} and {b.path} logged different samples (--limit / --only differ?)")
    for i in sorted(ia):  # the same data hash is not enough: the same instruction on the same scene
        if (ia[i]["scene"], ia[i]["instruction"]) != (ib[i]["scene"], ib[i]["instruction"]):
            raise UserError(
                f"{a.path} and {b.path} differ at sample {i}: scene {ia[i]['scene']!r} / {ib[i]['scene']!r}, "
                f"instruction {ia[i]['instruction']!r} / {ib[i]['instruction']!r}; compare runs on the same split"
            )
    ok = lambda s: s["category"] in ("correct", "correct_reject")
    fixed = [_pair(ia[i], ib[i]) for i in sorted(ia) if not ok(ia[i]) and ok(ib[i])]
    broken = [_pair(ia[i], ib[i]) for i in sorted(ia) if ok(ia[i]) and not ok(ib[i])]
    ca, cb = Counter(s["category"] for s in a.samples), Counter(s["category"] for s in b.samples)
    moves = Counter((ia[i]["category"], ib[i]["category"]) for i in ia)
    return {
        "a": {"recording": str(a.path), "model": a.run.get("model"), "checkpoint": a.run.get("checkpoint")},
        "b": {"recording": str(b.path), "model": b.run.get("model"), "checkpoint": b.run.get("checkpoint")},
        "samples": len(ia),
        "categories": {c: {"a": ca.get(c, 0), "b": cb.get(c, 0)} for c in CATEGORIES},
        "fixed": fixed,
        "broken": broken,
        # samples per (category in A, category in B): how many moved from each to each (the diagonal stayed)
        "transitions": {c: {d: moves.get((c, d), 0) for d in CATEGORIES} for c in CATEGORIES},
        "moved": [_pair(ia[i], ib[i]) for i in sorted(ia) if ia[i]["category"] != ib[i]["category"]],
    }


def set_of(s: dict) -> list[list]:
    """A recorded sample's set, most likely first: [[candidate, likelihood], ...], candidate -1 for "none of
    these"."""
    lik = [float(x) for x in str(s.get("likelihoods", "")).split(",") if x]
    members = [int(k) for k in str(s.get("set_members", "")).split(",") if k.strip()]
    out = [[k, round(lik[k], 6)] for k in members if 0 <= k < len(lik)]
    out.sort(key=lambda m: -m[1])
    return out + ([[-1, None]] if -1 in members else [])


def set_cell(s: dict) -> str:
    """A recorded sample's set as one CSV cell, most likely first: ``3:0.6200 7:0.3100`` (``none`` for "none of
    these"; empty for an empty set)."""
    return " ".join("none" if k < 0 else f"{k}:{p:.4f}" for k, p in set_of(s))


def set_text(members: list[list]) -> str:
    """``#3 0.62, #7 0.31`` (``none`` for "none of these"; ``empty``)."""
    text = ", ".join("none" if k < 0 else f"#{k} {p:.2f}" for k, p in members)
    return text or "empty"


def _pair(sa: dict, sb: dict) -> dict:
    return {
        "index": sa["index"],
        "step_a": sa["step"],
        "step_b": sb["step"],
        "instruction": sa["instruction"],
        "category_a": sa["category"],
        "category_b": sb["category"],
    }
