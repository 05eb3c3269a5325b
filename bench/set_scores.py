"""Which nonconformity score makes candidate sets say "the words fit two": the relative score the sets use
(s_j = 1 - p_j / max p) against a logit gap (s_j = logit(max p) - logit(p_j)), on the same likelihoods.

Per run and split: the ambiguity ceiling under each ranking (the highest `ambiguous` precision at recall >= 0.8
and >= 0.5 over every cut of the instructions ranked by their second candidate's score, the cut chosen with the
tags: no set rule on that score does better), then the conformal sets at 0.9 / 0.95 / 0.98 under each score, the
quantile taken from the checkpoint's stored calibration rows (p_target, max p), which come from the calibration
split carved from training (the ratio's sets are the checkpoint's own, ``Conformal.sets``): coverage, mean set
size on instructions one object fits, and `ambiguous` (the set holds the target and another candidate) precision
/ recall against the tag. Last, per split, the false alarms at the p2 / p1 cut that keeps 80 % of the ambiguous
instructions, by kind of phrase, and how decisive the model is on the ambiguous ones (median p2 / p1 per kind).
Both scores keep the absent test (no candidate when max p < tau); the triage categories' other rules are left
out, so the `ambiguous` numbers are close to, not equal to, `bench/sets.py`'s. ``--calibration TRAIN_DATA`` also
measures the run's own calibration split (the quantile then comes from the instructions it is measured on).

Usage: python -m bench set_scores RUN DATA [DATA ...] [--calibration TRAIN_DATA] [--cache-dir CACHE]
"""

from __future__ import annotations

import collections
import math
from pathlib import Path

import numpy as np

from bench.harness import parser, printed

COVERAGES = (0.9, 0.95, 0.98)
EPS = 1e-9


def logit(p: np.ndarray | float) -> np.ndarray:
    """log(p / (1 - p)), elementwise, p clipped to [EPS, 1 - EPS]."""
    p = np.clip(np.asarray(p, dtype=np.float64), EPS, 1 - EPS)
    return np.log(p) - np.log1p(-p)


def logit_gap(p: np.ndarray, best: np.ndarray | float) -> np.ndarray:
    """logit(best) - logit(p), elementwise."""
    return logit(best) - logit(p)


def gap_quantile(conformal, coverage: float) -> float:
    """The set quantile of the logit gap from the stored (p_target, max p) rows, as ``Conformal.quantiles``
    takes the ratio's: 0 where the target is the best candidate and passes the absent test, inf where the test
    rejects, else the target's gap; inf (every candidate) where the split is too small for the coverage."""
    tau = conformal.absent_cut() or 0.0
    t, m = np.asarray(conformal.present, dtype=np.float64).T
    s = np.where(m < tau, math.inf, np.where(t >= m - 1e-12, 0.0, logit_gap(t, m)))
    k = math.ceil((len(s) + 1) * coverage - 1e-9)
    return math.inf if k > len(s) else float(np.sort(s)[k - 1])


def gap_sets(likelihoods: list[np.ndarray], conformal, coverage: float) -> list[list[int]]:
    """The candidates within the gap quantile of the best one, none when the absent test rejects."""
    q, tau = gap_quantile(conformal, coverage), conformal.absent_cut() or 0.0
    return [
        [] if not len(p) or p.max() < tau else [int(k) for k in np.flatnonzero(logit_gap(p, p.max()) <= q + 1e-12)]
        for p in likelihoods
    ]


