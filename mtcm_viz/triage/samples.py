"""Error triage: one category per sample from its candidate set, source predictions and the ground truth.

The paper triaged its errors by hand (Fig. 5); this does it automatically. Each instruction gets a
*candidate set* (``mtcm_viz.reliability.conformal``): the candidates its words could mean, calibrated on the split
carved from training so that the target is in it for a share >= the coverage (default 0.9) of
instructions; it may hold no candidate ("none of these fits"). Checkpoints trained before the sets
fall back to the candidates that are likely (calibrated likelihood >= the threshold). The threshold
keeps deciding the boxes' TP / FP / TN / FN and region-wise accuracy. Categories, in this priority
order (the first that holds wins):

Samples whose target is in the scene (the candidates that *fit* are the set's and the likely ones, and where the
source reader is read and sure, only those in the source the words name: a look-alike in another bin does not fit
"from the left box"):
1. ``wrong_source``  -- the words name a source (the named-source head, which reads the words alone;
                        without one, MLP-S at the top candidate; confidently: p at least the confidence
                        calibrated for it, else 0.5) in which no set member lies (an empty set: where the
                        top candidate does not lie): the words point at a source that does not hold what
                        fits them. Only with ``read_sources``: predict sets it when that reader was
                        reliable on the calibration split.
2. ``none_likely``   -- the set holds no candidate: the model says nothing fits (target absent, or
                        the words do not describe the target: the paper's "green ball" that is yellow).
3. ``ambiguous``     -- two or more candidates fit, and nothing in the words tells the two best apart (the
                        target and its most likely rival, or the two most likely where the target does not
                        fit; ``facets.telling_facet``: no size word where their sizes differ, no ordinal where
                        they lie apart, no negation, no relation unless only one of them is next to what
                        its landmark phrase names (``facets.both_next_to``, the landmark found by the model,
                        ``Inference.landmarks``), no named source that only one of them lies in), and the
                        two look alike (``reliability.lookalikes``: the image encoder's features of
                        their crops, where the checkpoint stored a cut): the words fit several, whether or not
                        the annotator's pick is among them.
4. ``unsure``        -- the target and a rival fit, but something tells the two apart (``told_by``: the words'
                        "size", "ordinal", "relation", "negation" or "source", or "appearance": the two do not
                        look alike, so the words' kind and colour fit one): the words single out one
                        candidate, and the model could not tell which. Without the words (``words`` None)
                        only the appearance tells.
5. ``correct``       -- the target is the one candidate that fits.
6. ``misclassified`` -- what fits is another candidate (or others the words tell apart), not the target.

Samples whose target is absent from the scene:
- ``correct_reject`` -- the set holds no candidate;
- ``false_accept``   -- it holds some.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np

from mtcm_viz.reliability.conformal import Conformal, candidates_of, set_members
from mtcm_viz.triage.categories import CATEGORIES, ERROR_CATEGORIES
from mtcm_viz.words.facets import pair_told_by

__all__ = ["CATEGORIES", "ERROR_CATEGORIES"]  # re-exported: the names live in mtcm_viz.triage.categories

OUTCOMES: Final = ("TP", "TN", "FP", "FN")  # class ids 0..3 of the candidate boxes
SOURCE_CONFIDENCE: Final = 0.5  # MLP-S must be at least this sure of the source it reads
SUSPECT_MARGIN: Final = 0.5  # the viewer's suspects tab: the model prefers another candidate by this much


def suspect_margin(
    target: int | None, target_likelihood: float | None, top: int, top_likelihood: float
) -> float | None:
    """How much more likely the model finds another candidate than the annotated target (a label to check, as
    cleanlab ranks label issues by self-confidence); None when it prefers the target or there is none."""
    if target is None or target < 0 or target_likelihood is None or top == target:
        return None
    return float(top_likelihood) - float(target_likelihood)


@dataclass
class SampleTriage:
    """One sample's triage: its category and what it was decided from."""

    category: str
    outcomes: list[int]  # per candidate, index into OUTCOMES
    target_likelihood: float | None
    top_fp_likelihood: float | None  # highest likelihood among non-target candidates
    top_candidate: int
    predicted_source: int | None  # argmax of y_src at the top candidate (its own source without MLP-S)
    top1_correct: bool | None
    members: list[int]  # the candidate set (candidate indices, then NONE when "none of these" is in it)
    target_in_set: bool  # the annotated answer is in the set: the target; for an absent target, no candidate
    told_by: str | None = None  # ``unsure``: what tells the target from its closest rival (words or appearance)
    lookalikes: list[list[int]] | None = None  # every candidate's look-alikes (``reliability.lookalikes``)
    landmarks: list[int] | None = None  # the candidates the words' landmark phrase names (``Inference.landmarks``)

    @property
    def set_candidates(self) -> list[int]:
        return candidates_of(self.members)


def outcomes(likelihood: np.ndarray, target: int | None, threshold: float) -> list[int]:
    """TP / TN / FP / FN of every candidate (class ids 0..3)."""
    out = []
    for k, lik in enumerate(likelihood):
        likely = lik >= threshold
        is_t = k == target
        out.append(0 if likely and is_t else 2 if likely else 3 if is_t else 1)
    return out


