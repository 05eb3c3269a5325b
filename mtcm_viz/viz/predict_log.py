"""Log predictions to a Rerun recording: TP / FP / TN / FN boxes, sources, instruction, triage.

The entity tree and the sample row are declared in ``viz/schema.py``; samples are logged on the
``sample`` timeline, one step per instruction, ordered by scene. This module takes plain results
(likelihoods and their triage) and knows nothing of models.
"""

from __future__ import annotations

import io
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Final

import numpy as np

from mtcm_viz.data.schema import Dataset, Sample
from mtcm_viz.inputs import Scores
from mtcm_viz.metrics import RunningMetrics
from mtcm_viz.reliability.calibration import Calibration
from mtcm_viz.reliability.conformal import NONE
from mtcm_viz.reliability.lookalikes import joined
from mtcm_viz.triage.samples import (
    CATEGORIES,
    ERROR_CATEGORIES,
    OUTCOMES,
    SUSPECT_MARGIN,
    SampleTriage,
    is_likely,
    suspect_margin,
)
from mtcm_viz.viz import schema
from mtcm_viz.viz.curves import whole_timeline
from mtcm_viz.viz.dataset_view import md_escape
from mtcm_viz.viz.schema import SampleRow
from mtcm_viz.viz.stream import Sink, open_stream
from mtcm_viz.words.facets import facet_names, facets, landmark_phrase
from mtcm_viz.words.wording import unseen_words

CANDIDATE_CLASSES: Final = [  # the paper's Fig. 5 scheme
    (0, "TP", (0, 255, 0)),  # predicted likely, is the target: bright green
    (1, "TN", (20, 150, 60)),  # predicted unlikely, not the target: dark green (legible on the label grey)
    (2, "FP", (255, 40, 40)),  # predicted likely, not the target: bright red
    (3, "FN", (185, 0, 0)),  # predicted unlikely, is the target: dark red
]
SOURCE_CLASSES: Final = [
    (0, "source", (160, 160, 160)),
    (1, "predicted source", (40, 120, 255)),
    (2, "ground-truth source", (255, 200, 0)),
    (3, "predicted = ground truth", (0, 220, 255)),
]
LIKELY_RADIUS: Final = -3.0  # UI points: predicted-positive boxes thick
UNLIKELY_RADIUS: Final = -1.0  # predicted-negative boxes thin (the viewer has no dotted lines)
SOURCE_NAME_RADIUS: Final = -2.0  # UI points: the dot above a source's name, at the middle of its top edge
LINE_STYLES: Final = {  # entity -> (colour, radius in UI points)
    schema.CONTEXT: ((255, 0, 255), -2.0),  # magenta: the candidate attended to most
    schema.LANDMARK: ((255, 160, 0), -3.0),  # orange: the landmark the relationship module matched
}


@dataclass
class PredictSummary:
    """Where the recording went and its summary numbers."""

    path: Path | None
    logged: int
    scenes: int
    metrics: dict[str, float | None]
    categories: dict[str, int]
    sets: dict | None = None  # rule, target_in_set (share of samples with a target), mean_set_size
    warnings: tuple[
        str, ...
    ] = ()  # the data unlike the calibration split (``mtcm_viz.reliability.shift``), a line each
    notes: tuple[str, ...] = ()  # what the sets can show at this coverage (``conformal.TOP_ONLY_NOTE``)


def shown_fields(scores: Scores, words: bool = False) -> tuple[str, ...]:
    """The samples table's fields for these scores: the model-specific ones (mtcm-ctx's attended candidate,
    its landmark) only when the model produced them, the unseen words only when the checkpoint stores its
    training words (``words``)."""
    drop = (
        (schema.CONTEXT_FIELDS if scores.attended is None else ())
        + (schema.LANDMARK_FIELDS if scores.landmark is None else ())
        + (() if words else schema.WORDS_FIELDS)
    )
    return tuple(f for fs in schema.SAMPLE_GROUPS.values() for f in fs if f not in drop)


