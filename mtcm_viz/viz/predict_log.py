"""Log predictions to a Rerun recording: TP / FP / TN / FN boxes, sources, instruction, triage.

Entity tree (reads like the scene):
    scene/image          encoded PNG/JPEG, logged once per scene
    scene/candidates     all candidate boxes; class ids TP=0 TN=1 FP=2 FN=3 (static AnnotationContext)
    scene/sources        source boxes; class ids other=0 predicted=1 ground truth=2 both=3
    instruction          markdown: text, ground truth, prediction, likelihoods, category
    samples              per-sample values (for the Dataframe view): category, tags, likelihoods...
    triage/<category>    a text log entry only at the samples of that category
    metrics/*            running top-1, region-wise accuracy (all pairs) and source accuracy
on the ``sample`` timeline, one step per instruction, samples ordered by scene.
"""

from __future__ import annotations

import contextlib
import io
import signal
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Final

import numpy as np

from mtcm_viz.data.schema import Sample
from mtcm_viz.inference import Inference
from mtcm_viz.io import atomic_path
from mtcm_viz.scoring import Scores
from mtcm_viz.triage import CATEGORIES, ERROR_CATEGORIES, OUTCOMES, SampleTriage, categorize
from mtcm_viz.viz.dataset_view import md_escape

APP_ID: Final = "mtcm-viz"
CANDIDATE_CLASSES: Final = [  # the paper's Fig. 5 scheme
    (0, "TP", (0, 255, 0)),  # predicted likely, is the target: bright green
    (1, "TN", (0, 110, 40)),  # predicted unlikely, not the target: dark green
    (2, "FP", (255, 40, 40)),  # predicted likely, not the target: bright red
    (3, "FN", (140, 0, 0)),  # predicted unlikely, is the target: dark red
]
SOURCE_CLASSES: Final = [
    (0, "source", (160, 160, 160)),
    (1, "predicted source", (40, 120, 255)),
    (2, "ground-truth source", (255, 200, 0)),
    (3, "predicted = ground truth", (0, 220, 255)),
]
LIKELY_RADIUS: Final = -3.0  # UI points: predicted-positive boxes thick
UNLIKELY_RADIUS: Final = -1.0  # predicted-negative boxes thin (the viewer has no dotted lines)


@dataclass
class Sink:
    """Where the recording goes: a file (written atomically), a spawned viewer, a gRPC URL, the web."""

    save: Path | None = None
    spawn: bool = False
    connect: str | None = None
    serve_web: bool = False


@dataclass
class PredictSummary:
    path: Path | None
    logged: int
    scenes: int
    metrics: dict[str, float | None]
    categories: dict[str, int]
    stream: object | None = None  # the RecordingStream still serving (--serve-web)


def blueprint():
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(name="scene", origin="scene"),
            rrb.Vertical(
                rrb.TextDocumentView(name="instruction", origin="instruction"),
                rrb.TimeSeriesView(name="metrics", origin="metrics"),
                # no explicit DataframeQuery: building one imports pandas (~0.5 s); the only
                # timeline in the file is `sample`, which the view then uses
                rrb.DataframeView(name="samples", origin="samples"),
                row_shares=[2, 1, 2],
            ),
            column_shares=[3, 2],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed"),
    )


def triage_all(inf: Inference, scores: Scores, threshold: float) -> list[SampleTriage]:
    return [categorize(scores.likelihood[i], s.target, threshold, candidate_sources=s.scene.candidate_sources,
                       target_source=s.target_source, source_probs=scores.source[i])
            for i, s in enumerate(inf.ds.samples)]


