"""Which candidates of a scene look alike: what tells "the words fit several" (two red cups, "the red cup") from the
model's own doubt (a red cup and a red ball it cannot tell apart), whatever the model's strength.

Two candidates look alike when the image encoder's features of their crops (the pretrained encoder's, which no
training changes) are at least as close (cosine) as the ``LOOKALIKE_SHARE`` closest of all the pairs of candidates
that share a scene in the checkpoint's calibration split: a cut chosen on data carved from training and stored in
the checkpoint (``Calibration.lookalike_similarity``). Triage calls a set ``ambiguous`` only where its two best
candidates look alike. The pretrained encoders see a kind's shape better than its colour: two cups of different
colours can look alike to them, and a model's doubt between those two then shows as ``ambiguous``.
"""

from __future__ import annotations

import numpy as np

from mtcm_viz.defaults import LOOKALIKE_SHARE

MIN_PAIRS = 20  # fewer pairs than this in the calibration split: no cut (triage then reads the words alone)


def _unit(img) -> np.ndarray:
    x = np.asarray(img, dtype=np.float64)
    return x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12)


def scene_pairs(img, cand_offset: np.ndarray, scenes) -> np.ndarray:
    """The cosine similarity of every pair of candidates that share one of ``scenes`` (features ``img``, one row
    per candidate; scene k's candidates are rows ``cand_offset[k]`` to ``cand_offset[k + 1]``)."""
    x, out = _unit(img), []
    for k in scenes:
        rows = x[int(cand_offset[k]) : int(cand_offset[k + 1])]
        out.append((rows @ rows.T)[np.triu_indices(len(rows), 1)])
    return np.concatenate(out) if out else np.zeros(0)


def lookalike_cut(img, cand_offset: np.ndarray, scenes, share: float = LOOKALIKE_SHARE) -> float | None:
    """The similarity above which two candidates look alike: the ``share`` quantile of the pairs of ``scenes``
    (None with fewer than MIN_PAIRS pairs)."""
    pairs = scene_pairs(img, cand_offset, scenes)
    return float(np.quantile(pairs, share)) if len(pairs) >= MIN_PAIRS else None


def lookalike_pairs(img, cand_offset: np.ndarray, cut: float) -> list[list[list[int]]]:
    """Per scene, every candidate's look-alikes: the other candidates of its scene at least ``cut`` alike (pairs,
    not chains: a red cup like a red can like a red ball does not make the cup like the ball)."""
    x, out = _unit(img), []
    for k in range(len(cand_offset) - 1):
        rows = x[int(cand_offset[k]) : int(cand_offset[k + 1])]
        close = (rows @ rows.T) >= cut
        out.append([[int(j) for j in np.flatnonzero(close[i]) if j != i] for i in range(len(rows))])
    return out


def joined(lookalikes: list[list[int]] | None) -> str:
    """A sample's look-alikes as a recording stores them: per candidate its look-alikes joined by "+", the
    candidates by ";" ("" when none were computed)."""
    return "" if lookalikes is None else ";".join("+".join(str(j) for j in js) for js in lookalikes)


def parsed(text: str, n: int) -> list[list[int]] | None:
    """``joined``'s inverse for ``n`` candidates (None for ""); a ValueError says what is wrong."""
    if not text:
        return None
    parts = text.split(";")
    if len(parts) != n:
        raise ValueError(f"expected {n} candidates' look-alikes, got {len(parts)}")
    out = [[int(j) for j in p.split("+")] if p else [] for p in parts]
    if any(not 0 <= j < n for js in out for j in js):
        raise ValueError(f"a look-alike index out of range for {n} candidates")
    return out
