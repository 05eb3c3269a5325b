"""Candidate sets with a stated coverage: split conformal prediction over an instruction's candidates and
"none of these" (the target is absent).

An instruction's labels are its candidates and ``NONE``. Nonconformity scores come from the calibrated
region-wise likelihoods p_j (Platt, ``calibration``): candidate j scores 1 - p_j; "none" scores
max_j p_j (a candidate that fits makes "none" unlikely). The calibration split carved from training
(never the validation split) gives two sorted score lists, one per kind of instruction (class-conditional,
"Mondrian" split conformal; Vovk et al. 2005; the threshold rule of Sadinle et al., JASA 2019, which gives
the smallest sets on average, and the one KnowNo uses to decide when a robot should ask):

- instructions with a target: s = 1 - p_target;
- target-absent instructions: s = max_j p_j. The data's own absent instructions when the calibration split
  has at least ``MIN_NONE`` of them; else copies of its instructions with the target removed from the
  candidates (PFN-PIC has no absent instructions). A copy of an ambiguous instruction still holds a
  candidate that fits, so copies make "none" a little more often part of the sets: conservative.

At coverage 1 - alpha, q = the ceil((n + 1)(1 - alpha))-th smallest score (1 when that exceeds n: every
candidate), and the set is {j : 1 - p_j <= q} plus "none" when max_j p_j <= q_none. Then, for exchangeable
instructions, the target is in the set with probability >= 1 - alpha, and "none" is in it for an absent
target with probability >= 1 - alpha.

"Target absent" is a test of its own, with its own error rate: a set holds no candidate only when max_j p_j
< tau, tau = the floor((n + 1) e)-th smallest max_j p_j of the calibration instructions with a target (e =
``absent_error``, default 0.01). For an exchangeable instruction with a target, P(max p < tau) <= e: at most
a share e of them is called "target absent" (GREC's T_acc >= 1 - e), whatever the coverage. Otherwise the set
always keeps the most likely candidate, and the coverage quantile q is taken over scores that say so: 0 for a
calibration instruction whose target is its most likely candidate and passes the test, 1 - p_target for the
others (so the coverage stays at 1 - alpha rather than above it; tau comes from the same split, which moves
the guarantee by O(1/n)). Tying the empty set to the coverage instead calls about 1 - coverage of the
instructions with a target "absent", far more than the absent ones in PFN-PIC-layout data (a few per cent):
most of `none_likely` was model misses. The calibration stores (p_target, max p) per instruction
(``present``), so that another ``absent_error`` re-derives both tau and q from a recording.
Checkpoints calibrated before ``present`` existed keep the earlier rule (empty when nothing reaches the cut).

The score of a candidate is relative to the instruction's best one (``score = "ratio"``, every calibration
since): s_j = 1 - p_j / max_k p_k, so the set is the most likely candidate and every j with p_j >= (1 - q)
max_k p_k. The likelihoods' scale moves from one instruction to the next (a scene the model finds hard
lowers them all); a second candidate almost as likely as the first is what "the words fit both" looks like
at any scale. Chosen on the calibration split (seed 0 of bench/sets.py's runs): at 0.9 the mean set size
there is 1.30 against 1.44 (MTCM) and 1.21 against 1.27 (mtcm-ctx) for s_j = 1 - p_j (``score =
"likelihood"``, which calibrations stored before keep). The coverage guarantee is the same: any score fitted
on exchangeable data gives it.

Instructions whose words leave their most likely candidate and a look-alike of it untold apart (``groups``: the
words say a kind and a colour that fit both, ``facets.untold_lookalike``) are calibrated apart from the others
(Mondrian again, by a taxonomy that predict computes as it computes the sets: the model's top candidate, the
calibrated look-alike cut, the words, and the landmark the model finds). Among them the target is the runner-up
far more often, and a quantile over all instructions, dominated by the easy ones, left the twin out of the set:
on the 400-image mtcm-ctx run of bench/categories.py the set held one of two twins for 32 of the 41 ambiguous
instructions `triage` missed. Each group's quantile comes from its own calibration instructions, so the coverage
holds in each group (and so overall); a group with too few instructions for the coverage
(``min_rows``) takes the quantile over all.

A maintained library (torchcp, mapie, crepes, puncc) was not used: each expects one fixed label space of
classes per example and a classifier's softmax, while here the labels are a varying number of candidates
plus "none" scored by independent region-wise likelihoods; the rule itself is the order statistic below.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any, Final

import numpy as np

from mtcm_viz.defaults import ABSENT_ERROR, COVERAGES, DEFAULT_COVERAGE
from mtcm_viz.errors import UserError

TOP_ONLY_NOTE: Final = (  # predict and triage say it where ``Conformal.top_only`` holds
    "the model's top-1 on its calibration split reaches this coverage, so each set is the most likely "
    "candidate alone (a look-alike shows only where it is likely too): a higher --coverage (0.95, 0.98) shows "
    "the look-alikes"
)
NONE: Final = -1  # the "none of these" label in a set
MIN_NONE: Final = 30  # fewer absent instructions than this in the calibration split: use target-removed copies
RULE: Final = (
    "split conformal, class-conditional: candidate j is in the set when 1 - p_j / max_k p_k <= q (q from "
    "1 - p_target / max p of calibration instructions with a target); 'none' when max_j p_j <= q_none (from max p "
    "of absent ones); no candidate only when max_j p_j < tau (the absent_error quantile of max p of instructions "
    "with a target), else the most likely one always (q then from scores 0 for instructions whose target it is)"
)
LIKELIHOOD_RULE: Final = (  # calibrations stored before the relative score
    "split conformal, class-conditional: candidate j is in the set when 1 - p_j <= q (q from 1 - p_target of "
    "calibration instructions with a target); 'none' when max_j p_j <= q_none (from max p of absent ones); "
    "no candidate only when max_j p_j < tau (the absent_error quantile of max p of instructions with a target), "
    "else the most likely one always (q then from scores 0 for instructions whose target it is)"
)
GROUPS: Final = ("rest", "untold")  # 0: the others, 1: the top candidate has a look-alike the words leave untold
DIGITS: Final = 6  # significant digits of the stored scores
SCORES: Final = ("ratio", "likelihood")  # a candidate's nonconformity: 1 - p_j / max p (since), 1 - p_j (before)


def check_absent_error(e: float) -> float:
    """``e`` when it is in (0, 1), else a ValueError naming it."""
    if not isinstance(e, (int, float)) or isinstance(e, bool) or not 0 < e < 1:
        raise ValueError(f"absent_error must be in (0, 1), got {e!r}")
    return float(e)


def absent_error_option(e: float | None) -> float | None:
    """``--absent-error`` checked (None: the calibrated one): a one-line UserError when it is not in (0, 1)."""
    try:
        return None if e is None else check_absent_error(e)
    except ValueError as err:
        raise UserError(f"--absent-error: {err}") from None


def check_coverage(coverage: float) -> float:
    """``coverage`` when it is in (0, 1), else a ValueError naming it."""
    if not isinstance(coverage, (int, float)) or isinstance(coverage, bool) or not 0 < coverage < 1:
        raise ValueError(f"coverage must be in (0, 1), got {coverage!r}")
    return float(coverage)


def coverage_option(coverage: float) -> float:
    """``--coverage`` checked: a one-line UserError when it is not in (0, 1)."""
    try:
        return check_coverage(coverage)
    except ValueError as e:
        raise UserError(f"--coverage: {e}") from None


def conformal_quantile(scores: np.ndarray, coverage: float) -> float:
    """The ceil((n + 1) coverage)-th smallest of n sorted scores; 1.0 (take everything) when that is past n
    or there are none."""
    n = len(scores)
    k = math.ceil((n + 1) * check_coverage(coverage) - 1e-9)
    return 1.0 if k > n or n == 0 else float(scores[k - 1])


@dataclass(frozen=True)
class Conformal:
    """The calibration split's sorted nonconformity scores; ``cut`` / ``members`` give the set at a coverage."""

    scores: tuple[float, ...]  # 1 - p_target of calibration instructions with a target, sorted
    none_scores: tuple[float, ...] = ()  # max p of absent (or target-removed) calibration instructions, sorted
    none_from: str = ""  # "absent instructions" | "target-removed copies" | "" (none)
    rule: str = LIKELIHOOD_RULE
    present: tuple[tuple[float, float], ...] = ()  # (p_target, max p) of calibration instructions with a target
    absent_error: float = ABSENT_ERROR  # the absent test's error rate on instructions with a target
    score: str = "likelihood"  # "ratio": s_j = 1 - p_j / max p (needs ``present``); "likelihood": 1 - p_j
    coverage: float = DEFAULT_COVERAGE  # the sets' default coverage, chosen at training (``default_coverage``)
    groups: tuple[int, ...] = ()  # per ``present`` row, its group (index into GROUPS); empty: not grouped

    def error_rate(self, absent_error: float | None = None) -> float:
        """The absent test's error rate: ``absent_error`` checked, or the calibrated one."""
        return self.absent_error if absent_error is None else check_absent_error(absent_error)

    def absent_cut(self, absent_error: float | None = None) -> float | None:
        """tau: a set holds no candidate only when the best likelihood is below it (0.0: never; None: no
        ``present`` rows, a checkpoint calibrated before the absent test)."""
        if not self.present:
            return None
        e = self.error_rate(absent_error)
        k = math.floor((len(self.present) + 1) * e + 1e-9)
        return 0.0 if k < 1 else self._best[k - 1]

    @cached_property
    def _best(self) -> tuple[float, ...]:
        """max p of the ``present`` rows, sorted (sorted once: every set, cut and report reads it)."""
        return tuple(sorted(m for _, m in self.present))

    def group_rows(self, group: int | None, coverage: float) -> tuple[tuple[float, float], ...]:
        """The ``present`` rows of ``group`` (all of them for None, without stored groups, or where the group has
        fewer rows than the coverage needs, ``min_rows``)."""
        if group is None or not self.groups:
            return self.present
        rows = tuple(r for r, g in zip(self.present, self.groups) if g == group)
        return rows if len(rows) >= min_rows(coverage) else self.present

    def quantiles(
        self, coverage: float, absent_error: float | None = None, group: int | None = None
    ) -> tuple[float, float | None]:
        """(q, q_none) at ``coverage``; q_none None without absent calibration instructions. With the absent
        test, an instruction whose target is the most likely candidate and passes the test scores 0 (the set
        always keeps that candidate), the others 1 - p_target / max p (``score`` "ratio"; 1 when the test
        rejects) or 1 - p_target. ``group``: q from that group's instructions (``group_rows``)."""
        if self.present:
            tau = self.absent_cut(absent_error)
            if self.score == "ratio":  # an empty set (m < tau) never holds the target: score 1
                miss = lambda t, m: 1.0 - t / m if m >= tau and m > 0 else 1.0
            else:
                miss = lambda t, m: 1.0 - t
            rows = self.group_rows(group, coverage)
            kept = [0.0 if t >= m - 1e-12 and m >= tau else miss(t, m) for t, m in rows]
            q = conformal_quantile(np.sort(kept), coverage)
        else:
            q = conformal_quantile(np.asarray(self.scores), coverage)
        qn = conformal_quantile(np.asarray(self.none_scores), coverage) if self.none_scores else None
        return q, qn

    def check_reachable(self, coverage: float, absent_error: float | None = None) -> float:
        """``coverage`` when the sets can reach it, else a one-line UserError: the absent test empties the sets of
        up to a share ``absent_error`` of instructions with a target, and an empty set never holds the target, so
        no coverage above 1 - absent_error is reached (the quantile would take every candidate and still fall
        short)."""
        e = self.error_rate(absent_error)
        if self.present and coverage > 1 - e + 1e-12:
            raise UserError(
                f"--coverage {coverage:g} cannot be reached with an absent error of {e:g}: the absent test may empty "
                f"the sets of {e * 100:g} % of instructions with a target; ask for at most {1 - e:g} or a lower --absent-error"
            )
        return coverage

    def top_only(self, coverage: float, absent_error: float | None = None) -> bool:
        """Whether every set at ``coverage`` is at most the most likely candidate: the model's top-1 on the
        calibration split already reaches the coverage (q = 0), so no set is ``ambiguous``; with groups, in every
        group as in all (a set takes its group's q, or all's without groups). Only with the absent test
        (``present``); the earlier rule's sets could still hold several."""
        groups = (None, *range(len(GROUPS))) if self.groups else (None,)
        return bool(self.present) and all(self.quantiles(coverage, absent_error, g)[0] == 0.0 for g in groups)

    def cut(self, coverage: float, absent_error: float | None = None) -> float:
        """What a candidate other than the most likely one needs to be in the set, 1 - q: that likelihood, or
        (``score`` "ratio") that share of the best one's."""
        return 1.0 - self.quantiles(coverage, absent_error)[0]

    def members(self, likelihood: np.ndarray, coverage: float, absent_error: float | None = None) -> list[int]:
        """The set of one instruction: the most likely candidate unless the absent test rejects, the candidates
        with 1 - p <= q (1 - p / max p <= q), then NONE when max p <= q_none."""
        return self.sets([likelihood], coverage, absent_error)[0]

    def sets(
        self,
        likelihoods: list[np.ndarray],
        coverage: float,
        absent_error: float | None = None,
        groups: list[int] | None = None,
    ) -> list[list[int]]:
        """``members`` of each instruction (the quantiles computed once); ``groups``: each instruction's group,
        whose quantile its set takes where the calibration stores groups; a UserError for a coverage the sets
        cannot reach (``check_reachable``)."""
        q, qn = self.quantiles(self.check_reachable(coverage, absent_error), absent_error)
        cut = {None: 1.0 - q}
        if groups is not None and self.groups:
            cut.update({g: 1.0 - self.quantiles(coverage, absent_error, g)[0] for g in range(len(GROUPS))})
        else:
            groups = [None] * len(likelihoods)
        tau = self.absent_cut(absent_error)
        relative = self.score == "ratio"
        return [set_members(lik, cut[g], qn, tau, relative=relative) for lik, g in zip(likelihoods, groups)]

    def grouped(self, likelihoods: list[np.ndarray], targets: list[int | None], groups: list[int]) -> Conformal:
        """The same calibration with its ``present`` rows grouped: ``likelihoods`` and ``targets`` of the calibration
        instructions it was fitted on (calibrated as then), ``groups`` one per instruction."""
        rows = sorted(
            (_digits(float(lik[t])), _digits(float(np.max(lik))), int(g))
            for lik, t, g in zip(likelihoods, targets, groups)
            if t is not None
        )
        if len(rows) != len(self.present):
            raise ValueError(
                f"grouped: {len(rows)} instructions with a target, the calibration has {len(self.present)}"
            )
        return dataclasses.replace(self, present=tuple((t, m) for t, m, _ in rows), groups=tuple(g for *_, g in rows))

    def to_dict(self, coverage: float | None = None, absent_error: float | None = None) -> dict[str, Any]:
        coverage = self.coverage if coverage is None else coverage
        e = self.error_rate(absent_error)
        q, qn = self.quantiles(coverage, e)
        by_group = {n: self.quantiles(coverage, e, g)[0] for g, n in enumerate(GROUPS)} if self.groups else None
        return {
            "rule": self.rule,
            "score": self.score,
            "coverage": coverage,
            "alpha": round(1 - coverage, 10),
            "quantile": q,
            "none_quantile": qn,
            "n": len(self.scores),
            "n_none": len(self.none_scores),
            "none_from": self.none_from,
            "absent_error": e,
            "absent_cut": self.absent_cut(e),
            "scores": list(self.scores),
            "none_scores": list(self.none_scores),
            "present": [list(r) for r in self.present],
            "groups": list(self.groups),
            "group_quantiles": by_group,
            "group_sizes": {n: self.groups.count(g) for g, n in enumerate(GROUPS)} if self.groups else None,
        }

    @classmethod
    def from_dict(cls, d: Any) -> Conformal:
        """The conformal calibration a checkpoint (or a recording) stored; a ValueError names what is wrong."""
        if not isinstance(d, dict):
            raise ValueError(f"conformal must be an object, got {type(d).__name__}")
        out = {}
        for key in ("scores", "none_scores"):
            v = d.get(key, [])
            if not isinstance(v, list) or not all(
                isinstance(x, (int, float)) and not isinstance(x, bool) and 0 <= x <= 1 for x in v
            ):
                raise ValueError(f"conformal.{key} must be a list of numbers in [0, 1]")
            out[key] = tuple(sorted(float(x) for x in v))
        if not out["scores"]:
            raise ValueError("conformal.scores is empty")
        for key in ("none_from", "rule"):
            if not isinstance(d.get(key, ""), str):
                raise ValueError(f"conformal.{key} must be a string")
        present = d.get("present", [])
        unit = lambda x: isinstance(x, (int, float)) and not isinstance(x, bool) and 0 <= x <= 1
        if not isinstance(present, list) or not all(
            isinstance(r, list) and len(r) == 2 and unit(r[0]) and unit(r[1]) and r[0] <= r[1] + 1e-9 for r in present
        ):
            raise ValueError("conformal.present must be a list of [p_target, max p] pairs in [0, 1], p_target <= max p")
        try:
            e = check_absent_error(d.get("absent_error", ABSENT_ERROR))
        except ValueError as err:
            raise ValueError(f"conformal.{err}") from None
        rows = tuple((float(t), float(m)) for t, m in present)
        score = d.get("score", "likelihood")  # calibrations stored before the relative score: 1 - p_j
        if score not in SCORES or (score == "ratio" and not rows):
            raise ValueError(f"conformal.score must be one of {', '.join(SCORES)} ('ratio' needs present rows)")
        rule = d.get("rule", RULE if score == "ratio" else LIKELIHOOD_RULE)
        try:
            coverage = check_coverage(d.get("coverage", DEFAULT_COVERAGE))
        except ValueError as err:
            raise ValueError(f"conformal.{err}") from None
        groups = d.get("groups", [])
        if (
            not isinstance(groups, list)
            or (groups and len(groups) != len(rows))
            or not all(isinstance(g, int) and not isinstance(g, bool) and 0 <= g < len(GROUPS) for g in groups)
        ):
            raise ValueError(f"conformal.groups must be empty or one of 0..{len(GROUPS) - 1} per present row")
        return cls(
            out["scores"], out["none_scores"], d.get("none_from", ""), rule, rows, e, score, coverage, tuple(groups)
        )

    def with_coverage(self, coverage: float) -> Conformal:
        """The same scores with another default coverage."""
        return dataclasses.replace(self, coverage=check_coverage(coverage))