def measure(name: str, samples: list, likelihoods: list, conformal, notes: list[str]) -> None:
    from bench.sets import PHRASE_KINDS, best_precision, phrase_kind
    from mtcm_viz.reliability.conformal import candidates_of

    rows = [(s, np.asarray(p, dtype=np.float64)) for s, p in zip(samples, likelihoods) if s.target is not None]
    multi = [(s, np.sort(p)[::-1][:2]) for s, p in rows if len(p) >= 2]  # (p1, p2)
    amb = np.array(["ambiguous" in s.tags for s, _ in multi])
    kinds = [phrase_kind(s.tags) for s, _ in multi]
    p1, p2 = np.array([top for _, top in multi]).T
    ratio = p2 / np.maximum(p1, 1e-12)
    cells = [
        f"{100 * a:.1f} / {100 * b:.1f}"
        for a, b in (best_precision(-ratio, amb), best_precision(logit_gap(p2, p1), amb))
    ]
    print(f"| {name} | ceiling | {100 * amb.mean():.1f} % ambiguous | {cells[0]} | {cells[1]} |")

    cut = np.quantile(ratio[amb], 0.2)  # the ratio cut that keeps 80 % of the ambiguous ones
    false = collections.Counter(k for k, r, a in zip(kinds, ratio, amb) if r >= cut and not a)
    median = {k: np.median([r for kk, r, a in zip(kinds, ratio, amb) if a and kk == k]) for k in set(kinds)}
    notes.append(
        f"{name}: at p2 / p1 >= {cut:.2f} (recall 0.8) {sum(false.values())} false alarms ("
        + ", ".join(f"{k} {false[k]}" for k in PHRASE_KINDS)
        + "); median p2 / p1 of the ambiguous ones: "
        + ", ".join(f"{k} {median[k]:.2f}" for k in PHRASE_KINDS if k in median)
    )

    liks = [p for _, p in rows]
    for coverage in COVERAGES:
        cells = []
        ratio_sets = [candidates_of(m) for m in conformal.sets(liks, coverage)]  # the rule the sets use
        for sets in (ratio_sets, gap_sets(liks, conformal, coverage)):
            tp = fp = fn = 0
            covered, single = [], []
            for (s, _), members in zip(rows, sets):
                tagged, called = "ambiguous" in s.tags, s.target in members and len(members) >= 2
                tp, fp, fn = tp + (called and tagged), fp + (called and not tagged), fn + (tagged and not called)
                covered.append(s.target in members)
                if not tagged:
                    single.append(len(members))
            precision = f"{100 * tp / (tp + fp):.1f}" if tp + fp else "–"
            cells.append(
                f"{100 * np.mean(covered):.1f}, {np.mean(single):.2f}, {precision} / {100 * tp / max(tp + fn, 1):.1f}"
            )
        print(f"| {name} | {coverage} | | {cells[0]} | {cells[1]} |")


@printed
def main() -> None:
    from mtcm_viz.checkpoint import load_checkpoint
    from mtcm_viz.inference import prepare_inference, split_training_samples
    from mtcm_viz.inputs import score_all

    ap = parser(__doc__)
    ap.add_argument("run", type=Path)
    ap.add_argument("data", type=Path, nargs="*")
    ap.add_argument("--calibration", type=Path, help="the training data: also measure the run's calibration split")
    args = ap.parse_args()
    ck = load_checkpoint(args.run)
    print(
        "| split | coverage | | ratio: coverage, set size one fits, ambiguous P / R (ceiling: P at R 0.8 / 0.5) "
        "| logit gap: the same |"
    )
    print("|---|---|---|---|---|")
    notes = []
    if args.calibration is not None:
        inf = prepare_inference(ck, args.calibration, split="train", cache_dir=args.cache_dir)
        _, calib = split_training_samples(inf.fs, len(inf.ds.scenes), ck.train_config)
        sc = inf.calibrated(score_all(inf.model, inf.fs, samples=calib), calib)
        samples = [inf.ds.samples[i] for i in calib]
        measure(f"{args.calibration.name} calibration", samples, sc.likelihood, ck.calibration.sets, notes)
    for data in args.data:
        inf = prepare_inference(ck, data, split="validation", cache_dir=args.cache_dir)
        measure(data.name, inf.ds.samples, inf.score().likelihood, ck.calibration.sets, notes)
    print("\n" + "\n".join(notes))


if __name__ == "__main__":
    main()
