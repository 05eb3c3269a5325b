"""MTCM-GAN with G and D over every pair of a step and Table I's D ("before") against the adversarial terms on
64 pairs a step and the demo preset's small D ("after"): validation top-1 and region-wise gamma = 1 after N epochs.

Usage: python -m bench gan_before_after DATA [--epochs 5] [--seeds 0] [--cache-dir DIR] [--work DIR]
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from bench.harness import parser, printed

# both on the plain pair (the demo preset's D also sees o_I * o_V since bench/gan_stability.py chose it)
RECIPES = {
    "before": {"adversarial_pairs": 65536, "d_hidden": (100, 200, 400, 1000), "d_fusion": "concat"},
    "after": {"d_fusion": "concat"},
}


@printed
def main() -> None:
    from mtcm_viz.training.trainer import TrainOptions, train

    ap = parser(__doc__)
    ap.add_argument("data", type=Path)
    ap.add_argument("--epochs", type=int, default=5)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--work", type=Path)
    args = ap.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="mtcm-gan-ba-"))
    for name, arch in RECIPES.items():
        for seed in args.seeds:
            opts = TrainOptions(
                model="mtcm-gan",
                preset="demo",
                cache_dir=args.cache_dir,
                model_overrides=arch,
                train_overrides={"epochs": args.epochs, "patience": 0, "seed": seed},
                overwrite=True,
            )
            res = train(args.data, work / f"{name}-{seed}", opts)
            h = res.history[-1]
            loop = res.data_seconds + res.model_seconds
            print(
                f"{name} seed {seed}: top-1 {h['val_top1']:.3f}, region-wise {h['val_region_g1']:.3f}, loop {loop:.0f} s"
            )


if __name__ == "__main__":
    main()
