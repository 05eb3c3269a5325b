"""The paper's ablation (top-1) and MTCM vs MTCM-GAN (region-wise, F1, AUC),
at full and reduced training size, mean +- sample std over training seeds, on the synthetic
benchmark. Also writes one predict recording per model for the triage agreement numbers.

Usage: python -m bench results [--out bench/out] [--seeds 0 1 2] [--epochs 15]
Writes OUT/results.json and prints markdown tables (with --json, those tables are the stored result). Takes about half an hour on 2 CPU cores.
The benchmark (seed 7) is neither the demo's data (seed 0) nor the data used to choose the demo
preset (seed 123); nothing here is tuned on the validation split it reports.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from bench.harness import parser, printed
from mtcm_viz.reliability.calibration import REGION_GAMMAS

ABLATION = [  # name, model, text encoder, source head  (paper Table "Ablation study of the MTCM")
    ("Classic", "classic", "word", False),
    ("Classic + sub-word", "classic", "minilm", False),
    ("Classic + Source", "classic", "word", True),
    ("MTCM (sub-word + Source)", "mtcm", "minilm", True),
]
REGION = [  # name, model, conditioning
    ("MTCM", "mtcm", True),
    ("MTCM-GAN w/o conditioning", "mtcm-gan", False),
    ("MTCM-GAN w/ conditioning", "mtcm-gan", True),
]
GAMMAS = list(REGION_GAMMAS)


def run_one(data, out, cache, *, model, text, source_head, conditioning, seed, epochs, fraction):
    from mtcm_viz.evaluate import evaluate
    from mtcm_viz.features.encoders import EncoderSpec
    from mtcm_viz.io import CONFIG_FILE
    from mtcm_viz.training.trainer import TrainOptions, train

    # the README's tables of this script used the paper's recipe at demo sizes (before issue 9's recipe)
    arch = {"source_head": source_head, "fusion": "concat", "lambda_list": 0.0}
    arch |= {"conditioning": conditioning} if model == "mtcm-gan" else {}
    opts = TrainOptions(
        model=model,
        preset="demo",
        encoders=EncoderSpec(text_encoder=text),
        cache_dir=cache,
        train_overrides={
            "seed": seed,
            "epochs": epochs,
            "train_fraction": fraction,
            "negatives": "random",
            "calibration_fraction": 0.0,
        },
        model_overrides=arch,
    )

    t = time.perf_counter()
    reused = (out / CONFIG_FILE).is_file()  # a stopped run of this benchmark: its finished trainings are kept
    if not reused:
        train(data, out, opts)
    res = evaluate(out, data, gammas=GAMMAS, trials=5, cache_dir=cache)
    res["train_seconds"] = None if reused else time.perf_counter() - t
    return res


def agg(values):
    v = np.asarray([x for x in values if x is not None], dtype=float)
    if len(v) == 0:
        return None
    return {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if len(v) > 1 else 0.0, "n": int(len(v))}


@printed
def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--out", type=Path, default=Path("bench/out"))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--epochs", type=int, default=15)
    ap.add_argument("--scenes", type=int, default=40)
    ap.add_argument("--fractions", type=float, nargs="+", default=[1.0, 0.1])
    args = ap.parse_args()
    from mtcm_viz.data.synth import generate

    out = args.out
    data, cache = out / "data", out / "cache"
    if not (data / "en.train.jsonl").is_file():
        generate(data, scenes=args.scenes, val_scenes=20, seed=7)
    results: dict = {"config": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()}}
    results["ablation"] = _ablation(data, out, cache, args)
    results["region"] = _region(data, out, cache, args)
    results["triage_agreement"] = triage_agreement(data, out, cache, args.seeds)
    (out / "results.json").write_text(json.dumps(results, indent=2))
    print_tables(results)


def _ablation(data, out, cache, args) -> dict:
    """The paper's ablation: each variant's top-1 and training seconds over the seeds."""
    res: dict = {}
    for name, model, text, src in ABLATION:
        runs = [
            run_one(
                data,
                out / "runs" / f"abl-{model}-{text}-{int(src)}-s{s}",
                cache,
                model=model,
                text=text,
                source_head=src,
                conditioning=True,
                seed=s,
                epochs=args.epochs,
                fraction=1.0,
            )
            for s in args.seeds
        ]
        res[name] = {
            "top1": agg([r["top1"] for r in runs]),
            "seconds": agg([r["train_seconds"] for r in runs]),
        }
        print(name, res[name], file=sys.stderr, flush=True)
    return res


def _region(data, out, cache, args) -> dict:
    """MTCM against MTCM-GAN per training share: top-1, source accuracy, absent rejection, and region-wise, F1
    and AUC per gamma, over the seeds."""
    res: dict = {}
    for frac in args.fractions:
        for name, model, cond in REGION:
            if model == "mtcm" and frac == 1.0:
                runs_dir = [out / "runs" / f"abl-mtcm-minilm-1-s{s}" for s in args.seeds]
                from mtcm_viz.evaluate import evaluate

                runs = [evaluate(p, data, gammas=GAMMAS, trials=5, cache_dir=cache) for p in runs_dir]
            else:
                runs = [
                    run_one(
                        data,
                        out / "runs" / f"reg-{model}-{int(cond)}-f{frac}-s{s}",
                        cache,
                        model=model,
                        text="minilm",
                        source_head=True,
                        conditioning=cond,
                        seed=s,
                        epochs=args.epochs,
                        fraction=frac,
                    )
                    for s in args.seeds
                ]
            entry = {
                "top1": agg([r["top1"] for r in runs]),
                "source_accuracy": agg([r["source_accuracy"] for r in runs]),
                "absent_rejection": agg([r["absent_rejection"] for r in runs]),
            }
            for key in ("region", "f1", "auc"):
                entry[key] = {str(g): agg([r[key][str(g)]["mean"] for r in runs]) for g in GAMMAS}
            res.setdefault(str(frac), {})[name] = entry
            print(frac, name, {k: entry["region"][k]["mean"] for k in entry["region"]}, file=sys.stderr, flush=True)
    return res


def triage_agreement(data, out, cache, seeds):
    """Precision / recall of triage categories against the benchmark's tags, per model, over seeds."""
    from mtcm_viz.predict import predict
    from mtcm_viz.triage.report import report
    from mtcm_viz.viz.readback import read_run
    from mtcm_viz.viz.stream import Sink

    models = {"MTCM": "abl-mtcm-minilm-1-s{}", "MTCM-GAN w/ conditioning": "reg-mtcm-gan-1-f1.0-s{}"}
    res = {}
    for name, pattern in models.items():
        per_seed = []
        for s in seeds:
            rrd = out / f"{pattern.format(s)}.rrd"
            predict(checkpoint=out / "runs" / pattern.format(s), data=data, sink=Sink(save=rrd), cache_dir=cache)
            per_seed.append(report(read_run(rrd)).agreement)
        res[name] = {k: {m: agg([p[k][m] for p in per_seed]) for m in ("precision", "recall")} for k in per_seed[0]}
        print(name, res[name], file=sys.stderr, flush=True)
    return res


