"""The relation reading: an instruction that names a landmark ("the cup next to the blue box") raises the
likelihood of the candidates next to what the model finds for that landmark.

A model of per-candidate likelihoods reads "next to the blue box" only as well as its training taught it
(the mtcm-ctx preset at 400 training images: the target on top for 57 % of relation instructions, against
99 % of plain ones). The model itself finds the landmark (``Inference.landmarks``: the landmark phrase read as
an instruction, a likelihood per candidate); the reading adds to each candidate's logit, before Platt scaling,
one weight per reading of "next to" (``READINGS``, ``relation_mask``): ``next to`` (a landmark within 1.5 times
the candidate's nearest neighbour) and ``nearness`` (1 where it is its nearest neighbour, falling to 0 at that
reach; ``facets.landmark_nearness``). Every other candidate counts as the landmark by its share of the landmark
phrase's likelihood (``facets.share_nearness``), not all or nothing: the phrase read alone also fits candidates
that are not the landmark ("the white flask" finds the pink flask the instruction asks for), and a candidate
the phrase fits may still be the target. Graded, not "the nearest one alone": two candidates about equally near
the landmark keep about equal raises, so the words' ambiguity stays in the sets. How much of each the data's
annotators mean is not assumed: both weights are fitted on a split carved from training (the early-stopping
split; every held-out scene where that holds fewer than ``MIN_RELATIONS`` relation instructions with a landmark,
or where there is none), the pair of ``WEIGHTS`` that minimises the negative log-likelihood of the target under a
softmax over each relation instruction's candidates. (0, 0), the model as it is, whenever reading does not help
there or there are fewer than ``MIN_RELATIONS`` such instructions. Platt, the thresholds and the candidate sets are
then fitted on the read likelihoods. Checkpoints calibrated before the shares read their landmarks as the set the
model finds for the phrase, none of them raised (``calibration.LANDMARK_WEIGHINGS`` "set").
"""

from __future__ import annotations

import itertools
from typing import Any, Final

import numpy as np

from mtcm_viz.reliability.calibration import TINY, _logit
from mtcm_viz.words.facets import Box, landmark_nearness, share_nearness

WEIGHTS: Final = tuple(float(w) for w in np.arange(0.0, 12.01, 0.5))  # each reading's logit, the grid fitted over
READINGS: Final = ("next to", "nearness")  # the columns of a relation mask, one weight each
UNREAD: Final = (0.0, 0.0)  # no reading
MIN_RELATIONS: Final = 20  # relation instructions with a target and a landmark needed to fit a weight


def read_relation(p: np.ndarray, near: np.ndarray | None, weights: tuple[float, float]) -> np.ndarray:
    """Raw likelihoods ``p`` of one instruction's candidates with ``weights`` (one per reading) added to the logit
    of those ``near`` its landmark (per candidate, one 0 / 1 column per reading of ``READINGS``; None: no
    landmark, ``p`` unchanged)."""
    if near is None or not any(weights):
        return p
    x = _logit(np.asarray(p, dtype=np.float64), TINY) + raise_of(near, weights)
    return (1.0 / (1.0 + np.exp(-x))).astype(np.float32)


def relation_mask(landmarks: list[int], boxes: list[Box], shares: np.ndarray | None = None) -> np.ndarray:
    """A scene's relation mask (one row per candidate of ``boxes``, one column per reading of ``READINGS``). With
    ``shares`` (the landmark phrase's likelihood per candidate; ``calibration.LANDMARK_WEIGHINGS`` "shares"): both
    readings of every other candidate, each weighed by its share of that likelihood (``facets.share_nearness``).
    Without (checkpoints calibrated before, "set"): whether it lies next to one of ``landmarks`` (0 / 1), and how near, graded (1 where
    one is its nearest neighbour, down to 0 at the reach of "next to"; ``facets.landmark_nearness``); 0 for the
    landmarks themselves."""
    rows = landmark_nearness(landmarks, boxes) if shares is None else share_nearness([float(q) for q in shares], boxes)
    return np.array(rows, dtype=np.float32).reshape(-1, len(READINGS))


def raise_of(near: np.ndarray, weights: tuple[float, float]) -> np.ndarray:
    """Per candidate, the logit the reading adds (``near``: its relation mask)."""
    return np.asarray(near, dtype=np.float64).reshape(-1, len(READINGS)) @ np.asarray(weights, dtype=np.float64)


def read_all(
    likelihoods: list[np.ndarray], near: list[np.ndarray | None], weights: tuple[float, float]
) -> list[np.ndarray]:
    """``read_relation`` of every instruction (``near``: one mask or None per instruction)."""
    return [read_relation(p, m, weights) for p, m in zip(likelihoods, near)]


def _nll(rows: list[tuple[np.ndarray, int, np.ndarray]], weights: tuple[float, float]) -> float:
    out = 0.0
    for x, t, m in rows:
        y = x + m @ np.asarray(weights)
        y = y - y.max()
        out -= y[t] - np.log(np.exp(y).sum())
    return out / len(rows)


def fit_relation_weights(
    likelihoods: list[np.ndarray], targets: list[int | None], near: list[np.ndarray | None]
) -> tuple[tuple[float, float], dict[str, Any]]:
    """(the weights, what the fit saw) from a split's raw likelihoods, targets and masks (``read_relation``)."""
    rows = [
        (_logit(np.asarray(p, dtype=np.float64), TINY), t, np.asarray(m, dtype=np.float64).reshape(-1, len(READINGS)))
        for p, t, m in zip(likelihoods, targets, near)
        if t is not None and m is not None and np.any(m)
    ]
    info: dict[str, Any] = {"relations": len(rows)}
    if len(rows) < MIN_RELATIONS:
        return UNREAD, {**info, "note": f"fewer than {MIN_RELATIONS} relation instructions with a landmark"}
    nll = {w: _nll(rows, w) for w in itertools.product(WEIGHTS, repeat=len(READINGS))}
    best = min(nll, key=lambda w: (nll[w], sum(w), w))
    hits = lambda w: sum(int(np.argmax(x + m @ np.asarray(w))) == t for x, t, m in rows)
    return best, {
        **info,
        "weights": dict(zip(READINGS, best)),
        "nll_unread": nll[UNREAD],
        "nll_read": nll[best],
        "top1_unread": hits(UNREAD) / len(rows),
        "top1_read": hits(best) / len(rows),
    }