def blueprint(extra_tabs: tuple[str, ...] = ()):
    """The default layout: the scene and the instruction with the plots beside them, and below, across the
    whole width, the samples table and one table per error category (columns grouped as
    ``schema.SAMPLE_GROUPS``: what a reviewer reads first on the left)."""
    import rerun.blueprint as rrb
    import rerun.blueprint.archetypes as rrba
    import rerun.blueprint.encodings as rrbe

    def table(name: str, cat: str | None = None):  # a category's: its samples only; a click on a row moves the scene
        query = rrba.DataframeQuery(
            timeline=schema.TIMELINE,
            entity_order=[f"/{e}" for e in schema.SAMPLE_ENTITIES],
            filter_is_not_null=None
            if cat is None
            else rrbe.ComponentColumnSelector(entity_path=f"/{schema.TRIAGE}/{cat}", component="TextLog:text"),
        )
        contents = [f"/{e}" for e in schema.SAMPLE_ENTITIES] + ([f"/{schema.TRIAGE}/{cat}"] if cat else [])
        return rrb.DataframeView(name=name, origin="/", contents=contents, query=query)

    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                rrb.Spatial2DView(name="scene", origin="scene"),
                rrb.Vertical(
                    rrb.TextDocumentView(name="instruction", origin=schema.INSTRUCTION),
                    rrb.Tabs(
                        rrb.TimeSeriesView(
                            name="metrics",
                            origin=schema.METRICS,
                            time_ranges=whole_timeline(schema.TIMELINE),
                            plot_legend=rrb.PlotLegend(corner="RightBottom"),  # the curves run near the top
                        ),
                        rrb.BarChartView(name="categories", origin=f"{schema.PLOTS}/categories"),
                        rrb.BarChartView(name="reliability", origin=f"{schema.PLOTS}/reliability"),
                        rrb.Spatial2DView(name="precision-recall", origin=f"{schema.PLOTS}/precision_recall"),
                    ),
                    row_shares=[3, 2],
                ),
                column_shares=[3, 2],
            ),
            rrb.Tabs(table("samples"), *(table(c, c) for c in (*ERROR_CATEGORIES, "suspects", *extra_tabs))),
            row_shares=[5, 3],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline=schema.TIMELINE, play_state="paused"),  # still; `open` moves it
    )


def log_predictions(
    ds: Dataset,
    scores: Scores,
    triage: list[SampleTriage],
    sink: Sink,
    *,
    run: dict[str, str],
    threshold: float = 0.5,
    only_errors: bool = False,
    calibration: Calibration | None = None,
    training_words: frozenset[str] | None = None,
    progress: Callable[[str, int | None], Callable[[int], None]] | None = None,
    tabs: dict[str, dict[int, str]] | None = None,
    raises: list[np.ndarray | None] | None = None,
) -> PredictSummary:
    """Write one recording of a split's predictions; ``run`` and ``calibration`` become its properties.
    ``tabs``: more tables after the categories' (name -> {sample index: the line its tab shows}), as ``audit``'s
    one per kind. ``raises``: per sample of ``ds``, the logit the relation reading added to each candidate
    (``Inference.relation_raises``; None: not read), for the instruction panel.
    ``training_words`` (the checkpoint's) marks each instruction's words outside them (``mtcm_viz.words.wording``).
    ``progress(description, total)`` opens a progress bar (``advance(n)``), once the number of samples is known."""
    import rerun as rr

    chosen = [i for i, t in enumerate(triage) if not only_errors or t.category in ERROR_CATEGORIES]
    scene_rank = {id(sc): k for k, sc in enumerate(ds.scenes)}
    order = sorted(chosen, key=lambda i: (scene_rank[id(ds.samples[i].scene)], i))  # by scene
    fields = shown_fields(scores, training_words is not None)
    bp = blueprint(tuple(tabs or ()))
    with open_stream(
        sink, application_id=schema.APP_ID, recording_id=f"predict-{run['data_hash']}-{run['model']}", blueprint=bp
    ) as rec:
        rec.send_recording_name(f"{run['model']} on {Path(run['dataset']).name}/{run['split']}")
        rec.log(schema.CANDIDATES, rr.AnnotationContext(CANDIDATE_CLASSES), static=True)
        rec.log(schema.SOURCES, rr.AnnotationContext(SOURCE_CLASSES), static=True)
        cols = _columns_for(run, fields, calibration, training_words, raises)
        metrics, scenes = _log_samples(cols, ds, scores, triage, order, threshold, progress)
        cols.triage.update(tab_entries(order, tabs or {}))
        cols.send(rr, rec)
        counts = {c: sum(1 for i in order if triage[i].category == c) for c in CATEGORIES}
        log_plots(rec, counts, [scores.likelihood[i] for i in order], [ds.samples[i].target for i in order], threshold)
        sets = _set_summary(
            run.get("set_rule", "threshold"), [triage[i] for i in order if ds.samples[i].target is not None]
        )
        rec.send_property(schema.RUN_PROPERTY, rr.AnyValues(**run, start_sample=str(start_step(cols.triage))))
        if calibration is not None:
            rec.send_property(schema.CALIBRATION_PROPERTY, rr.AnyValues(**calibration_properties(calibration)))
        summary = {k: (v if v is not None else float("nan")) for k, v in metrics.values().items()}
        rec.send_property(
            schema.SUMMARY_PROPERTY,
            rr.AnyValues(
                samples=len(order),
                scenes=scenes,
                **summary,
                **{f"n_{c}": n for c, n in counts.items()},
                set_coverage=sets["target_in_set"],
                mean_set_size=sets["mean_set_size"],
            ),
        )
    return PredictSummary(sink.save, len(order), scenes, metrics.values(), counts, sets)


