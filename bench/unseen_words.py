"""How the words no training instruction uses sit among a recording's calls: per category, how many samples
use such a word, and the tagged categories' precision / recall on samples with and without one; the same for
the words naming the source (the facet ``source``, from the words alone) holding an unseen word.

Reads `mtcm-viz predict --save` recordings of checkpoints that store their training words (``--coverage``
re-triages, as `triage --coverage` does). The tags (the generator's) only measure.

Usage: python -m bench unseen_words RECORDING [RECORDING ...] [--coverage 0.98]
"""

from __future__ import annotations

from pathlib import Path

from bench.harness import parser, write_json

TAGGED = ("wrong_source", "ambiguous")  # categories whose tag has the same name


def rows_of(path: Path, coverage: float | None) -> list[dict]:
    from mtcm_viz.triage.report import triage_recording

    rep = triage_recording(path, coverage=coverage)
    if rep.unseen_words is None:
        raise SystemExit(f"{path}: its checkpoint stores no training words (trained before they were stored)")
    return rep.rows


def split_counts(rows: list[dict], cat: str, group) -> dict[str, tuple[int, int, int]]:
    """Per group (True / False): (tagged, called, both) for ``cat`` against its tag."""
    out = {}
    for g in (True, False):
        rs = [r for r in rows if group(r) == g]
        tagged = [cat in r["tags"].split(",") for r in rs]
        called = [r["category"] == cat for r in rs]
        out[g] = (sum(tagged), sum(called), sum(t and c for t, c in zip(tagged, called)))
    return out


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("recordings", type=Path, nargs="+")
    ap.add_argument("--coverage", type=float, default=None, help="re-triage at this coverage")
    args = ap.parse_args()
    from mtcm_viz.features.encoders import word_tokens
    from mtcm_viz.words.facets import facets

    pct = lambda a, b: f"{100 * a / b:.1f}" if b else "–"
    stored = []
    print("| recording | samples | with an unseen word % | in the source words % | per category: with / all |")
    print("|---|---|---|---|---|")
    tables = []
    for path in args.recordings:
        rows = rows_of(path, args.coverage)
        unseen = lambda r: bool(r["unseen_words"])
        in_source = lambda r: bool(
            set(r["unseen_words"].split(",")) & set(word_tokens(facets(r["instruction"])["source"]))
        )
        cats = sorted({r["category"] for r in rows})
        per = ", ".join(
            f"{c} {sum(unseen(r) for r in rows if r['category'] == c)} / {sum(r['category'] == c for r in rows)}"
            for c in cats
        )
        print(
            f"| {path.name} | {len(rows)} | {pct(sum(map(unseen, rows)), len(rows))} "
            f"| {pct(sum(map(in_source, rows)), len(rows))} | {per} |"
        )
        tables.append((path, rows, unseen, in_source))
        n_unseen, n_source = sum(map(unseen, rows)), sum(map(in_source, rows))
        stored.append({"recording": path.name, "samples": len(rows), "with_unseen": n_unseen, "in_source": n_source})
    print("\n| recording | category | samples that have | tagged / called / P / R |")
    print("|---|---|---|---|")
    for path, rows, unseen, in_source in tables:
        for cat in TAGGED:
            for name, group in (("an unseen word", unseen), ("an unseen word in the source words", in_source)):
                for g, (t, c, b) in split_counts(rows, cat, group).items():
                    label = name if g else "no " + name.removeprefix("an ")
                    print(f"| {path.name} | {cat} | {label} | {t} / {c} / {pct(b, c)} / {pct(b, t)} |")

    if args.json:
        write_json(args.json, args.label, {"rows": stored})


if __name__ == "__main__":
    main()
