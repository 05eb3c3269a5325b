"""The relation reading: an instruction that names a landmark ("the cup next to the blue box") raises the
likelihood of the candidates next to what the model finds for that landmark.

A model of per-candidate likelihoods reads "next to the blue box" only as well as its training taught it
(the mtcm-ctx preset at 400 training images: the target on top for 57 % of relation instructions, against
99 % of plain ones). The model itself finds the landmark (``Inference.landmarks``: the landmark phrase read as
an instruction); the reading adds ``weight`` to the logit of every candidate next to it that is not the
landmark itself (``facets.near_landmark``), before Platt scaling. The weight is fitted on a split carved from
training (the early-stopping split; every held-out scene where that holds fewer than ``MIN_RELATIONS`` relation
instructions with a landmark, or where there is none): the one of ``WEIGHTS`` that minimises the
negative log-likelihood of the target under a softmax over each relation instruction's candidates. 0, the
model as it is, whenever reading does not help there or there are fewer than ``MIN_RELATIONS`` such
instructions. Platt, the thresholds and the candidate sets are then fitted on the read likelihoods.
"""

from __future__ import annotations

from typing import Any, Final

import numpy as np

from mtcm_viz.reliability.calibration import TINY, _logit

WEIGHTS: Final = tuple(float(w) for w in np.arange(0.0, 8.01, 0.5))  # the logit added next to the landmark
MIN_RELATIONS: Final = 20  # relation instructions with a target and a landmark needed to fit a weight


def read_relation(p: np.ndarray, near: np.ndarray | None, weight: float) -> np.ndarray:
    """Raw likelihoods ``p`` of one instruction's candidates with ``weight`` added to the logit of those ``near``
    its landmark (a bool per candidate; None: no landmark, ``p`` unchanged)."""
    if near is None or weight == 0:
        return p
    x = _logit(np.asarray(p, dtype=np.float64), TINY) + weight * np.asarray(near, dtype=np.float64)
    return (1.0 / (1.0 + np.exp(-x))).astype(np.float32)


def read_all(likelihoods: list[np.ndarray], near: list[np.ndarray | None], weight: float) -> list[np.ndarray]:
    """``read_relation`` of every instruction (``near``: one mask or None per instruction)."""
    return [read_relation(p, m, weight) for p, m in zip(likelihoods, near)]


def _nll(rows: list[tuple[np.ndarray, int, np.ndarray]], weight: float) -> float:
    out = 0.0
    for p, t, m in rows:
        x = _logit(np.asarray(p, dtype=np.float64), TINY) + weight * m
        x = x - x.max()
        out -= x[t] - np.log(np.exp(x).sum())
    return out / len(rows)


def fit_relation_weight(
    likelihoods: list[np.ndarray], targets: list[int | None], near: list[np.ndarray | None]
) -> tuple[float, dict[str, Any]]:
    """(the weight, what the fit saw) from a split's raw likelihoods, targets and masks (``read_relation``)."""
    rows = [
        (p, t, np.asarray(m, dtype=np.float64))
        for p, t, m in zip(likelihoods, targets, near)
        if t is not None and m is not None and np.any(m)
    ]
    info: dict[str, Any] = {"relations": len(rows)}
    if len(rows) < MIN_RELATIONS:
        return 0.0, {**info, "note": f"fewer than {MIN_RELATIONS} relation instructions with a landmark"}
    nll = {w: _nll(rows, w) for w in WEIGHTS}
    best = min(WEIGHTS, key=lambda w: (nll[w], w))
    hits = lambda w: sum(int(np.argmax(_logit(np.asarray(p, np.float64), TINY) + w * m)) == t for p, t, m in rows)
    return best, {
        **info,
        "nll_unread": nll[0.0],
        "nll_read": nll[best],
        "top1_unread": hits(0.0) / len(rows),
        "top1_read": hits(best) / len(rows),
    }
