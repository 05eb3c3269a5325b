"""Can a model's own uncertainty tell "the words fit several" from "the model cannot tell which"?

For the instructions with a target whose candidate set (at ``--coverage``) holds two candidates or more, each
signal below is scored by its AUC at separating those the generator tagged ``ambiguous`` (the words fit several)
from the others (the words single out one; the model's doubt put a second candidate in the set). An AUC of 0.5
separates nothing. The tags only measure; every signal is computed without them.

- ``ratio``: p2 / p1, the calibrated likelihoods of the two best candidates (what the set itself is cut on);
- ``mc_tie``: Monte-Carlo dropout (Gal & Ghahramani 2016; ``--passes`` passes, dropout on): the share of passes
  in which the second stays in the set (p2 / p1 at least the set's cut); aleatoric, "every pass sees a tie";
- ``mc_flip``: the share of passes whose most likely candidate is another than the deterministic one;
- ``removed``: the second's likelihood when the first is taken out of the scene (mtcm-ctx reads the others);
- ``words_tie``: no facet the words carry (size, ordinal, a named source, a relation; ``mtcm_viz.words.facets``
  English word lists) tells the two apart in the scene (``words_tie``): the words' side, no model at all;
- with several RUNs (trained with one ``--split-seed``), a deep ensemble (Lakshminarayanan et al. 2017) whose
  average makes the sets: ``members_tie``, the share of members whose own p2 / p1 reaches the cut (shared by all:
  the words', Depeweg et al. 2018), and ``members_agree``, whether all members have the same most likely one.

Usage: python -m bench ambiguity_signals DATA RUN [RUN ...] [--coverage 0.9] [--passes 16] [--json OUT --label NAME]
bench/results/ambiguity_signals.json holds one entry per label; bench/RESULTS.md says what they show.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def auc(pos: list[float], neg: list[float]) -> float | None:
    """P(a positive scores above a negative), ties counted half (the Mann-Whitney U statistic)."""
    if not pos or not neg:
        return None
    p, n = np.asarray(pos)[:, None], np.asarray(neg)[None, :]
    return float(np.mean((p > n) + 0.5 * (p == n)))


def _passes(model, fs, candidates, passes: int) -> list[list[np.ndarray]]:
    """Raw likelihoods of every sample over ``candidates(s)``: one deterministic pass (``passes`` = 0) or that many
    passes with dropout on (seeded)."""
    import torch

    from mtcm_viz.inputs import make_batch, pair_batches

    model.eval()
    if passes:
        for m in model.modules():
            if isinstance(m, (torch.nn.Dropout, torch.nn.MultiheadAttention)):
                m.train()
    out = []
    for t in range(max(passes, 1)):
        torch.manual_seed(t)
        liks = []
        with torch.no_grad():
            for ps, pc, bounds in pair_batches(list(range(fs.n_samples)), candidates, 4096):
                y = model(make_batch(fs, ps, pc, device="cpu")).y_targ.numpy()
                start = 0
                for n in bounds:
                    liks.append(y[start : start + n])
                    start += n
        out.append(liks)
    model.eval()
    return out


def words_tie(text: str, boxes: list, sources: list[int], a: int, b: int) -> float:
    """1.0 when no facet the words carry (``mtcm_viz.words.facets``: plain English word lists) tells a from b, else 0.0:
    a size word and boxes whose areas differ by 1.4 times or more; an ordinal and boxes apart by more than half
    a width (or height); a named source and members in different sources; any relation to a landmark."""
    from mtcm_viz.words.facets import facets

    f = facets(text)
    ba, bb = boxes[a], boxes[b]
    area = sorted([ba.w * ba.h, bb.w * bb.h])
    apart = abs(ba.x - bb.x) > max(ba.w, bb.w) / 2 or abs(ba.y - bb.y) > max(ba.h, bb.h) / 2
    told = (
        (f["size"] and area[1] >= 1.4 * area[0])
        or (f["ordinal"] and apart)
        or (bool(f["source"]) and sources[a] != sources[b])
        or f["relation"]
    )
    return 0.0 if told else 1.0


def signals(data: Path, runs: list[Path], coverage: float, passes: int, cache: Path | None) -> dict:
    from mtcm_viz.inference import prepare_inference
    from mtcm_viz.reliability.conformal import candidates_of

    inf = prepare_inference(runs if len(runs) > 1 else runs[0], data, cache_dir=cache)
    cal, fs, samples = inf.calibration, inf.fs, inf.ds.samples
    sc = inf.score()
    sets = cal.sets.sets(sc.likelihood, coverage)
    cut = cal.sets.cut(coverage)
    mc = [[cal.apply(lik) for lik in p] for p in _passes(inf.model, fs, fs.scene_candidates, passes)]
    top = [int(np.argmax(lik)) for lik in sc.likelihood]
    without = _passes(inf.model, fs, lambda s: np.delete(fs.scene_candidates(s), top[s]), 0)[0]
    members = []
    if len(runs) > 1:  # each member on its own, with its own calibration
        members = [prepare_inference(r, data, cache_dir=cache).score().likelihood for r in runs]
    rows = []
    for i, s in enumerate(samples):
        m = candidates_of(sets[i])
        if s.target is None or len(m) < 2:
            continue
        lik, a = sc.likelihood[i], top[i]
        b = max((k for k in m if k != a), key=lambda k: lik[k])
        row = {
            "tagged": "ambiguous" in s.tags,
            "tags": s.tags,
            "ratio": float(lik[b] / lik[a]),
            "mc_tie": float(np.mean([p[i][b] >= cut * p[i][a] for p in mc])),
            "mc_flip": float(np.mean([int(np.argmax(p[i])) != a for p in mc])),
            "removed": float(cal.apply(without[i])[b - (b > a)]),
            "words_tie": words_tie(s.instruction, s.scene.candidates, s.scene.candidate_sources, a, b),
        }
        if members:
            row["members_tie"] = float(np.mean([min(p[i][a], p[i][b]) >= cut * max(p[i][a], p[i][b]) for p in members]))
            row["members_agree"] = float(len({int(np.argmax(p[i])) for p in members}) == 1)
        rows.append(row)
    pos, neg = [r for r in rows if r["tagged"]], [r for r in rows if not r["tagged"]]
    keys = [k for k in rows[0] if k not in ("tagged", "tags")] if rows else []
    kinds = ("relation", "ordinal", "size", "pattern", "source_phrase", "misspelled")
    return {
        "data": str(data),
        "runs": [str(r) for r in runs],
        "coverage": coverage,
        "cut": cut,
        "passes": passes,
        "with_target": sum(s.target is not None for s in samples),
        "tagged_ambiguous": sum("ambiguous" in s.tags for s in samples),
        "sets_of_two_or_more": len(rows),
        "of_them_tagged": len(pos),
        "other_by_tag": {t: sum(t in r["tags"] for r in neg) for t in kinds},  # what the model's doubt sits on
        "auc": {k: auc([r[k] for r in pos], [r[k] for r in neg]) for k in keys},
        "mean_tagged": {k: float(np.mean([r[k] for r in pos])) if pos else None for k in keys},
        "mean_other": {k: float(np.mean([r[k] for r in neg])) if neg else None for k in keys},
    }


def report(entry: dict) -> list[str]:
    """RESULTS.md's table of one stored result: a row per signal."""
    from bench.report import table

    rows = [[k, v, entry["mean_tagged"][k], entry["mean_other"][k]] for k, v in entry["auc"].items()]
    head = [
        f"Coverage {entry['coverage']}: {entry['sets_of_two_or_more']} sets of two or more, "
        f"{entry['of_them_tagged']} of them tagged ambiguous.",
        "",
    ]
    return head + table(["signal", "AUC", "mean, tagged", "mean, other"], rows)


def main() -> None:
    from bench.harness import parser, write_json

    ap = parser(__doc__)
    ap.add_argument("data", type=Path)
    ap.add_argument("runs", type=Path, nargs="+")
    ap.add_argument("--coverage", type=float, default=0.9)
    ap.add_argument("--passes", type=int, default=16)
    args = ap.parse_args()
    res = signals(args.data, args.runs, args.coverage, args.passes, args.cache_dir)
    print(
        f"coverage {res['coverage']} (cut {res['cut']:.3f}): {res['sets_of_two_or_more']} sets of two or more, "
        f"{res['of_them_tagged']} of them tagged ambiguous ({res['tagged_ambiguous']} tagged in all)"
    )
    print(f"{'signal':14s} {'AUC':>6s} {'tagged':>7s} {'other':>7s}")
    for k, v in res["auc"].items():
        print(f"{k:14s} {v:6.3f} {res['mean_tagged'][k]:7.3f} {res['mean_other'][k]:7.3f}")
    print("the others' tags:", ", ".join(f"{t} {n}" for t, n in res["other_by_tag"].items()))
    if args.json:
        write_json(args.json, args.label, res)


if __name__ == "__main__":
    main()
