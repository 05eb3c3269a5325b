"""Whether a recording's data behave like the calibration split the categories were fitted on.

The candidate sets' coverage and the source reader's cut are fitted on the calibration split carved from
training. They hold on data like it: other images in the same phrasing, for instance. On instructions phrased
in words the model never read, they need not hold, and a reviewer should know before trusting the categories.
Two checks from what a recording stores, with no model and nothing generator-specific:

- **coverage**: among samples with an annotated target, the share whose set holds it, against the coverage
  asked for. Split conformal guarantees at least that share on exchangeable data, on average over calibration
  splits; for the one calibration split a checkpoint drew, the coverage is itself random, Beta(k, n + 1 - k)
  with n calibration instructions and k = ceil((n + 1)(1 - alpha)) (Vovk, 2012; Angelopoulos and Bates, 2021,
  sec. 3.2). So the count of covered targets is beta-binomial under "like the calibration split", and a
  shortfall beyond what that allows (one-sided, p < ``ALPHA``) says these data are not exchangeable with it.
  (A binomial test at the nominal share, used before, ignores the calibration split's own chance: with 393
  calibration instructions it warned on held-out images in the training phrasing.)
- **source reader**: the share of samples with a target whose source reading is sure enough to count
  (confidence at or above the calibrated cut), against that share on the calibration split. A difference
  beyond chance (two-proportion z test, p < ``ALPHA``) of at least ``MIN_GAP`` says the words name sources
  unlike the training data's, or name them far more or less often. Either way, `wrong_source` was not
  fitted for them.
"""

from __future__ import annotations

import math
from typing import Any, Final

import numpy as np

ALPHA: Final = 0.001  # how unlikely under "like the calibration split" a result must be to be reported
MIN_GAP: Final = 0.10  # the least difference in the reader's sure share worth reporting


def binomial_lower_tail(k: int, n: int, p: float) -> float:
    """P(X <= k) for X ~ Binomial(n, p), exact (log space)."""
    if n <= 0 or k >= n:
        return 1.0
    if k < 0:
        return 0.0
    if p <= 0.0:
        return 1.0
    if p >= 1.0:
        return 0.0
    i = np.arange(k + 1)
    log_c = np.array([math.lgamma(n + 1) - math.lgamma(j + 1) - math.lgamma(n - j + 1) for j in i])
    return _sum_of_exps(log_c + i * math.log(p) + (n - i) * math.log1p(-p))


def _sum_of_exps(log_terms: np.ndarray) -> float:
    """sum(exp(log_terms)), capped at 1, without underflow: a tail probability from its log terms."""
    top = log_terms.max()
    return float(min(1.0, math.exp(top) * np.exp(log_terms - top).sum()))


def beta_binomial_lower_tail(k: int, n: int, a: float, b: float) -> float:
    """P(X <= k) for X ~ BetaBinomial(n, a, b): X ~ Binomial(n, C) with C ~ Beta(a, b) (log space)."""
    if n <= 0 or k >= n:
        return 1.0
    if k < 0:
        return 0.0
    lbeta = lambda x, y: math.lgamma(x) + math.lgamma(y) - math.lgamma(x + y)
    base = math.lgamma(n + 1) - lbeta(a, b)
    return _sum_of_exps(
        np.array([base - math.lgamma(j + 1) - math.lgamma(n - j + 1) + lbeta(j + a, n - j + b) for j in range(k + 1)])
    )


def coverage_p_value(covered: int, n: int, nominal: float, calibration_n: int | None) -> float:
    """How likely ``covered`` of ``n`` or fewer is on data like the calibration split: beta-binomial over the
    coverage that ``calibration_n`` calibration instructions give (binomial at ``nominal`` where that is not
    known, or where the quantile is the largest score, which covers at least as often)."""
    if calibration_n:
        k = math.ceil((calibration_n + 1) * nominal)
        if k <= calibration_n:
            return beta_binomial_lower_tail(covered, n, k, calibration_n + 1 - k)
    return binomial_lower_tail(covered, n, nominal)


