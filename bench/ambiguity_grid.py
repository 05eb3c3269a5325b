"""Triage's categories at the defaults over data the code was not written against: generator variations (seed,
layout, phrasing, image size) x models x training seeds, each trained with `mtcm-viz train DATA --model M` and
nothing else, measured as ``bench categories`` measures (the generator's tags only measure); then per model the
mean and the worst run of ``ambiguous`` precision / recall, the absent and ``wrong_source`` calls and coverage.

A run folder that holds a finished checkpoint is measured again, not trained again, and the JSON is written after
every run: a grid too long for one sitting goes on where the last stopped (a run stopped mid-way is trained again
from the start). ``--trained-only`` measures the runs trained so far and trains none: what a grid still
under way reports. With ``--json``, the rows an earlier sitting stored under the same ``--label`` stay in the
result (sittings need not share a disk) while they still stand: each row records the commit that measured it,
and a row stands only while the library and the measuring code are as at that commit and the data set is of
the same size; a run measured again replaces its row.

Usage: python -m bench ambiguity_grid --out DIR [--scenes 60] [--val-scenes 12] [--seeds 0 1 2]
       [--models mtcm mtcm-ctx] [--variations NAME ...] [--trained-only] [--json FILE --label NAME]
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from bench.harness import code_state, finished, parser, same_code, train_run, write_json

VARIATIONS = {  # name -> generator arguments, image scale
    "seed 21, bins, other phrasing": ({"seed": 21, "layout": "bins", "phrasing": "other"}, 1.0),
    "seed 22, named sources (wrs), other phrasing": ({"seed": 22, "layout": "wrs", "phrasing": "other"}, 1.0),
    "seed 23, bins, images 1.5x": ({"seed": 23, "layout": "bins", "phrasing": "default"}, 1.5),
}


def scaled(root: Path, factor: float) -> None:
    """Scale a PFN-PIC-layout folder's images and every box in its JSONL by ``factor``, in place."""
    from PIL import Image

    def box(b: dict) -> dict:
        return {k: round(v * factor, 1) for k, v in b.items()}

    for path in root.glob("*.jsonl"):
        lines = [json.loads(x) for x in path.read_text().splitlines() if x.strip()]
        for rec in lines:
            for o in rec["objects"]:
                o["bbox"] = box(o["bbox"])
            for s in rec.get("sources", []):
                s["bbox"] = box(s["bbox"])
        path.write_text("\n".join(json.dumps(x) for x in lines) + "\n")
    for img in (root / "image_file").glob("*.png"):
        im = Image.open(img)
        im.resize((round(im.width * factor), round(im.height * factor)), Image.BILINEAR).save(img)


def data_root(out: Path, name: str) -> Path:
    """Where the variation's data set lies under ``out``: a folder named by its seed ("data/seed21")."""
    return out / "data" / name.split(",")[0].replace(" ", "")


def data_for(out: Path, name: str, scenes: int, val_scenes: int) -> Path:
    """The variation's data set under ``out`` (generated once, into a folder renamed when it is complete: a job
    stopped while generating or scaling leaves no half-made set to be reused)."""
    import shutil

    from mtcm_viz.data.synth import generate

    gen, factor = VARIATIONS[name]
    root = data_root(out, name)
    if not root.is_dir():
        part = root.with_name(root.name + ".part")
        shutil.rmtree(part, ignore_errors=True)
        generate(part, scenes=scenes, val_scenes=val_scenes, **gen)
        if factor != 1.0:
            scaled(part, factor)
        part.rename(root)
    return root


MEASURED_BY = ("mtcm_viz", "mtcm_model", "bench/categories.py")  # the code a row's figures come from


def run_key(row: dict) -> tuple:
    return row["variation"], row["model"], row["seed"]


