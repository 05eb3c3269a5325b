"""Which candidates of a scene look alike: what tells "the words fit several" (two red cups, "the red cup") from the
model's own doubt (a red cup and a red ball it cannot tell apart), whatever the model's strength.

How alike two candidates are (``LOOKALIKE_MEASURE``, "appearance+colour"): the cosine of the image encoder's
features of their crops (the pretrained encoder's, which no training changes) times the overlap of their colour
histograms (``mtcm_viz.features.colour``, compared by ``colour_overlap``; the encoders see a kind's shape better
than its colour, so two cups of different colours are close to them). Both are 1 for an object and its copy.
Two candidates look alike when they are at least as alike as the ``LOOKALIKE_SHARE`` closest of all the pairs of
candidates that share a scene in the checkpoint's calibration split: a cut chosen on data carved from training
and stored in the checkpoint (``Calibration.lookalike_similarity``, with the measure it cuts,
``lookalike_measure``; checkpoints calibrated before colour was read store "appearance", the cosine alone, and are
read so). Triage calls a set ``ambiguous`` only where its two best candidates look alike.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Final

import numpy as np

from mtcm_viz.defaults import LOOKALIKE_SHARE

MIN_PAIRS = 20  # fewer pairs than this in the calibration split: no cut (triage then reads the words alone)
MEASURES: Final = ("appearance", "appearance+colour")  # what a cut was taken on: the cosine, or it times colour
LOOKALIKE_MEASURE: Final = "appearance+colour"  # what a calibration fitted by this version cuts

Colours = Callable[[int], np.ndarray]  # scene index -> its candidates' colour histograms


def _unit(img) -> np.ndarray:
    x = np.asarray(img, dtype=np.float64)
    return x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12)


def colour_overlap(hists: np.ndarray) -> np.ndarray:
    """(n, n) Bhattacharyya coefficients of one scene's colour histograms (each summing to 1): 1 for the same
    colours, 0 for none shared."""
    root = np.sqrt(np.asarray(hists, dtype=np.float64))
    return root @ root.T


def scene_similarity(x: np.ndarray, cand_offset: np.ndarray, k: int, colours: Colours | None) -> np.ndarray:
    """(n, n) how alike scene ``k``'s candidates are: the cosine of their unit features ``x``, times their colour
    overlap when ``colours`` is given."""
    rows = x[int(cand_offset[k]) : int(cand_offset[k + 1])]
    sim = rows @ rows.T
    return sim * colour_overlap(colours(k)) if colours is not None else sim


def scene_pairs(img, cand_offset: np.ndarray, scenes, colours: Colours | None = None) -> np.ndarray:
    """How alike every pair of candidates that share one of ``scenes`` is (features ``img``, one row per
    candidate; scene k's candidates are rows ``cand_offset[k]`` to ``cand_offset[k + 1]``; ``colours``: see
    ``scene_similarity``)."""
    x, out = _unit(img), []
    for k in scenes:
        sim = scene_similarity(x, cand_offset, k, colours)
        out.append(sim[np.triu_indices(len(sim), 1)])
    return np.concatenate(out) if out else np.zeros(0)


def lookalike_cut(
    img, cand_offset: np.ndarray, scenes, colours: Colours | None = None, share: float = LOOKALIKE_SHARE
) -> float | None:
    """The similarity above which two candidates look alike: the ``share`` quantile of the pairs of ``scenes``
    (None with fewer than MIN_PAIRS pairs)."""
    pairs = scene_pairs(img, cand_offset, scenes, colours)
    return float(np.quantile(pairs, share)) if len(pairs) >= MIN_PAIRS else None


def lookalike_pairs(img, cand_offset: np.ndarray, cut: float, colours: Colours | None = None) -> list[list[list[int]]]:
    """Per scene, every candidate's look-alikes: the other candidates of its scene at least ``cut`` alike (pairs,
    not chains: a red cup like a red can like a red ball does not make the cup like the ball)."""
    x, out = _unit(img), []
    for k in range(len(cand_offset) - 1):
        close = scene_similarity(x, cand_offset, k, colours) >= cut
        out.append([[int(j) for j in np.flatnonzero(close[i]) if j != i] for i in range(len(close))])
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