def _set_summary(rule: str, with_t: list[SampleTriage]) -> dict:
    """The run's candidate sets in brief: the rule, the share of targets in their set and the mean set size, over
    the samples with a target (``with_t``; nan without any)."""
    nan = float("nan")
    return {
        "rule": rule,
        "target_in_set": float(np.mean([t.target_in_set for t in with_t])) if with_t else nan,
        "mean_set_size": float(np.mean([len(t.set_candidates) for t in with_t])) if with_t else nan,
    }


def _columns_for(
    run: dict, fields: tuple[str, ...], calibration: Calibration | None, training_words, raises
) -> "_Columns":
    """The run's column gatherer: the set's label in the instruction panel (its coverage), the source reader's
    confidence where the calibration reads sources, the note on data unlike the calibration split."""
    cover = run.get("coverage")
    only = ", top-1 only" if run.get("top_only") == "True" else ""  # short: the key column stays narrow
    reads = calibration is not None and calibration.reads_sources
    return _Columns(
        f"candidate set ({float(cover):.0%} coverage{only})" if cover else "candidate set (likely ones)",
        fields,
        named_confidence=calibration.named_source_confidence if reads else None,
        note=UNLIKE_NOTE if run.get("warnings", "none") != "none" else "",
        training_words=training_words,
        raises=raises,
    )


def _log_samples(cols: "_Columns", ds: Dataset, scores: Scores, triage, order, threshold, progress):
    """Every sample of ``order`` into ``cols`` (a scene's image at its first sample) with the running metrics
    after it; the metrics and the number of scenes."""
    metrics = RunningMetrics()
    last_scene, scenes = None, 0
    advance = progress("logging", len(order)) if progress else None
    for step, i in enumerate(order):
        s, t = ds.samples[i], triage[i]
        if s.scene.scene_id != last_scene:
            cols.image(step, s.scene.image_path)
            last_scene = s.scene.scene_id
            scenes += 1
        cols.add(step, i, s, t, scores, threshold)
        metrics.add(
            has_target=s.target is not None,
            top1_correct=t.top1_correct,
            outcomes=t.outcomes,
            predicted_source=t.predicted_source,
            target_source=s.target_source,
        )
        cols.metrics(step, metrics.values())
        if advance:
            advance(1)
    return metrics, scenes


def _sample_row(i: int, s: Sample, t: SampleTriage, scores: Scores, src_name, attention, landmark, unseen) -> SampleRow:
    """The sample's table row: what a reviewer reads (rounded), and the raw fields triage reads back."""
    sc, lik = s.scene, scores.likelihood[i]
    attended, attention = attention
    landmark, vote = landmark
    return SampleRow(
        index=i,
        scene=sc.scene_id,
        instruction=s.instruction,
        category=t.category,
        tags=tuple(s.tags),
        target=-1 if s.target is None else s.target,
        target_likelihood=_read(t.target_likelihood),
        top_likelihood=_read(float(lik[t.top_candidate])),
        top_fp_likelihood=_read(t.top_fp_likelihood),
        top_candidate=t.top_candidate,
        correct=t.category in ("correct", "correct_reject"),
        predicted_source=src_name(t.predicted_source),
        target_source=src_name(s.target_source),
        attended=attended,
        attention=_read(attention),
        landmark=landmark,
        landmark_vote=vote,
        facets=facet_names(facets(s.instruction)),
        unseen_words=unseen,
        set_size=len(set(t.set_candidates)),
        target_in_set=t.target_in_set,
        set_members=",".join(str(k) for k in t.members),
        likelihoods=",".join(f"{v:.6g}" for v in lik),
        candidate_sources=",".join(str(int(c)) for c in sc.candidate_sources),
        candidate_boxes=",".join(f"{v:.5g}" for b in sc.candidates for v in b.as_xywh()),
        candidate_lookalikes=joined(t.lookalikes),
        phrase_landmarks=",".join(str(k) for k in t.landmarks or []),
        target_source_index=-1 if s.target_source is None else int(s.target_source),
        source_reader=_joined(_source_reader(i, t, scores)),
    )