def log_predictions(inf: Inference, scores: Scores, sink: Sink, *, threshold: float = 0.5,
                    only_errors: bool = False, properties: dict[str, str] | None = None,
                    progress: Callable[[int], None] | None = None) -> PredictSummary:
    """Write one recording for the run; returns where it went and its summary numbers."""
    import rerun as rr

    tri = triage_all(inf, scores, threshold)
    chosen = [i for i, t in enumerate(tri) if not only_errors or t.category in ERROR_CATEGORIES]
    scene_rank = {id(sc): k for k, sc in enumerate(inf.ds.scenes)}
    order = sorted(chosen, key=lambda i: (scene_rank[id(inf.ds.samples[i].scene)], i))  # by scene
    run = {"checkpoint": str(inf.ck.path), "model": inf.ck.model_config.model, "dataset": str(inf.ds.root),
           "split": inf.ds.split, "lang": inf.ds.lang, "data_hash": inf.ds.content_hash,
           "threshold": str(threshold), "only_errors": str(only_errors), **(properties or {})}
    rec_id = f"predict-{inf.ds.content_hash}-{inf.ck.model_config.model}"
    with _target(sink) as tmp:
        rec = rr.RecordingStream(APP_ID, recording_id=rec_id)
        if tmp is not None:
            rec.save(tmp, default_blueprint=blueprint())
        elif sink.spawn:
            rec.spawn(default_blueprint=blueprint())
        elif sink.connect:
            rec.connect_grpc(sink.connect, default_blueprint=blueprint())
        else:
            uri = rec.serve_grpc(default_blueprint=blueprint())
            rr.serve_web_viewer(connect_to=uri, open_browser=False)
        rec.send_recording_name(f"{run['model']} on {Path(run['dataset']).name}/{run['split']}")
        rec.log("scene/candidates", rr.AnnotationContext(CANDIDATE_CLASSES), static=True)
        rec.log("scene/sources", rr.AnnotationContext(SOURCE_CLASSES), static=True)
        metrics = _Running()
        cols = _Columns()
        last_scene = None
        scenes = 0
        for step, i in enumerate(order):
            s, t = inf.ds.samples[i], tri[i]
            if s.scene.scene_id != last_scene:
                cols.image(step, s.scene.image_path)
                last_scene = s.scene.scene_id
                scenes += 1
            cols.add(step, i, s, t, scores, threshold)
            metrics.add(s, t, scores.likelihood[i], threshold)
            cols.metrics(step, metrics.values())
            if progress:
                progress(1)
        cols.send(rr, rec)
        counts = {c: sum(1 for i in order if tri[i].category == c) for c in CATEGORIES}
        summary = {k: (v if v is not None else float("nan")) for k, v in metrics.values().items()}
        rec.send_property("run", rr.AnyValues(**run))
        rec.send_property("summary", rr.AnyValues(samples=len(order), scenes=scenes, **summary,
                                                  **{f"n_{c}": n for c, n in counts.items()}))
        rec.flush()
        if not sink.serve_web:  # a served recording lives as long as the stream: the caller holds it
            rec.disconnect()
    return PredictSummary(sink.save, len(order), scenes, metrics.values(), counts,
                          stream=rec if sink.serve_web else None)


@contextlib.contextmanager
def _target(sink: Sink):
    """A temporary file for --save (renamed when complete); SIGTERM cleans up like Ctrl-C."""
    if sink.save is None:
        yield None
        return

    def on_term(signum, frame):
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, on_term)
    try:
        with atomic_path(sink.save) as tmp:
            yield tmp
    finally:
        signal.signal(signal.SIGTERM, old)


def _encoded_image(path: Path) -> tuple[bytes, str]:
    data = path.read_bytes()
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return data, "image/png"
    if data[:3] == b"\xff\xd8\xff":
        return data, "image/jpeg"
    from PIL import Image

    buf = io.BytesIO()
    with Image.open(path) as im:
        im.convert("RGB").save(buf, format="PNG")
    return buf.getvalue(), "image/png"


