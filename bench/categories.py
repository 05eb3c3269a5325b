"""What triage's categories find, per run, at the coverage the checkpoint stored (or ``--coverage``): precision and
recall of ``ambiguous``, ``wrong_source`` and the absent categories against the data's tags, the size of
``unsure`` and how many tagged-ambiguous instructions it holds, coverage against the nominal, mean set size on
plain instructions, top-1 on plain and relation instructions, and KnowNo's asking rates. The tags only measure.

Usage: python -m bench categories DATA RUN [RUN ...] [--coverage C] [--json FILE --label NAME]
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

HARD = ("ambiguous", "relation", "ordinal")  # "plain" instructions: none of these tags


def measure(run: Path, data: Path, cache: Path | None = None, coverage: float | None = None) -> dict:
    """One run's categories on ``data``'s validation split (the generator's tags only measure)."""
    from mtcm_viz.inference import prepare_inference
    from mtcm_viz.reliability.conformal import candidates_of, coverage_report
    from mtcm_viz.triage.samples import agreement, triage_samples

    inf = prepare_inference(run, data, cache_dir=cache)
    raw = inf.score(calibrated=False)
    cal, sc, ds = inf.calibration, inf.calibrated(raw), inf.ds  # read as predict reads them
    cover = cal.coverage if coverage is None else coverage
    targets = [s.target for s in ds.samples]
    tags = [tuple(s.tags) for s in ds.samples]
    sets = inf.candidate_sets(sc, cover)
    tri = triage_samples(ds.samples, sc, cal.threshold, sets=sets, **inf.triage_options())
    cats = [t.category for t in tri]
    with_t = [i for i, t in enumerate(targets) if t is not None]
    plain = [i for i in with_t if not set(HARD) & set(tags[i])]
    relation = [i for i in with_t if "relation" in tags[i] and "ambiguous" not in tags[i]]
    hits = lambda liks, idx: float(np.mean([int(np.argmax(liks[i])) == targets[i] for i in idx])) if idx else None
    top1 = lambda idx: hits(sc.likelihood, idx)
    amb = agreement(cats, list(tags), "ambiguous", "ambiguous")
    either = agreement(cats, list(tags), ("ambiguous", "wrong_source"), "ambiguous")  # the recall
    asks = [i for i in with_t if cats[i] in ("ambiguous", "unsure")]
    tagged = [i for i in with_t if "ambiguous" in tags[i]]
    rep = coverage_report(sc.likelihood, targets, cal.sets, cover, members=sets)
    return {
        "run": str(run),
        "data": str(data),
        "coverage": cover,
        "stored_coverage": cal.coverage,
        "empirical_coverage": rep["empirical_coverage"],
        "mean_set_size": rep["mean_set_size"],
        "mean_set_size_plain": float(np.mean([len(candidates_of(sets[i])) for i in plain])) if plain else None,
        "top1": top1(with_t),
        "top1_plain": top1(plain),
        "top1_relation": top1(relation),
        "top1_relation_model": hits(raw.likelihood, relation),  # without the relation reading
        "categories": {c: cats.count(c) for c in sorted(set(cats))},
        "ambiguous": amb,
        "ambiguous_recall_either": either["recall"],
        "ambiguous_or_unsure": agreement(cats, list(tags), ("ambiguous", "unsure"), "ambiguous"),  # the rule before
        "unsure": {"n": cats.count("unsure"), "tagged_ambiguous": sum(cats[i] == "unsure" for i in tagged)},
        "absent": agreement(cats, list(tags), ("none_likely", "correct_reject"), "absent"),
        "wrong_source": agreement(cats, list(tags), "wrong_source", "wrong_source"),
        "asking": {
            "help_rate": len(asks) / len(with_t) if with_t else None,
            "over_ask": float(np.mean([cats[i] in ("ambiguous", "unsure") for i in with_t if i not in set(tagged)]))
            if len(with_t) > len(tagged)
            else None,
            "over_step": float(np.mean([cats[i] not in ("ambiguous", "unsure") for i in tagged])) if tagged else None,
        },
    }


def line(m: dict) -> str:
    """One run in a line."""
    f = lambda v: "-" if v is None else f"{v:.2f}"
    a, ab, ws = m["ambiguous"], m["absent"], m["wrong_source"]
    return (
        f"cov {m['coverage']} (got {f(m['empirical_coverage'])}) top-1 {f(m['top1'])} plain {f(m['top1_plain'])} "
        f"rel {f(m['top1_relation'])} (model {f(m.get('top1_relation_model'))}) | ambiguous {a['predicted']} P {f(a['precision'])} R {f(a['recall'])} | "
        f"unsure {m['unsure']['n']} ({m['unsure']['tagged_ambiguous']} tagged; both P "
        f"{f(m['ambiguous_or_unsure']['precision'])} R {f(m['ambiguous_or_unsure']['recall'])}) | absent P {f(ab['precision'])} "
        f"R {f(ab['recall'])} | wrong_source P {f(ws['precision'])} R {f(ws['recall'])} | "
        f"plain set {f(m['mean_set_size_plain'])}"
    )


def report(entry: dict) -> list[str]:
    """RESULTS.md's table of one stored result: a row per run."""
    from bench.report import cell, table

    pr = lambda d: f"{cell(d['precision'])} / {cell(d['recall'])}"
    cols = ["run", "coverage (stored / got)", "top-1 (plain / relation; relation, model alone)", "`ambiguous` P / R"]
    cols += ["`unsure` (tagged)"]
    cols += ["absent P / R", "`wrong_source` P / R", "set size, plain", "help / over-ask / over-step"]
    rows = []
    for m in entry["rows"]:
        a = m["asking"]
        rows.append(
            [
                Path(m["run"]).name,
                f"{cell(m['stored_coverage'])} / {cell(m['empirical_coverage'])}",
                f"{cell(m['top1'])} ({cell(m['top1_plain'])} / {cell(m['top1_relation'])}; "
                f"{cell(m.get('top1_relation_model'))})",
                pr(m["ambiguous"]),
                f"{m['unsure']['n']} ({m['unsure']['tagged_ambiguous']})",
                pr(m["absent"]),
                pr(m["wrong_source"]),
                m["mean_set_size_plain"],
                f"{cell(a['help_rate'])} / {cell(a['over_ask'])} / {cell(a['over_step'])}",
            ]
        )
    return table(cols, rows)


def main() -> None:
    from bench.harness import parser, write_json

    ap = parser(__doc__)
    ap.add_argument("data", type=Path)
    ap.add_argument("runs", type=Path, nargs="+")
    ap.add_argument("--coverage", type=float)
    args = ap.parse_args()
    rows = []
    for run in args.runs:
        rows.append(measure(run, args.data, args.cache_dir, args.coverage))
        print(run, line(rows[-1]))
    if args.json:
        write_json(args.json, args.label, {"rows": rows})


if __name__ == "__main__":
    main()
