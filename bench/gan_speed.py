"""MTCM-GAN's epoch against MTCM's, side by side in one run: same data, same preset, same training pairs.

Trains each model for one epoch (demo preset, early stopping off) ``--rounds`` times, interleaved, on the
training split of DATA (features cached first, so extraction is not timed), and prints the median training
loop time (forward, backward and optimiser steps plus batch building; validation and calibration excluded)
and the ratio MTCM-GAN / MTCM. Target: at most 1.5.

Usage: python -m bench gan_speed DATA [--rounds 3] [--cache-dir DIR] [--work DIR]
"""

from __future__ import annotations

import shutil
import statistics
import tempfile
from pathlib import Path

from bench.harness import parser, write_json


def one_epoch(data: Path, run: Path, model: str, cache: Path | None) -> float:
    """Seconds of one epoch's training loop (batch building + model time)."""
    from mtcm_viz.training.trainer import TrainOptions, train

    shutil.rmtree(run, ignore_errors=True)
    opts = TrainOptions(model=model, preset="demo", cache_dir=cache, train_overrides={"epochs": 1, "patience": 0})
    res = train(data, run, opts)
    return res.data_seconds + res.model_seconds


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("data", type=Path)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--work", type=Path)
    args = ap.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="mtcm-gan-speed-"))
    one_epoch(args.data, work / "warm", "mtcm", args.cache_dir)  # extracts and caches the features
    times: dict[str, list[float]] = {"mtcm": [], "mtcm-gan": []}
    for _ in range(args.rounds):
        for model in times:
            times[model].append(one_epoch(args.data, work / model, model, args.cache_dir))
    med = {m: statistics.median(t) for m, t in times.items()}
    for m, t in times.items():
        print(f"{m}: one epoch {med[m]:.1f} s (median of {', '.join(f'{x:.1f}' for x in t)})")
    print(f"MTCM-GAN epoch / MTCM epoch: {med['mtcm-gan'] / med['mtcm']:.2f} (target <= 1.5)")
    if args.json:
        row = [f"{med['mtcm']:.1f} s", f"{med['mtcm-gan']:.1f} s", med["mtcm-gan"] / med["mtcm"]]
        cols = ["MTCM epoch", "MTCM-GAN epoch", "ratio (target ≤ 1.5)"]
        write_json(args.json, args.label, {"table": {"columns": cols, "rows": [row]}, "epochs": times})


if __name__ == "__main__":
    main()