def tab_entries(order: list[int], tabs: dict[str, dict[int, str]]) -> dict[str, tuple[list[int], list[str]]]:
    """``log_predictions``' extra tabs as the categories' are kept: name -> (steps, lines), the steps of the
    samples in ``order`` that the tab names."""
    return {
        name: ([step for step, i in enumerate(order) if i in lines], [lines[i] for i in order if i in lines])
        for name, lines in tabs.items()
    }


def calibration_properties(cal: Calibration) -> dict[str, str | float]:
    """The calibration as recording properties: all of it as JSON (``Calibration.from_dict`` reads it back),
    and the Platt parameters and the threshold as numbers for the viewer's property panel."""
    import json

    return {
        "json": json.dumps(cal.to_dict()),
        "method": cal.method,
        "a": cal.a,
        "b": cal.b,
        "calibrated_threshold": cal.threshold,
    }


def start_step(triage_steps: dict[str, tuple[list[int], list[str]]]) -> int:
    """Where `mtcm-viz open` puts the time cursor: the first sample of the first error category (in the
    tabs' order) that has samples, else sample 0."""
    for cat in ERROR_CATEGORIES:
        steps = triage_steps.get(cat, ([], []))[0]
        if steps:
            return min(steps)
    return 0


PLOT_PX: Final = 400  # the precision-recall plot's square, in scene units


def log_plots(rec, counts: dict[str, int], likelihoods: list[np.ndarray], targets: list, threshold: float) -> None:
    """Static plots: one bar per category (a legend entry each), the reliability bars (share of targets
    per likelihood bin; ideal: the bin's centre), and the precision-recall curve over all pairs with
    the threshold's point."""
    import rerun as rr

    from mtcm_viz.metrics import reliability
    from mtcm_viz.reliability.calibration import pairs_of

    for k, (cat, n) in enumerate(counts.items()):
        rec.log(f"{schema.PLOTS}/categories/{cat}", rr.BarChart([n], abscissa=[k]), static=True)
    p, y = pairs_of(likelihoods, targets)
    if len(p) == 0:
        return
    bins = reliability(p, y)
    centres = [(b["lo"] + b["hi"]) / 2 for b in bins]
    rec.log(
        f"{schema.PLOTS}/reliability/observed",
        rr.BarChart([0.0 if b["count"] == 0 else b["accuracy"] for b in bins], abscissa=centres, widths=[1 / 15] * 15),
        static=True,
    )
    order = np.argsort(-p, kind="mergesort")
    tp = np.cumsum(y[order])
    precision = tp / np.arange(1, len(p) + 1)
    recall = tp / max(int(y.sum()), 1)
    s = PLOT_PX
    curve = np.stack([recall * s, (1 - precision) * s], axis=1).astype(np.float32)  # y grows downwards
    rec.log(
        f"{schema.PLOTS}/precision_recall/frame",
        rr.LineStrips2D(
            [[[0, 0], [s, 0], [s, s], [0, s], [0, 0]]],
            colors=[(120, 120, 120)],
            labels=["recall → (x), precision ↑ (y)"],
        ),
        static=True,
    )
    rec.log(f"{schema.PLOTS}/precision_recall/curve", rr.LineStrips2D([curve], colors=[(0, 200, 255)]), static=True)
    at = int(np.searchsorted(-p[order], -threshold, side="right")) - 1
    if at >= 0:
        rec.log(
            f"{schema.PLOTS}/precision_recall/threshold",
            rr.Points2D(
                [curve[at]],
                radii=[-6.0],
                colors=[(255, 200, 0)],
                labels=[f"threshold {threshold:.2f}: P {precision[at]:.2f} R {recall[at]:.2f}"],
            ),
            static=True,
        )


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


UNLIKE_NOTE: Final = (  # above the table: the first thing under the words
    "**These data are unlike the calibration split** (the run property `warnings`; `mtcm-viz triage` says how): "
    "the candidate sets and the categories may not hold here.\n\n"
)


