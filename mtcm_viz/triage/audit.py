"""Label errors of a training split, found out of sample (``mtcm-viz audit``).

No model can judge a label it was trained on: it has memorised it. So the training images are split into K folds
(by image: no scene is on both sides), a model is trained on K - 1 of them and predicts the held-out fold, until
every training instruction has a prediction from a model that never saw its scene (cross-fitting, as confident
learning does for classification: Northcutt et al., JAIR 2021; FiftyOne's mistakenness). Each instruction is
then scored by how much more the out-of-sample model believes another candidate than the annotated one:

    score = 1 - p(annotated) / max(p(annotated), p(suggested)),  suggested = the most likely other candidate,

with p the fold model's calibrated region-wise likelihoods (each fold model is calibrated on its own calibration
split, carved from its training folds). It is the candidate sets' own nonconformity score of the annotated
candidate (``mtcm_viz.reliability.conformal``, "ratio"): 0 when the annotated object is the most likely one, near 1 when
another fits the words far better, at any scale of the likelihoods (a hard scene lowers them all). Ranked by it,
ties by the annotated likelihood, lowest first (cleanlab's self-confidence). A kind says what the row looks like:

- ``duplicate``: the same words (case, spaces and punctuation aside) annotated to different objects of one image;
- ``no_fit``: the best likelihood is below the fold model's absent cut (what 99 % of its calibration instructions
  with a target reach): the words fit nothing in the scene;
- ``wrong_source``: the source reader, sure as far as it proved reliable on the calibration split, names a source
  the annotated object is not in;
- ``other_object``: another candidate is more likely than the annotated one;
- ``ok``: none of these.

A fold is trained like ``train`` (same presets, features cache and seeds) into ``OUT/fold<k>``; its held-out
predictions go to ``OUT/fold<k>/heldout.json`` when it is done, so a stopped audit resumes at the fold it was in.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import os
import shutil
import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np

from mtcm_viz.data import load_split
from mtcm_viz.data.schema import Dataset
from mtcm_viz.defaults import AUDIT_FOLDS, AUDIT_TOP
from mtcm_viz.errors import UserError
from mtcm_viz.inference import prepare_inference
from mtcm_viz.inputs import score_all
from mtcm_viz.io import CONFIG_FILE, write_text_atomic
from mtcm_viz.training.trainer import TrainOptions, train
from mtcm_viz.words.wording import words

KINDS: Final = ("other_object", "no_fit", "wrong_source", "duplicate", "ok")


HELDOUT: Final = "heldout.json"  # a fold's out-of-sample predictions, written when the fold is done
SUSPECTS: Final = "suspects.csv"
RECORDING: Final = "audit.rrd"
COLUMNS: Final = (
    "rank",
    "scene",
    "instruction",
    "annotated",
    "suggested",
    "p_annotated",
    "p_suggested",
    "kind",
    "score",
    "fold",
    "line",
    "action",
)
ACTIONS: Final = ("", "keep", "drop", "relabel")


@dataclass
class AuditResult:
    """What an audit wrote and how long it took."""

    out: Path
    rows: list[dict[str, Any]]  # most suspect first
    folds: int
    seconds: float
    fold_seconds: list[float]
    resumed: int = 0  # folds read back from a previous run
    preds: list[dict[str, Any]] = dataclasses.field(default_factory=list)  # each fold's held-out predictions
    ds: Dataset | None = None  # the train split audited

    @property
    def folds_seconds(self) -> float | None:
        """What training and predicting every fold took, folds resumed from earlier runs included (None when a
        fold was written by a version that did not record it)."""
        times = [p.get("seconds") for p in self.preds]
        return float(sum(times)) if times and all(isinstance(t, (int, float)) for t in times) else None


def scene_folds(n_scenes: int, k: int, seed: int) -> np.ndarray:
    """Fold of each training image: a seeded permutation dealt round-robin (fold sizes differ by at most one)."""
    order = np.random.default_rng([seed, 11]).permutation(n_scenes)
    folds = np.empty(n_scenes, dtype=np.int64)
    folds[order] = np.arange(n_scenes) % k
    return folds


def check_folds(ds: Dataset, k: int) -> None:
    """A one-line error when the split cannot be cut into ``k`` folds of whole images."""
    if not isinstance(k, int) or k < 2:
        raise UserError(f"--folds must be at least 2, got {k}")
    if len(ds.scenes) < 2 * k:
        raise UserError(
            f"{ds.root}: the train split has {len(ds.scenes)} images, too few for {k} folds (each fold needs at "
            f"least one image to hold out and one more to calibrate on); use --folds {max(2, len(ds.scenes) // 2)} "
            "or fewer"
        )


def normalised(text: str) -> str:
    """Words as the duplicate test compares them: as an uncased encoder reads them (``wording.words``: case,
    punctuation and accents dropped)."""
    return " ".join(words(text))


def _fold_predictions(fold_dir: Path, data: Path, samples: np.ndarray, cache_dir: Path | None) -> dict[str, Any]:
    """The fold model's calibrated likelihoods (and source readings) on the held-out samples, with the cuts."""
    inf = prepare_inference(fold_dir, data, split="train", cache_dir=cache_dir)
    cal = inf.calibration
    sc = score_all(inf.model, inf.fs, device=inf.device, samples=samples)
    read = inf.calibrated(sc, samples)  # as predict reads them: the relation reading, then Platt
    conformal = cal.sets
    sure = cal.named_source_confidence if cal.reads_sources else None
    return {
        "samples": [int(s) for s in samples],
        "likelihood": [[round(float(v), 6) for v in lik] for lik in read.likelihood],
        "named_source": [[round(float(v), 6) for v in p] for p in sc.named_source] if sc.named_source else None,
        "absent_cut": conformal.absent_cut() if conformal is not None else None,
        "source_confidence": sure,
        "reads_sources": bool(cal.reads_sources),
        "threshold": float(cal.threshold),
        "model": inf.model_label,
    }


