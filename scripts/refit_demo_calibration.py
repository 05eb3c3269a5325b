"""Refit the embedded demo's calibration (Platt, thresholds, candidate sets) with this version's rules, on its
float16 weights and its calibration split, without retraining: after a change to the calibration, instead of
``bash scripts/build_demo.sh``. Writes mtcm_viz/demo/config.json in place (through a temporary file).

Usage: python scripts/refit_demo_calibration.py
"""

from __future__ import annotations

import json
from pathlib import Path

from mtcm_viz.checkpoint import load_checkpoint
from mtcm_viz.inference import refit_calibration
from mtcm_viz.io import write_text_atomic
from mtcm_viz.predict import demo_checkpoint_path, demo_data


def main() -> None:
    path = demo_checkpoint_path()
    ck = load_checkpoint(path)
    with demo_data(ck.info) as root:
        cal = refit_calibration([ck], ck.build("cpu"), root)
    config = Path(path) / "config.json"
    meta = json.loads(config.read_text())
    meta["calibration"] = cal.to_dict()
    write_text_atomic(config, json.dumps(meta, indent=1))
    sets = meta["calibration"]["conformal"]
    print(
        f"wrote {config}: threshold {cal.threshold:.3f}, cut at 0.9 {1 - sets['quantile']:.3f}, "
        f"absent cut {sets['absent_cut']:.3f} ({sets['n']} calibration instructions with a target)"
    )


if __name__ == "__main__":
    main()