def carried(path: Path | None, label: str, size: dict) -> tuple[list[dict], list[str]]:
    """The rows stored under ``label`` in ``path`` that still stand (see the module's docstring), and the stored
    notes while any row stands (``--note`` replaces them); the rows that no longer stand are named."""
    if path is None or not path.is_file():
        return [], []
    kept, entry = [], json.loads(path.read_text()).get(label, {})
    for r in entry.get("rows", []):
        if all(r.get(k) == v for k, v in size.items()) and same_code(r.get("commit", ""), MEASURED_BY):
            kept.append(r)
        else:
            print(f"dropped (other code or data size than now): {r.get('run')} at {r.get('commit')}", flush=True)
    return kept, entry.get("notes", []) if kept else []


def summary(rows: list[dict]) -> dict:
    """Per model: mean and worst run of the figures the issue sets targets on."""
    out: dict = {}
    for model in sorted({r["model"] for r in rows}):
        mine = [r for r in rows if r["model"] == model]

        def stat(get, worst=np.min):
            vals = [v for v in (get(r) for r in mine) if v is not None]
            return {"mean": float(np.mean(vals)), "worst": float(worst(vals))} if vals else None

        out[model] = {
            "runs": len(mine),
            "ambiguous_precision": stat(lambda r: r["ambiguous"]["precision"]),
            "ambiguous_recall": stat(lambda r: r["ambiguous_recall_either"]),
            "absent_precision": stat(lambda r: r["absent"]["precision"]),
            "absent_recall": stat(lambda r: r["absent"]["recall"]),
            "wrong_source_precision": stat(lambda r: r["wrong_source"]["precision"]),
            "wrong_source_recall": stat(lambda r: r["wrong_source"]["recall"]),
            "coverage_gap": stat(lambda r: abs(r["empirical_coverage"] - r["stored_coverage"]), np.max),
            "top1_plain": stat(lambda r: r["top1_plain"]),
            "top1_relation": stat(lambda r: r["top1_relation"]),
            "top1_relation_model": stat(lambda r: r.get("top1_relation_model")),  # without the relation reading
        }
    return out


def by_variation(rows: list[dict]) -> list[list]:
    """Per variation and model, the mean over its training seeds of what the per-run rows hold (the JSON keeps
    every run)."""
    out = []
    for key in dict.fromkeys((r["variation"], r["model"]) for r in rows):
        mine = [r for r in rows if (r["variation"], r["model"]) == key]

        def mean(get) -> str:
            vals = [v for v in (get(r) for r in mine) if v is not None]
            return f"{np.mean(vals):.2f}" if vals else "–"

        pr = lambda k: f"{mean(lambda r: r[k]['precision'])} / {mean(lambda r: r[k]['recall'])}"
        out.append(
            [*key, len(mine), f"{mean(lambda r: r['stored_coverage'])} / {mean(lambda r: r['empirical_coverage'])}"]
            + [
                f"{mean(lambda r: r['top1_plain'])} / {mean(lambda r: r['top1_relation'])} "
                f"({mean(lambda r: r.get('top1_relation_model'))})",
                f"{mean(lambda r: r['ambiguous']['precision'])} / {mean(lambda r: r['ambiguous_recall_either'])}",
                f"{np.mean([r['unsure']['n'] for r in mine]):.0f}",
                pr("absent"),
            ]
            + [pr("wrong_source"), mean(lambda r: r["mean_set_size_plain"])]
            + [" / ".join(mean(lambda r, k=k: r["asking"][k]) for k in ("help_rate", "over_ask", "over_step"))]
        )
    return out


