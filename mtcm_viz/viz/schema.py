"""The declared layout of a predict recording: entity paths, properties, and one sample row.

Written by ``predict_log``, read by ``readback``, reported by ``mtcm_viz.triage.report``: each reads the
names from here.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Final

from mtcm_viz.reliability.lookalikes import parsed

APP_ID: Final = "mtcm-viz"
TIMELINE: Final = "sample"  # one step per logged instruction, samples ordered by scene

SCENE_IMAGE: Final = "scene/image"  # encoded PNG / JPEG, logged once per scene
CANDIDATES: Final = "scene/candidates"  # candidate boxes; class ids TP=0 TN=1 FP=2 FN=3
CONTEXT: Final = "scene/context"  # mtcm-ctx: a line from the top candidate to the candidate it attended to most
LANDMARK: Final = "scene/landmark"  # mtcm-ctx: a line from the top candidate to the neighbour its relationship
# module matched with the words about a landmark, where that match added LANDMARK_MIN_VOTE more to its logit
# than to the scene's median candidate's
LANDMARK_MIN_VOTE: Final = 2.0  # PFN-PIC-sized calibration split: 95 % of relation instructions, 6.5 % of others
SOURCES: Final = "scene/sources"  # source boxes; class ids other=0 predicted=1 ground truth=2 both=3
SOURCE_NAMES: Final = "scene/sources/names"  # the predicted and the ground-truth source: a point at the box's
# top edge labelled "name p" (p: the top candidate's source probability); class ids as SOURCES'
INSTRUCTION: Final = "instruction"  # markdown: text, ground truth, prediction, likelihoods, category
SAMPLES: Final = "samples"  # one SampleRow per step (AnyValues, for the dataframe view)
SAMPLES_RAW: Final = "samples_raw"  # the row's raw fields (per-candidate lists for re-triage), kept out of the table
TRIAGE: Final = "triage"  # triage/<category>: a text log entry only at that category's samples
PLOTS: Final = "plots"  # plots/categories/<c> bars, plots/reliability, plots/precision_recall (static)
METRICS: Final = "metrics"  # metrics/<name>: running top-1, region-wise and source accuracy

RUN_PROPERTY: Final = "run"  # checkpoint, model, dataset, split, lang, data_hash, threshold, coverage, set_rule, ...
SUMMARY_PROPERTY: Final = "summary"  # samples, scenes, final metrics, n_<category>
CALIBRATION_PROPERTY: Final = "calibration"  # json: the checkpoint's Calibration.to_dict() (Platt a, b, the
# thresholds, the source reader, the conformal scores: the candidate sets at any coverage); method, a, b and
# calibrated_threshold again as numbers, for a reader of the viewer's properties


_REPORT: Final = {"report": True}  # also a column of the triage report's sample rows
_RAW: Final = {"raw": True}  # stored under SAMPLES_RAW: not shown in the samples table


@dataclass
class SampleRow:
    """What a recording stores per sample in ``samples`` (missing likelihoods are NaN in the file)."""

    index: int = field(metadata=_REPORT)  # the sample's index in its split
    scene: str = field(metadata=_REPORT)  # scene id (image file)
    instruction: str = field(metadata=_REPORT)
    category: str = field(metadata=_REPORT)  # triage category
    tags: tuple[str, ...] = field(metadata=_REPORT)  # data set tags (comma-joined in the file)
    target: int  # candidate index of the target, -1 when absent
    target_likelihood: float | None = field(metadata=_REPORT)
    top_likelihood: float
    top_fp_likelihood: float | None = field(metadata=_REPORT)  # highest likelihood of a non-target
    top_candidate: int
    correct: bool
    predicted_source: str = field(metadata=_REPORT)
    target_source: str
    likelihoods: str = field(default="", metadata=_RAW)  # every candidate's likelihood, comma-joined (re-triage)
    candidate_sources: str = field(default="", metadata=_RAW)  # every candidate's source index, comma-joined
    candidate_boxes: str = field(default="", metadata=_RAW)  # every candidate's x, y, w, h, comma-joined (4 each)
    candidate_lookalikes: str = field(default="", metadata=_RAW)  # per candidate its look-alikes ("+"), by ";"
    phrase_landmarks: str = field(default="", metadata=_RAW)  # the candidates the words' landmark phrase names,
    # comma-joined ("": no such phrase; triage.samples.categorize)
    target_source_index: int = field(default=-1, metadata=_RAW)  # the target's source index (-1: absent)
    source_reader: str = field(default="", metadata=_RAW)  # the source distribution triage read, comma-joined
    facets: tuple[str, ...] = field(
        default=(), metadata=_REPORT
    )  # from the words (mtcm_viz.words.facets), comma-joined
    unseen_words: tuple[str, ...] = field(default=(), metadata=_REPORT)  # words no training instruction uses
    # (mtcm_viz.words.wording), comma-joined; empty also where the checkpoint stores no training words
    attended: int = -1  # mtcm-ctx: the candidate the top candidate attended to most (-1: none, other models)
    attention: float | None = None  # that attention weight
    landmark: int = -1  # mtcm-ctx: the neighbour the relationship module matched best (-1: none, other models)
    landmark_vote: float | None = None  # what that match added to the top candidate's target logit, less what it
    # added to the scene's median candidate's
    set_size: int = field(default=-1, metadata=_REPORT)  # candidates in the candidate set (-1: written before sets)
    target_in_set: bool = field(default=False, metadata=_REPORT)  # the annotated answer is in the set: the
    # target; for an absent target, no candidate (the set says "none fits")
    set_members: str = field(default="", metadata=_RAW)  # the set's candidates, comma-joined; -1 for "none"

    def to_values(self) -> dict[str, Any]:
        """The row as the file stores it: tags joined, None as NaN."""
        d = {f: getattr(self, f) for f in FIELDS}  # not asdict: it deep-copies, 490 rows cost 30 ms
        d["tags"] = ",".join(self.tags)
        d["facets"] = ",".join(self.facets)
        d["unseen_words"] = ",".join(self.unseen_words)
        return {k: (float("nan") if v is None else v) for k, v in d.items()}

    @classmethod
    def from_values(cls, values: dict[str, Any]) -> SampleRow:
        """The row from the file's values (tags split, NaN as None); a ValueError names a field of the
        wrong type."""
        d = {f: values.get(f) for f in FIELDS}
        for f, kinds in _TYPES.items():
            v = d[f]
            if v is not None and (not isinstance(v, kinds) or (isinstance(v, bool) and bool not in kinds)):
                raise ValueError(f"field {f} is {type(v).__name__} {v!r}, expected {kinds[0].__name__}")
        for f in ("index", "scene", "instruction", "category"):
            if d[f] is None:
                raise ValueError(f"field {f} is missing")
        d["tags"] = tuple(t for t in (d["tags"] or "").split(",") if t)
        d["facets"] = tuple(t for t in (d["facets"] or "").split(",") if t)
        d["unseen_words"] = tuple(t for t in (d["unseen_words"] or "").split(",") if t)
        for f in ("attended", "landmark"):
            if d[f] is None:  # recordings of other models, or written before mtcm-ctx / its relationship module
                d[f] = -1
        for f, empty in (
            ("likelihoods", ""),
            ("candidate_sources", ""),
            ("candidate_boxes", ""),
            ("candidate_lookalikes", ""),
            ("phrase_landmarks", ""),
            ("source_reader", ""),
            ("target_source_index", -1),
            ("set_size", -1),
            ("target_in_set", False),
            ("set_members", ""),
        ):
            if d[f] is None:  # recordings written before these fields
                d[f] = empty
        for f in ("target_likelihood", "top_fp_likelihood", "attention", "landmark_vote"):
            if isinstance(d[f], float) and d[f] != d[f]:
                d[f] = None
        row = cls(**d)
        row.check()
        return row

    def check(self) -> None:
        """The fields agree with each other: likelihoods in [0, 1], one per candidate, every candidate index in
        range (a ValueError names the field)."""

        def parse(f: str, kind):
            try:
                return [kind(x) for x in getattr(self, f).split(",")] if getattr(self, f) else []
            except ValueError:
                raise ValueError(
                    f"field {f} is not comma-separated {kind.__name__}s: {getattr(self, f)[:60]!r}"
                ) from None

        lik = parse("likelihoods", float)
        if not all(0.0 <= v <= 1.0 for v in lik):  # NaN fails too
            raise ValueError("field likelihoods: every value must be a number in [0, 1]")
        for f in ("target_likelihood", "top_likelihood", "top_fp_likelihood"):
            v = getattr(self, f)
            if v is not None and not 0.0 <= v <= 1.0:
                raise ValueError(f"field {f} is {v}, not in [0, 1]")
        reader = parse("source_reader", float)
        if not all(0.0 <= v <= 1.0 for v in reader):
            raise ValueError("field source_reader: every value must be a probability in [0, 1]")
        if not lik:  # written before likelihoods were stored per candidate: nothing to check them against
            return
        n = len(lik)
        sources = parse("candidate_sources", int)
        if len(sources) != n or any(v < 0 for v in sources):
            raise ValueError(f"field candidate_sources: expected {n} source indices (one per candidate)")
        if not -1 <= self.target < n or not 0 <= self.top_candidate < n:
            raise ValueError(f"field target / top_candidate out of range for {n} candidates")
        boxes = parse("candidate_boxes", float)
        if boxes and len(boxes) != 4 * n:
            raise ValueError(f"field candidate_boxes: expected {4 * n} numbers (x, y, w, h per candidate)")
        try:
            parsed(self.candidate_lookalikes, n)
        except ValueError as e:
            raise ValueError(f"field candidate_lookalikes: {e}") from None
        if reader and any(v >= len(reader) for v in sources):
            raise ValueError("field candidate_sources: a source index beyond the source reader's sources")
        if not -1 <= self.target_source_index < max(len(reader), max(sources) + 1):
            raise ValueError(f"field target_source_index is {self.target_source_index}, not a source of this scene")
        if any(not 0 <= k < n for k in parse("phrase_landmarks", int)):
            raise ValueError(f"field phrase_landmarks: a candidate index out of range for {n} candidates")
        if any(not -1 <= k < n for k in parse("set_members", int)):
            raise ValueError(f"field set_members: a candidate index out of range for {n} candidates")


FIELDS: Final = tuple(f.name for f in dataclasses.fields(SampleRow))
_TYPES: Final = {  # what each field must be in the file (None allowed: missing)
    "index": (int,),
    "scene": (str,),
    "instruction": (str,),
    "category": (str,),
    "tags": (str,),
    "target": (int,),
    "target_likelihood": (float, int),
    "top_likelihood": (float, int),
    "top_fp_likelihood": (float, int),
    "top_candidate": (int,),
    "correct": (bool,),
    "predicted_source": (str,),
    "target_source": (str,),
    "facets": (str,),
    "unseen_words": (str,),
    "likelihoods": (str,),
    "candidate_sources": (str,),
    "candidate_boxes": (str,),
    "candidate_lookalikes": (str,),
    "phrase_landmarks": (str,),
    "target_source_index": (int,),
    "source_reader": (str,),
    "attended": (int,),
    "attention": (float, int),
    "landmark": (int,),
    "landmark_vote": (float, int),
    "set_size": (int,),
    "target_in_set": (bool,),
    "set_members": (str,),
}
RAW_FIELDS: Final = tuple(f.name for f in dataclasses.fields(SampleRow) if f.metadata.get("raw"))


def entity_of(field_name: str) -> str:
    """The entity that stores a SampleRow field (recordings written before the groups kept every shown
    field on ``samples`` itself; the reader falls back to it)."""
    if field_name in RAW_FIELDS:
        return SAMPLES_RAW
    return next(f"{SAMPLES}/{g}" for g, fs in SAMPLE_GROUPS.items() if field_name in fs)


WORDS_FIELDS: Final = ("unseen_words",)  # logged only where the checkpoint stores its training words
CONTEXT_FIELDS: Final = ("attended", "attention")  # mtcm-ctx's: logged only by models that produce them
LANDMARK_FIELDS: Final = ("landmark", "landmark_vote")
SAMPLE_GROUPS: Final = {  # samples/<group>: the samples tables' column groups, in this order (the viewer
    # groups columns by entity and sorts them by name inside one, so the groups set the order)
    "sample": ("category", "correct", "instruction", "target", "top_candidate"),
    "scores": ("set_size", "target_in_set", "target_likelihood", "top_fp_likelihood", "top_likelihood"),
    "sources": ("predicted_source", "target_source"),
    "words": ("facets", "tags", "unseen_words"),
    "context": (*CONTEXT_FIELDS, *LANDMARK_FIELDS),
    "row": ("index", "scene"),
}
SAMPLE_ENTITIES: Final = tuple(f"{SAMPLES}/{g}" for g in SAMPLE_GROUPS)
REPORT_FIELDS: Final = tuple(f.name for f in dataclasses.fields(SampleRow) if f.metadata.get("report"))


def column(entity: str, component: str) -> str:
    """The reader's column name of an entity's component (``/samples:category``)."""
    return f"/{entity}:{component}"
