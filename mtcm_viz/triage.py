"""Error triage: one category per sample from its likelihoods, source predictions and the ground truth.

The paper triaged its errors by hand (Fig. 5); this does it automatically. "Likely" means a
(calibrated) likelihood >= the threshold; the top candidate is the most likely one. Categories,
in this priority order (the first that holds wins):

Samples whose target is in the scene:
1. ``wrong_source``  -- the source the instruction names (the named-source head, which reads the
                        words alone; without one, MLP-S at the top candidate), confidently (p at least
                        the confidence calibrated for it, else 0.5),
                        is not where the top candidate lies: the words point at a source that does
                        not hold the best-fitting object. Only with ``read_sources``: predict sets it
                        when that reader was reliable on the calibration split.

2. ``correct``       -- the target is the top candidate, likely, and no other likely candidate
                        comes within ``margin`` of it.
3. ``ambiguous``     -- the target is likely and another likely candidate comes within ``margin``
                        of the top one: the words fit several candidates about equally. When the
                        source reader is read and sure, only candidates in the source the words
                        name count (a look-alike in another bin does not fit "from the left box").
4. ``none_likely``   -- no candidate is likely: the target is a false negative.
5. ``misclassified`` -- any other error (another candidate clearly preferred).

Samples whose target is absent from the scene:
- ``correct_reject`` -- no candidate is likely;
- ``false_accept``   -- some candidate is likely.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np

CATEGORIES: Final = (
    "correct",
    "ambiguous",
    "none_likely",
    "wrong_source",
    "misclassified",
    "correct_reject",
    "false_accept",
)
ERROR_CATEGORIES: Final = ("ambiguous", "none_likely", "wrong_source", "misclassified", "false_accept")
OUTCOMES: Final = ("TP", "TN", "FP", "FN")  # class ids 0..3 of the candidate boxes
MARGIN: Final = 0.1  # likely candidates within this much of the top one are "about equal"
SOURCE_CONFIDENCE: Final = 0.5  # MLP-S must be at least this sure of the source it reads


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
    target_source: int | None,
    source_probs: np.ndarray | None = None,
    named_source: np.ndarray | None = None,
    margin: float = MARGIN,
    read_sources: bool = True,
    source_confidence: float = SOURCE_CONFIDENCE,
) -> SampleTriage:
    """The category of one sample (see the module docstring for the priority order)."""
    lik = np.asarray(likelihood, dtype=np.float64)
    likely = set(np.flatnonzero(lik >= threshold).tolist())
    top = int(np.argmax(lik))
    pred_src = int(np.argmax(source_probs[top])) if source_probs is not None else int(candidate_sources[top])
    others = [k for k in range(len(lik)) if k != target]
    top_fp = max(others, key=lambda k: lik[k]) if others else None
    oc = outcomes(lik, target, threshold)
    if target is None:
        cat = "correct_reject" if not likely else "false_accept"
        return SampleTriage(cat, oc, None, float(lik[top]), top, pred_src, None)
    near_top = {k for k in likely if lik[k] >= lik[top] - margin}
    named = named_source if named_source is not None else source_probs[top] if source_probs is not None else None
    reads = read_sources and named is not None and float(np.max(named)) >= source_confidence
    names_other_source = reads and int(np.argmax(named)) != candidate_sources[top]
    if reads:  # look-alikes in other sources do not fit words that name the top candidate's source
        near_top = {k for k in near_top if candidate_sources[k] == int(np.argmax(named))}
    if names_other_source:
        cat = "wrong_source"
    elif top == target and near_top == {target}:
        cat = "correct"
    elif target in near_top:
        cat = "ambiguous"
    elif not likely:
        cat = "none_likely"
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
    )


def triage_samples(
    samples: list, scores, threshold: float, *, read_sources: bool = True, source_confidence: float | None = None
) -> list[SampleTriage]:
    """The triage of every sample of a split from its scores (``inputs.Scores``); ``source_confidence``:
    how sure the source reader must be (the calibrated one; default ``SOURCE_CONFIDENCE``)."""
    return [
        categorize(
            scores.likelihood[i],
            s.target,
            threshold,
            candidate_sources=s.scene.candidate_sources,
            target_source=s.target_source,
            source_probs=scores.source[i],
            named_source=scores.named_source[i] if scores.named_source is not None else None,
            read_sources=read_sources,
            source_confidence=SOURCE_CONFIDENCE if source_confidence is None else source_confidence,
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
