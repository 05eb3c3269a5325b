"""Read a predict recording back (no model, no data set): run properties and one row per sample."""

from __future__ import annotations

import contextlib
import json
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mtcm_viz.errors import UserError
from mtcm_viz.reliability.calibration import Calibration
from mtcm_viz.triage.samples import CATEGORIES
from mtcm_viz.viz import schema
from mtcm_viz.viz.schema import FIELDS, SampleRow


@dataclass
class RunRecord:
    """A predict recording read back: run properties, summary, and one dict per sample (SampleRow + step)."""

    path: Path
    run: dict[str, Any]  # properties of the run: checkpoint, model, dataset, split, data_hash, ...
    summary: dict[str, Any]
    samples: list[dict[str, Any]]  # one per logged sample, with "step" (the sample timeline)
    calibration: Calibration | None = None  # the checkpoint's (None: the recording carries none)


def read_run(path: Path | str) -> RunRecord:
    """The run's properties and samples; one-line errors for anything that is not our recording."""
    path = Path(path)
    if not path.is_file():
        what = (
            "a folder"
            if path.is_dir()
            else "not a regular file (a FIFO or a device?)"
            if path.exists()
            else "no such file"
        )
        raise UserError(f"{path}: {what}, expected a .rrd recording written by predict")
    with _reading(path):
        store, names = _store(path)
        if not any(n.startswith(f"/{schema.SAMPLES}") for n in names):
            raise UserError(_not_predict(path, names))
        contents = [f"/{schema.SAMPLES}/**", f"/{schema.SAMPLES_RAW}"]
        rows = pylist(store.reader(index=schema.TIMELINE, contents=contents).to_arrow_table())
        props = _properties(store, names)
    grouped = schema.column(schema.entity_of("category"), "category") in names  # else written before the groups

    def col(f: str) -> str:
        e = schema.entity_of(f)
        return schema.column(e if grouped or e == schema.SAMPLES_RAW else schema.SAMPLES, f)

    category = col("category")
    if category not in names:
        raise UserError(_not_predict(path, names))
    run, summary = props.get(schema.RUN_PROPERTY, {}), props.get(schema.SUMMARY_PROPERTY, {})
    calibration = props.get(schema.CALIBRATION_PROPERTY, {})
    if not summary:
        raise UserError(f"{path}: incomplete recording (the run summary, written last, is missing: truncated?)")
    samples = _samples(path, rows, category, col)
    return RunRecord(path, run, summary, samples, _calibration(path, calibration))


def _samples(path: Path, rows: list[dict], category: str, col) -> list[dict[str, Any]]:
    """The recording's sample rows as dicts with their step, each checked: its fields, a known category, and
    no sample index logged twice."""
    samples = []
    seen: dict[int, int] = {}  # sample index -> step
    for r in rows:
        if r.get(category) is None:
            continue
        values = {}
        for f in FIELDS:
            v = r.get(col(f))
            values[f] = v[0] if isinstance(v, list) and v else v
        try:
            row = SampleRow.from_values(values)
        except (ValueError, TypeError) as e:
            raise UserError(f"{path}: sample at step {r.get(schema.TIMELINE)}: {e}") from None
        if row.category not in CATEGORIES:
            raise UserError(
                f"{path}: sample at step {r.get(schema.TIMELINE)} has unknown category {row.category!r} "
                f"(known: {', '.join(CATEGORIES)})"
            )
        if row.index in seen:
            raise UserError(
                f"{path}: sample {row.index} is logged twice (steps {seen[row.index]} and {r[schema.TIMELINE]})"
            )
        seen[row.index] = r[schema.TIMELINE]
        samples.append(
            {
                "step": r[schema.TIMELINE],
                **{f: getattr(row, f) for f in FIELDS},
                "tags": list(row.tags),
                "facets": list(row.facets),
                "unseen_words": list(row.unseen_words),
            }
        )
    return samples


def _not_predict(path: Path, names: set[str]) -> str:
    """Why a readable recording is not one triage reads: which kind it looks like."""
    kind = (
        "training curves, from `train --rrd`"
        if any(n.startswith("/train/") or n.startswith("/validation/") for n in names)
        else "a data set view, from `dataset view`"
        if any(n.startswith("/scene") for n in names)
        else "not written by mtcm-viz predict"
    )
    return f"{path}: not a predict recording ({kind}): this command reads what `mtcm-viz predict --save` writes"


def _calibration(path: Path, props: dict[str, Any]) -> Calibration | None:
    """The calibration a recording carries (property ``calibration``, field ``json``), checked as a checkpoint's."""
    if not props:
        return None
    raw = props.get("json")
    if not isinstance(raw, str):
        raise UserError(
            f"{path}: calibration property: no json field (written by an older mtcm-viz? run predict again)"
        )
    try:
        return Calibration.from_dict(json.loads(raw))
    except (ValueError, TypeError) as e:  # json.JSONDecodeError is a ValueError
        raise UserError(f"{path}: calibration property json: {' '.join(str(e).split())[:300]}") from None


def pylist(table) -> list[dict[str, Any]]:
    """Rows as dicts, without timestamp columns (``log_time``): pyarrow needs pandas to convert those."""
    import pyarrow as pa

    keep = [f.name for f in table.schema if not pa.types.is_timestamp(f.type)]
    return table.select(keep).to_pylist()


def start_sample(path: Path | str) -> int:
    """The step a predict recording asks the viewer to open at (run property ``start_sample``; 0 when it
    has none). One-line errors as ``read_run``."""
    path = Path(path)
    with _reading(path):
        v = _properties(*_store(path)).get(schema.RUN_PROPERTY, {}).get("start_sample")
    return int(v) if isinstance(v, str) and v.isdigit() else 0


@contextlib.contextmanager
def _reading(path: Path) -> Iterator[None]:
    """Any failure of the Rerun reader on ``path`` as one line (UserErrors pass through)."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    except UserError:
        raise
    except Exception as e:
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise UserError(f"{path}: not a readable Rerun recording ({msg})") from None


def _store(path: Path):
    """The recording's chunk store and its column names."""
    from rerun.chunk import RrdReader

    store = RrdReader(path).stream().collect()
    return store, {c.name for c in store.schema()}


def _properties(store, names: set[str]) -> dict[str, dict[str, Any]]:
    """The recording's properties by group (``run``, ``summary``, ``calibration``): name -> value."""
    if not any(n.startswith("property:") for n in names):
        return {}
    out: dict[str, dict[str, Any]] = {}
    for row in pylist(store.reader(index=None, contents="/__properties/**").to_arrow_table()):
        for k, v in row.items():
            parts = k.split(":", 2)
            if v is not None and len(parts) == 3 and parts[0] == "property":
                out.setdefault(parts[1], {})[parts[2]] = v[0] if isinstance(v, list) and v else v
    return out
