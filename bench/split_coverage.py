"""Early stopping on scenes of its own: the validation coverage of candidate sets against the nominal one, for
runs whose early stopping read the calibration split (``stop_share`` 0, as before) and runs whose early stopping
read half of the held-out scenes (``stop_share`` 0.5, the default), trained side by side on one data set.

Also the default coverage each run stored (``conformal.default_coverage``) and the categories at it. The
validation split only measures; it chooses nothing.

Usage: python -m bench split_coverage DATA --out RUNS [--model mtcm-ctx] [--seeds 0 1] [--json FILE]
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from mtcm_viz.io import CONFIG_FILE

SHARES = {"one split": 0.0, "split": 0.5}


def train_pair(data: Path, out: Path, model: str, seed: int, cache: Path | None) -> dict[str, Path]:
    """One run per stop share (trained unless its folder holds a checkpoint)."""
    from mtcm_viz.training.trainer import TrainOptions, train

    runs = {}
    for name, share in SHARES.items():
        run = out / f"{model}-s{seed}-stop{share}"
        if not (run / CONFIG_FILE).is_file():
            over = {"stop_share": share, "seed": seed}
            train(data, run, TrainOptions(model=model, train_overrides=over, cache_dir=cache, overwrite=True))
        runs[name] = run
    return runs


def measure(run: Path, data: Path, cache: Path | None) -> dict:
    """Coverage at 0.9 and at the stored default, set sizes, and the categories' agreement with the tags."""
    from mtcm_viz.inference import prepare_inference
    from mtcm_viz.reliability.conformal import candidates_of, coverage_report
    from mtcm_viz.triage.samples import triage_samples
    from mtcm_viz.triage.summaries import agreement_table

    inf = prepare_inference(run, data, cache_dir=cache)
    cal, sc, ds = inf.calibration, inf.score(), inf.ds
    targets = [s.target for s in ds.samples]
    tags = [tuple(s.tags) for s in ds.samples]
    out = {"run": str(run), "stored_coverage": cal.coverage, "epoch": inf.ck.info.get("epoch"), "at": {}}
    out["top1"] = float(np.mean([int(np.argmax(lik)) == t for lik, t in zip(sc.likelihood, targets) if t is not None]))
    opts = inf.triage_options()  # look-alikes and landmarks: one reading, whatever the coverage
    for c in sorted({0.9, cal.coverage}):
        sets = inf.candidate_sets(sc, c)
        rep = coverage_report(sc.likelihood, targets, cal.sets, c, members=sets)
        tri = triage_samples(ds.samples, sc, cal.threshold, sets=sets, **opts)
        plain = [
            len(candidates_of(m))
            for m, t, tg in zip(sets, targets, tags)
            if t is not None and not {"ambiguous", "relation", "ordinal"} & set(tg)
        ]
        rep["mean_set_size_plain"] = float(np.mean(plain)) if plain else None
        rep["agreement"] = agreement_table([t.category for t in tri], tags)
        out["at"][str(c)] = rep
    return out


def report(entry: dict) -> list[str]:
    """RESULTS.md's table of one stored result: a row per run and coverage."""
    from bench.report import cell, table

    rows = []
    for r in entry["rows"]:
        for c, rep in r["at"].items():
            amb = rep["agreement"].get("ambiguous vs tag ambiguous", {})
            rows.append(
                [r["seed"], r["kind"], r["epoch"], r["top1"], c, rep["empirical_coverage"], rep["mean_set_size"]]
                + [rep["mean_set_size_plain"], f"{cell(amb.get('precision'))} / {cell(amb.get('recall'))}"]
            )
    cols = ["seed", "split", "epoch kept", "top-1", "nominal", "coverage", "mean set size", "set size, plain"]
    return table([*cols, "`ambiguous` P / R"], rows)


def main() -> None:
    from bench.harness import parser, write_json

    ap = parser(__doc__)
    ap.add_argument("data", type=Path)
    ap.add_argument("--out", type=Path, required=True, help="run folders (trained there when missing)")
    ap.add_argument("--model", default="mtcm-ctx")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    args = ap.parse_args()
    rows = []
    for seed in args.seeds:
        t0 = time.perf_counter()
        runs = train_pair(args.data, args.out, args.model, seed, args.cache_dir)
        for name, run in runs.items():
            row = {"seed": seed, "kind": name, "stop_share": SHARES[name], **measure(run, args.data, args.cache_dir)}
            rows.append(row)
            for c, rep in row["at"].items():
                amb = rep["agreement"].get("ambiguous vs tag ambiguous", {})
                print(
                    f"seed {seed} {name:9s} epoch {row['epoch']} top-1 {row['top1']:.3f} stored {row['stored_coverage']}"
                    f" | at {c}: coverage {rep['empirical_coverage']:.3f} mean size {rep['mean_set_size']:.2f} "
                    f"plain {rep['mean_set_size_plain']:.2f} ambiguous P {amb.get('precision')} R {amb.get('recall')}"
                )
        print(f"seed {seed}: {time.perf_counter() - t0:.0f} s")
    if args.json:
        write_json(args.json, args.label, {"rows": rows})


if __name__ == "__main__":
    main()
