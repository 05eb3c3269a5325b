"""Which part of mtcm-ctx separates two look-alikes: its attention layers, or the superlative module's vote.

Per kind of phrase (ordinal, relation, neither; instructions one object fits, then those tagged ambiguous), on
the instructions of a split with a target and two candidates or more: n, top-1, and the medians of the raw
(uncalibrated) target logit of the model's first and second candidate, with the superlative module's vote and
without it (its six weights zeroed, so the vote is 0; the relation module still votes), the vote's share of the
second's gap (vote on the second minus vote on the first), and the calibrated p2 / p1 (median; share >= 0.44,
the wrs32 cut that keeps 80 % of the ambiguous instructions). A model that reads "the leftmost mug" in its
attention layers gives the second look-alike a low logit without the vote. The tags are the generator's and
only measure.

Usage: python -m bench votes RUN DATA [--cache-dir CACHE]
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bench.harness import parser, printed


def votes(run: Path, data: Path, cache: Path | None) -> dict[str, np.ndarray]:
    """Per kind, one row per instruction: logit of the first / second candidate with the vote, without it,
    calibrated p2 / p1 and whether the first is the target."""
    import torch

    from bench.set_scores import logit
    from bench.sets import phrase_kind
    from mtcm_viz.inference import prepare_inference

    inf = prepare_inference(run, data, split="validation", cache_dir=cache)
    sup = getattr(inf.model, "superlative", None)
    if sup is None:
        raise SystemExit(f"{run}: no superlative module (an mtcm-ctx checkpoint with superlatives is needed)")
    raw = inf.score(calibrated=False)
    with_vote, cal = raw.likelihood, inf.calibrated(raw).likelihood
    saved = {k: v.clone() for k, v in sup.weights.state_dict().items()}
    with torch.no_grad():
        for v in sup.weights.parameters():
            v.zero_()
    without = inf.score(calibrated=False).likelihood
    sup.weights.load_state_dict(saved)
    rows: dict[str, list] = {}
    for s, p, q, c in zip(inf.ds.samples, with_vote, without, cal):
        if s.target is None or len(p) < 2:
            continue
        kind = f"ambiguous {phrase_kind(s.tags)}" if "ambiguous" in s.tags else phrase_kind(s.tags)
        i, j = np.argsort(-p)[:2]
        rows.setdefault(kind, []).append(
            (logit(p[i]), logit(p[j]), logit(q[i]), logit(q[j]), c[j] / c[i], i == s.target)
        )
    return {k: np.array(v, dtype=np.float64) for k, v in rows.items()}


@printed
def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("run", type=Path)
    ap.add_argument("data", type=Path)
    args = ap.parse_args()
    from bench.sets import PHRASE_KINDS

    rows = votes(args.run, args.data, args.cache_dir)
    print(f"{args.run} on {args.data.name} (medians of raw logits: with the vote / without it)")
    print(
        "| kind | n | top-1 | first | second | first, no vote | second, no vote | vote on the gap | p2 / p1 | >= 0.44 |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for kind in [*PHRASE_KINDS, *(f"ambiguous {k}" for k in PHRASE_KINDS)]:
        r = rows.get(kind)
        if r is None:
            continue
        med = np.median(r, axis=0)
        vote = np.median((r[:, 1] - r[:, 3]) - (r[:, 0] - r[:, 2]))
        print(
            f"| {kind} | {len(r)} | {100 * r[:, 5].mean():.1f} | {med[0]:.2f} | {med[1]:.2f} | {med[2]:.2f} "
            f"| {med[3]:.2f} | {vote:.2f} | {med[4]:.2f} | {100 * np.mean(r[:, 4] >= 0.44):.0f} % |"
        )


if __name__ == "__main__":
    main()
