"""Refit a trained checkpoint's calibration (Platt, thresholds, the relation reading, candidate sets and their
groups) with this version's rules, on its own calibration split of the train split it trained on, without
retraining: after a change to the calibration. Writes RUN/config.json in place (through a temporary file).

Usage: python scripts/refit_calibration.py RUN DATA [--cache-dir DIR]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from mtcm_viz.checkpoint import load_checkpoint
from mtcm_viz.inference import refit_calibration
from mtcm_viz.io import CONFIG_FILE, write_text_atomic


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("data", type=Path)
    ap.add_argument("--cache-dir", type=Path)
    args = ap.parse_args()
    ck = load_checkpoint(args.run)
    cal = refit_calibration([ck], ck.build("cpu"), args.data, cache_dir=args.cache_dir)
    config = args.run / CONFIG_FILE
    meta = json.loads(config.read_text())
    meta["calibration"] = cal.to_dict()
    write_text_atomic(config, json.dumps(meta, indent=1))
    read = cal.fit.get("relation_reading", {})
    print(
        f"wrote {config}: relation weights {cal.relation_weights} ({cal.landmark_weighing}), "
        f"{read.get('relations')} relation instructions, top-1 {read.get('top1_unread')} -> {read.get('top1_read')}"
    )


if __name__ == "__main__":
    main()
