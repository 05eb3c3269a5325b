"""The triage report of one recording: counts per category and tag, the cross-tab, the agreement, the sets of one
category (``--category``), the CSV of one row per sample."""

from __future__ import annotations

import csv
import dataclasses
import io
import json
from collections import Counter
from pathlib import Path
from typing import Any, Final

from mtcm_viz.errors import UserError
from mtcm_viz.io import write_text_atomic
from mtcm_viz.reliability.calibration import weak_model_warning
from mtcm_viz.triage.categories import CATEGORIES
from mtcm_viz.triage.retriage import retriage, sweep
from mtcm_viz.triage.summaries import (
    NO_TAG,
    agreement_table,
    ask_metrics,
    set_summary,
    shift_checks,
    suspects,
    suspects_precision,
    unseen_word_summary,
)
from mtcm_viz.viz.readback import RunRecord, read_run
from mtcm_viz.viz.schema import REPORT_FIELDS as ROW_FIELDS
from mtcm_viz.words.facets import FACETS

LIST_FIELDS: Final = ("tags", "facets", "unseen_words")  # joined by commas in the report's rows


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
