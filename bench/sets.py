"""Candidate sets and the categories built on them, measured against the synthetic benchmark's tags.

Per run (model, recipe, seed) and per validation split measured on: empirical coverage against nominal at
0.8 / 0.9 / 0.95, mean set size on instructions with a target not tagged ambiguous (one object fits),
``ambiguous`` / absent / ``wrong_source`` precision and recall against the tags at 0.9 (``ambiguous`` at 0.98 too), GREC's N_acc
(absent instructions with an empty set) and T_acc (instructions with a target whose set is not empty), top-1
and region-wise gamma = 1. Then the diagnosis on the training data itself: how decisive the model is between
candidates the words cannot tell apart (instructions tagged ambiguous: the gap between the two highest
likelihoods, and how often the second one reaches the 0.9 set) on the instructions it trained on against the
calibration split's (memorised scenes show as a larger gap on the training instructions). And a ceiling:
the highest ``ambiguous`` precision at recall >= 0.8 that any cut of the ratio of the two highest likelihoods
reaches on the split (the cut picked with the tags, so no set rule on these likelihoods does better), and the
coverage of the tagged-ambiguous instructions with and without a destination phrase.

Nothing here is used at train or predict time; the tags are the generator's and only measure. Thresholds,
Platt and the conformal quantiles all come from the calibration split carved from training.

Recipes: ``sets`` = the preset as it is ("none" in J_list, target-removed copies, early stopping on the
calibration split's NLL where the preset has it); ``noes`` = the same without early stopping; ``before`` =
without any of the three (the recipe before the candidate sets); ``shared`` = the preset with every seed holding
out seed 0's calibration split (for ensembles); ``shared-copies`` = ``shared`` with "none" in J_list and
target-removed copies (0.25) (the preset of every model now); ``shared-nocopies`` = ``shared`` without
them (mtcm-ctx's preset before); ``shared-copies-es`` = ``shared-copies`` stopped early on the calibration
split's NLL (patience 2, the preset's when it was measured; now 3, so ``shared`` stops early too;
``--epochs`` is then the most it trains); ``finetune`` = ``shared`` with the text
encoder fine-tuned; ``embeddings`` = ``shared`` on the text encoder's input-embedding table (context-free token
features).

Usage: python -m bench sets DATA --out RUNS --model mtcm-ctx --recipe sets --seeds 0 1 2 [--epochs N]
       [--measure-on OTHER ...] [--json FILE] [--ensemble]
``--ensemble`` (with ``--recipe shared``) also measures the seeds' runs as one deep ensemble, calibrated on the
calibration split they all held out (row recipe ``shared+ensemble``); ``--pair-with MODEL`` measures each seed's
run together with MODEL's run of the same recipe and seed (an ensemble of two model types, e.g. MTCM and
mtcm-ctx).
Run folders that exist are measured, not retrained (``--resume`` continues one that stopped before its epochs).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from bench.harness import parser, stopped_short, stored_rows, write_json
from mtcm_viz.io import CONFIG_FILE

RECIPES = {
    "sets": ({}, {}),
    "noes": ({"patience": 0}, {}),  # without early stopping
    "copies": ({"absent_copies": 0.25}, {}),  # with target-removed copies (mtcm-ctx's preset had none before)
    "before": ({"absent_copies": 0.0, "patience": 0}, {"list_none": False}),
    "shared": ({"split_seed": 0}, {}),  # the preset, every seed holding out seed 0's calibration split (ensembles)
    # "shared" without "none" and copies: mtcm-ctx's preset before it had them
    "shared-nocopies": ({"split_seed": 0, "absent_copies": 0.0}, {"list_none": False}),
    "finetune": ({"split_seed": 0}, {"text_finetune": True}),  # "shared" with the sub-word encoder fine-tuned
    "shared-copies": ({"split_seed": 0, "absent_copies": 0.25}, {"list_none": True}),  # "shared" + "none" + copies
    # "shared-copies" with early stopping: the epoch count chosen on the calibration split's NLL (with --epochs N)
    "shared-copies-es": ({"split_seed": 0, "absent_copies": 0.25, "patience": 2}, {"list_none": True}),
    "embeddings": ({"split_seed": 0}, {}),  # "shared" on the encoder's input-embedding table (context-free tokens)
}
ENCODERS = {"embeddings": {"text_layer": "embeddings"}}  # a recipe's encoder spec, where not the default
COVERAGES = (0.8, 0.9, 0.95)
HIGH = 0.98  # where a model's sets of two appear when its top-1 exceeds 0.95: `ambiguous` measured there too


def train_run(
    data: Path,
    run: Path,
    *,
    model: str,
    recipe: str,
    seed: int,
    epochs: int | None,
    cache: Path | None,
    resume: bool = False,
):
    from bench.recipes import train_recipe

    train_over, arch = RECIPES[recipe]
    if model == "mtcm-gan":
        arch = {}  # its MTCM part's list_none comes with the preset's MTCM
    enc = ENCODERS.get(recipe)
    train_recipe(data, run, model, train_over, arch, seed=seed, epochs=epochs, cache=cache, resume=resume, encoders=enc)


def measure(
    run: Path | list[Path], data: Path, cache: Path | None, split: str = "validation", refit: bool = False
) -> dict:
    """The sets, categories and accuracies of ``run`` (several: a deep ensemble) on ``data``'s ``split``;
    ``refit``: the calibration fitted anew with this version's rules (as it is for runs calibrated before the
    absent test, and for ensembles)."""
    from mtcm_viz.evaluate import evaluate_scores
    from mtcm_viz.inference import prepare_inference, refit_calibration
    from mtcm_viz.reliability.conformal import candidates_of, coverage_report
    from mtcm_viz.triage.samples import triage_samples
    from mtcm_viz.triage.summaries import agreement_table

    inf = prepare_inference(run, data, split=split, cache_dir=cache)
    if not inf.members and inf.calibration.sets is not None and (refit or not inf.calibration.sets.present):
        # asked, or calibrated before the absent test: refit on its calibration split with this version's rules
        inf = dataclasses.replace(inf, fitted=refit_calibration([inf.ck], inf.model, data, cache_dir=cache))
    cal = inf.calibration
    conf = cal.sets
    sc = inf.score()
    ds = inf.ds
    targets = [s.target for s in ds.samples]
    tags = [tuple(s.tags) for s in ds.samples]
    ev = evaluate_scores(
        sc,
        targets,
        [s.target_source for s in ds.samples],
        gammas=[1],
        trials=5,
        threshold=cal.threshold,
        region_thresholds=cal.region_thresholds,
    )
    out = {"data": str(data), "split": split, "samples": len(targets), "top1": ev["top1"]}
    out["region_g1"] = ev["region"]["1"]["mean"]
    out["region_g1_own"] = (ev["region_gamma_threshold"].get("1") or {}).get("mean")
    out["coverage"] = {}
    sets_at = {}
    opts = inf.triage_options()  # look-alikes and landmarks: one reading, whatever the coverage
    for c in (*COVERAGES, HIGH):
        sets = sets_at[c] = inf.candidate_sets(sc, c)
        rep = coverage_report(sc.likelihood, targets, conf, c, members=sets)
        single = [
            len(candidates_of(m)) for m, t, tg in zip(sets, targets, tags) if t is not None and "ambiguous" not in tg
        ]
        rep["mean_set_size_single"] = float(np.mean(single)) if single else None
        tri = triage_samples(ds.samples, sc, cal.threshold, sets=sets, **opts)
        rep["agreement"] = agreement_table([t.category for t in tri], list(tags))
        rep["categories"] = {k: [t.category for t in tri].count(k) for k in sorted({t.category for t in tri})}
        out["coverage"][str(c)] = rep
    # before the sets: the likely candidates at the calibrated threshold (what triage did without them)
    tri = triage_samples(ds.samples, sc, cal.threshold, **opts)
    out["threshold_sets"] = {"agreement": agreement_table([t.category for t in tri], list(tags))}
    out["ambiguity_ceiling"] = ambiguity_ceiling(sc.likelihood, targets, tags)
    out["ambiguous_by_destination"] = {}
    for name, want in (("with", True), ("without", False)):
        got = [
            (t in m, not candidates_of(m))
            for m, t, tg in zip(sets_at[0.9], targets, tags)
            if "ambiguous" in tg and ("destination" in tg) == want
        ]
        out["ambiguous_by_destination"][name] = {
            "n": len(got),
            "coverage": float(np.mean([g[0] for g in got])) if got else None,
            "empty": float(np.mean([g[1] for g in got])) if got else None,
        }
    return out


PHRASE_KINDS = ("ordinal", "relation", "neither")


def phrase_kind(tags) -> str:
    """An instruction's kind of phrase by its tags: "relation", else "ordinal", else "neither"."""
    return next((k for k in ("relation", "ordinal") if k in tags), "neither")


