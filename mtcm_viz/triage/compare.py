"""Two recordings of one split side by side: the categories' counts and the transitions between them."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path
from typing import Any

from mtcm_viz.errors import UserError
from mtcm_viz.io import write_text_atomic
from mtcm_viz.triage.categories import CATEGORIES
from mtcm_viz.viz.readback import RunRecord, read_run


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


def _pair(sa: dict, sb: dict) -> dict:
    return {
        "index": sa["index"],
        "step_a": sa["step"],
        "step_b": sb["step"],
        "instruction": sa["instruction"],
        "category_a": sa["category"],
        "category_b": sb["category"],
    }