def min_rows(coverage: float) -> int:
    """The fewest calibration instructions whose quantile at ``coverage`` is not "every candidate": n with
    ceil((n + 1) coverage) <= n."""
    return math.ceil(check_coverage(coverage) / (1 - coverage) - 1e-9)


def default_coverage(conformal: Conformal | None) -> float:
    """The coverage a checkpoint's sets default to, chosen on the early-stopping split's scores (``conformal``;
    the calibration split's when one split does both): the first of COVERAGES that the model's top-1 there does
    not already reach (at a coverage the top-1 reaches, every set is that candidate alone and none can show a
    look-alike), else the highest that the absent test lets the sets reach. DEFAULT_COVERAGE without scores."""
    if conformal is None:
        return DEFAULT_COVERAGE
    reachable = [c for c in COVERAGES if c <= 1 - conformal.absent_error + 1e-12] or [DEFAULT_COVERAGE]
    return next((c for c in reachable if not conformal.top_only(c)), reachable[-1])


def set_members(
    likelihood: np.ndarray,
    cut: float,
    none_quantile: float | None = None,
    absent_cut: float | None = None,
    *,
    relative: bool = False,
) -> list[int]:
    """Candidates with a likelihood >= ``cut`` (``relative``: >= ``cut`` times the best one's, when the best
    one is >= ``absent_cut``) by index; when none reaches it and the best one is >= ``absent_cut`` (the
    absent test does not reject), the best one alone; then NONE when the best one is <= ``none_quantile``."""
    lik = np.asarray(likelihood, dtype=np.float64)
    best = float(lik.max()) if len(lik) else 0.0
    if relative:
        rejected = absent_cut is not None and best < absent_cut
        out = [] if rejected or best <= 0 else [int(k) for k in np.flatnonzero(lik >= cut * best - 1e-12)]
    else:
        out = [int(k) for k in np.flatnonzero(lik >= cut - 1e-12)]
    if not out and absent_cut is not None and len(lik) and best >= absent_cut:
        out = [int(np.argmax(lik))]
    if none_quantile is not None and (len(lik) == 0 or best <= none_quantile + 1e-12):
        out.append(NONE)
    return out