class _Columns:
    """Everything a run logs, gathered per entity and sent with one ``send_columns`` each."""

    def __init__(self) -> None:
        self.img_steps: list[int] = []
        self.img_blobs: list[bytes] = []
        self.img_types: list[str] = []
        self.steps: list[int] = []
        self.cand: dict[str, list] = {k: [] for k in ("centers", "half_sizes", "class_ids", "radii", "labels", "n")}
        self.src: dict[str, list] = {k: [] for k in ("centers", "half_sizes", "class_ids", "radii", "labels", "n")}
        self.text: list[str] = []
        self.values: dict[str, list] = {}
        self.triage: dict[str, tuple[list[int], list[str]]] = {}
        self.metric: dict[str, tuple[list[int], list[float]]] = {}

    def image(self, step: int, path: Path) -> None:
        blob, media = _encoded_image(path)
        self.img_steps.append(step)
        self.img_blobs.append(blob)
        self.img_types.append(media)

    @staticmethod
    def _boxes(into: dict[str, list], xywh: np.ndarray, class_ids, radii, labels) -> None:
        into["centers"].append(xywh[:, :2] + xywh[:, 2:] / 2)
        into["half_sizes"].append(xywh[:, 2:] / 2)
        into["class_ids"].append(np.asarray(class_ids, dtype=np.uint16))
        into["radii"].append(np.asarray(radii, dtype=np.float32))
        into["labels"].extend(labels)
        into["n"].append(len(xywh))

    def add(self, step: int, i: int, s: Sample, t: SampleTriage, scores: Scores, threshold: float) -> None:
        sc = s.scene
        lik = scores.likelihood[i]
        self.steps.append(step)
        self._boxes(self.cand, np.array([b.as_xywh() for b in sc.candidates], dtype=np.float32), t.outcomes,
                    np.where(lik >= threshold, LIKELY_RADIUS, UNLIKELY_RADIUS),
                    [f"{OUTCOMES[o]} {v:.2f}" for o, v in zip(t.outcomes, lik)])
        src_probs = scores.source[i][t.top_candidate] if scores.source[i] is not None else None
        src_ids = [(1 if k == t.predicted_source else 0) + (2 if k == s.target_source else 0)
                   for k in range(len(sc.sources))]
        self._boxes(self.src, np.array([x.box.as_xywh() for x in sc.sources], dtype=np.float32), src_ids,
                    [-2.0 if c else -0.5 for c in src_ids],
                    [f"{x.name} {src_probs[k]:.2f}" if src_probs is not None and k < len(src_probs) else x.name
                     for k, x in enumerate(sc.sources)])

        def src_name(k):
            return sc.sources[k].name if k is not None and k < len(sc.sources) else "-"

        self.text.append(_markdown(i, s, t, lik, threshold, src_name))
        nan = float("nan")
        row = dict(
            index=i, scene=sc.scene_id, instruction=s.instruction, category=t.category,
            tags=",".join(s.tags), target=-1 if s.target is None else s.target,
            target_likelihood=nan if t.target_likelihood is None else t.target_likelihood,
            top_likelihood=float(lik[t.top_candidate]),
            top_fp_likelihood=nan if t.top_fp_likelihood is None else t.top_fp_likelihood,
            top_candidate=t.top_candidate, correct=t.category in ("correct", "correct_reject"),
            predicted_source=src_name(t.predicted_source), target_source=src_name(s.target_source),
        )
        for k, v in row.items():
            self.values.setdefault(k, []).append(v)
        steps, texts = self.triage.setdefault(t.category, ([], []))
        steps.append(step)
        texts.append(f"#{i} {s.instruction}")

    def metrics(self, step: int, values: dict[str, float | None]) -> None:
        for k, v in values.items():
            if v is not None:
                steps, vals = self.metric.setdefault(k, ([], []))
                steps.append(step)
                vals.append(v)

    def send(self, rr, rec) -> None:
        seq = lambda steps: [rr.TimeColumn("sample", sequence=steps)]
        if self.img_steps:
            rec.send_columns("scene/image", indexes=seq(self.img_steps),
                             columns=rr.EncodedImage.columns(blob=self.img_blobs, media_type=self.img_types))
        if not self.steps:
            return
        for entity, d in (("scene/candidates", self.cand), ("scene/sources", self.src)):
            rec.send_columns(entity, indexes=seq(self.steps), columns=rr.Boxes2D.columns(
                centers=np.concatenate(d["centers"]), half_sizes=np.concatenate(d["half_sizes"]),
                class_ids=np.concatenate(d["class_ids"]), radii=np.concatenate(d["radii"]),
                labels=d["labels"]).partition(d["n"]))
        rec.send_columns("instruction", indexes=seq(self.steps), columns=rr.TextDocument.columns(
            text=self.text, media_type=[rr.MediaType.MARKDOWN] * len(self.text)))
        rec.send_columns("samples", indexes=seq(self.steps), columns=rr.AnyValues.columns(**self.values))
        for cat, (steps, texts) in self.triage.items():
            rec.send_columns(f"triage/{cat}", indexes=seq(steps), columns=rr.TextLog.columns(text=texts))
        for k, (steps, vals) in self.metric.items():
            rec.send_columns(f"metrics/{k}", indexes=seq(steps), columns=rr.Scalars.columns(scalars=vals))


def _markdown(i, s: Sample, t: SampleTriage, lik, threshold, src_name) -> str:
    likely = [k for k in np.argsort(-lik) if lik[k] >= threshold]
    gt = "absent from the scene" if s.target is None else f"candidate {s.target} (source {src_name(s.target_source)})"
    pred = (", ".join(f"{k} ({lik[k]:.2f})" for k in likely) or "none likely")
    rows = [("category", f"**{t.category}**"), ("dataset tags", ", ".join(s.tags) or "-"),
            ("ground truth", gt), ("likely candidates", pred),
            ("target likelihood", "-" if t.target_likelihood is None else f"{t.target_likelihood:.3f}"),
            ("top false positive", "-" if t.top_fp_likelihood is None else f"{t.top_fp_likelihood:.3f}"),
            ("predicted source", src_name(t.predicted_source)), ("threshold", f"{threshold:g}"),
            ("sample", f"#{i}, scene `{s.scene.scene_id}`, line {s.line}")]
    table = "\n".join(f"| {k} | {v} |" for k, v in rows)
    return f"### {md_escape(s.instruction)}\n\n| | |\n|---|---|\n{table}\n"


class _Running:
    """Running top-1, region-wise accuracy over all pairs seen, and source accuracy."""

    def __init__(self) -> None:
        self.top1 = [0, 0]
        self.pairs = [0, 0]
        self.src = [0, 0]

    def add(self, s: Sample, t: SampleTriage, lik: np.ndarray, threshold: float) -> None:
        if s.target is not None:
            self.top1[0] += int(t.top1_correct)
            self.top1[1] += 1
            if t.predicted_source is not None and s.target_source is not None:
                self.src[0] += int(t.predicted_source == s.target_source)
                self.src[1] += 1
        self.pairs[0] += sum(1 for o in t.outcomes if o in (0, 1))
        self.pairs[1] += len(t.outcomes)

    def values(self) -> dict[str, float | None]:
        r = lambda a: a[0] / a[1] if a[1] else None
        return {"top1": r(self.top1), "region_accuracy": r(self.pairs), "source_accuracy": r(self.src)}
