"""MTCM against MTCM-GAN without and with conditioning, the paper's Table II shape: top-1, region-wise accuracy,
F1 and AUC at gamma = 1, 2, 4, 5, 10 (mean +- sample std over training seeds), the same epochs for every model,
on the whole training set and on a share of it (``--fractions 1 0.1``), and G's Frechet distance.

Usage: python -m bench table2 DATA --out RUNS [--seeds 0 1 2] [--epochs 10] [--fractions 1 0.1]
       [--gammas 1 2 4 5 10] [--cache-dir DIR] [--json OUT.json]
       python -m bench table2 --table A.json [B.json ...]        # the markdown table of written results
Each model is its demo preset with early stopping off (``patience`` 0) so that all train the same epochs; nothing
is tuned on the validation split it reports (thresholds come from the calibration split carved from training).
Run folders that hold a complete checkpoint are measured again, not retrained.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from bench.harness import parser, stored_rows, write_json
from mtcm_viz.io import CONFIG_FILE

VARIANTS = {  # name -> model, architecture overrides
    "MTCM": ("mtcm", {}),
    # Table I's D on the plain pair (the demo preset's D also sees o_I * o_V since gan_stability.py chose it)
    "MTCM-GAN w/o conditioning": ("mtcm-gan", {"conditioning": False, "d_fusion": "concat"}),
    "MTCM-GAN w/ conditioning": ("mtcm-gan", {"conditioning": True, "d_fusion": "concat"}),
    # not in the paper: D also sees o_I * o_V (chosen on the calibration split by bench/gan_stability.py)
    "MTCM-GAN w/ conditioning, D product": ("mtcm-gan", {"conditioning": True, "d_fusion": "product"}),
    # and D learns on detached real pairs (the MTCM part trains from J_MTCM only; bench/gan_stability.py)
    "MTCM-GAN w/ conditioning, D product, detached": (
        "mtcm-gan",
        {"conditioning": True, "d_fusion": "product", "d_trains_mtcm": False},
    ),
}
DEFAULT_VARIANTS = list(VARIANTS)[:3]  # the paper's Table II rows


def run_name(variant: str, fraction: float, seed: int) -> str:
    model, arch = VARIANTS[variant]
    cond = "" if model == "mtcm" else ("-cond" if arch["conditioning"] else "-nocond")
    cond += "-dprod" if arch.get("d_fusion") == "product" else ""
    cond += "-detach" if arch.get("d_trains_mtcm") is False else ""
    return f"{model}{cond}-f{fraction:g}-s{seed}"


def complete(run: Path, epochs: int) -> bool:
    try:
        info = json.loads((run / CONFIG_FILE).read_text())["info"]
    except (OSError, ValueError, KeyError):
        return False
    return info.get("epoch") == epochs


def train_run(
    data: Path,
    run: Path,
    model: str,
    arch: dict,
    train: dict,
    *,
    fraction: float,
    seed: int,
    epochs: int,
    cache: Path | None,
) -> None:
    """One demo-preset training with early stopping off (every model the same epochs)."""
    from bench.recipes import train_recipe

    over = {"patience": 0, "train_fraction": fraction, **train}
    res = train_recipe(data, run, model, over, arch, seed=seed, epochs=epochs, cache=cache, overwrite=True)
    print(f"trained {run.name}: {res.seconds:.0f} s, loop {res.data_seconds + res.model_seconds:.0f} s", flush=True)


def measure(run: Path, data: Path, gammas: list[int], cache: Path | None) -> dict:
    from mtcm_viz.evaluate import evaluate

    res = evaluate(run, data, gammas=gammas, trials=5, cache_dir=cache)
    out = {"top1": res["top1"], "frechet_distance": res.get("frechet_distance")}
    for key in ("region", "f1", "auc"):
        out[key] = {g: res[key][g]["mean"] for g in res[key]}
    return out


def cell(xs: list, scale: float = 100) -> str:
    """Mean +- sample std (percent by default)."""
    xs = [x for x in xs if x is not None]
    if not xs:
        return "–"
    v = scale * np.asarray(xs, dtype=float)
    return f"{v.mean():.1f}" + (f" ± {v.std(ddof=1):.1f}" if len(v) > 1 else "")


def table(rows: list[dict]) -> str:
    gammas = sorted({g for r in rows for g in r["region"]}, key=int)
    head = ["data", "train share", "model", "seeds", "top-1", *[f"region γ={g}" for g in gammas]]
    head += [f"F1 γ={g}" for g in gammas[:1]] + [f"AUC γ={g}" for g in gammas[:1]] + ["Fréchet distance"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    keys = []
    for r in rows:
        k = (r["data"], r["fraction"], r["variant"])
        if k not in keys:
            keys.append(k)
    for data, frac, variant in keys:
        rs = [r for r in rows if (r["data"], r["fraction"], r["variant"]) == (data, frac, variant)]
        cells = [Path(data).name, f"{100 * frac:g} %", variant, str(len(rs)), cell([r["top1"] for r in rs])]
        cells += [cell([r["region"].get(g) for r in rs]) for g in gammas]
        cells += [cell([r["f1"].get(g) for r in rs]) for g in gammas[:1]]
        cells += [cell([r["auc"].get(g) for r in rs]) for g in gammas[:1]]
        cells.append(cell([r["frechet_distance"] for r in rs], scale=1))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("data", type=Path, nargs="?")
    ap.add_argument("--out", type=Path, default=Path("bench/out/table2"))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--epochs", type=int, default=10)
    ap.add_argument("--fractions", type=float, nargs="+", default=[1.0, 0.1])
    ap.add_argument("--gammas", type=int, nargs="+", default=[1, 2, 4, 5, 10])
    ap.add_argument("--variants", nargs="+", choices=VARIANTS, default=DEFAULT_VARIANTS)
    ap.add_argument("--table", type=Path, nargs="+")
    args = ap.parse_args()
    if args.table:
        print(table([r for p in args.table for r in stored_rows(p)]))
        return
    if args.data is None:
        ap.error("DATA is required unless --table is given")
    rows = []
    for frac in args.fractions:
        for seed in args.seeds:  # seed by seed, so that a cut-short run still has every model of its first seeds
            for variant in args.variants:
                run = args.out / run_name(variant, frac, seed)
                if not complete(run, args.epochs):
                    model, arch = VARIANTS[variant]
                    train_run(
                        args.data,
                        run,
                        model,
                        arch,
                        {},
                        fraction=frac,
                        seed=seed,
                        epochs=args.epochs,
                        cache=args.cache_dir,
                    )
                row = {"data": str(args.data), "fraction": frac, "variant": variant, "seed": seed, "run": str(run)}
                rows.append(row | measure(run, args.data, args.gammas, args.cache_dir))
                print(json.dumps(rows[-1]), flush=True)
                if args.json:  # after every run: an interrupted study keeps what it measured
                    write_json(args.json, args.label, {"rows": rows})
    print(table(rows))


if __name__ == "__main__":
    main()
