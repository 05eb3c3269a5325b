"""Refit the embedded demo's calibration (Platt, thresholds, candidate sets) with this version's rules, on its
float16 weights and its calibration split, without retraining: after a change to the calibration, instead of
``bash scripts/build_demo.sh``. Also stores its training instructions' words (``mtcm_viz.words.wording``), from the
same split as training drew. Writes mtcm_viz/demo/config.json in place (through a temporary file).

Usage: python scripts/refit_demo_calibration.py
"""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from mtcm_viz.checkpoint import load_checkpoint
from mtcm_viz.data import load_split
from mtcm_viz.inference import refit_calibration, split_training_samples
from mtcm_viz.io import CONFIG_FILE, write_text_atomic
from mtcm_viz.predict import demo_checkpoint_path, demo_data
from mtcm_viz.words.wording import training_vocabulary


def main() -> None:
    path = demo_checkpoint_path()
    ck = load_checkpoint(path)
    with demo_data(ck.info) as root:
        cal = refit_calibration([ck], ck.build("cpu"), root)
        ds = load_split(root, "train")
        rank = {id(sc): k for k, sc in enumerate(ds.scenes)}
        scenes = SimpleNamespace(sample_scene=np.array([rank[id(s.scene)] for s in ds.samples]))  # all the split uses
        fit, calib = split_training_samples(scenes, len(ds.scenes), ck.train_config)
        words = training_vocabulary(
            (ds.samples[i].instruction for i in fit), [ds.samples[i].instruction for i in calib]
        )
    config = Path(path) / CONFIG_FILE
    meta = json.loads(config.read_text())
    meta["calibration"] = cal.to_dict()
    meta["info"].update(words)
    write_text_atomic(config, json.dumps(meta, indent=1))
    sets = meta["calibration"]["conformal"]
    print(
        f"wrote {config}: threshold {cal.threshold:.3f}, cut at 0.9 {1 - sets['quantile']:.3f}, "
        f"absent cut {sets['absent_cut']:.3f} ({sets['n']} calibration instructions with a target)"
    )


if __name__ == "__main__":
    main()
