"""The paper's evaluation protocol: top-1, region-wise accuracy per gamma, F1, ROC AUC, source accuracy."""

from __future__ import annotations

import numpy as np


def top1(likelihoods: list[np.ndarray], targets: list[int | None]) -> float:
    """Share of samples with a target whose highest-likelihood candidate is the target."""
    hits = [int(np.argmax(lik) == t) for lik, t in zip(likelihoods, targets) if t is not None]
    return float(np.mean(hits)) if hits else float("nan")


def region_pairs(
    likelihoods: list[np.ndarray], targets: list[int | None], gamma: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """R(i) = R+(i) with gamma R-(i): each target's correct pair plus gamma incorrect pairs.

    The incorrect candidates j != i are drawn at random (with replacement) from the same image.
    Returns (scores, labels) over all pairs.
    """
    scores, labels = [], []
    for lik, t in zip(likelihoods, targets):
        if t is None or len(lik) < 2:
            continue
        others = np.delete(np.arange(len(lik)), t)
        scores.append(lik[t])
        labels.append(1)
        js = rng.choice(others, size=gamma, replace=True)
        scores.extend(lik[js])
        labels.extend([0] * gamma)
    return np.asarray(scores, dtype=np.float64), np.asarray(labels, dtype=np.int64)


def region_draws(likelihoods: list[np.ndarray], targets: list[int | None], gamma: int, trials: int):
    """The region-wise protocol's pairs, one (scores, labels) per trial, trial k drawn with seed [k, gamma]:
    ``evaluate`` and the training epoch line read the same draws, so one checkpoint has one figure."""
    return [region_pairs(likelihoods, targets, gamma, np.random.default_rng([k, gamma])) for k in range(trials)]


def accuracy(scores: np.ndarray, labels: np.ndarray, threshold: float = 0.5) -> float:
    """E_r: share of pairs whose likelihood lies on the right side of the threshold."""
    return float(np.mean((scores >= threshold).astype(np.int64) == labels)) if len(labels) else float("nan")


def f1(scores: np.ndarray, labels: np.ndarray, threshold: float = 0.5) -> float:
    """F1 of the likely class at the threshold."""
    pred = scores >= threshold
    tp = int(np.sum(pred & (labels == 1)))
    fp = int(np.sum(pred & (labels == 0)))
    fn = int(np.sum(~pred & (labels == 1)))
    return 2 * tp / (2 * tp + fp + fn) if tp + fp + fn else float("nan")


def roc_auc(scores: np.ndarray, labels: np.ndarray) -> float:
    """Probability that a random positive scores above a random negative (ties count one half)."""
    pos, neg = scores[labels == 1], scores[labels == 0]
    if len(pos) == 0 or len(neg) == 0:
        return float("nan")
    order = np.argsort(np.concatenate([pos, neg]), kind="mergesort")
    allv = np.concatenate([pos, neg])[order]
    ranks = np.empty(len(allv))
    i = 0
    while i < len(allv):  # average ranks over ties
        j = i
        while j + 1 < len(allv) and allv[j + 1] == allv[i]:
            j += 1
        ranks[i : j + 1] = (i + j) / 2 + 1
        i = j + 1
    r = np.empty(len(allv))
    r[order] = ranks
    r_pos = r[: len(pos)].sum()
    return float((r_pos - len(pos) * (len(pos) + 1) / 2) / (len(pos) * len(neg)))


def source_accuracy(
    src_probs: list[np.ndarray | None], targets: list[int | None], target_sources: list[int | None]
) -> float:
    """Share of samples with a target whose predicted source (at the target's pair) is right."""
    hits = [
        int(np.argmax(p[t]) == s)
        for p, t, s in zip(src_probs, targets, target_sources)
        if p is not None and t is not None and s is not None
    ]
    return float(np.mean(hits)) if hits else float("nan")


def absent_rejection(likelihoods: list[np.ndarray], targets: list[int | None], threshold: float = 0.5) -> float:
    """Share of target-absent samples where every candidate is below the threshold."""
    hits = [int(np.max(lik) < threshold) for lik, t in zip(likelihoods, targets) if t is None]
    return float(np.mean(hits)) if hits else float("nan")


def mean_std(values: list[float]) -> tuple[float, float]:
    """Mean and sample standard deviation (ddof=1; 0 for one value)."""
    v = np.asarray(values, dtype=np.float64)
    return float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else 0.0


class RunningMetrics:
    """Top-1, region-wise accuracy over all pairs, and source accuracy, updated one triaged sample at a time."""

    def __init__(self) -> None:
        self.top1 = [0, 0]
        self.pairs = [0, 0]
        self.src = [0, 0]

    def add(
        self,
        *,
        has_target: bool,
        top1_correct: bool | None,
        outcomes: list[int],
        predicted_source: int | None,
        target_source: int | None,
    ) -> None:
        """One sample: its top-1 hit, its pairs' outcomes (TP / TN count as right) and its source."""
        if has_target:
            self.top1[0] += int(bool(top1_correct))
            self.top1[1] += 1
            if predicted_source is not None and target_source is not None:
                self.src[0] += int(predicted_source == target_source)
                self.src[1] += 1
        self.pairs[0] += sum(1 for o in outcomes if o in (0, 1))
        self.pairs[1] += len(outcomes)

    def values(self) -> dict[str, float | None]:
        r = lambda a: a[0] / a[1] if a[1] else None
        return {"top1": r(self.top1), "region_accuracy": r(self.pairs), "source_accuracy": r(self.src)}


def ece(probs: np.ndarray, labels: np.ndarray, bins: int = 15) -> float:
    """Expected calibration error: |accuracy - confidence| per equal-width bin of the likelihood, weighted."""
    p = np.asarray(probs, dtype=np.float64)
    y = np.asarray(labels, dtype=np.float64)
    if len(p) == 0:
        return float("nan")
    idx = np.minimum((p * bins).astype(np.int64), bins - 1)
    total = 0.0
    for b in range(bins):
        m = idx == b
        if m.any():
            total += m.sum() * abs(y[m].mean() - p[m].mean())
    return float(total / len(p))


def brier(probs: np.ndarray, labels: np.ndarray) -> float:
    """Mean squared difference between likelihood and label."""
    p = np.asarray(probs, dtype=np.float64)
    return float(np.mean((p - np.asarray(labels, dtype=np.float64)) ** 2)) if len(p) else float("nan")


def reliability(probs: np.ndarray, labels: np.ndarray, bins: int = 15) -> list[dict[str, float]]:
    """Per bin: mean likelihood, share of targets, count (the reliability diagram's points)."""
    p = np.asarray(probs, dtype=np.float64)
    y = np.asarray(labels, dtype=np.float64)
    idx = np.minimum((p * bins).astype(np.int64), bins - 1)
    return [
        {
            "lo": b / bins,
            "hi": (b + 1) / bins,
            "confidence": float(p[idx == b].mean()),
            "accuracy": float(y[idx == b].mean()),
            "count": int((idx == b).sum()),
        }
        for b in range(bins)
        if (idx == b).any()
    ]


def top1_by_tag(
    likelihoods: list[np.ndarray], targets: list[int | None], tags: list[tuple[str, ...]]
) -> dict[str, dict[str, float | int]]:
    """Top-1 over the samples with a target that carry each tag (and over those with no tag)."""
    groups: dict[str, list[int]] = {}
    for lik, t, ts in zip(likelihoods, targets, tags):
        if t is None:
            continue
        hit = int(np.argmax(lik) == t)
        for tag in ts or ("(no tag)",):
            groups.setdefault(tag, []).append(hit)
    return {tag: {"n": len(h), "top1": float(np.mean(h))} for tag, h in sorted(groups.items())}


def frechet_distance(real: np.ndarray, fake: np.ndarray) -> float:
    """Frechet distance between Gaussians fitted to two sets of rows (N, d) (Heusel et al., 2017, on features):
    ||mu_r - mu_f||^2 + Tr(S_r + S_f - 2 (S_r S_f)^(1/2)). Tr((S_r S_f)^(1/2)) is the sum of the square roots of
    the eigenvalues of S_r^(1/2) S_f S_r^(1/2), symmetric, so no complex matrix square root is needed."""
    real, fake = np.asarray(real, dtype=np.float64), np.asarray(fake, dtype=np.float64)
    if real.ndim != 2 or real.shape[1] != fake.shape[1] or min(len(real), len(fake)) < 2:
        raise ValueError(f"need two sets of at least 2 rows of the same width, got {real.shape} and {fake.shape}")
    mu_r, mu_f = real.mean(0), fake.mean(0)
    s_r, s_f = np.cov(real, rowvar=False), np.cov(fake, rowvar=False)
    w, v = np.linalg.eigh(s_r)
    root_r = (v * np.sqrt(np.clip(w, 0, None))) @ v.T
    cross = np.linalg.eigvalsh(root_r @ s_f @ root_r)
    tr_cross = np.sqrt(np.clip(cross, 0, None)).sum()
    return float(((mu_r - mu_f) ** 2).sum() + np.trace(s_r) + np.trace(s_f) - 2 * tr_cross)
