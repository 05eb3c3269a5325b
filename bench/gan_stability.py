"""MTCM-GAN's stabilisers, chosen on the calibration split only: top-1 and region-wise gamma = 1 on the
calibration split carved from training (never the validation split), mean +- sample std over training seeds.

Usage: python -m bench gan_stability DATA --out RUNS [--seeds 0 1 2] [--epochs 10] [--fraction 0.1]
       [--variants mtcm demo sn smooth ttur all dfusion dfusion-ttur dfusion-detach] [--cache-dir DIR] [--json OUT.json]
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from bench.harness import parser, write_json
from bench.table2 import cell, complete, train_run  # noqa: E402

PLAIN = {"d_fusion": "concat"}  # the demo preset's D before this study chose its product fusion
VARIANTS = {  # name -> model, architecture overrides, training overrides
    "mtcm": ("mtcm", {}, {}),
    "demo": ("mtcm-gan", PLAIN, {}),
    "sn": ("mtcm-gan", {**PLAIN, "spectral_norm": True}, {}),
    "smooth": ("mtcm-gan", {**PLAIN, "real_label": 0.9}, {}),
    "ttur": ("mtcm-gan", PLAIN, {"g_lr": 1e-4}),  # D (gan_lr 5e-4) four times as fast as G
    "all": ("mtcm-gan", {**PLAIN, "spectral_norm": True, "real_label": 0.9}, {"g_lr": 1e-4}),
    "dfusion": ("mtcm-gan", {"d_fusion": "product"}, {}),  # D also sees o_I * o_V, as MTCM's recipe head does
    # the two that brought the spread under a point, together
    "dfusion-ttur": ("mtcm-gan", {"d_fusion": "product"}, {"g_lr": 1e-4}),
    # D learns on detached real pairs: the MTCM part trains from J_MTCM alone, as MTCM does
    "dfusion-detach": ("mtcm-gan", {"d_fusion": "product", "d_trains_mtcm": False}, {}),
}


def on_calibration(run: Path, data: Path, cache: Path | None) -> dict:
    """Top-1 and region-wise gamma = 1 (at the calibrated threshold) on the run's calibration split."""
    from mtcm_viz.checkpoint import load_checkpoint
    from mtcm_viz.evaluate import evaluate_scores
    from mtcm_viz.inference import prepare_inference, split_training_samples
    from mtcm_viz.inputs import score_all

    ck = load_checkpoint(run)
    inf = prepare_inference(ck, data, split="train", cache_dir=cache)
    _, calib = split_training_samples(inf.fs, len(inf.ds.scenes), ck.train_config)
    sc = inf.calibrated(score_all(inf.model, inf.fs, samples=calib), calib)
    samples = [inf.ds.samples[i] for i in calib]
    ev = evaluate_scores(
        sc,
        [s.target for s in samples],
        [s.target_source for s in samples],
        gammas=[1],
        trials=5,
        threshold=inf.calibration.threshold,
    )
    return {"top1": ev["top1"], "region_g1": ev["region"]["1"]["mean"], "samples": len(samples)}


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("data", type=Path)
    ap.add_argument("--out", type=Path, default=Path("bench/out/gan_stability"))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--epochs", type=int, default=10)
    ap.add_argument("--fraction", type=float, default=0.1)
    ap.add_argument("--variants", nargs="+", choices=VARIANTS, default=[v for v in VARIANTS if v != "all"])
    args = ap.parse_args()
    rows = []
    for seed in args.seeds:
        for name in args.variants:
            model, arch, train = VARIANTS[name]
            run = args.out / f"{name}-f{args.fraction:g}-s{seed}"
            if not complete(run, args.epochs):
                train_run(
                    args.data,
                    run,
                    model,
                    arch,
                    train,
                    fraction=args.fraction,
                    seed=seed,
                    epochs=args.epochs,
                    cache=args.cache_dir,
                )
            rows.append({"variant": name, "seed": seed, **on_calibration(run, args.data, args.cache_dir)})
            print(json.dumps(rows[-1]), flush=True)
            if args.json:  # after every run: an interrupted study keeps what it measured
                write_json(args.json, args.label, {"rows": rows})
    print("| variant | seeds | top-1 (calibration split) | region γ=1 (calibration split) | std of region γ=1 |")
    print("|---|---|---|---|---|")
    for name in args.variants:
        rs = [r for r in rows if r["variant"] == name]
        sd = np.std([100 * r["region_g1"] for r in rs], ddof=1) if len(rs) > 1 else float("nan")
        print(
            f"| {name} | {len(rs)} | {cell([r['top1'] for r in rs])} | {cell([r['region_g1'] for r in rs])} | "
            f"{sd:.1f} |"
        )


if __name__ == "__main__":
    main()