def candidates_of(members: list[int]) -> list[int]:
    """The set's candidates (without NONE)."""
    return [k for k in members if k != NONE]


def _digits(v: float) -> float:
    return float(f"{min(max(v, 0.0), 1.0):.{DIGITS}g}")


def _rounded(x: np.ndarray) -> tuple[float, ...]:
    return tuple(sorted(_digits(float(v)) for v in x))


def fit_conformal(
    likelihoods: list[np.ndarray], targets: list[int | None], removed: list[np.ndarray] | None = None
) -> Conformal | None:
    """The scores of a calibration split: ``likelihoods`` calibrated, per instruction; ``removed``: the
    likelihoods of copies with the target removed (used when there are fewer than MIN_NONE absent ones).
    None without an instruction with a target."""
    present = [1.0 - float(lik[t]) for lik, t in zip(likelihoods, targets) if t is not None]
    if not present:
        return None
    rows = [(float(lik[t]), float(np.max(lik))) for lik, t in zip(likelihoods, targets) if t is not None]
    absent = [float(np.max(lik)) if len(lik) else 0.0 for lik, t in zip(likelihoods, targets) if t is None]
    none_from = "absent instructions" if absent else ""
    if len(absent) < MIN_NONE and removed:
        absent = [float(np.max(lik)) if len(lik) else 0.0 for lik in removed]
        none_from = "target-removed copies"
    return Conformal(
        _rounded(np.array(present)),
        _rounded(np.array(absent)),
        none_from if absent else "",
        RULE,
        present=tuple(sorted((_digits(t), _digits(m)) for t, m in rows)),
        score="ratio",
    )