class _Columns:
    """Everything a run logs, gathered per entity and sent with one ``send_columns`` each."""

    def __init__(
        self,
        set_label: str = "candidate set",
        fields: tuple[str, ...] = schema.FIELDS,
        named_confidence: float | None = None,  # the named-source head's calibrated confidence (None: not read)
        note: str = "",  # a line under every instruction panel (the data unlike the calibration split)
        training_words: frozenset[str] | None = None,  # the checkpoint's (None: not stored, nothing marked)
        raises: list[np.ndarray | None] | None = None,  # per sample, the relation reading's logits (None: none)
    ) -> None:
        self.set_label = set_label
        self.raises = raises
        self.training_words = training_words
        self.note = note
        self.fields = fields  # the samples table's columns
        self.named_confidence = named_confidence
        self.img_steps: list[int] = []
        self.img_blobs: list[bytes] = []
        self.img_types: list[str] = []
        self.steps: list[int] = []
        self.cand: dict[str, list] = {k: [] for k in ("centers", "half_sizes", "class_ids", "radii", "labels", "n")}
        self.src: dict[str, list] = {k: [] for k in ("centers", "half_sizes", "class_ids", "radii", "labels", "n")}
        self.src_names: dict[str, list] = {k: [] for k in ("positions", "class_ids", "labels", "n")}
        # mtcm-ctx's lines from the top candidate: to the candidate it attended to, to the landmark it matched
        self.lines: dict[str, dict[str, list]] = {e: {"strips": [], "labels": [], "n": []} for e in LINE_STYLES}
        self.text: list[str] = []
        self.values: dict[str, list] = {}
        self.triage: dict[str, tuple[list[int], list[str]]] = {}
        self.metric: dict[str, tuple[list[int], list[float]]] = {}

    def image(self, step: int, path: Path) -> None:
        blob, media = _encoded_image(path)
        self.img_steps.append(step)
        self.img_blobs.append(blob)
        self.img_types.append(media)

    def _line(self, entity: str, sc, a: int, b: int | None, label: str = "") -> None:
        """One sample's line on ``entity`` from candidate a to candidate b (none when b is None)."""
        into = self.lines[entity]
        if b is not None:
            into["strips"].append(np.array([_centre(sc.candidates[a]), _centre(sc.candidates[b])], dtype=np.float32))
            into["labels"].append(label)
        into["n"].append(0 if b is None else 1)

    @staticmethod
    def _boxes(into: dict[str, list], xywh: np.ndarray, class_ids, radii, labels) -> None:
        into["centers"].append(xywh[:, :2] + xywh[:, 2:] / 2)
        into["half_sizes"].append(xywh[:, 2:] / 2)
        into["class_ids"].append(np.asarray(class_ids, dtype=np.uint16))
        into["radii"].append(np.asarray(radii, dtype=np.float32))
        into["labels"].extend(labels)
        into["n"].append(len(xywh))

    def add(self, step: int, i: int, s: Sample, t: SampleTriage, scores: Scores, threshold: float) -> None:
        """One sample: its marks on the scene, its instruction panel, its table row and its triage entries."""
        sc = s.scene
        lik = scores.likelihood[i]
        self.steps.append(step)
        self._candidates(s, t, lik)
        self._sources(s, t, scores.source[i][t.top_candidate] if scores.source[i] is not None else None)
        attended, attention = self._attention(i, s, t, scores)
        landmark, vote = self._landmark(i, s, t, scores)

        def src_name(k):
            return sc.sources[k].name if k is not None and k < len(sc.sources) else "-"

        unseen = () if self.training_words is None else unseen_words(s.instruction, self.training_words)
        self.text.append(
            _markdown(
                i,
                s,
                t,
                lik,
                threshold,
                src_name,
                attended,
                attention,
                self._named_source(scores.named_source[i] if scores.named_source is not None else None, src_name),
                landmark,
                vote,
                self.set_label,
                self.note,
                None if self.training_words is None else unseen,
                self._landmark_words(i, s, t),
            )
        )
        row = _sample_row(i, s, t, scores, src_name, (attended, attention), (landmark, vote), unseen)
        for k, v in row.to_values().items():
            if k in self.fields or k in schema.RAW_FIELDS:
                self.values.setdefault(k, []).append(v)
        self._triage_entries(step, i, s, t, float(lik[t.top_candidate]))

    def _candidates(self, s: Sample, t: SampleTriage, lik) -> None:
        """The candidate boxes: the outcome's colour, thick where predicted likely, a short label."""
        in_set = set(t.set_candidates)
        self._boxes(
            self.cand,
            np.array([b.as_xywh() for b in s.scene.candidates], dtype=np.float32),
            t.outcomes,
            [LIKELY_RADIUS if is_likely(o) else UNLIKELY_RADIUS for o in t.outcomes],
            [candidate_label(k, o, v, k in in_set) for k, (o, v) in enumerate(zip(t.outcomes, lik))],
        )

    def _sources(self, s: Sample, t: SampleTriage, src_probs) -> None:
        """The source boxes, coloured predicted / ground truth, and the names of those two with the top
        candidate's source probability, on a point at the middle of the box's top edge (a box's own label sits
        under it, on the candidates of the source below; the other sources' names stay off the picture)."""
        sources = s.scene.sources
        ids = [(1 if k == t.predicted_source else 0) + (2 if k == s.target_source else 0) for k in range(len(sources))]
        xywh = np.array([x.box.as_xywh() for x in sources], dtype=np.float32).reshape(-1, 4)
        self._boxes(self.src, xywh, ids, [-2.0 if c else -0.5 for c in ids], [""] * len(sources))
        named = [k for k, c in enumerate(ids) if c]
        has = lambda k: src_probs is not None and k < len(src_probs)
        names = self.src_names
        names["positions"].append(np.stack([xywh[named, 0] + xywh[named, 2] / 2, xywh[named, 1]], axis=1))
        names["class_ids"].append(np.asarray([ids[k] for k in named], dtype=np.uint16))
        names["labels"].extend(f"{sources[k].name} {src_probs[k]:.2f}" if has(k) else sources[k].name for k in named)
        names["n"].append(len(named))

    def _attention(self, i: int, s: Sample, t: SampleTriage, scores: Scores) -> tuple[int, float | None]:
        """mtcm-ctx: the line from the top candidate to the one it attended to most (unlabelled: the panel and
        the table give the weight; a label at the line's middle covers the boxes' own)."""
        if scores.attended is None:
            return -1, None
        attended = int(scores.attended[i][t.top_candidate])
        self._line(schema.CONTEXT, s.scene, t.top_candidate, attended if attended >= 0 else None)
        return attended, float(scores.attention[i][t.top_candidate])

    def _landmark_words(self, i: int, s: Sample, t: SampleTriage) -> str:
        """The instruction panel's line on the landmark its words name: the phrase, what the model finds for it
        and, where the checkpoint reads relations, whose logit the reading raised; "" without one."""
        phrase = landmark_phrase(s.instruction)
        if not t.landmarks or phrase is None:
            return ""
        text = f"“{md_escape(phrase)}”: " + ", ".join(f"#{k}" for k in t.landmarks)
        if self.raises is not None and self.raises[i] is not None:
            up = np.round(self.raises[i], 1)
            by = sorted({float(w) for w in up if w > 0}, reverse=True)
            raised = "; ".join(f"+{w:g} on " + ", ".join(f"#{k}" for k, u in enumerate(up) if u == w) for w in by)
            text += f"; read: {raised or 'no logit raised'}"
        return text

    def _landmark(self, i: int, s: Sample, t: SampleTriage, scores: Scores) -> tuple[int, float | None]:
        """mtcm-ctx: the line to the landmark its relationship module matched, where the match added at least
        LANDMARK_MIN_VOTE over the scene's median candidate."""
        if scores.landmark is None:
            return -1, None
        landmark = int(scores.landmark[i][t.top_candidate])
        votes = scores.landmark_vote[i]  # above the scene's median candidate: what singles the top one out
        vote = float(votes[t.top_candidate] - np.median(votes)) if landmark >= 0 else None
        drawn = landmark >= 0 and vote >= schema.LANDMARK_MIN_VOTE
        label = f"landmark #{landmark} ({vote:+.1f})" if drawn else ""
        self._line(schema.LANDMARK, s.scene, t.top_candidate, landmark if drawn else None, label)
        return landmark, vote

    def _named_source(self, p, src_name) -> str:
        """What triage reads of the source the words name: only a confident reading of a reliable head."""
        if p is None:
            return ""
        sure = self.named_confidence is not None and float(np.max(p)) >= self.named_confidence
        return f"{src_name(int(np.argmax(p)))} ({float(np.max(p)):.2f})" if sure else "none confidently"

    def _triage_entries(self, step: int, i: int, s: Sample, t: SampleTriage, top: float) -> None:
        """The sample's line in its category's tab, and in `suspects` where the model confidently prefers
        another candidate than the annotated one (a label to check)."""
        steps, texts = self.triage.setdefault(t.category, ([], []))
        steps.append(step)
        texts.append(f"sample {i}: {s.instruction}")
        margin = suspect_margin(s.target, t.target_likelihood, t.top_candidate, top)
        if margin is not None and margin >= SUSPECT_MARGIN:
            steps, texts = self.triage.setdefault("suspects", ([], []))
            steps.append(step)
            texts.append(
                f"sample {i}: annotated #{s.target} ({t.target_likelihood:.2f}) but prefers #{t.top_candidate} "
                f"({top:.2f}): {s.instruction}"
            )

    def metrics(self, step: int, values: dict[str, float | None]) -> None:
        for k, v in values.items():
            if v is not None:
                steps, vals = self.metric.setdefault(k, ([], []))
                steps.append(step)
                vals.append(v)

    def send(self, rr, rec) -> None:
        seq = lambda steps: [rr.TimeColumn(schema.TIMELINE, sequence=steps)]
        if self.img_steps:
            rec.send_columns(
                schema.SCENE_IMAGE,
                indexes=seq(self.img_steps),
                columns=rr.EncodedImage.columns(blob=self.img_blobs, media_type=self.img_types),
            )
        if not self.steps:
            return
        for entity, d in ((schema.CANDIDATES, self.cand), (schema.SOURCES, self.src)):
            rec.send_columns(
                entity,
                indexes=seq(self.steps),
                columns=rr.Boxes2D.columns(
                    centers=np.concatenate(d["centers"]),
                    half_sizes=np.concatenate(d["half_sizes"]),
                    class_ids=np.concatenate(d["class_ids"]),
                    radii=np.concatenate(d["radii"]),
                    labels=d["labels"],
                ).partition(d["n"]),
            )
        names = self.src_names
        rec.send_columns(
            schema.SOURCE_NAMES,
            indexes=seq(self.steps),
            columns=rr.Points2D.columns(
                positions=np.concatenate(names["positions"]),
                class_ids=np.concatenate(names["class_ids"]),
                radii=np.full(sum(names["n"]), SOURCE_NAME_RADIUS, dtype=np.float32),
                labels=names["labels"],
            ).partition(names["n"]),
        )
        for entity, d in self.lines.items():
            if not d["strips"]:
                continue
            colour, radius = LINE_STYLES[entity]
            rec.send_columns(
                entity,
                indexes=seq(self.steps),
                columns=rr.LineStrips2D.columns(
                    strips=d["strips"],
                    labels=d["labels"],
                    colors=[colour] * len(d["strips"]),
                    radii=[radius] * len(d["strips"]),
                ).partition(d["n"]),
            )
        rec.send_columns(
            schema.INSTRUCTION,
            indexes=seq(self.steps),
            columns=rr.TextDocument.columns(text=self.text, media_type=[rr.MediaType.MARKDOWN] * len(self.text)),
        )
        by_entity: dict[str, dict[str, list]] = {}
        for k, v in self.values.items():
            by_entity.setdefault(schema.entity_of(k), {})[k] = v
        for entity, values in by_entity.items():
            rec.send_columns(entity, indexes=seq(self.steps), columns=rr.AnyValues.columns(**values))
        for cat, (steps, texts) in self.triage.items():
            rec.send_columns(f"{schema.TRIAGE}/{cat}", indexes=seq(steps), columns=rr.TextLog.columns(text=texts))
        for k, (steps, vals) in self.metric.items():
            rec.send_columns(f"{schema.METRICS}/{k}", indexes=seq(steps), columns=rr.Scalars.columns(scalars=vals))


