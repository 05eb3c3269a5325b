"""Write a copy of a predict recording with altered sample rows (run as its own process: the Rerun SDK
remembers a field's type per process). Usage: python -m tests.hostile.rewrite SRC DST MODE"""

from __future__ import annotations

import sys

CHANGES = {
    "unknown-category": lambda v: {**v, "category": "bogus" if v["index"] == 0 else v["category"]},
    "int-instruction": lambda v: {**v, "instruction": 7},
    "other-instructions": lambda v: {**v, "instruction": v["instruction"] + " please"},
    "target-999": lambda v: {**v, "target": 999 if v["index"] == 0 else v["target"]},
    "bad-likelihoods": lambda v: {**v, "likelihoods": "abc,def" if v["index"] == 0 else v["likelihoods"]},
    "nan-likelihoods": lambda v: {**v, "likelihoods": ",".join("nan" for _ in v["likelihoods"].split(","))},
    "short-sources": lambda v: {**v, "candidate_sources": "0"},
    "garbage-reader": lambda v: {**v, "source_reader": "x,y"},
    "twice": lambda v: v,
    "terminal": lambda v: {**v, "tags": "[/bold]", "instruction": "\x1b[2J\x1b[H" + v["instruction"]},
}
RUN_CHANGES = {"terminal": {"model": "[/bold]"}}


def main(src: str, dst: str, mode: str) -> None:
    import rerun as rr

    from mtcm_viz.viz import schema
    from mtcm_viz.viz.readback import read_run

    rec = read_run(src)
    stream = rr.RecordingStream(schema.APP_ID, recording_id="hostile")
    stream.save(dst)
    rows = rec.samples + (rec.samples if mode == "twice" else [])
    steps = [s["step"] + (k // len(rec.samples)) * 100_000 for k, s in enumerate(rows)]
    cols: dict[str, dict[str, list]] = {}
    for s in rows:
        row = {**{k: s[k] for k in schema.FIELDS}, **{k: ",".join(s[k]) for k in ("tags", "facets", "unseen_words")}}
        for k, v in CHANGES[mode](row).items():
            cols.setdefault(schema.entity_of(k), {}).setdefault(k, []).append(float("nan") if v is None else v)
    for entity, values in cols.items():
        stream.send_columns(
            entity, indexes=[rr.TimeColumn(schema.TIMELINE, sequence=steps)], columns=rr.AnyValues.columns(**values)
        )
    run = {**{k: str(v) for k, v in rec.run.items()}, **RUN_CHANGES.get(mode, {})}
    stream.send_property(schema.RUN_PROPERTY, rr.AnyValues(**run))
    stream.send_property(schema.SUMMARY_PROPERTY, rr.AnyValues(samples=len(rows)))
    stream.flush()
    stream.disconnect()


if __name__ == "__main__":
    main(*sys.argv[1:4])
