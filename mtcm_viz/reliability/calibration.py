"""Calibrated likelihoods: Platt scaling of the target likelihood, fitted on a split carved from training.

The calibration split is a seeded share of the training *scenes* (all instructions of an image go
to the same side), held out from training; the validation split is never used. On it, every
(instruction, candidate) pair is a labelled example (1 for the target). Platt scaling fits
p' = sigmoid(a * logit(p) + b) by maximum likelihood (temperature scaling is the special case
b = 0, T = 1 / a). The threshold is the one of best F1 over all pairs of the calibration split.

The paper's region-wise accuracy pairs each target with gamma other candidates of its image, so its
share of positives (1 / (1 + gamma)) is far above the all-pairs one the F1 threshold was chosen for
(about 1 / #candidates): a likelihood that is rightly "unlikely" among ten candidates can be rightly
"target" against one. The calibration therefore also stores, per gamma of the paper, the threshold
of best expected region-wise accuracy on the calibration split (``region_thresholds``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any, Final

import numpy as np

from mtcm_viz.defaults import DEFAULT_COVERAGE, DEFAULT_THRESHOLD, WEAK_TOP1
from mtcm_viz.errors import UserError
from mtcm_viz.metrics import brier, ece
from mtcm_viz.reliability.conformal import Conformal, fit_conformal
from mtcm_viz.reliability.lookalikes import MEASURES as LOOKALIKE_MEASURES

EPS: Final = 1e-6  # the fit's clip of raw likelihoods
TINY: Final = 1e-45  # apply's: float32's smallest positive, so that no two raw likelihoods meet (MTCM-GAN's D
# puts whole scenes below 1e-6; clipped there, they tied and top-1 fell from 59.5 to 40.7 %)
RELIABLE_SOURCE: Final = 0.9  # source accuracy on the calibration split above which triage reads MLP-S
# the named-source head's confident readings must match the target's source this often on the calibration
# split; wrong-source instructions count against it, so 0.8 leaves room for a fifth of those readings
RELIABLE_NAMED: Final = 0.8
MIN_NAMED_READINGS: Final = 5  # and at least this many of them
NAMED_WINDOW: Final = 0.05  # ... and so must the last this share of the readings above the cut (the margin)
NAMED_FLOOR: Final = 0.5  # a reading puts more than half its mass on one source, whatever the split says
REGION_GAMMAS: Final = (1, 2, 4, 5, 10)  # the paper's Table I
# how the relation reading counts the landmark phrase's candidates (``relations``): "shares", each by its share of
# the phrase's likelihood; "set", every one the model finds for it alike, none of them raised (calibrated before)
LANDMARK_WEIGHINGS: Final = ("shares", "set")


def threshold_option(threshold: float) -> float:
    """A threshold the user gave (``--threshold``), checked: in (0, 1)."""
    if not 0 < threshold < 1:
        raise UserError(f"--threshold must be in (0, 1), got {threshold}")
    return float(threshold)


@dataclass(frozen=True)
class Calibration:
    """Platt parameters and the chosen threshold; ``apply`` maps raw likelihoods to calibrated ones."""

    a: float = 1.0  # slope on logit(p)
    b: float = 0.0  # offset
    threshold: float = DEFAULT_THRESHOLD  # likely when the calibrated likelihood >= threshold
    method: str = "platt"
    rule: str = ""  # how the calibration split was carved
    source_accuracy: float | None = None  # MLP-S at the target on the calibration split (None: no source head)
    named_source_confidence: float | None = None  # named-source head: read when max p >= this (None: unreliable)
    named_source_precision: float | None = None  # share of those readings that match the target's source
    named_source_share: float | None = None  # share of calibration instructions read that confidently
    fit: dict[str, Any] = field(default_factory=dict)  # pairs, samples, ECE / Brier before and after
    region_thresholds: dict[str, float] = field(default_factory=dict)  # str(gamma) -> region-wise threshold
    conformal: dict[str, Any] = field(default_factory=dict)  # candidate sets (Conformal.to_dict); empty: none
    lookalike_similarity: float | None = None  # candidates this alike look alike (``lookalikes``; None: no cut)
    lookalike_measure: str = "appearance"  # what that cut was taken on (``lookalikes.MEASURES``); "appearance",
    # the encoder's cosine alone, for checkpoints calibrated before colour was read
    relation_weight: float = 0.0  # the relation reading's logit next to the landmark (``relations``; 0: none)
    nearness_weight: float = 0.0  # its logit times the candidate's nearness to the landmark (``facets``)
    landmark_weighing: str = "set"  # how the weights were fitted (``LANDMARK_WEIGHINGS``); "set" before the shares
    # how landmarks are found where the reading was fitted: ``landmark_reading()`` of the calibration the weight was
    # fitted with, so that predict finds the landmarks the fit saw; {}: this calibration's own
    landmark_reader: dict[str, Any] = field(default_factory=dict)

    @property
    def relation_weights(self) -> tuple[float, float]:
        """The relation reading's weights, one per ``relations.READINGS`` ((0, 0): it does not read)."""
        return (float(self.relation_weight), float(self.nearness_weight))

    @property
    def sets(self) -> Conformal | None:
        """The candidate sets' conformal calibration (None for checkpoints trained before it)."""
        return Conformal.from_dict(self.conformal) if self.conformal else None

    @property
    def coverage(self) -> float:
        """The candidate sets' default coverage, as training chose it (DEFAULT_COVERAGE before it did)."""
        return self.sets.coverage if self.conformal else DEFAULT_COVERAGE

    def with_coverage(self, coverage: float) -> Calibration:
        """The same calibration whose sets default to ``coverage`` (unchanged without sets)."""
        if not self.conformal:
            return self
        return replace(self, conformal=self.sets.with_coverage(coverage).to_dict())

    def landmark_reading(self) -> dict[str, Any]:
        """How a landmark phrase's candidates are found (``Inference.landmarks``): Platt's ``a`` and ``b``, the
        likely ``threshold``, and the candidate set's ``cut`` at the default coverage (None without sets), on
        ``relative`` (ratio) scores or not; the stored ``landmark_reader`` where there is one."""
        if self.landmark_reader:
            return dict(self.landmark_reader)
        conf = self.sets
        cut = conf.cut(self.coverage) if conf is not None else None
        relative = conf is not None and conf.score == "ratio"
        return {"a": self.a, "b": self.b, "threshold": self.threshold, "cut": cut, "relative": relative}

    def apply(self, p: np.ndarray) -> np.ndarray:
        """Calibrated likelihoods of raw ones (same shape)."""
        x = _logit(np.asarray(p, dtype=np.float64), TINY)  # strictly increasing down to float32's resolution
        return (1.0 / (1.0 + np.exp(-(self.a * x + self.b)))).astype(np.float32)

    @property
    def reads_sources(self) -> bool:
        """Whether the source reader was reliable enough on the calibration split for triage to trust it
        (wrong_source): the named-source head's confident readings, else MLP-S at the target."""
        if self.named_source_share is not None:  # the model has a named-source head
            return self.named_source_confidence is not None
        return self.source_accuracy is not None and self.source_accuracy >= RELIABLE_SOURCE

    def triage_options(self) -> dict[str, Any]:
        """``triage_samples``' keyword arguments for the source reader: whether and how sure."""
        return {"read_sources": self.reads_sources, "source_confidence": self.named_source_confidence}

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Calibration:
        """The calibration a checkpoint stored (a ValueError names what is wrong)."""
        if not isinstance(d, dict):
            raise ValueError(f"calibration must be an object, got {type(d).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"calibration: unknown field {unknown[0]!r}")
        number = lambda v: isinstance(v, (int, float)) and not isinstance(v, bool)
        for k in ("a", "b", "threshold", "relation_weight", "nearness_weight"):
            if k in d and not number(d[k]):
                raise ValueError(f"calibration.{k}: expected a number, got {d[k]!r}")
        for k in ("source_accuracy", "named_source_confidence", "named_source_precision", "named_source_share"):
            v = d.get(k)
            if v is not None and not (number(v) and 0 <= v <= 1):
                raise ValueError(f"calibration.{k}: expected a number in [0, 1] or null, got {v!r}")
        v = d.get("lookalike_similarity")
        if v is not None and not (number(v) and -1 <= v <= 1):
            raise ValueError(f"calibration.lookalike_similarity: expected a similarity in [-1, 1] or null, got {v!r}")
        if d.get("landmark_weighing", "set") not in LANDMARK_WEIGHINGS:
            raise ValueError(
                f"calibration.landmark_weighing: expected one of {', '.join(LANDMARK_WEIGHINGS)}, got "
                f"{d['landmark_weighing']!r} (written by a newer mtcm-viz?)"
            )
        if d.get("lookalike_measure", "appearance") not in LOOKALIKE_MEASURES:
            raise ValueError(
                f"calibration.lookalike_measure: expected one of {', '.join(LOOKALIKE_MEASURES)}, got "
                f"{d['lookalike_measure']!r} (written by a newer mtcm-viz?)"
            )
        for k in ("method", "rule"):
            if k in d and not isinstance(d[k], str):
                raise ValueError(f"calibration.{k}: expected a string, got {d[k]!r}")
        reader = d.get("landmark_reader", {})
        if reader and not (
            isinstance(reader, dict)
            and set(reader) == {"a", "b", "threshold", "cut", "relative"}
            and all(number(reader[k]) for k in ("a", "b", "threshold"))
            and (reader["cut"] is None or number(reader["cut"]))
            and isinstance(reader["relative"], bool)
        ):
            raise ValueError(f"calibration.landmark_reader: expected a, b, threshold, cut and relative, got {reader!r}")
        for k in ("fit", "region_thresholds", "conformal"):
            if k in d and not isinstance(d[k], dict):
                raise ValueError(f"calibration.{k}: expected an object, got {type(d[k]).__name__}")
        cal = cls(**d)
        if not (np.isfinite(cal.a) and np.isfinite(cal.b) and 0 < cal.threshold < 1):
            raise ValueError(f"calibration needs finite a, b and a threshold in (0, 1), got {d}")
        for k in ("relation_weight", "nearness_weight"):
            if not (np.isfinite(getattr(cal, k)) and getattr(cal, k) >= 0):
                raise ValueError(f"calibration.{k}: expected a finite number >= 0, got {getattr(cal, k)}")
        region = cal.region_thresholds
        if not isinstance(region, dict) or not all(isinstance(v, (int, float)) and 0 < v < 1 for v in region.values()):
            raise ValueError(f"calibration's region_thresholds must map gamma to a threshold in (0, 1), got {region}")
        if cal.conformal != {}:  # {}: trained before the candidate sets
            Conformal.from_dict(cal.conformal)  # a ValueError names the field
        return cal


IDENTITY: Final = Calibration(method="none")


def _logit(p: np.ndarray, eps: float = EPS) -> np.ndarray:
    p = np.clip(p, eps, 1 - EPS)
    return np.log(p) - np.log1p(-p)


def _nll(p: np.ndarray, y: np.ndarray) -> float:
    p = np.clip(p, EPS, 1 - EPS)
    return float(-np.mean(np.where(y == 1, np.log(p), np.log1p(-p))))


def pairs_of(likelihoods: list[np.ndarray], targets: list[int | None]) -> tuple[np.ndarray, np.ndarray]:
    """Every (instruction, candidate) pair as (likelihood, label 1 for the target)."""
    probs = [np.asarray(lik, dtype=np.float64) for lik in likelihoods]
    labels = [np.arange(len(lik)) == (-1 if t is None else t) for lik, t in zip(probs, targets)]
    if not probs:
        return np.zeros(0), np.zeros(0, dtype=np.int64)
    return np.concatenate(probs), np.concatenate(labels).astype(np.int64)


def fit_platt(p: np.ndarray, y: np.ndarray, *, iters: int = 100, l2: float = 1e-4) -> tuple[float, float]:
    """(a, b) maximising the likelihood of y under sigmoid(a * logit(p) + b): Newton's method with
    step halving, so every step lowers the (slightly L2-penalised) loss; (nearly) separable pairs
    no longer send a and b to infinity."""
    x = _logit(p)
    w = np.array([1.0, 0.0])
    X = np.stack([x, np.ones_like(x)], axis=1)  # (N, 2)

    def loss(v: np.ndarray) -> float:
        z = X @ v
        return float(np.sum(np.logaddexp(0.0, z) - y * z) + 0.5 * l2 * len(x) * v @ v)

    current = loss(w)
    for _ in range(iters):
        q = 1.0 / (1.0 + np.exp(-(X @ w)))
        grad = X.T @ (q - y) + l2 * len(x) * w
        hess = (X * (q * (1 - q))[:, None]).T @ X + l2 * len(x) * np.eye(2)
        step = np.linalg.solve(hess, grad)
        t = 1.0
        while t > 1e-6 and loss(w - t * step) > current:
            t /= 2
        if t <= 1e-6:
            break
        w = w - t * step
        new = loss(w)
        if current - new < 1e-10 * max(1.0, abs(current)):
            break
        current = new
    return float(w[0]), float(w[1])


def _best_cut(ps: np.ndarray, score: np.ndarray, floor: float) -> float:
    """The threshold halfway below the k+1 highest likelihoods ``ps`` (sorted, highest first) where
    ``score[k]`` (of predicting those as likely) is best, cutting only between distinct values."""
    last = np.r_[ps[1:] != ps[:-1], True]
    k = int(np.argmax(np.where(last, score, -1)))
    nxt = ps[k + 1] if k + 1 < len(ps) else 0.0
    return float(np.clip((ps[k] + nxt) / 2, floor, 1 - floor))


def best_f1_threshold(p: np.ndarray, y: np.ndarray) -> float:
    """The threshold of best F1 (likely = p >= threshold), halfway between neighbouring likelihoods."""
    order = np.argsort(-p, kind="mergesort")
    ps, ys = p[order], y[order]
    tp = np.cumsum(ys)
    fp = np.cumsum(1 - ys)
    return _best_cut(ps, 2 * tp / (tp + fp + ys.sum()), 1e-3)


def best_region_threshold(likelihoods: list[np.ndarray], targets: list[int | None], gamma: int) -> float | None:
    """The threshold of best *expected* region-wise accuracy at ``gamma``: each target instruction's
    target pair weighs 1 and each of its n - 1 other candidates gamma / (n - 1), the mean of the
    protocol's random draws; halfway between neighbouring likelihoods. None without such instructions."""
    ps, ws, ys = [], [], []
    for lik, t in zip(likelihoods, targets):
        if t is None or len(lik) < 2:
            continue
        n = len(lik)
        ps.append(np.asarray(lik, dtype=np.float64))
        ys.append(np.arange(n) == t)
        ws.append(np.where(ys[-1], 1.0, gamma / (n - 1)))
    if not ps:
        return None
    p, w, y = np.concatenate(ps), np.concatenate(ws), np.concatenate(ys)
    order = np.argsort(-p, kind="mergesort")
    p, w, y = p[order], w[order], y[order]
    # predicting the first k+1 as likely: right on the positives among them and the negatives after
    right = np.cumsum(np.where(y, w, 0.0)) + (w[~y].sum() - np.cumsum(np.where(y, 0.0, w)))
    return _best_cut(p, right, 1e-6)


def named_source_reliability(named: list[np.ndarray] | None, sources: list[int | None]) -> dict[str, float | None]:
    """When to trust the source reader (the named-source head, or the scene's source names), from the
    calibration split: the lowest confidence (max p), at least ``NAMED_FLOOR``, at which its readings, taken
    from the most confident down, still match the target's source at least ``RELIABLE_NAMED`` of the time
    (over instructions whose target is in the scene), both all of them and the last ``NAMED_WINDOW`` of them
    (at least ``MIN_NAMED_READINGS``, with every reading tied at the cut): the marginal readings, not only
    the cumulative share, which stays high while readings near the cut are mostly wrong (a name's colour
    word said of the object, "the white cup", beside a white shelf). The scan stops where the margin first
    falls short once the window is full. Returns the Calibration fields; ``named_source_confidence`` None
    when no confidence qualifies (or no reader)."""
    out: dict[str, float | None] = {
        "named_source_confidence": None,
        "named_source_precision": None,
        "named_source_share": None,
    }
    if named is None:
        return out
    known = [(float(np.max(p)), int(np.argmax(p)) == s) for p, s in zip(named, sources) if s is not None]
    out["named_source_share"] = 0.0
    if not known:
        return out
    conf = np.array([c for c, _ in known])
    right = np.array([r for _, r in known], dtype=np.float64)
    order = np.argsort(-conf, kind="mergesort")
    c, hits = conf[order], np.r_[0.0, np.cumsum(right[order])]
    n = np.arange(1, len(order) + 1)
    precision = hits[1:] / n
    last = np.r_[c[1:] != c[:-1], True]  # cut only between distinct confidences
    first = np.searchsorted(-c, -c, side="left")  # where each reading's tie block starts
    w = max(MIN_NAMED_READINGS, int(round(NAMED_WINDOW * len(order))))
    start = np.minimum(first, np.maximum(n - w, 0))  # the window ending at each reading, its ties included
    margin = (hits[1:] - hits[start]) / (n - start)
    enough = n >= MIN_NAMED_READINGS
    # the scan stops where the margin first falls short, once the window is full (before, the margin is the
    # cumulative share, and a few wrong-source instructions among the first readings must not end it)
    short = np.flatnonzero(enough & last & (n >= w) & (margin < RELIABLE_NAMED))
    scanned = n <= (short[0] if len(short) else len(order))
    ok = np.flatnonzero((precision >= RELIABLE_NAMED) & (margin >= RELIABLE_NAMED) & last & enough & scanned)
    ok = ok[c[ok] >= NAMED_FLOOR]
    if len(ok):
        k = int(ok[-1])
        out.update(
            named_source_confidence=float(c[k]),
            named_source_precision=float(precision[k]),
            named_source_share=(k + 1) / len(known),
        )
    return out


def fit_calibration(
    likelihoods: list[np.ndarray],
    targets: list[int | None],
    *,
    rule: str = "",
    source_accuracy: float | None = None,
    named_source: dict[str, float | None] | None = None,
    removed: list[np.ndarray] | None = None,
) -> Calibration:
    """Platt scaling, the best-F1 threshold, the region-wise ones per gamma and the candidate sets' conformal
    scores from a calibration split's likelihood tables (``removed``: of copies of its instructions with the
    target removed, for "none"); the source readers' reliability (``source_accuracy``, ``named_source`` =
    (precision, share)) is stored with it."""
    p, y = pairs_of(likelihoods, targets)
    readers = named_source or {}
    if source_accuracy is not None and source_accuracy != source_accuracy:  # NaN: no sample to measure it on
        source_accuracy = None
    if len(p) == 0 or y.min() == y.max():
        fit = {"pairs": int(len(p)), "note": "one class only"}
        return Calibration(method="none", rule=rule, fit=fit, source_accuracy=source_accuracy, **readers)
    a, b = fit_platt(p, y)
    cal = Calibration(a=a, b=b, rule=rule)
    calibrated = [cal.apply(lik) for lik in likelihoods]
    q = np.concatenate(calibrated)  # pairs_of's order
    fit = {
        "samples": len(likelihoods),
        "pairs": int(len(p)),
        "ece_before": ece(p, y),
        "ece_after": ece(q, y),
        "brier_before": brier(p, y),
        "brier_after": brier(q, y),
        "nll_after": _nll(q.astype(np.float64), y),  # mean log-loss of the calibrated pairs (early stopping)
    }
    threshold = best_f1_threshold(q.astype(np.float64), y)
    region = {str(g): best_region_threshold(calibrated, targets, g) for g in REGION_GAMMAS}
    sets = fit_conformal(calibrated, targets, [cal.apply(lik) for lik in removed] if removed else None)
    return Calibration(
        a=a,
        b=b,
        threshold=threshold,
        rule=rule,
        fit=fit,
        source_accuracy=source_accuracy,
        region_thresholds={g: t for g, t in region.items() if t is not None},
        conformal=sets.to_dict() if sets is not None else {},
        **readers,
    )


def calibration_scenes(n_scenes: int, fraction: float, seed: int) -> np.ndarray:
    """Indices of the training scenes held out for calibration: a seeded share, at least one of two or more."""
    if fraction <= 0 or n_scenes < 2:
        return np.zeros(0, dtype=np.int64)
    k = min(n_scenes - 1, max(1, int(round(fraction * n_scenes))))
    return np.sort(np.random.default_rng([seed, 7]).permutation(n_scenes)[:k])


def stopping_scenes(held: np.ndarray, share: float, seed: int) -> np.ndarray:
    """The held-out scenes that early stopping reads (a seeded ``share`` of ``held``, at least one, never all);
    empty when ``share`` is 0 or fewer than two scenes are held out (then the calibration split does both)."""
    if share <= 0 or len(held) < 2:
        return np.zeros(0, dtype=np.int64)
    k = min(len(held) - 1, max(1, int(round(share * len(held)))))
    return np.sort(held[np.random.default_rng([seed, 8]).permutation(len(held))[:k]])


def split_rule(fraction: float, seed: int, stop_share: float = 0.0) -> str:
    """The calibration split's rule in words (stored with the calibration); ``stop_share``: the share of the
    held-out scenes that early stopping read instead (0: none, or the same scenes)."""
    rule = (
        f"training scenes, seeded: numpy default_rng([{seed}, 7]).permutation(n_scenes)[:round({fraction} * "
        f"n_scenes)] (at least 1); those scenes' instructions are not trained on"
    )
    if stop_share > 0:
        rule += (
            f"; of those k scenes, default_rng([{seed}, 8]).permutation(k)[:round({stop_share} * k)] early-stop "
            "training and the others calibrate (no scene does both)"
        )
    return rule


def calibration_top1(cal: Calibration | None) -> float | None:
    """The share of calibration instructions with a target whose target is the most likely candidate (None for a
    calibration without per-instruction rows)."""
    rows = cal.sets.present if cal is not None and cal.conformal else ()
    return sum(t >= m - 1e-12 for t, m in rows) / len(rows) if rows else None


def weak_model_warning(cal: Calibration | None) -> str | None:
    """One line when the model is too weak for the categories to mean what they say, with the figure."""
    top = calibration_top1(cal)
    if top is None or top >= WEAK_TOP1:
        return None
    return (
        f"the model's top-1 on its calibration split is {100 * top:.0f} %, below {100 * WEAK_TOP1:.0f} %: its sets "
        "hold its own doubt, so ambiguous, unsure and wrong_source say more about the model than about the words"
    )
