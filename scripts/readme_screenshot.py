"""The README screenshot: the embedded demo's recording, opened (paused) at its first sample that triage calls
ambiguous and the data tags ambiguous, so that the picture shows a candidate set of two.

The recording holds that sample's scene, that sample first: the viewer opens at sample 0.
Usage: python scripts/readme_screenshot.py OUT.rrd, then render it headless on a screen larger than twice the
window, so that the pointer (it rests at the screen's centre) is outside the window and no hover readout shows:
  Xvfb :77 -screen 0 3000x1800x24 &
  DISPLAY=:77 WGPU_BACKEND=vulkan rerun OUT.rrd --screenshot-to docs/screenshot.png --window-size 1280x720
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

from mtcm_viz.checkpoint import load_checkpoint
from mtcm_viz.defaults import DEFAULT_COVERAGE
from mtcm_viz.inference import prepare_inference
from mtcm_viz.predict import demo_checkpoint_path, demo_data, run_properties
from mtcm_viz.triage.samples import triage_samples
from mtcm_viz.viz.predict_log import log_predictions
from mtcm_viz.viz.stream import Sink


def main(out: Path) -> None:
    ck = load_checkpoint(demo_checkpoint_path())
    with demo_data(ck.info) as root:
        inf = prepare_inference(ck, root)
        sc, cal, ds = inf.score(), inf.calibration, inf.ds
        sets = inf.candidate_sets(sc, DEFAULT_COVERAGE)
        tri = triage_samples(ds.samples, sc, cal.threshold, sets=sets, **inf.triage_options())

        first = next(
            i for i, (s, t) in enumerate(zip(ds.samples, tri)) if t.category == "ambiguous" and "ambiguous" in s.tags
        )
        scene = ds.samples[first].scene
        keep = [first] + [i for i, s in enumerate(ds.samples) if s.scene is scene and i != first]
        pick = lambda xs: [xs[i] for i in keep]
        sub = dataclasses.replace(ds, scenes=[scene], samples=pick(ds.samples))
        scores = dataclasses.replace(
            sc,
            **{f.name: pick(getattr(sc, f.name)) for f in dataclasses.fields(sc) if getattr(sc, f.name) is not None},
        )
        props = run_properties(inf, threshold=cal.threshold, only_errors=False, embedded_demo="True")
        props.update(set_rule="conformal", coverage=str(DEFAULT_COVERAGE))
        log_predictions(
            sub,
            scores,
            pick(tri),
            Sink(save=out),
            run=props,
            threshold=cal.threshold,
            calibration=cal,
            training_words=inf.training_words,
        )
        print(f"wrote {out}: sample {first} of the demo split first ({ds.samples[first].instruction!r})")


if __name__ == "__main__":
    main(Path(sys.argv[1]))