READ_DIGITS = 3  # decimals of the numbers a person reads in the tables (the likelihoods column keeps 6 digits)


def _read(v: float | None) -> float | None:
    """A number as the tables show it: rounded to READ_DIGITS decimals."""
    return None if v is None else round(float(v), READ_DIGITS)


def _source_reader(i: int, t: SampleTriage, scores: Scores):
    """The source probabilities triage reads: the named-source head's where the model has one, else the top
    candidate's source head's (None: no source head)."""
    if scores.named_source is not None:
        return scores.named_source[i]
    return scores.source[i][t.top_candidate] if scores.source[i] is not None else None


def _joined(values) -> str:
    return "" if values is None else ",".join(f"{v:.6g}" for v in values)


def _centre(box) -> tuple[float, float]:
    x, y, w, h = box.as_xywh()
    return x + w / 2, y + h / 2


def _told_text(told_by: str | None) -> str:
    """What tells an ``unsure`` sample's target from its rival, as the instruction panel says it."""
    if told_by is None:
        return ""
    if told_by == "appearance":
        return " (the two do not look alike: the words fit one of them)"
    return f" (the words' {told_by} should tell them apart)"


def _set_text(members: list[int], lik) -> str:
    """The candidate set in words: its candidates with their likelihoods, "none of these" when it is in it."""
    cands = sorted((k for k in members if k != NONE), key=lambda k: -lik[k])
    text = ", ".join(f"#{k} ({lik[k]:.2f})" for k in cands)
    if not cands:
        return "empty: no candidate fits" + (" (none of these)" if NONE in members else "")
    return text + (" or none of these" if NONE in members else "")