def coverage_report(
    likelihoods: list[np.ndarray],
    targets: list[int | None],
    conformal: Conformal,
    coverage: float,
    absent_error: float | None = None,
    members: list[list[int]] | None = None,
) -> dict[str, Any]:
    """Empirical coverage and set sizes of a split at ``coverage``; N_acc / T_acc (GREC): the share of absent
    instructions whose set holds no candidate, of instructions with a target whose set holds one. ``members``:
    the sets ``conformal.sets`` gives these likelihoods, where the caller has them already."""
    if members is None:
        members = conformal.sets(likelihoods, coverage, absent_error)
    sets = [candidates_of(m) for m in members]
    with_t = [(s, t) for s, t in zip(sets, targets) if t is not None]
    absent = [s for s, t in zip(sets, targets) if t is None]
    mean = lambda xs: float(np.mean(xs)) if len(xs) else None
    return {
        "coverage": coverage,
        "empirical_coverage": mean([t in s for s, t in with_t]),
        "mean_set_size": mean([len(s) for s, _ in with_t]),
        "empty_sets": mean([not s for s in sets]),
        "n_acc": mean([not s for s in absent]),
        "t_acc": mean([bool(s) for s, _ in with_t]),
        "cut": conformal.cut(coverage, absent_error),
        "absent_cut": conformal.absent_cut(absent_error),
        "absent_error": conformal.error_rate(absent_error),
    }
