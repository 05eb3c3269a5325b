"""`wrong_source` on the other phrasing, by the kind of source phrase: where the named-source reader goes wrong.

For each instruction with a target in a ``dataset synth --phrasing other`` split, the kind of bin phrase its
sentence uses (compass "northwest", "back / front left", "top-left corner", "left-hand top", "upper lefthand";
"none" = no bin phrase), the reader's accuracy on the source the words name (the generator's, measurement
only), the share it reads confidently (at the calibrated confidence) and how accurate those are, and
`wrong_source` precision / recall against the tag at coverage 0.9.

Usage: python bench/source_phrases.py DATA RUN [RUN ...] [--cache-dir CACHE]
"""

from __future__ import annotations

import argparse
import collections
from pathlib import Path

import numpy as np

KINDS = {
    "compass": ("northwest", "northeast", "southwest", "southeast"),
    "back / front": ("back left", "back right", "front left", "front right"),
    "corner": ("corner",),
    "left-hand": ("-hand",),
    "lefthand": ("lefthand", "righthand"),
}


def kind(text: str) -> str:
    low = text.lower()
    return next((k for k, words in KINDS.items() if any(w in low for w in words)), "none")


def by_kind(data: Path, run: Path, cache: Path | None) -> dict:
    from mtcm_viz.data.synth import regenerated
    from mtcm_viz.inference import prepare_inference
    from mtcm_viz.triage import candidate_sets, triage_samples

    scenes = regenerated(data, "validation")
    if scenes is None:
        raise SystemExit(f"{data}: no synth.json: this needs a data set written by `mtcm-viz dataset synth`")
    named = {(sc.image_file, spec.text): spec.desc.source for sc in scenes for per in sc.instructions for spec in per}
    inf = prepare_inference(run, data, split="validation", cache_dir=cache)
    cal, sc = inf.calibration, inf.score()
    opts = cal.triage_options()
    sure = opts["source_confidence"] if opts["source_confidence"] is not None else np.inf
    sets = candidate_sets(sc.likelihood, cal.threshold, cal.sets, 0.9)
    tri = triage_samples(inf.ds.samples, sc, cal.threshold, sets=sets, **opts)
    out: dict = collections.defaultdict(collections.Counter)
    for s, t, reading in zip(inf.ds.samples, tri, sc.named_source):
        if s.target is None:
            continue
        c, src = out[kind(s.instruction)], named[(s.scene.scene_id, s.instruction)]
        c["n"] += 1
        if src is not None:
            read, confident = int(np.argmax(reading)), float(reading.max()) >= sure
            c["named"] += 1
            c["right"] += read == src
            c["confident"] += confident
            c["confident_right"] += confident and read == src
        tagged, called = "wrong_source" in s.tags, t.category == "wrong_source"
        c["tagged"] += tagged
        c["called"] += called
        c["hit"] += tagged and called
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", type=Path)
    ap.add_argument("runs", type=Path, nargs="+")
    ap.add_argument("--cache-dir", type=Path)
    args = ap.parse_args()
    share = lambda a, b: "–" if not b else f"{100 * a / b:.0f}"
    print(
        "| run | source phrase | instructions | reader right | read confidently (right) | wrong_source: tagged, called, P / R |"
    )
    print("|---|---|---|---|---|---|")
    for run in args.runs:
        for k, c in sorted(by_kind(args.data, run, args.cache_dir).items()):
            print(
                f"| {run.name} | {k} | {c['n']} | {share(c['right'], c['named'])} "
                f"| {share(c['confident'], c['named'])} ({share(c['confident_right'], c['confident'])}) "
                f"| {c['tagged']}, {c['called']}, {share(c['hit'], c['called'])} / {share(c['hit'], c['tagged'])} |"
            )


if __name__ == "__main__":
    main()