def ambiguity_ceiling(likelihoods: list, targets: list, tags: list) -> dict:
    """The best any rule on the two highest likelihoods could do: instructions with a target and at least two
    candidates ranked by p2 / p1, and the highest precision (against the tag) at recall >= 0.8 and >= 0.5 over
    every cut of that ranking (the cut chosen with the tags: a ceiling, not a rule)."""
    ratio, amb = [], []
    for lik, t, tg in zip(likelihoods, targets, tags):
        if t is None or len(lik) < 2:
            continue
        p = np.sort(np.asarray(lik))[::-1]
        ratio.append(p[1] / max(p[0], 1e-12))
        amb.append("ambiguous" in tg)
    y = np.asarray(amb, dtype=bool)
    if not y.any():
        return {"p_at_r80": None, "p_at_r50": None, "share": 0.0}
    p80, p50 = best_precision(-np.asarray(ratio), y)
    return {"p_at_r80": p80, "p_at_r50": p50, "share": float(y.mean())}


def best_precision(rank: np.ndarray, ambiguous: np.ndarray) -> tuple[float, float]:
    """The highest precision at recall >= 0.8 and at recall >= 0.5 over every cut of the instructions taken in
    ascending ``rank`` (the most ambiguous-looking first; ties in their order), against ``ambiguous``."""
    hits = np.cumsum(ambiguous[np.argsort(rank, kind="stable")])
    precision, recall = hits / np.arange(1, len(ambiguous) + 1), hits / ambiguous.sum()
    return float(precision[recall >= 0.8].max()), float(precision[recall >= 0.5].max())


