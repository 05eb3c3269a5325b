"""Training pairs: each sample's correct pair and gamma incorrect pairs from the same image."""

from __future__ import annotations

import numpy as np

from mtcm_viz.inputs import FeatureSet


def absent_copy_pairs(fs: FeatureSet, samples: np.ndarray, share: float, rng: np.random.Generator):
    """Copies of a seeded ``share`` of ``samples`` (those with a target and another candidate) whose target is
    removed from the candidates: every other candidate an incorrect pair, the target's source kept. Any
    data set, PFN-PIC included, so teaches "none of these fits". Returns (pair_sample, pair_cand, y_targ, y_src)."""
    ps, pc, ys = [], [], []
    for s in samples:
        t = fs.sample_target[s]
        if t < 0 or rng.random() >= share:
            continue
        others = fs.scene_candidates(s)
        others = others[others != t]
        ps.extend([s] * len(others)), pc.extend(others.tolist()), ys.extend([fs.sample_source[s]] * len(others))
    return (
        np.asarray(ps, dtype=np.int64),
        np.asarray(pc, dtype=np.int64),
        np.zeros(len(ps), dtype=np.int64),
        np.asarray(ys, dtype=np.int64),
    )


def training_pairs(
    fs: FeatureSet,
    samples: np.ndarray,
    gamma: int,
    rng: np.random.Generator,
    *,
    triplets: bool = False,
    negatives: str = "random",
):
    """Correct pairs (i, i) and gamma incorrect pairs (i, j), j a random other candidate of the image.

    Samples without a target give gamma + 1 incorrect pairs. With ``negatives="all"`` every other
    candidate of the image is an incorrect pair (gamma is not used): the look-alikes that random
    sampling rarely draws are always there, as they are when every candidate is scored. With ``triplets`` (Classic), also (k, i):
    the instruction of another candidate k of the same image with candidate i, and the triplets.
    Returns (pair_sample, pair_cand, y_targ, y_src, triplets or None).
    """
    ps, pc, yt, ys, trip = [], [], [], [], []
    by_scene: dict[int, list[int]] = {}
    if triplets:
        for s in range(fs.n_samples):
            if fs.sample_target[s] >= 0:
                by_scene.setdefault(int(fs.sample_scene[s]), []).append(s)
    for s in samples:
        cands = fs.scene_candidates(s)
        t = fs.sample_target[s]
        src = fs.sample_source[s]
        others = cands[cands != t]
        if t >= 0:
            pos = len(ps)
            ps.append(s), pc.append(t), yt.append(1), ys.append(src)
        if len(others) == 0:
            continue
        n_neg = gamma if t >= 0 else gamma + 1
        if triplets and t < 0:
            continue
        js = others if negatives == "all" else rng.choice(others, size=n_neg, replace=len(others) < n_neg)
        for j in js:
            neg = len(ps)
            ps.append(s), pc.append(j), yt.append(0), ys.append(src)
            if triplets:
                mates = [m for m in by_scene.get(int(fs.sample_scene[s]), []) if fs.sample_target[m] != t]
                k = -1
                if mates:
                    k = len(ps)
                    ps.append(int(rng.choice(mates))), pc.append(t), yt.append(0), ys.append(-1)
                trip.append((pos, neg, k))
    return (
        np.asarray(ps),
        np.asarray(pc),
        np.asarray(yt),
        np.asarray(ys),
        np.asarray(trip, dtype=np.int64).reshape(-1, 3) if triplets else None,
    )