def fmt(d, scale=100.0):
    return "–" if d is None else f"{scale * d['mean']:.1f} ± {scale * d['std']:.1f}"


def print_tables(results) -> None:
    print("\n| Method | Top-1 [%] |\n|---|---|")
    for name, e in results["ablation"].items():
        print(f"| {name} | {fmt(e['top1'])} |")
    print("\n| Training size | Method | Top-1 | " + " | ".join(f"γ={g}" for g in GAMMAS) + " | F1 γ=1 | AUC γ=1 |")
    print("|---|---|---|" + "---|" * len(GAMMAS) + "---|---|")
    for frac, block in results["region"].items():  # one table: each row says its training share
        for name, e in block.items():
            cells = " | ".join(fmt(e["region"][str(g)]) for g in GAMMAS)
            row = f"{fmt(e['top1'])} | {cells} | {fmt(e['f1']['1'])} | {fmt(e['auc']['1'])}"
            print(f"| {float(frac):.0%} | {name} | {row} |")
    print("\n| Model | category vs tag | precision [%] | recall [%] |\n|---|---|---|---|")
    for name, block in results.get("triage_agreement", {}).items():
        for k, v in block.items():
            print(f"| {name} | {k} | {fmt(v['precision'])} | {fmt(v['recall'])} |")


if __name__ == "__main__":
    main()
