"""How well ``mtcm-viz audit`` finds moved labels: precision at K (K = the instructions the data's ``label_noise``
tag marks, moved to another object of their image by ``dataset synth --label-noise``) and recall within the top
2K, from an audit's suspects.csv; with ``--train-out``, the audit's minutes against one ``train`` of the same
preset, run side by side here. The tags only measure.

The generator also writes, on purpose, training instructions that name a source their target is not in (its
``wrong_source`` tag, about 5 % of them): errors of the words, which an audit should find and does. Counted against
the moved labels they are false alarms, so the figures are given twice: over every row, and with those
instructions set aside (``*_known_aside``: the ranking of the moved labels among the rows whose truth is clean).

Usage: python -m bench audit DATA AUDIT_DIR [--audit-minutes M] [--train-out RUN --epochs N | --train-minutes M]
       [--json FILE --label NAME]
"""

from __future__ import annotations

import csv
import time
from pathlib import Path


def score(data: Path, suspects: Path) -> dict:
    """Precision at K and recall within 2K of the suspects ranking against the label_noise tags."""
    from mtcm_viz.data import load_split

    ds = load_split(data, "train")

    def keys(tag: str) -> set:
        return {(s.scene.scene_id, s.instruction, s.target) for s in ds.samples if tag in s.tags}

    moved = keys("label_noise")
    wrong_words = keys("wrong_source") - moved
    with open(suspects, encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    key = [(r["scene"], r["instruction"], int(r["annotated"])) for r in rows]
    hit = [x in moved for x in key]
    aside = [h for x, h in zip(key, hit) if x not in wrong_words]
    k = len(moved)
    kinds = {}
    for r, h in zip(rows[:k], hit[:k]):
        kinds.setdefault(r["kind"], [0, 0])
        kinds[r["kind"]][0] += 1
        kinds[r["kind"]][1] += h
    return {
        "instructions": len(rows),
        "moved": k,
        "precision_at_k": sum(hit[:k]) / k if k else None,
        "recall_at_2k": sum(hit[: 2 * k]) / k if k else None,
        "wrong_source_words": len(wrong_words),
        "precision_at_k_known_aside": sum(aside[:k]) / k if k else None,
        "recall_at_2k_known_aside": sum(aside[: 2 * k]) / k if k else None,
        "top_k_kinds": {kd: {"n": n, "moved": m} for kd, (n, m) in kinds.items()},
    }


def report(entry: dict) -> list[str]:
    """RESULTS.md's table of one stored result."""
    from bench.report import table

    kinds = ", ".join(f"{k} {v['n']} ({v['moved']} moved)" for k, v in entry.get("top_k_kinds", {}).items())
    row = [entry["instructions"], entry["moved"], entry["precision_at_k"], entry["recall_at_2k"]]
    row += [entry.get("precision_at_k_known_aside"), entry.get("recall_at_2k_known_aside")]
    row += [entry.get("audit_minutes"), entry.get("train_minutes"), entry.get("audit_over_train"), kinds]
    cols = [
        "instructions",
        "moved",
        "precision at K",
        "recall within 2K",
        "P@K, wrong-source words aside",
        "R@2K, aside",
    ]
    cols += ["audit minutes", "train minutes", "audit / train"]
    return table([*cols, "kinds in the top K"], [row])


def main() -> None:
    from bench.harness import parser, write_json

    ap = parser(__doc__)
    ap.add_argument("data", type=Path)
    ap.add_argument("audit", type=Path)
    ap.add_argument("--audit-minutes", type=float, help="the audit's wall time (its last line says it)")
    ap.add_argument("--train-out", type=Path, help="time one train of the same preset into this folder")
    ap.add_argument("--train-minutes", type=float, help="or: that train's wall time, measured beside the audit")
    ap.add_argument("--model", default="mtcm")
    ap.add_argument("--epochs", type=int)
    ap.add_argument("--image-encoder", default="efficientnet-lite0")
    args = ap.parse_args()
    res = score(args.data, args.audit / "suspects.csv")
    if args.train_out:
        from mtcm_viz.features.encoders import EncoderSpec
        from mtcm_viz.training.trainer import TrainOptions, train

        over = {"epochs": args.epochs} if args.epochs else {}
        t = time.perf_counter()
        enc = EncoderSpec(image_encoder=args.image_encoder)
        train(
            args.data,
            args.train_out,
            TrainOptions(model=args.model, train_overrides=over, encoders=enc, overwrite=True),
        )
        res["train_minutes"] = (time.perf_counter() - t) / 60
    if args.train_minutes is not None and "train_minutes" not in res:
        res["train_minutes"] = args.train_minutes
    if args.audit_minutes is not None:
        res["audit_minutes"] = args.audit_minutes
        if "train_minutes" in res:
            res["audit_over_train"] = args.audit_minutes / res["train_minutes"]
    print(
        f"{res['moved']} moved of {res['instructions']}: precision at K {res['precision_at_k']:.3f}, recall within 2K "
        f"{res['recall_at_2k']:.3f} (the generator's {res['wrong_source_words']} wrong-source instructions set aside: "
        f"{res['precision_at_k_known_aside']:.3f}, {res['recall_at_2k_known_aside']:.3f}); top-K kinds {res['top_k_kinds']}"
        + (f"; audit / train {res['audit_over_train']:.2f}" if "audit_over_train" in res else "")
    )
    if args.json:
        write_json(args.json, args.label, res)


if __name__ == "__main__":
    main()