def diagnose(run: Path, data: Path, cache: Path | None, coverage: float = 0.9) -> dict:
    """Decisiveness on instructions tagged ambiguous: trained-on instructions against the calibration split's."""
    from mtcm_viz.checkpoint import load_checkpoint
    from mtcm_viz.inference import prepare_inference, split_training_samples
    from mtcm_viz.inputs import score_all

    ck = load_checkpoint(run)
    inf = prepare_inference(ck, data, split="train", cache_dir=cache)
    pool, calib = split_training_samples(inf.fs, len(inf.ds.scenes), ck.train_config)
    rng = np.random.default_rng(0)
    pool = np.sort(rng.choice(pool, size=min(len(pool), len(calib)), replace=False))  # as many as calibration
    conformal = inf.calibration.sets
    out = {}
    for name, idx in (("trained_on", pool), ("calibration", calib)):
        sc = inf.calibrated(score_all(inf.model, inf.fs, samples=idx), idx)
        samples = [inf.ds.samples[i] for i in idx]
        top1 = np.mean(
            [int(np.argmax(lik)) == s.target for lik, s in zip(sc.likelihood, samples) if s.target is not None]
        )
        amb_lik = [lik for lik, s in zip(sc.likelihood, samples) if "ambiguous" in s.tags and len(lik) > 1]
        amb = [np.sort(lik)[::-1] for lik in amb_lik]
        second = [int(np.argsort(-np.asarray(lik), kind="stable")[1]) for lik in amb_lik]
        in_set = [k in m for k, m in zip(second, conformal.sets(amb_lik, coverage))]
        out[name] = {
            "instructions": len(idx),
            "top1": float(top1),
            "ambiguous": len(amb),
            "ambiguous_gap": float(np.mean([a[0] - a[1] for a in amb])) if amb else None,
            "ambiguous_second_in_set": float(np.mean(in_set)) if amb else None,
        }
    return out


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("data", type=Path)
    ap.add_argument("--out", type=Path, default=Path("bench/out/sets"))
    ap.add_argument("--model", default="mtcm-ctx")
    ap.add_argument("--recipe", choices=RECIPES, default="sets")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--epochs", type=int)
    ap.add_argument("--measure-on", type=Path, nargs="*", default=[])
    ap.add_argument("--train-only", action="store_true")
    ap.add_argument("--resume", action="store_true", help="continue a seed's run that stopped before its epochs")
    ap.add_argument("--refit", action="store_true", help="measure with the calibration refitted by this version")
    ap.add_argument("--no-diagnosis", action="store_true")
    ap.add_argument("--table", type=Path, nargs="*", help="print the table of these JSON files and stop")
    ap.add_argument("--ensemble", action="store_true", help="also measure the seeds' runs as one ensemble")
    ap.add_argument(
        "--pair-with",
        metavar="MODEL",
        help="also measure each seed's run with MODEL's run of the same recipe and seed as one ensemble",
    )
    args = ap.parse_args()
    if args.table:
        rows = [r for f in args.table for r in stored_rows(f)]
        print(table(rows))
        print(ceiling_table(rows))
        return
    rows = _per_seed(args) + _ensembles(args)
    if args.json and rows:
        write_json(args.json, args.label, {"rows": rows})
    if rows:
        print(table(rows))
        print(ceiling_table(rows))


