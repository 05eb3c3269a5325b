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
from mtcm_viz.viz.dataset_view import _md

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


def blueprint():
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(name="scene", origin="scene"),
            rrb.Vertical(
                rrb.TextDocumentView(name="instruction", origin="instruction"),
                rrb.TimeSeriesView(name="metrics", origin="metrics"),
                rrb.DataframeView(name="samples", origin="samples",
                                  query=rrb.archetypes.DataframeQuery(timeline="sample")),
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
            rr.serve_web_viewer(connect_to=uri)
        rec.send_recording_name(f"{run['model']} on {Path(run['dataset']).name}/{run['split']}")
        rec.log("scene/candidates", rr.AnnotationContext(CANDIDATE_CLASSES), static=True)
        rec.log("scene/sources", rr.AnnotationContext(SOURCE_CLASSES), static=True)
        metrics = _Running()
        last_scene = None
        scenes = 0
        for step, i in enumerate(order):
            s, t = inf.ds.samples[i], tri[i]
            rec.set_time("sample", sequence=step)
            if s.scene.scene_id != last_scene:
                rec.log("scene/image", _encoded_image(rr, s.scene.image_path))
                last_scene = s.scene.scene_id
                scenes += 1
            _log_sample(rr, rec, i, s, t, scores, threshold)
            metrics.add(s, t, scores.likelihood[i], threshold)
            for k, v in metrics.values().items():
                if v is not None:
                    rec.log(f"metrics/{k}", rr.Scalars(v))
            if progress:
                progress(1)
        counts = {c: sum(1 for i in order if tri[i].category == c) for c in CATEGORIES}
        summary = {k: (v if v is not None else float("nan")) for k, v in metrics.values().items()}
        rec.send_property("run", rr.AnyValues(**run))
        rec.send_property("summary", rr.AnyValues(samples=len(order), scenes=scenes, **summary,
                                                  **{f"n_{c}": n for c, n in counts.items()}))
        rec.flush()
        rec.disconnect()
    return PredictSummary(sink.save, len(order), scenes, metrics.values(), counts)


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


def _encoded_image(rr, path: Path):
    data = path.read_bytes()
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return rr.EncodedImage(contents=data, media_type="image/png")
    if data[:3] == b"\xff\xd8\xff":
        return rr.EncodedImage(contents=data, media_type="image/jpeg")
    from PIL import Image

    buf = io.BytesIO()
    with Image.open(path) as im:
        im.convert("RGB").save(buf, format="PNG")
    return rr.EncodedImage(contents=buf.getvalue(), media_type="image/png")


def _log_sample(rr, rec, i: int, s: Sample, t: SampleTriage, scores: Scores, threshold: float) -> None:
    sc = s.scene
    lik = scores.likelihood[i]
    likely = lik >= threshold
    rec.log("scene/candidates", rr.Boxes2D(
        array=np.array([b.as_xywh() for b in sc.candidates], dtype=np.float32),
        array_format=rr.Box2DFormat.XYWH, class_ids=np.array(t.outcomes, dtype=np.uint16),
        radii=np.where(likely, LIKELY_RADIUS, UNLIKELY_RADIUS).astype(np.float32),
        labels=[f"{OUTCOMES[o]} {v:.2f}" for o, v in zip(t.outcomes, lik)],
        show_labels=False,
    ))
    src_probs = scores.source[i][t.top_candidate] if scores.source[i] is not None else None
    src_ids = []
    for k in range(len(sc.sources)):
        src_ids.append((1 if k == t.predicted_source else 0) + (2 if k == s.target_source else 0))
    rec.log("scene/sources", rr.Boxes2D(
        array=np.array([x.box.as_xywh() for x in sc.sources], dtype=np.float32),
        array_format=rr.Box2DFormat.XYWH, class_ids=np.array(src_ids, dtype=np.uint16),
        radii=np.array([-2.0 if c else -0.5 for c in src_ids], dtype=np.float32),
        labels=[f"{x.name} {src_probs[k]:.2f}" if src_probs is not None and k < len(src_probs) else x.name
                for k, x in enumerate(sc.sources)],
    ))
    src_name = lambda k: sc.sources[k].name if k is not None and k < len(sc.sources) else "-"
    rec.log("instruction", rr.TextDocument(_markdown(i, s, t, lik, threshold, src_name), media_type=rr.MediaType.MARKDOWN))
    nan = float("nan")
    rec.log("samples", rr.AnyValues(
        index=i, scene=sc.scene_id, instruction=s.instruction, category=t.category,
        tags=",".join(s.tags), target=-1 if s.target is None else s.target,
        target_likelihood=nan if t.target_likelihood is None else t.target_likelihood,
        top_likelihood=float(lik[t.top_candidate]),
        top_fp_likelihood=nan if t.top_fp_likelihood is None else t.top_fp_likelihood,
        top_candidate=t.top_candidate, correct=t.category in ("correct", "correct_reject"),
        predicted_source=src_name(t.predicted_source), target_source=src_name(s.target_source),
    ))
    rec.log(f"triage/{t.category}", rr.TextLog(f"#{i} {s.instruction}"))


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
    return f"### {_md(s.instruction)}\n\n| | |\n|---|---|\n{table}\n"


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
