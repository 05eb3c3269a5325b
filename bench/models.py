"""Classic / MTCM / MTCM-GAN / mtcm-ctx side by side: what a plain `mtcm-viz train DATA --model M` gives.

Per model and training seed: top-1 and model / words ceiling, top-1 per phrase tag, region-wise
gamma = 1 at the calibrated (best-F1) threshold and at the calibration split's gamma = 1 threshold, ECE, and triage against the tags; then mean +- sample std
over the seeds. Each model's preset defaults (demo) except ``--epochs``. Nothing is tuned on the
validation split: thresholds and calibration come from the calibration split carved from training.

Usage: python -m bench models DATA --out bench/out/models [--seeds 0 1 2] [--model mtcm-ctx ...]
       [--epochs M=N ...] [--measure-on OTHER_DATA]
``--measure-on``: measure the runs trained on DATA on another benchmark's validation split (say one
generated with another seed: images no design decision has seen), writing models-OTHER.json.
Run folders that exist are measured again, not retrained (so runs can be added seed by seed); one
whose checkpoint stopped before its last epoch (a killed run) is continued with --resume first
(under --measure-on it is skipped).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from bench.harness import parser, write_json

MODELS = ("classic", "mtcm", "mtcm-gan", "mtcm-ctx")
TAGS = ("colour", "size", "pattern", "source_phrase", "relation", "ordinal", "misspelled", "wrong_source")


def mean_std(xs: list[float]) -> str:
    xs = [100 * x for x in xs if x is not None]
    if not xs:
        return "–"
    return f"{np.mean(xs):.1f}" + (f" ± {np.std(xs, ddof=1):.1f}" if len(xs) > 1 else "")


def table(rows: list[dict]) -> str:
    """Markdown: per model, top-1 (model / ceiling), region gamma = 1, and top-1 per tag."""
    head = ["model", "seeds", "top-1", "/ ceiling", "region γ=1", "(γ's thr.)", *TAGS]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    ceil = rows[0]["ceiling_by_tag"] if rows else {}
    for m in MODELS:
        rs = [r for r in rows if r["model"] == m]
        if not rs:
            continue
        cells = [
            m,
            str(len(rs)),
            mean_std([r["top1"] for r in rs]),
            mean_std([r["top1_over_ceiling"] for r in rs]),
            mean_std([r["region_g1"] for r in rs]),
            mean_std([r.get("region_g1_own") for r in rs]),
            *[mean_std([r["top1_by_tag"].get(t) for r in rs]) for t in TAGS],
        ]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append(
        "| words ceiling | | "
        + mean_std([rows[0]["ceiling"]])
        + " | | | | "
        + " | ".join(mean_std([ceil.get(t)]) for t in TAGS)
        + " |"
    )
    return "\n".join(lines)


def main() -> None:
    from bench.recipes import study

    ap = parser(__doc__)
    ap.add_argument("data", type=Path)
    ap.add_argument("--out", type=Path, default=Path("bench/out/models"))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--model", action="append", choices=MODELS)
    ap.add_argument("--epochs", action="append", default=[], help="M=N: train model M for N epochs")
    ap.add_argument(
        "--measure-on", type=Path, help="measure the runs trained on DATA on this data set's validation split"
    )
    args = ap.parse_args()
    epochs = {k: int(v) for k, v in (e.split("=") for e in args.epochs)}
    args.out.mkdir(parents=True, exist_ok=True)
    results = args.out / f"models-{(args.measure_on or args.data).name}.json"
    rows = json.loads(results.read_text()) if results.is_file() else []
    for m in args.model or MODELS:
        for seed in args.seeds:
            r = study(
                args.data,
                args.out,
                "default",
                epochs=epochs.get(m),
                seed=seed,
                cache=args.cache_dir,
                model=m,
                measure_on=args.measure_on,
            )
            if r is None:
                print(f"{m} seed {seed}: no finished run in {args.out}, skipped")
                continue
            rows = [x for x in rows if (x["model"], x["seed"]) != (m, seed)] + [r]
            results.write_text(json.dumps(rows, indent=1))
            ag = {k: (a["precision"], a["recall"]) for k, a in r["agreement"].items()}
            print(f"{m} seed {seed}: top-1 {100 * r['top1']:.1f} %, region {100 * r['region_g1']:.1f} %, {ag}")
    print(table(rows))
    if args.json:
        write_json(args.json, args.label, {"rows": rows})


if __name__ == "__main__":
    main()