def candidate_label(k: int, outcome: int, likelihood: float, in_set: bool) -> str:
    """A candidate box's label, short so that close boxes stay legible: ``#k 0.85`` and " ✔" for the set's
    members (the outcome is the box's colour and thickness); a TN outside the set, which the model rules out,
    only ``#k`` (its likelihood is in the tables)."""
    if OUTCOMES[outcome] == "TN" and not in_set:
        return f"#{k}"
    return f"#{k} {likelihood:.2f}{' ✔' if in_set else ''}"


def _markdown(
    i,
    s: Sample,
    t: SampleTriage,
    lik,
    threshold,
    src_name,
    attended=-1,
    attention=None,
    named="",
    landmark=-1,
    vote=None,
    set_label="candidate set",
    note="",
    unseen: tuple[str, ...] | None = None,  # words no training instruction uses (None: not known)
    landmark_words: str = "",  # the landmark the words name (``_Columns._landmark_words``)
) -> str:
    likely = [k for k in np.argsort(-lik) if is_likely(t.outcomes[k])]
    gt = "absent from the scene" if s.target is None else f"#{s.target} (source {src_name(s.target_source)})"
    pred = ", ".join(f"#{k} ({lik[k]:.2f})" for k in likely) or "none likely"
    rows = [
        ("category", f"**{t.category}**" + _told_text(t.told_by)),
        ("dataset tags", ", ".join(s.tags) or "-"),
        ("facets (from the words)", ", ".join(facet_names(facets(s.instruction))) or "-"),
        ("ground truth", gt),
        (set_label, _set_text(t.members, lik)),
        ("likely candidates", pred),
        ("target likelihood", "-" if t.target_likelihood is None else f"{t.target_likelihood:.3f}"),
        ("top false positive", "-" if t.top_fp_likelihood is None else f"{t.top_fp_likelihood:.3f}"),
        ("predicted source", src_name(t.predicted_source)),
        *([("source the words name", named)] if named else []),
        *(
            [("words not in the training instructions", ", ".join(f"**{w}**" for w in unseen) or "-")]
            if unseen is not None
            else []
        ),
        *([("top candidate attended to", f"#{attended} ({attention:.2f})")] if attended >= 0 else []),
        *([("landmark the words name", landmark_words)] if landmark_words else []),
        *([("landmark (relationship module)", f"#{landmark} (logit {vote:+.2f})")] if landmark >= 0 else []),
        ("threshold", f"{threshold:g}"),
    ]
    table = "\n".join(f"| {k} | {v} |" for k, v in rows)
    head = f"| sample {i} | scene `{s.scene.scene_id}`, line {s.line} |"  # a header, not an empty row
    return f"### {marked(md_escape(s.instruction), unseen or ())}\n\n{note}{head}\n|---|---|\n{table}\n"


def marked(text: str, words: tuple[str, ...]) -> str:
    """``text`` (markdown-escaped) with each of ``words`` in italics where it stands as a word (any case): the
    words no training instruction uses, in place in the panel's heading."""
    if not words:
        return text
    pattern = re.compile(r"(?<![^\W_])(" + "|".join(map(re.escape, words)) + r")(?![^\W_])", re.IGNORECASE)
    return pattern.sub(r"*\1*", text)
