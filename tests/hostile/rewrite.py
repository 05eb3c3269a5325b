"""Write a copy of a predict recording with altered sample rows (run as its own process: the Rerun SDK
remembers a field's type per process). Usage: python -m tests.hostile.rewrite SRC DST MODE"""

from __future__ import annotations

import sys

CHANGES = {
    "unknown-category": lambda v: {**v, "category": "bogus" if v["index"] == 0 else v["category"]},
    "int-instruction": lambda v: {**v, "instruction": 7},
    "other-instructions": lambda v: {**v, "instruction": v["instruction"] + " please"},
}


def main(src: str, dst: str, mode: str) -> None:
    import rerun as rr

    from mtcm_viz.viz import schema
    from mtcm_viz.viz.readback import read_run

    rec = read_run(src)
    stream = rr.RecordingStream(schema.APP_ID, recording_id="hostile")
    stream.save(dst)
    cols: dict[str, list] = {}
    for s in rec.samples:
        row = {**{k: s[k] for k in schema.FIELDS}, "tags": ",".join(s["tags"]), "facets": ",".join(s["facets"])}
        values = CHANGES[mode](row)
        for k, v in values.items():
            cols.setdefault(k, []).append(float("nan") if v is None else v)
    stream.send_columns(
        schema.SAMPLES,
        indexes=[rr.TimeColumn(schema.TIMELINE, sequence=[s["step"] for s in rec.samples])],
        columns=rr.AnyValues.columns(**cols),
    )
    stream.send_property(schema.RUN_PROPERTY, rr.AnyValues(**{k: str(v) for k, v in rec.run.items()}))
    stream.send_property(schema.SUMMARY_PROPERTY, rr.AnyValues(samples=len(rec.samples)))
    stream.flush()
    stream.disconnect()


if __name__ == "__main__":
    main(*sys.argv[1:4])