def _ms(xs: list) -> str:
    """mean ± sample std (in %) of the values that exist."""
    xs = [100 * x for x in xs if x is not None]
    if not xs:
        return "–"
    return f"{np.mean(xs):.1f}" + (f" ± {np.std(xs, ddof=1):.1f}" if len(xs) > 1 else "")


def _head(head: list[str]) -> list[str]:
    """A markdown table's header and rule."""
    return ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]


def _groups(rows: list[dict], need: str | None = None) -> dict:
    """The measurements of ``rows`` per (model, recipe, data set name), in order; with ``need``, only those
    that hold that key (rows measured before it existed have none)."""
    groups: dict = {}
    for r in rows:
        for m in r["measured"]:
            if need is None or need in m:
                groups.setdefault((r["model"], r["recipe"], Path(m["data"]).name), []).append(m)
    return groups


def table(rows: list[dict]) -> str:
    """Markdown, one line per (model, recipe, data set measured): mean ± std over the seeds."""
    head = [
        "model",
        "recipe",
        "data",
        "seeds",
        "top-1",
        "region γ=1",
        "coverage at 0.8 / 0.9 / 0.95",
        "set size, one fits (0.9)",
        "ambiguous P / R",
        "absent P / R",
        "N_acc / T_acc",
        "wrong_source P / R",
        "before: ambiguous P / R",
        "before: absent P / R",
    ]
    lines = _head(head)
    for (model, recipe, data), ms in _groups(rows).items():
        c9 = [m["coverage"]["0.9"] for m in ms]
        pr = lambda src, k: f"{_ms([a[k]['precision'] for a in src])} / {_ms([a[k]['recall'] for a in src])}"
        agr = [c["agreement"] for c in c9]
        before = [m["threshold_sets"]["agreement"] for m in ms]
        amb, absent, ws = (
            "ambiguous vs tag ambiguous",
            "none_likely+correct_reject vs tag absent",
            "wrong_source vs tag wrong_source",
        )
        cells = [
            model,
            recipe,
            data,
            str(len(ms)),
            _ms([m["top1"] for m in ms]),
            _ms([m["region_g1"] for m in ms]),
            " / ".join(_ms([m["coverage"][str(c)]["empirical_coverage"] for m in ms]) for c in COVERAGES),
            f"{np.mean([c['mean_set_size_single'] for c in c9]):.2f}",
            pr(agr, amb),
            pr(agr, absent),
            f"{_ms([c['n_acc'] for c in c9])} / {_ms([c['t_acc'] for c in c9])}",
            pr(agr, ws),
            pr(before, amb),
            pr(before, absent),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def ceiling_table(rows: list[dict]) -> str:
    """Markdown: how far any set rule could take ``ambiguous`` with these likelihoods, and the tagged-ambiguous
    instructions' coverage at 0.9 with and without a destination phrase (rows measured before these existed: –)."""
    head = [
        "model",
        "recipe",
        "data",
        "ambiguous share",
        "ceiling P at R ≥ 0.8 / 0.5",
        f"ambiguous P / R at {HIGH}",
        "ambiguous with destination: n, coverage, empty",
        "without destination: n, coverage, empty",
    ]
    lines = _head(head)

    def high(ms: list[dict]) -> str:
        got = [m["coverage"][str(HIGH)]["agreement"] for m in ms if str(HIGH) in m["coverage"]]
        if not got:
            return "–"
        k = "ambiguous vs tag ambiguous"
        return f"{_ms([a[k]['precision'] for a in got])} / {_ms([a[k]['recall'] for a in got])}"

    for (model, recipe, data), ms in _groups(rows, need="ambiguity_ceiling").items():
        ce = [m["ambiguity_ceiling"] for m in ms]
        by = lambda k: (
            f"{np.mean([m['ambiguous_by_destination'][k]['n'] for m in ms]):.0f}, "
            f"{_ms([m['ambiguous_by_destination'][k]['coverage'] for m in ms])}, "
            f"{_ms([m['ambiguous_by_destination'][k]['empty'] for m in ms])}"
        )
        cells = [
            model,
            recipe,
            data,
            _ms([c["share"] for c in ce]),
            f"{_ms([c['p_at_r80'] for c in ce])} / {_ms([c['p_at_r50'] for c in ce])}",
            high(ms),
            by("with"),
            by("without"),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def summary(row: dict) -> dict:
    """The headline numbers of one run (per data set measured)."""
    pct = lambda v: None if v is None else round(100 * v, 1)
    out = {"run": row["run"], "diagnosis": row.get("diagnosis")}
    for m in row["measured"]:
        c9 = m["coverage"]["0.9"]
        ag = c9["agreement"]
        out[Path(m["data"]).name] = {
            "top1": pct(m["top1"]),
            "region_g1": pct(m["region_g1"]),
            "coverage 0.8/0.9/0.95": [pct(m["coverage"][str(c)]["empirical_coverage"]) for c in COVERAGES],
            "size_single@0.9": c9["mean_set_size_single"],
            "n_acc / t_acc": [pct(c9["n_acc"]), pct(c9["t_acc"])],
            **{k.split(" vs ")[0]: [pct(v["precision"]), pct(v["recall"])] for k, v in ag.items()},
            "before (threshold)": {
                k.split(" vs ")[0]: [pct(v["precision"]), pct(v["recall"])]
                for k, v in m["threshold_sets"]["agreement"].items()
            },
        }
    return out


def _per_seed(args) -> list[dict]:
    """Each seed's run, trained where it is missing (or stopped short, with --resume), measured on every data
    set, with the diagnosis."""
    rows: list[dict] = []
    for seed in args.seeds:
        run = args.out / f"{args.model}-{args.recipe}-s{seed}"
        again = args.resume and (run / CONFIG_FILE).is_file() and stopped_short(run)
        if again or not (run / CONFIG_FILE).is_file():
            train_run(
                args.data,
                run,
                model=args.model,
                recipe=args.recipe,
                seed=seed,
                epochs=args.epochs,
                cache=args.cache_dir,
                resume=again,
            )
        if args.train_only:
            continue
        row = {"model": args.model, "recipe": args.recipe, "seed": seed, "run": str(run), "measured": []}
        for data in [args.data, *args.measure_on]:
            row["measured"].append(measure(run, data, args.cache_dir, refit=args.refit))
        if not args.no_diagnosis:
            row["diagnosis"] = diagnose(run, args.data, args.cache_dir)
        rows.append(row)
        print(json.dumps(summary(row), indent=1))
    return rows


def _ensembles(args) -> list[dict]:
    """The seeds' runs as one ensemble (--ensemble), and each seed's run with --pair-with's of the same seed."""
    rows: list[dict] = []
    if args.ensemble and not args.train_only:
        runs = [args.out / f"{args.model}-{args.recipe}-s{seed}" for seed in args.seeds]
        row = {"model": args.model, "recipe": f"{args.recipe}+ensemble", "seed": None, "run": [str(r) for r in runs]}
        row["measured"] = [measure(runs, data, args.cache_dir) for data in [args.data, *args.measure_on]]
        rows.append(row)
        print(json.dumps(summary(row), indent=1))
    if args.pair_with and not args.train_only:
        for seed in args.seeds:
            runs = [args.out / f"{m}-{args.recipe}-s{seed}" for m in (args.model, args.pair_with)]
            row = {"model": f"{args.model} + {args.pair_with}", "recipe": f"{args.recipe}+ensemble", "seed": seed}
            row["run"] = [str(r) for r in runs]
            row["measured"] = [measure(runs, data, args.cache_dir) for data in [args.data, *args.measure_on]]
            rows.append(row)
            print(json.dumps(summary(row), indent=1))
    return rows


if __name__ == "__main__":
    main()