def coverage_check(covered: int, n: int, nominal: float, calibration_n: int | None = None) -> dict[str, Any]:
    """Whether ``covered`` of ``n`` targets in their sets falls short of ``nominal`` beyond chance (the chance of
    these data and of the ``calibration_n`` calibration instructions the sets were fitted on)."""
    p = coverage_p_value(covered, n, nominal, calibration_n)
    return {
        "nominal": nominal,
        "empirical": covered / n if n else None,
        "n": n,
        "p_value": p,
        "short": bool(n and covered / n < nominal and p < ALPHA),
    }


def reader_check(sure: int, n: int, calibration_share: float, calibration_n: int | None) -> dict[str, Any]:
    """Whether the share of sure source readings, ``sure`` of ``n``, differs from the calibration split's
    (``calibration_share`` of ``calibration_n`` instructions; None: taken as exact) beyond chance and by at least
    ``MIN_GAP``."""
    share = sure / n if n else None
    out = {"share": share, "calibration_share": calibration_share, "n": n, "p_value": 1.0, "differs": False}
    if not n:
        return out
    if calibration_n:
        pooled = (sure + calibration_share * calibration_n) / (n + calibration_n)
        var = pooled * (1 - pooled) * (1 / n + 1 / calibration_n)
    else:
        var = calibration_share * (1 - calibration_share) / n
    z = (
        abs(share - calibration_share) / math.sqrt(var)
        if var > 0
        else (0.0 if share == calibration_share else math.inf)
    )
    out["p_value"] = math.erfc(z / math.sqrt(2))  # two-sided
    out["differs"] = bool(out["p_value"] < ALPHA and abs(share - calibration_share) >= MIN_GAP)
    return out


def data_checks(
    in_set: list[bool] | None,
    nominal: float | None,
    reader_max: list[float] | None,
    cut: float | None,
    calibration_share: float | None,
    calibration_n: int | None,
) -> dict[str, Any]:
    """Both checks over the samples with an annotated target: ``in_set`` (whether each one's set holds it; None:
    no sets) at coverage ``nominal``, and ``reader_max`` (each one's source reading confidence; None: no reader)
    against the calibrated ``cut`` and the share read that confidently on the calibration split. Each entry is
    None where it cannot be told."""
    out: dict[str, Any] = {"coverage": None, "source_reader": None}
    if in_set and nominal:
        out["coverage"] = coverage_check(sum(map(bool, in_set)), len(in_set), nominal, calibration_n)
    if reader_max and cut is not None and calibration_share is not None:
        sure = sum(c >= cut for c in reader_max)
        out["source_reader"] = reader_check(sure, len(reader_max), calibration_share, calibration_n)
    return out


def warnings(checks: dict[str, Any]) -> list[str]:
    """A line per check that failed (``data_checks``)."""
    cov, reader = checks.get("coverage") or {}, checks.get("source_reader") or {}
    return [
        *([coverage_warning(cov)] if cov.get("short") else []),
        *([reader_warning(reader)] if reader.get("differs") else []),
    ]


def coverage_warning(c: dict[str, Any]) -> str:
    """One line for a coverage shortfall."""
    return (
        f"the target is in its set for {100 * c['empirical']:.1f} % of the {c['n']} samples with a target, below "
        f"the {100 * c['nominal']:.0f} % asked for by more than chance allows (p {c['p_value']:.1g}): these data are "
        "unlike the calibration split, so the sets, and `ambiguous` and target absent built on them, are not "
        "guaranteed here"
    )


def reader_warning(r: dict[str, Any]) -> str:
    """One line for a source reader whose sure share moved."""
    return (
        f"the source reader is sure which source the words name for {100 * r['share']:.0f} % of these "
        f"instructions, against {100 * r['calibration_share']:.0f} % on its calibration split: if they name a "
        "source as often, they name it in words it was not trained on, and `wrong_source` may not mean what it "
        "says here"
    )


__all__ = [
    "ALPHA",
    "MIN_GAP",
    "beta_binomial_lower_tail",
    "binomial_lower_tail",
    "coverage_p_value",
    "coverage_check",
    "coverage_warning",
    "data_checks",
    "reader_check",
    "reader_warning",
    "warnings",
]