def report(entry: dict) -> list[str]:
    """RESULTS.md: per variation and model the mean over training seeds, then per model the mean and the worst
    run."""
    from bench.report import table

    head = ["variation", "model", "seeds", "coverage (stored / got)", "top-1 plain / relation (model alone)"]
    head += ["`ambiguous` P / R"]
    head += ["`unsure`"]
    head += ["absent P / R", "`wrong_source` P / R", "set size, plain", "help / over-ask / over-step"]
    lines = [*table(head, by_variation(entry["rows"])), ""]
    cell = lambda s: "–" if s is None else f"{s['mean']:.2f} ({s['worst']:.2f})"
    rows = [
        [m, s["runs"], *(cell(s[k]) for k in ("ambiguous_precision", "ambiguous_recall", "absent_precision"))]
        + [cell(s[k]) for k in ("absent_recall", "wrong_source_precision", "wrong_source_recall", "coverage_gap")]
        + [cell(s.get("top1_relation")), cell(s.get("top1_relation_model"))]
        for m, s in entry["summary"].items()
    ]
    cols = ["model", "runs", "ambiguous P", "R", "absent P", "R", "wrong_source P", "R", "coverage gap"]
    cols += ["top-1 relation", "model alone"]
    return [*lines, "Mean (worst run):", "", *table(cols, rows)]


def _entry_minutes(entry: dict, own: bool) -> dict:
    """Run folder -> training minutes of one stored result: its rows', and with ``own`` (the grid's own label;
    other results may hold a number there) its ``train_minutes`` map, which outlives a dropped row."""
    rows = {r["run"]: r["train_minutes"] for r in entry.get("rows", []) if r.get("train_minutes")}
    return entry.get("train_minutes", {}) | rows if own else rows


def _stored_minutes(path: Path | None, label: str) -> tuple[dict, dict]:
    """Run folder -> the training minutes a stored result measured, for the runs this sitting reuses: every
    result in the file that trained the folder (``label``'s own win), and ``label``'s own alone (kept in its
    entry, so that a row dropped now keeps its minutes)."""
    stored = json.loads(path.read_text()) if path is not None and path.is_file() else {}
    own = _entry_minutes(stored.get(label, {}), own=True)
    others: dict = {}
    for name, entry in stored.items():
        others |= _entry_minutes(entry, own=False) if name != label and isinstance(entry, dict) else {}
    return others | own, own


def main() -> None:
    from bench.categories import line, measure

    ap = parser(__doc__)
    ap.add_argument("--out", type=Path, default=Path("bench/out/ambiguity_grid"))
    ap.add_argument("--scenes", type=int, default=60)
    ap.add_argument("--val-scenes", type=int, default=12)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--models", nargs="+", default=["mtcm", "mtcm-ctx"])
    ap.add_argument("--variations", nargs="+", choices=sorted(VARIATIONS), default=list(VARIATIONS))
    ap.add_argument("--trained-only", action="store_true", help="measure the runs already trained, train none")
    args = ap.parse_args()
    size, commit = {"scenes": args.scenes, "val_scenes": args.val_scenes}, code_state(MEASURED_BY)
    (rows, notes), (before, own) = carried(args.json, args.label, size), _stored_minutes(args.json, args.label)
    for name in args.variations:
        if args.trained_only and not data_root(args.out, name).is_dir():
            continue
        data = data_for(args.out, name, args.scenes, args.val_scenes)
        for model in args.models:
            for seed in args.seeds:
                run = args.out / "runs" / f"{data.name}-{model}-s{seed}"
                if args.trained_only and not finished(run):
                    continue
                _, minutes = train_run(data, run, model=model, train_overrides={"seed": seed}, cache_dir=args.cache_dir)
                m = measure(run, data, args.cache_dir) | {"variation": name, "model": model, "seed": seed}
                m |= size | {"commit": commit}
                m["train_minutes"] = minutes or before.get(str(run), minutes)  # reused: as measured
                own[str(run)] = m["train_minutes"]
                rows = [r for r in rows if run_key(r) != run_key(m)] + [m]  # measured again: replaced
                print(run.name, line(m), flush=True)
                if args.json:  # after every run: a stopped grid keeps what it measured
                    kept = {"rows": rows, "summary": summary(rows), "notes": notes, "train_minutes": own}
                    write_json(args.json, args.label, kept)
    print(json.dumps(summary(rows), indent=1))


if __name__ == "__main__":
    main()
