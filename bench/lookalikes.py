"""Which look-alikes a model confuses, and how many of its `ambiguous` false alarms a wider tag would call ambiguous.

For each instruction with a target not tagged ambiguous, where the model's second likelihood is at least
``--ratio`` of its first (the model says "these two fit"), the generator's categories and colours of the two
candidates, counted by pair, and how many use a relation or an ordinal; then, per kind of phrase, the model's
top-1 and how often it splits between two candidates on the instructions one object fits. A wider tag:
``--same cup=ball`` merges categories (an instruction counts as ambiguous when the generator's matcher, with
those categories as one, fits two objects: what a viewer of the picture would say when the two are drawn
alike); ``--ties ORDINAL,NEAR`` reads ordinals and relations with
those tolerances (`matches(..., ties=True)`; the generator's tag uses 0.5,1.25). The ambiguity ceiling
(`bench/sets.py`) is then printed against the data's tag and against the wider one. Only synthetic data has
the categories: measurement only.

Usage: python -m bench lookalikes DATA RUN [RUN ...] [--same cup=ball] [--ties 0.5,1.25] [--ratio 0.7]
       [--cache-dir CACHE]
"""

from __future__ import annotations

import collections
import dataclasses
from pathlib import Path

import numpy as np

from bench.harness import parser, printed


def merged(desc, same: dict[str, str]):
    """``desc`` (and the landmark it names) with the merged categories."""
    if desc is None:
        return None
    near = merged(desc.near, same) if desc.near is not None else None
    return dataclasses.replace(desc, category=same.get(desc.category, desc.category), near=near)


def lookalikes(
    data: Path, run: Path, same: dict[str, str], ratio: float, cache: Path | None, ties: tuple[float, float] | None
) -> dict:
    from bench.sets import ambiguity_ceiling, phrase_kind
    from mtcm_viz.data.grammar import matches
    from mtcm_viz.data.synth import regenerated
    from mtcm_viz.inference import prepare_inference

    scenes = regenerated(data, "validation")
    if scenes is None:
        raise SystemExit(f"{data}: no synth.json: this needs a data set written by `mtcm-viz dataset synth`")
    tol = {"ties": True, "ordinal_tie": ties[0], "near_tie": ties[1]} if ties else {}
    wide, objects = {}, {}
    for sc in scenes:
        objs = [dataclasses.replace(o, category=same.get(o.category, o.category)) for o in sc.objects]
        objects[sc.image_file] = sc.objects
        for spec in [s for per in sc.instructions for s in per] + sc.unmatched:
            wide[(sc.image_file, spec.text)] = len(matches(merged(spec.desc, same), objs, **tol)) > 1
    inf = prepare_inference(run, data, split="validation", cache_dir=cache)
    lik = inf.score().likelihood
    samples = inf.ds.samples
    targets = [s.target for s in samples]
    tags = [tuple(s.tags) for s in samples]
    wider = [
        tuple(
            set(t) | ({"ambiguous"} if wide[(s.scene.scene_id, s.instruction)] and "wrong_source" not in t else set())
        )
        for s, t in zip(samples, tags)
    ]
    pairs, phrases = collections.Counter(), collections.Counter()
    reading = collections.defaultdict(collections.Counter)  # per phrase kind: n, top-1 right, split
    for s, p in zip(samples, lik):
        if s.target is None or "ambiguous" in s.tags or len(p) < 2:
            continue
        top = np.argsort(-p)
        kind = phrase_kind(s.tags)
        split = p[top[1]] >= ratio * p[top[0]]
        r = reading[kind]
        r["n"] += 1
        r["right"] += int(top[0]) == s.target
        r["split"] += split
        if not split:
            continue
        a, b = (objects[s.scene.scene_id][k] for k in top[:2])
        pairs[(" / ".join(sorted((a.category, b.category))), a.colour == b.colour)] += 1
        phrases[kind] += 1
    return {
        "run": str(run),
        "only_by_wider": sum(
            "ambiguous" in w and "ambiguous" not in t and y is not None for w, t, y in zip(wider, tags, targets)
        ),
        "ceiling_tag": ambiguity_ceiling(lik, targets, tags),
        "ceiling_wide": ambiguity_ceiling(lik, targets, wider),
        "pairs": pairs.most_common(8),
        "phrases": phrases,
        "reading": reading,
    }


@printed
def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("data", type=Path)
    ap.add_argument("runs", type=Path, nargs="+")
    ap.add_argument("--same", default="", help="categories drawn alike, a=b[,c=d]")
    ap.add_argument("--ties", help="read ordinals and relations with these tolerances: ORDINAL,NEAR")
    ap.add_argument("--ratio", type=float, default=0.7)
    args = ap.parse_args()
    same = dict(kv.split("=", 1) for kv in args.same.split(",") if kv)
    ties = tuple(float(v) for v in args.ties.split(",")) if args.ties else None
    wider = ", ".join([*([args.same] if same else []), *([f"ties {args.ties}"] if ties else [])]) or "none"
    pct = lambda v: "-" if v is None else f"{100 * v:.1f}"
    print(
        f"| run | ambiguous only by the wider tag ({wider}) | ceiling P at R 0.8: tag | wider tag | doubtful untagged: relation / ordinal / neither | top-2 pairs |"
    )
    print("|---|---|---|---|---|---|")
    kinds = ("relation", "ordinal", "neither")
    results = [lookalikes(args.data, run, same, args.ratio, args.cache_dir, ties) for run in args.runs]
    for run, r in zip(args.runs, results):
        top = ", ".join(f"{k} ({'same' if c else 'other'} colour) {n}" for (k, c), n in r["pairs"][:4])
        print(
            f"| {run.name} | {r['only_by_wider']} | {pct(r['ceiling_tag']['p_at_r80'])} "
            f"| {pct(r['ceiling_wide']['p_at_r80'])} "
            f"| {' / '.join(str(r['phrases'][k]) for k in kinds)} | {top} |"
        )
    print(f"\nInstructions with a target not tagged ambiguous: n, top-1 and share split (p2 >= {args.ratio} p1)")
    print("| run | " + " | ".join(kinds) + " |")
    print("|---|" + "---|" * len(kinds))
    share = lambda c, f: pct(c[f] / c["n"]) if c["n"] else "-"
    for run, r in zip(args.runs, results):
        cells = [r["reading"][k] for k in kinds]
        print(
            f"| {run.name} | " + " | ".join(f"{c['n']}, {share(c, 'right')}, {share(c, 'split')}" for c in cells) + " |"
        )


if __name__ == "__main__":
    main()
