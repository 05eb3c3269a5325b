"""The words ceiling: what an ideal reader of the instructions achieves on a synthetic split.

The reader is the generator's own matcher (``grammar.matches``) on the generator's description of
each instruction: the candidates that fit every word said (for a wrong-source instruction, which
fits nothing, every word but the source phrase). It picks one of them at random, so its expected
top-1 is the mean of 1 / |fit| over the samples with a target (0 when the target does not fit).
It reads near-ties as a viewer does and as the ``ambiguous`` tag does (``matches(..., ties=True)``: two
objects at nearly the same x are both "the leftmost"); ``--strict`` reads ordinals and relations exactly,
as the generator settled them (the reading of tags written before the tie-aware tag).
Only synthetic data has these descriptions: this lives in bench/, never at train or predict time.

Usage: python -m bench ceiling DATA [--split validation] [--strict]   (DATA written by `mtcm-viz dataset synth`)
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from bench.harness import parser, write_json


def words_ceiling(data: Path, split: str = "validation", *, ties: bool = True) -> dict:
    """Expected top-1 of the ideal reader, overall and per tag, and how many samples no reader resolves."""
    from mtcm_viz.data import load_split
    from mtcm_viz.data.grammar import matches
    from mtcm_viz.data.synth import regenerated

    scenes = regenerated(data, split)
    if scenes is None:
        raise SystemExit(f"{data}: no synth.json: the ceiling needs a data set written by `mtcm-viz dataset synth`")
    specs = [(spec, sc.objects) for sc in scenes for per_obj in sc.instructions for spec in per_obj]
    loaded = [s for s in load_split(data, split).samples if s.target is not None]
    if [s.instruction for s in loaded] != [spec.text for spec, _ in specs]:
        raise SystemExit(f"{data}: the files differ from what synth.json regenerates (edited after generation?)")
    per_sample, by_tag, unresolved = [], {}, 0
    for spec, objs in specs:
        fit = matches(spec.desc, objs, ties=ties)
        if not fit and spec.desc.source is not None:  # a wrong source: the reader drops the source phrase
            fit = matches(replace(spec.desc, source=None), objs, ties=ties)
        p = 1 / len(fit) if spec.target in fit else 0.0
        unresolved += p < 1
        per_sample.append(p)
        for tag in spec.tags or ["(no tag)"]:
            by_tag.setdefault(tag, []).append(p)
    mean = lambda v: sum(v) / len(v) if v else float("nan")
    return {
        "data": str(data),
        "split": split,
        "ties": ties,
        "samples": len(per_sample),
        "top1": mean(per_sample),
        "unresolvable": unresolved,
        "top1_by_tag": {t: {"n": len(v), "top1": mean(v)} for t, v in sorted(by_tag.items())},
    }


def report(entry: dict) -> list[str]:
    """RESULTS.md's table of one stored result: the ceiling per tag (top-1, and the instructions in brackets)."""
    from bench.report import cell, table

    head = [
        f"Words ceiling top-1 {entry['top1']:.3f} over {entry['samples']} instructions with a target; "
        f"{entry['unresolvable']} that no reader can resolve (several fit).",
        "",
    ]
    tags = entry["top1_by_tag"]
    return head + table(list(tags), [[f"{cell(v['top1'])} ({v['n']})" for v in tags.values()]])


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("data", type=Path)
    ap.add_argument("--split", default="validation")
    ap.add_argument("--strict", action="store_true", help="read ordinals and relations exactly (no near-ties)")
    args = ap.parse_args()
    res = words_ceiling(args.data, args.split, ties=not args.strict)
    print(
        f"{res['data']} [{res['split']}, {'strict' if args.strict else 'near-ties'}]: words ceiling top-1 {100 * res['top1']:.1f} % over {res['samples']} "
        f"samples with a target; {res['unresolvable']} no reader can resolve (several fit)"
    )
    for t, v in res["top1_by_tag"].items():
        print(f"  {t:14s} {100 * v['top1']:5.1f} %  ({v['n']})")
    if args.json:
        write_json(args.json, args.label, res)


if __name__ == "__main__":
    main()
