"""Read a predict recording back (no model, no data set): run properties and one row per sample."""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

from mtcm_viz.errors import UserError

SAMPLE_FIELDS: Final = ("index", "scene", "instruction", "category", "tags", "target", "target_likelihood",
                        "top_likelihood", "top_fp_likelihood", "top_candidate", "correct", "predicted_source",
                        "target_source")


@dataclass
class RunRecord:
    path: Path
    run: dict[str, Any]  # properties of the run: checkpoint, model, dataset, split, data_hash, ...
    summary: dict[str, Any]
    samples: list[dict[str, Any]]  # one per logged sample, with "step" (the sample timeline)


def read_run(path: Path | str) -> RunRecord:
    """The run's properties and samples; one-line errors for anything that is not our recording."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: no such file")
    try:
        from rerun.chunk import RrdReader

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            store = RrdReader(path).stream().collect()
            names = {c.name for c in store.schema()}
            rows = store.reader(index="sample", contents="/samples").to_arrow_table().to_pylist()
            props = store.reader(index=None, contents="/__properties/**").to_arrow_table().to_pylist() \
                if any(n.startswith("property:run:") for n in names) else []
    except UserError:
        raise
    except Exception as e:
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise UserError(f"{path}: not a readable Rerun recording ({msg})") from None
    if "/samples:category" not in names:
        raise UserError(f"{path}: not an mtcm-viz predict recording (no /samples entity with categories)")
    run, summary = {}, {}
    for row in props:
        for k, v in row.items():
            if v is None:
                continue
            val = v[0] if isinstance(v, list) and v else v
            if k.startswith("property:run:"):
                run[k.split(":", 2)[2]] = val
            elif k.startswith("property:summary:"):
                summary[k.split(":", 2)[2]] = val
    samples = []
    for r in rows:
        if r.get("/samples:category") is None:
            continue
        s = {"step": r["sample"]}
        for f in SAMPLE_FIELDS:
            v = r.get(f"/samples:{f}")
            s[f] = v[0] if isinstance(v, list) and v else v
        s["tags"] = [t for t in (s["tags"] or "").split(",") if t]
        for f in ("target_likelihood", "top_fp_likelihood"):
            if isinstance(s[f], float) and s[f] != s[f]:
                s[f] = None
        samples.append(s)
    return RunRecord(path, run, summary, samples)
