"""Recipe study: MTCM trained with the paper's recipe and with each recipe change, on one synthetic data set.

For each recipe: train (demo sizes), then on the validation split top-1 (argmax y_targ and by
similarity matching), model / words ceiling, top-1 per phrase tag, region-wise gamma = 1 at the
calibrated threshold, ECE before / after calibration, and triage against the data set's tags.
Nothing is tuned on the validation split: thresholds and calibration come from the calibration
split carved from training.

Usage: python -m bench recipes DATA --out bench/out/recipes [--epochs 10] [--recipe NAME ...]
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from bench.harness import parser, write_json
from mtcm_viz.io import CONFIG_FILE

RECIPES = {  # name -> (train config overrides, architecture overrides); demo sizes throughout
    "default": ({}, {}),  # what a plain `mtcm-viz train DATA --out RUN --model M` trains
    "paper": ({"negatives": "random"}, {"fusion": "concat", "lambda_list": 0.0}),
    "product": ({"negatives": "random"}, {"fusion": "product", "lambda_list": 0.0}),
    "all+product+list": ({"negatives": "all"}, {"fusion": "product", "lambda_list": 1.0}),
}


def train_recipe(
    data: Path,
    run: Path,
    model: str,
    train_over: dict,
    arch: dict,
    *,
    seed: int,
    epochs: int | None,
    cache: Path | None,
    resume: bool = False,
    overwrite: bool = False,
    encoders: dict | None = None,
):
    """Train ``model`` with the demo preset and a recipe's overrides (train config, architecture, encoder
    spec) into ``run``; the ``TrainResult``."""
    from mtcm_viz.features.encoders import EncoderSpec
    from mtcm_viz.training.trainer import TrainOptions, train

    opts = TrainOptions(
        model=model,
        preset="demo",
        cache_dir=cache,
        model_overrides=arch,
        train_overrides={**train_over, "seed": seed, **({"epochs": epochs} if epochs is not None else {})},
        resume=resume,
        overwrite=overwrite,
        encoders=EncoderSpec(**(encoders or {})),
    )
    return train(data, run, opts)


def study(
    data: Path,
    out: Path,
    name: str,
    *,
    epochs: int | None,
    seed: int,
    cache: Path,
    model: str = "mtcm",
    measure_on: Path | None = None,
) -> dict | None:
    """Train one recipe on ``data`` (unless its run folder exists) and measure it on the validation
    split of ``measure_on`` (default: ``data``'s); with ``measure_on``, None when there is no finished run."""
    from bench.ceiling import words_ceiling
    from mtcm_viz.checkpoint import load_checkpoint
    from mtcm_viz.defaults import DEFAULT_COVERAGE
    from mtcm_viz.evaluate import evaluate
    from mtcm_viz.inference import prepare_inference
    from mtcm_viz.triage.samples import triage_samples
    from mtcm_viz.triage.summaries import agreement_table

    train_over, arch = RECIPES[name]
    run = out / f"{model}-{name}-s{seed}"
    t = time.perf_counter()
    saved = load_checkpoint(run) if (run / CONFIG_FILE).is_file() else None
    # a run stopped mid-training keeps its last finished epoch's checkpoint: continue it, never measure it
    unfinished = (
        saved is not None
        and saved.info.get("epoch", 0) < saved.train_config.epochs
        and not saved.info.get("stopped_early")
    )
    if saved is None or unfinished:
        if measure_on is not None:
            return None
        train_recipe(data, run, model, train_over, arch, seed=seed, epochs=epochs, cache=cache, resume=unfinished)
    seconds = time.perf_counter() - t
    data = measure_on or data
    ev = evaluate(run, data, gammas=[1], trials=5, cache_dir=cache)
    ceil = words_ceiling(data)
    inf = prepare_inference(run, data, cache_dir=cache)
    cal = inf.calibration  # as predict does
    sc = inf.score()
    sets = inf.candidate_sets(sc, DEFAULT_COVERAGE)
    tri = triage_samples(inf.ds.samples, sc, cal.threshold, sets=sets, **inf.triage_options())

    cats, tags = [x.category for x in tri], [s.tags for s in inf.ds.samples]
    return {
        "recipe": name,
        "model": model,
        "seed": seed,
        "epochs": epochs,
        "train_seconds": seconds,
        "top1": ev["top1"],
        "top1_similarity": ev["top1_similarity"],
        "ceiling": ceil["top1"],
        "top1_over_ceiling": ev["top1"] / ceil["top1"],
        "region_g1": ev["region"]["1"]["mean"],
        "region_g1_own": (ev["region_gamma_threshold"].get("1") or {}).get("mean"),
        "source_accuracy": ev["source_accuracy"],
        "threshold": ev["threshold"],
        "ece": ev["ece"],
        "ece_uncalibrated": ev["ece_uncalibrated"],
        "brier": ev["brier"],
        "brier_uncalibrated": ev["brier_uncalibrated"],
        "top1_by_tag": {t: v["top1"] for t, v in ev["top1_by_tag"].items()},
        "ceiling_by_tag": {t: v["top1"] for t, v in ceil["top1_by_tag"].items()},
        "categories": {c: cats.count(c) for c in sorted(set(cats))},
        "agreement": agreement_table(cats, tags),
    }


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("data", type=Path)
    ap.add_argument("--out", type=Path, default=Path("bench/out/recipes"))
    ap.add_argument("--epochs", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--model", default="mtcm")
    ap.add_argument("--recipe", action="append", choices=sorted(RECIPES))
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for name in args.recipe or list(RECIPES):
        r = study(args.data, args.out, name, epochs=args.epochs, seed=args.seed, cache=args.cache_dir, model=args.model)
        rows.append(r)
        ag = r["agreement"]
        print(
            f"{name:18s} top-1 {100 * r['top1']:.1f} % ({100 * r['top1_over_ceiling']:.0f} % of the ceiling "
            f"{100 * r['ceiling']:.1f}), region g=1 {100 * r['region_g1']:.1f} %, ECE {r['ece_uncalibrated']:.3f}"
            f" -> {r['ece']:.3f}, train {r['train_seconds']:.0f} s"
        )
        for k, a in ag.items():
            p = "-" if a["precision"] is None else f"{100 * a['precision']:.0f}"
            rc = "-" if a["recall"] is None else f"{100 * a['recall']:.0f}"
            print(f"    {k}: precision {p} %, recall {rc} % ({a['predicted']} called, {a['tagged']} tagged)")
    (args.out / f"recipes-{args.data.name}-s{args.seed}.json").write_text(json.dumps(rows, indent=1))  # the runs'
    if args.json:
        write_json(args.json, args.label, {"rows": rows})


if __name__ == "__main__":
    main()