def categorize(
    likelihood: np.ndarray,
    target: int | None,
    threshold: float,
    *,
    candidate_sources: list[int],
    source_probs: np.ndarray | None = None,
    named_source: np.ndarray | None = None,
    members: list[int] | None = None,
    read_sources: bool = True,
    source_confidence: float | None = None,
    words: str | None = None,
    candidate_boxes: list | None = None,
    lookalikes: list[list[int]] | None = None,
    landmarks: list[int] | None = None,
) -> SampleTriage:
    """The category of one sample from its candidate set ``members`` (default: the likely candidates), its
    instruction's ``words``, its ``candidate_boxes`` (x, y, w, h each), its candidates' ``lookalikes`` and the
    candidates its relation's ``landmarks`` phrase names (see the module docstring for the priority order)."""
    lik = np.asarray(likelihood, dtype=np.float64)
    members = set_members(lik, threshold) if members is None else list(members)
    in_set = candidates_of(members)
    top = int(np.argmax(lik))
    pred_src = int(np.argmax(source_probs[top])) if source_probs is not None else int(candidate_sources[top])
    others = [k for k in range(len(lik)) if k != target]
    top_fp = max(others, key=lambda k: lik[k]) if others else None
    oc = outcomes(lik, target, threshold)
    if target is None:
        cat = "correct_reject" if not in_set else "false_accept"
        return SampleTriage(
            cat, oc, None, float(lik[top]), top, pred_src, None, members, not in_set, None, lookalikes, landmarks
        )
    named = named_source if named_source is not None else source_probs[top] if source_probs is not None else None
    sure = SOURCE_CONFIDENCE if source_confidence is None else source_confidence  # None: not calibrated
    reads = read_sources and named is not None and float(np.max(named)) >= sure
    fitting = sorted(set(in_set) | {k for k in range(len(lik)) if lik[k] >= threshold}, key=lambda k: -lik[k])
    if reads:  # look-alikes in other sources do not fit words that name a source
        named_k = int(np.argmax(named))
        fitting = [k for k in fitting if candidate_sources[k] == named_k]
    told = None
    if reads and not any(candidate_sources[k] == named_k for k in in_set or [top]):
        cat = "wrong_source"
    elif not in_set:
        cat = "none_likely"
    elif len(fitting) >= 2:  # the words may fit several: unless something in them tells the two best apart
        first = target if target in fitting else fitting[0]
        rival = next(k for k in fitting if k != first)
        if words is not None:
            told = pair_told_by(words, candidate_sources, candidate_boxes or None, first, rival, landmarks)
        if told is None and lookalikes is not None and rival not in lookalikes[first]:
            told = "appearance"  # they do not look alike: what the words say of kind and colour fits one
        cat = "ambiguous" if told is None else "unsure" if first == target else "misclassified"
    elif target in fitting:
        cat = "correct"
    else:
        cat = "misclassified"
    return SampleTriage(
        cat,
        oc,
        float(lik[target]),
        float(lik[top_fp]) if top_fp is not None else None,
        top,
        pred_src,
        bool(top == target),
        members,
        target in in_set,
        told if cat == "unsure" else None,
        lookalikes,
        landmarks,
    )


def candidate_sets(
    likelihoods: list[np.ndarray],
    threshold: float,
    conformal: Conformal | None,
    coverage: float,
    absent_error: float | None = None,
    groups: list[int] | None = None,
) -> list[list[int]]:
    """Every sample's candidate set: conformal at ``coverage`` (and the absent test at ``absent_error``, default
    the calibrated one; ``groups``: each sample's group, ``inference.untold_groups``) when calibrated, else the
    likely candidates."""
    if conformal is None:
        return [set_members(lik, threshold) for lik in likelihoods]
    return conformal.sets(likelihoods, coverage, absent_error, groups)


def triage_samples(
    samples: list,
    scores,
    threshold: float,
    *,
    sets: list[list[int]] | None = None,
    read_sources: bool = True,
    source_confidence: float | None = None,
    lookalikes: list[list[list[int]]] | None = None,
    landmarks: list[list[int] | None] | None = None,
) -> list[SampleTriage]:
    """The triage of every sample of a split from its scores (``inputs.Scores``) and candidate sets (default:
    the likely candidates); ``source_confidence``: how sure the source reader must be (the calibrated one;
    default ``SOURCE_CONFIDENCE``); ``lookalikes``: per sample, each candidate's look-alikes; ``landmarks``: per
    sample, the candidates its relation's landmark phrase names (``Inference.triage_options`` gives them all)."""
    return [
        categorize(
            scores.likelihood[i],
            s.target,
            threshold,
            candidate_sources=s.scene.candidate_sources,
            source_probs=scores.source[i],
            named_source=scores.named_source[i] if scores.named_source is not None else None,
            members=None if sets is None else sets[i],
            read_sources=read_sources,
            source_confidence=source_confidence,
            words=s.instruction,
            candidate_boxes=[b.as_xywh() for b in s.scene.candidates],
            lookalikes=None if lookalikes is None else lookalikes[i],
            landmarks=None if landmarks is None else landmarks[i],
        )
        for i, s in enumerate(samples)
    ]


def is_likely(outcome: int) -> bool:
    """TP or FP: the candidate was predicted likely."""
    return outcome in (0, 2)


def agreement(
    categories: list[str], tags: list[tuple[str, ...]], category: str | tuple[str, ...], tag: str
) -> dict[str, float | int | None]:
    """Precision and recall of a category (or set of categories) against a data set tag."""
    cats = (category,) if isinstance(category, str) else tuple(category)
    pred = np.array([c in cats for c in categories])
    true = np.array([tag in t for t in tags])
    tp = int(np.sum(pred & true))
    return {
        "tp": tp,
        "predicted": int(pred.sum()),
        "tagged": int(true.sum()),
        "precision": tp / int(pred.sum()) if pred.any() else None,
        "recall": tp / int(true.sum()) if true.any() else None,
    }