def _kind(p: np.ndarray, a: int, b: int, dup: bool, pred: dict[str, Any], k: int, named: list | None, src: int) -> str:
    if dup:
        return "duplicate"
    cut = pred["absent_cut"]
    if cut is not None and float(p.max()) < cut:
        return "no_fit"
    if named is not None and pred["reads_sources"]:
        reading = np.asarray(named[k])
        sure = pred["source_confidence"]
        if sure is not None and float(reading.max()) >= sure and int(reading.argmax()) != src:
            return "wrong_source"
    if b != a and p[b] > p[a]:  # b: the most likely other candidate
        return "other_object"
    return "ok"


def suspect_rows(ds: Dataset, folds: np.ndarray, preds: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per training instruction with a target, most suspect first (``score`` descending)."""
    texts: dict[tuple[str, str], set[int]] = defaultdict(set)
    for s in ds.samples:
        if s.target is not None:
            texts[(s.scene.scene_id, normalised(s.instruction))].add(s.target)
    scene_of = _sample_scenes(ds)
    rows = []
    for f, pred in enumerate(preds):
        named = pred.get("named_source")
        for k, (i, lik) in enumerate(zip(pred["samples"], pred["likelihood"])):
            s = ds.samples[i]
            if s.target is None:
                continue
            p, a = np.asarray(lik, dtype=np.float64), s.target
            others = [j for j in range(len(p)) if j != a]
            b = max(others, key=lambda j: p[j]) if others else a
            dup = len(texts[(s.scene.scene_id, normalised(s.instruction))]) > 1
            rows.append(
                {
                    "scene": s.scene.scene_id,
                    "instruction": s.instruction,
                    "annotated": a,
                    "suggested": b,
                    "p_annotated": round(float(p[a]), 4),
                    "p_suggested": round(float(p[b]), 4),
                    "kind": _kind(p, a, b, dup, pred, k, named, int(s.target_source)),
                    "score": round(1.0 - float(p[a]) / max(float(p[a]), float(p[b]), 1e-12), 4),
                    "fold": f,
                    "line": s.line,
                    "action": "",
                    "_sample": i,
                    "_scene": scene_of[i],
                }
            )
    assert all(folds[r["_scene"]] == r["fold"] for r in rows)
    rows.sort(key=lambda r: (-r["score"], r["p_annotated"], r["_sample"]))
    for n, r in enumerate(rows, start=1):
        r["rank"] = n
    return rows


def write_suspects(path: Path, rows: list[dict[str, Any]]) -> Path:
    """DIR/suspects.csv: every row, COLUMNS only, written atomically."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(COLUMNS), extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    return write_text_atomic(path, buf.getvalue())


def _inside(out: Path, data: Path) -> bool:
    """Whether ``out`` is the folder ``data`` or lies inside it (links resolved)."""
    return out.resolve() == data.resolve() or data.resolve() in out.resolve().parents


def check_out(out: Path, data: Path, resume: bool) -> None:
    """Refuse an --out that holds an audit unless resuming, and one inside DATA."""
    out, data = Path(out), Path(data)
    if _inside(out, data):
        raise UserError(f"--out {out}: inside the data set {data}; choose a folder outside it")
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not resume:
        raise UserError(f"--out {out}: holds an audit or other files (continue a stopped audit with --resume)")


def audit(
    data: Path,
    out: Path,
    opts: TrainOptions,
    *,
    folds: int = AUDIT_FOLDS,
    resume: bool = False,
    on_fold: Callable[[int, int, float, float | None], None] | None = None,
    progress=None,
) -> AuditResult:
    """Cross-fit ``folds`` models over DATA's training images and write OUT/suspects.csv (every training
    instruction with a target, most suspect first). ``on_fold(done, folds, seconds, eta)`` after each fold
    (``eta``: the seconds left, from the folds trained in this call); ``progress``: ``train``'s progress bars."""
    t0 = time.perf_counter()
    check_out(out, data, resume)
    ds = load_split(data, "train", lang=opts.lang)
    check_folds(ds, folds)
    seed = int(opts.train_overrides.get("seed", 0))
    fold_of = scene_folds(len(ds.scenes), folds, seed)
    sample_fold = np.array([fold_of[k] for k in _sample_scenes(ds)])
    out.mkdir(parents=True, exist_ok=True)
    _check_plan(out, ds, folds, seed, resume)
    preds, spent, resumed = [], [], 0
    for f in range(folds):
        fold_dir = out / f"fold{f}"
        done = fold_dir / HELDOUT
        if resume and done.is_file():
            preds.append(json.loads(done.read_text(encoding="utf-8")))
            resumed += 1
        else:
            t = time.perf_counter()
            excluded = tuple(int(k) for k in np.flatnonzero(fold_of == f))
            going_on = resume and (fold_dir / CONFIG_FILE).is_file()
            fold_opts = dataclasses.replace(
                opts, exclude_scenes=excluded, resume=going_on, overwrite=not going_on, rrd=None
            )
            train(data, fold_dir, fold_opts, progress=progress)
            pred = _fold_predictions(fold_dir, data, np.flatnonzero(sample_fold == f), opts.cache_dir)
            pred["seconds"] = round(time.perf_counter() - t, 1)  # a resumed audit still knows what each fold took
            write_text_atomic(done, json.dumps(pred))
            preds.append(pred)
            spent.append(pred["seconds"])
        if on_fold:
            left = folds - f - 1
            on_fold(f + 1, folds, time.perf_counter() - t0, float(np.mean(spent)) * left if spent else None)
    rows = suspect_rows(ds, fold_of, preds)
    write_suspects(out / SUSPECTS, rows)
    return AuditResult(out, rows, folds, time.perf_counter() - t0, spent, resumed, preds, ds)


def _sample_scenes(ds: Dataset) -> list[int]:
    rank = {id(sc): k for k, sc in enumerate(ds.scenes)}
    return [rank[id(s.scene)] for s in ds.samples]


def _check_plan(out: Path, ds: Dataset, folds: int, seed: int, resume: bool) -> None:
    """OUT/audit.json records the data and the folds; resuming with others is refused."""
    plan = {"train_hash": ds.content_hash, "folds": folds, "seed": seed}
    path = out / "audit.json"
    if resume and path.is_file():
        held = json.loads(path.read_text(encoding="utf-8"))
        for key, v in plan.items():
            if held.get(key) != v:
                raise UserError(
                    f"{out}: the audit there has {key} {held.get(key)!r}, not {v!r}: resume it with the same data, "
                    "--folds and --seed, or choose another --out"
                )
        return
    write_text_atomic(path, json.dumps(plan, indent=1))


@dataclass
class FixReport:
    """What ``fix_dataset`` applied."""

    out: Path
    kept: int
    dropped: int
    relabelled: int
    rows: int  # reviewed rows read


def _reviewed(path: Path) -> list[tuple[int, dict[str, str]]]:
    """(row number, row) of the reviewed CSV's rows with an action; one-line errors naming the row."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise UserError(f"{path}: cannot read the reviewed CSV ({e})") from None
    reader = csv.DictReader(io.StringIO(text))
    need = {"scene", "instruction", "annotated", "suggested", "action"}
    missing = sorted(need - set(reader.fieldnames or ()))
    if missing:
        raise UserError(f"{path}: row 1: missing column(s) {', '.join(missing)} (write them as audit does)")
    out = []
    for n, row in enumerate(reader, start=2):
        action = (row.get("action") or "").strip().lower()
        if action not in ACTIONS:
            raise UserError(f"{path}: row {n}: action {row['action']!r} is not one of keep, drop, relabel (or empty)")
        if not action:  # not reviewed: kept as it is, not counted
            continue
        for key in {"drop": ("annotated",), "relabel": ("annotated", "suggested")}.get(action, ()):
            if not (row.get(key) or "").strip().isdigit():
                raise UserError(f"{path}: row {n}: {key} {row.get(key)!r} is not a candidate number")
        out.append((n, {**row, "action": action}))
    return out


def fix_dataset(data: Path, reviewed: Path, out: Path, *, lang: str = "en") -> FixReport:
    """A new PFN-PIC-layout folder OUT: DATA with the reviewer's drops and relabels applied to its train split
    (the other files copied, the images hard-linked where the file system allows, else copied; DATA is never
    written). Written beside OUT and renamed into place when complete. Tags stay as they were."""
    data, out = Path(data), Path(out)
    if _inside(out, data):
        raise UserError(f"--out {out}: is or lies inside {data}; the fixed data set goes to a folder of its own")
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise UserError(f"--out {out}: exists and is not an empty folder")
    train_path = data / f"{lang}.train.jsonl"
    if not train_path.is_file():
        raise UserError(f"{data}: no {train_path.name}")
    lines = train_path.read_text(encoding="utf-8").splitlines()
    records = [json.loads(ln) if ln.strip() else None for ln in lines]
    by_image = {r["image_file"]: k for k, r in enumerate(records) if r is not None}
    moves, counts = [], {"keep": 0, "drop": 0, "relabel": 0}
    rows = _reviewed(reviewed)
    for n, row in rows:
        counts[row["action"]] += 1
        if row["action"] == "keep":
            continue
        k = by_image.get(row["scene"])
        objs = records[k]["objects"] if k is not None else []
        a = int(row["annotated"])
        text = row["instruction"].strip()
        if k is None or a >= len(objs) or text not in [t.strip() for t in objs[a].get("instructions", [])]:
            raise UserError(
                f"{reviewed}: row {n}: no instruction {text!r} annotated to candidate {a} of {row['scene']!r} in "
                f"{train_path}"
            )
        b = int(row["suggested"]) if row["action"] == "relabel" else None
        if b is not None and (b >= len(objs) or b == a):
            raise UserError(f"{reviewed}: row {n}: suggested candidate {b} is not another object of {row['scene']!r}")
        moves.append((k, a, text, b))
    for k, a, text, b in moves:
        _move(records[k]["objects"], a, text, b)
    partial = out.with_name(f".{out.name}.{os.getpid()}.partial")
    shutil.rmtree(partial, ignore_errors=True)
    try:
        shutil.copytree(data, partial, copy_function=_link_or_copy)
        fixed = "\n".join(json.dumps(r, ensure_ascii=False) if r is not None else "" for r in records) + "\n"
        (partial / train_path.name).unlink()
        (partial / train_path.name).write_text(fixed, encoding="utf-8")
        if out.is_dir():
            out.rmdir()
        partial.rename(out)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    return FixReport(out, counts["keep"], counts["drop"], counts["relabel"], len(rows))


def _move(objs: list[dict[str, Any]], a: int, text: str, b: int | None) -> None:
    """Take instruction ``text`` (and its tags) off object ``a``; give it to object ``b`` (None: drop it)."""
    src = objs[a]
    k = [t.strip() for t in src["instructions"]].index(text)
    tags = src.get("instruction_tags")
    src["instructions"].pop(k)
    moved_tags = tags.pop(k) if isinstance(tags, list) and len(tags) > k else None
    if b is None:
        return
    dst = objs[b]
    dst.setdefault("instructions", []).append(text)
    if moved_tags is not None or "instruction_tags" in dst:
        dst_tags = dst.setdefault("instruction_tags", [[] for _ in dst["instructions"][:-1]])
        dst_tags.append(list(moved_tags or []))


def _link_or_copy(src: str, dst: str) -> str:
    """Images hard-linked (they are never rewritten), falling back to a copy; every other file copied, so that
    editing the new data set's files never edits DATA's."""
    if "image_file" in Path(src).parts:
        try:
            os.link(src, dst)
            return dst
        except OSError:
            pass
    shutil.copy2(src, dst)
    return dst


def audit_recording(
    res: AuditResult, data: Path, path: Path, *, top: int = AUDIT_TOP, cache_dir: Path | None = None
) -> Path:
    """OUT/audit.rrd: the ``top`` suspects in ``predict``'s layout (the scene, the annotated target as the ground
    truth and the candidate the fold model prefers, the instruction), each with its own fold model's likelihoods
    and threshold, and one table per kind (its rows say the score, annotated and suggested). Written atomically;
    ``mtcm-viz triage`` reads it."""
    from mtcm_viz.inputs import Scores
    from mtcm_viz.triage.samples import categorize
    from mtcm_viz.viz.predict_log import log_predictions
    from mtcm_viz.viz.stream import Sink

    ds = res.ds if res.ds is not None else load_split(data, "train")
    by_sample = {}
    for pred in res.preds:
        named = pred.get("named_source")
        for k, i in enumerate(pred["samples"]):
            by_sample[i] = (pred, np.asarray(pred["likelihood"][k], dtype=np.float32), named[k] if named else None)
    chosen = [r for r in res.rows if r["kind"] != "ok"][:top] or res.rows[:top]
    samples = [ds.samples[r["_sample"]] for r in chosen]
    sub = ds.subset(samples, ds.content_hash)
    liks = [by_sample[r["_sample"]][1] for r in chosen]
    named = [by_sample[r["_sample"]][2] for r in chosen]
    has_named = all(n is not None for n in named)
    scores = Scores(liks, [None] * len(chosen), named_source=[np.asarray(n) for n in named] if has_named else None)
    tri = []
    for s, r, lik, n in zip(samples, chosen, liks, named):
        pred = by_sample[r["_sample"]][0]
        tri.append(
            categorize(
                lik,
                s.target,
                pred["threshold"],
                candidate_sources=s.scene.candidate_sources,
                candidate_boxes=[b.as_xywh() for b in s.scene.candidates],
                named_source=np.asarray(n) if n is not None else None,
                read_sources=pred["reads_sources"],
                source_confidence=pred["source_confidence"],
                words=s.instruction,
            )
        )
    tabs: dict[str, dict[int, str]] = {k: {} for k in KINDS if k != "ok"}
    for k, r in enumerate(chosen):
        if r["kind"] in tabs:
            tabs[r["kind"]][k] = (
                f"rank {r['rank']}, score {r['score']:.2f}: annotated #{r['annotated']} ({r['p_annotated']:.2f}), "
                f"suggested #{r['suggested']} ({r['p_suggested']:.2f}), fold {r['fold']}: {r['instruction']}"
            )
    first = res.preds[0]
    run = {
        "checkpoint": str(res.out / "fold*"),
        "model": f"{first['model']} (audit, {res.folds} folds, out of sample)",
        "dataset": str(ds.root),
        "split": "train",
        "lang": ds.lang,
        "data_hash": ds.content_hash,
        "threshold": str(first["threshold"]),
        "only_errors": "False",
        "audit": "True",
    }
    log_predictions(sub, scores, tri, Sink(save=path), run=run, threshold=first["threshold"], tabs=tabs)
    return path
