"""Candidate sets: the conformal quantile, coverage on exchangeable draws, "none", stored and refused fields."""

from __future__ import annotations

import numpy as np
import pytest

from mtcm_viz.reliability.calibration import Calibration, fit_calibration
from mtcm_viz.reliability.conformal import (
    ABSENT_ERROR,
    MIN_NONE,
    NONE,
    Conformal,
    conformal_quantile,
    coverage_report,
    fit_conformal,
    set_members,
)


def scenes(rng, n, absent_share=0.0, n_cand=8):
    """Likelihood tables of a noisy region-wise model: the target's likelihood is drawn high, the others low,
    one look-alike in five instructions as high as the target."""
    liks, targets = [], []
    for _ in range(n):
        lik = rng.beta(1, 6, size=n_cand)
        t = None if rng.random() < absent_share else int(rng.integers(n_cand))
        if t is not None:
            lik[t] = rng.beta(6, 1.5)
            if rng.random() < 0.2:
                lik[(t + 1) % n_cand] = rng.beta(6, 1.5)
        liks.append(lik)
        targets.append(t)
    return liks, targets


def test_quantile_is_the_finite_sample_order_statistic():
    s = np.arange(1, 10) / 10  # 9 sorted scores
    assert conformal_quantile(s, 0.9) == pytest.approx(0.9)  # ceil(10 * 0.9) = 9th
    assert conformal_quantile(s, 0.5) == pytest.approx(0.5)  # ceil(5) = 5th
    assert conformal_quantile(s, 0.95) == 1.0  # ceil(9.5) = 10 > 9: every candidate
    assert conformal_quantile(np.zeros(0), 0.9) == 1.0
    with pytest.raises(ValueError, match="coverage"):
        conformal_quantile(s, 1.0)


@pytest.mark.parametrize("coverage", [0.8, 0.9, 0.95])
def test_coverage_holds_on_exchangeable_instructions(coverage):
    hits, none_hits, top1 = [], [], []
    for trial in range(40):  # the guarantee is marginal over calibration and test draws: average over both
        rng = np.random.default_rng(trial)
        conf = fit_conformal(*scenes(rng, 300, absent_share=0.2))
        assert conf.none_from == "absent instructions" and len(conf.none_scores) >= MIN_NONE
        test_l, test_t = scenes(rng, 300, absent_share=0.2)
        for lik, t in zip(test_l, test_t):
            m = conf.members(lik, coverage)
            (hits if t is not None else none_hits).append(t in m if t is not None else NONE in m)
            if t is not None:
                top1.append(int(np.argmax(lik)) == t)
    # a set keeps its most likely candidate, so the coverage is at least the top-1 accuracy (here ~0.89)
    assert coverage - 0.01 <= np.mean(hits) <= max(coverage, np.mean(top1)) + 0.03
    assert coverage - 0.02 <= np.mean(none_hits) <= coverage + 0.05
    rep = coverage_report(test_l, test_t, conf, coverage)
    assert rep["mean_set_size"] > 0.9 and 0 <= rep["n_acc"] <= 1 and rep["t_acc"] >= coverage - 0.05


def test_sets_widen_with_coverage_and_can_be_empty():
    rng = np.random.default_rng(1)
    conf = fit_conformal(*scenes(rng, 300))
    lik = np.array([0.02, 0.05, 0.01])  # nothing fits
    assert [k for k in conf.members(lik, 0.8) if k != NONE] == []
    test_l, _ = scenes(rng, 200)
    sizes = [np.mean([len(conf.members(lik, c)) for lik in test_l]) for c in (0.5, 0.8, 0.9, 0.95)]
    assert sizes == sorted(sizes) and sizes[0] < sizes[-1]
    assert set_members(np.array([0.9, 0.4, 0.2]), 0.3) == [0, 1]
    assert set_members(np.array([0.2, 0.1]), 0.3, none_quantile=0.25) == [NONE]


def test_none_comes_from_target_removed_copies_when_the_data_has_no_absent_targets():
    rng = np.random.default_rng(2)
    liks, targets = scenes(rng, 100)
    removed = [np.delete(lik, t) for lik, t in zip(liks, targets)]
    conf = fit_conformal(liks, targets, removed)
    assert conf.none_from == "target-removed copies" and len(conf.none_scores) == 100
    assert conf.none_scores == tuple(sorted(float(f"{np.max(r):.6g}") for r in removed))
    assert fit_conformal(liks, targets).none_scores == ()  # no copies, no absent: no "none" label
    assert fit_conformal([np.array([0.3])], [None]) is None  # no instruction with a target


def test_the_calibration_stores_the_sets_and_refuses_forged_ones():
    rng = np.random.default_rng(3)
    liks, targets = scenes(rng, 200, absent_share=0.2)
    cal = fit_calibration(liks, targets)
    d = cal.to_dict()["conformal"]
    assert d["n"] == sum(t is not None for t in targets) and d["n_none"] == sum(t is None for t in targets)
    assert d["alpha"] == pytest.approx(0.1) and d["quantile"] == pytest.approx(cal.sets.quantiles(0.9)[0])
    again = Calibration.from_dict(cal.to_dict())
    assert again.sets == cal.sets
    for bad in ({"scores": []}, {"scores": "abc"}, {"scores": [0.1, 2.0]}, {"scores": [0.1], "none_from": 3}, []):
        with pytest.raises(ValueError, match="conformal"):
            Calibration.from_dict({**cal.to_dict(), "conformal": bad})
    with pytest.raises(ValueError, match="conformal"):
        Conformal.from_dict({"scores": [True]})


@pytest.mark.parametrize("error", [0.01, 0.05])
def test_the_absent_test_calls_at_most_its_error_rate_of_targets_absent(error):
    false_absent, caught, old_false = [], [], []
    for trial in range(40):  # marginal over calibration and test draws
        rng = np.random.default_rng(100 + trial)
        conf = fit_conformal(*scenes(rng, 300, absent_share=0.2))
        assert len(conf.present) == len(conf.scores) and conf.absent_error == ABSENT_ERROR
        old = Conformal(conf.scores, conf.none_scores, conf.none_from)  # calibrated before the absent test
        test_l, test_t = scenes(rng, 300, absent_share=0.2)
        for lik, t in zip(test_l, test_t):
            empty = not [k for k in conf.members(lik, 0.9, error) if k != NONE]
            (false_absent if t is not None else caught).append(empty)
            if t is not None:
                old_false.append(not [k for k in old.members(lik, 0.9) if k != NONE])
    assert error / 2 <= np.mean(false_absent) <= error + 0.005  # T_acc >= 1 - error, and the test is used
    assert np.mean(caught) > 0.5  # most absent targets still get an empty set
    assert np.mean(old_false) > max(np.mean(false_absent), 2 * 0.01)  # tied to the coverage: more called absent


def test_the_coverage_report_states_the_absent_test_it_used():
    rng = np.random.default_rng(7)
    conf = fit_conformal(*scenes(rng, 300, absent_share=0.2))
    test_l, test_t = scenes(rng, 300, absent_share=0.2)
    low, high = (coverage_report(test_l, test_t, conf, 0.8, e) for e in (None, 0.2))  # 0.8: reachable at 0.2
    assert low["absent_error"] == ABSENT_ERROR and low["absent_cut"] == pytest.approx(conf.absent_cut())
    assert high["absent_error"] == 0.2 and high["absent_cut"] == pytest.approx(conf.absent_cut(0.2))
    assert high["absent_cut"] > low["absent_cut"]
    assert high["t_acc"] < low["t_acc"] and high["n_acc"] >= low["n_acc"]  # a looser test: more sets empty


def test_a_set_is_empty_only_when_the_absent_test_rejects():
    lik = np.array([0.2, 0.3, 0.1])  # nothing reaches the cut 0.5
    assert set_members(lik, 0.5, absent_cut=0.25) == [1]  # the best one alone: not evidence of absence
    assert set_members(lik, 0.5, absent_cut=0.35) == []  # below tau: target absent
    assert set_members(lik, 0.5, none_quantile=0.4, absent_cut=0.25) == [1, NONE]
    assert set_members(lik, 0.5) == []  # no absent test (older checkpoints): empty when nothing reaches the cut
    rows = tuple((float(m) if k % 2 else float(m) / 2, float(m)) for k, m in enumerate(np.linspace(0.05, 0.95, 99)))
    conf = Conformal((0.1, 0.5), present=rows, absent_error=0.05)
    assert conf.absent_cut() == pytest.approx(0.05 + 0.9 * 4 / 98)  # floor(100 * 0.05) = 5th smallest max p
    assert conf.absent_cut(0.001) == 0.0  # fewer than one: never rejects
    assert Conformal((0.1,)).absent_cut() is None
    d = conf.to_dict()
    assert d["absent_error"] == 0.05 and d["absent_cut"] == pytest.approx(conf.absent_cut())
    assert Conformal.from_dict(d) == conf
    old = {k: v for k, v in d.items() if k not in ("present", "absent_error")}
    assert Conformal.from_dict(old).absent_cut() is None  # a checkpoint from before the absent test
    with pytest.raises(ValueError, match="conformal.absent_error"):
        Conformal.from_dict({**d, "absent_error": 1.5})
    for bad in ([[0.9, 0.5]], [[0.1]], "x", [[0.1, 1.2]]):  # p_target above max p, not a pair, not in [0, 1]
        with pytest.raises(ValueError, match="conformal.present"):
            Conformal.from_dict({**d, "present": bad})


def test_the_quantile_counts_the_kept_most_likely_candidate():
    # calibration: 8 of 10 targets are the most likely candidate (and pass the test), 2 are not (p 0.3, 0.1)
    rows = tuple([(0.9, 0.9)] * 8 + [(0.3, 0.8), (0.1, 0.7)])
    conf = Conformal(tuple(sorted(1 - t for t, _ in rows)), present=rows)
    assert conf.quantiles(0.7)[0] == 0.0  # ceil(11 * 0.7) = 8th smallest score: 0, the most likely one alone
    assert conf.members(np.array([0.6, 0.5, 0.2]), 0.7) == [0]
    assert conf.quantiles(0.8)[0] == pytest.approx(0.7)  # the 9th smallest: 1 - 0.3
    assert conf.members(np.array([0.6, 0.5, 0.2]), 0.8) == [0, 1]


def test_the_relative_score_reads_a_close_second_at_any_scale():
    rng = np.random.default_rng(3)
    conf = fit_conformal(*scenes(rng, 400))
    assert conf.score == "ratio" and "p_j / max_k p_k" in conf.rule
    old = Conformal(conf.scores, conf.none_scores, conf.none_from, present=conf.present)  # 1 - p_j
    assert old.score == "likelihood"
    lik = np.array([0.9, 0.8, 0.05])
    for scale in (1.0, 0.6):  # a scene the model finds hard lowers every likelihood: the close second stays
        got = [k for k in conf.members(lik * scale, 0.95) if k != NONE]
        assert got == [0, 1]
    assert [k for k in old.members(lik * 0.6, 0.95) if k != NONE] == [0]  # an absolute cut drops it
    tau = conf.absent_cut()
    assert [k for k in conf.members(np.array([tau * 0.9, tau * 0.8]), 0.9) if k != NONE] == []  # absent test
    assert set_members(np.zeros(3), 0.8, absent_cut=0.0, relative=True) == [0]  # not "all within 0.8 of 0"
    test_l, test_t = scenes(rng, 400)
    small = [np.mean([len(c.members(x, 0.95)) for x in test_l]) for c in (conf, old)]
    assert small[0] <= small[1] + 0.05  # no larger sets on this model's kind of scores


def test_the_score_is_stored_and_older_calibrations_keep_theirs():
    conf = fit_conformal(*scenes(np.random.default_rng(4), 100))
    d = conf.to_dict()
    assert d["score"] == "ratio" and Conformal.from_dict(d) == conf
    older = {k: v for k, v in d.items() if k not in ("score", "rule")}
    assert Conformal.from_dict(older).score == "likelihood"  # a checkpoint or recording written before
    for bad in ({**d, "score": "softmax"}, {**d, "present": []}):
        with pytest.raises(ValueError, match="conformal.score"):
            Conformal.from_dict(bad)


def test_a_coverage_above_one_minus_the_absent_error_is_refused():
    from mtcm_viz.errors import UserError

    conf = fit_conformal(*scenes(np.random.default_rng(0), 300))
    assert conf.absent_error == ABSENT_ERROR == 0.01
    liks = scenes(np.random.default_rng(1), 5)[0]
    assert len(conf.sets(liks, 0.99)) == 5  # the most that the absent test leaves reachable
    with pytest.raises(UserError, match=r"^--coverage 0.995 cannot be reached with an absent error of 0.01: .*0.99"):
        conf.sets(liks, 0.995)
    assert len(conf.sets(liks, 0.995, absent_error=0.005)) == 5  # a lower error makes it reachable
    with pytest.raises(UserError, match="absent error of 0.005"):
        conf.check_reachable(0.999, 0.005)


def test_the_default_coverage_is_the_first_one_the_top1_does_not_reach():
    from mtcm_viz.reliability.calibration import Calibration
    from mtcm_viz.reliability.conformal import default_coverage

    def conformal(hits: int, n: int = 100, e: float = 0.01) -> Conformal:  # top-1 right on `hits` of n
        rows = tuple([(0.9, 0.9)] * hits + [(0.4, 0.8)] * (n - hits))
        return Conformal(tuple(sorted(1 - t / m for t, m in rows)), present=rows, absent_error=e, score="ratio")

    assert default_coverage(conformal(60)) == 0.9  # a weak model: its sets already hold several at 0.9
    assert default_coverage(conformal(93)) == 0.95  # its top-1 alone reaches 0.9: every set would be one candidate
    assert conformal(93).top_only(0.9) and not conformal(93).top_only(0.95)
    assert default_coverage(conformal(97)) == 0.98
    assert default_coverage(conformal(99)) == 0.98  # reaches all of them: the highest
    assert default_coverage(conformal(97, e=0.04)) == 0.95  # 0.98 is out of reach with an absent error of 0.04
    assert default_coverage(None) == 0.9
    # stored with the checkpoint's calibration, read back as the sets' default; older calibrations: 0.9
    cal = Calibration(conformal=conformal(60).to_dict()).with_coverage(0.95)
    again = Calibration.from_dict(cal.to_dict())
    assert again.coverage == 0.95 and again.sets.coverage == 0.95 and again.conformal["coverage"] == 0.95
    old = {k: v for k, v in cal.conformal.items() if k != "coverage"}
    assert Calibration(conformal=old).coverage == 0.9
    with pytest.raises(ValueError, match="conformal.coverage"):
        Conformal.from_dict({**cal.conformal, "coverage": 1.5})


def twin_scenes(rng, n, n_cand=6):
    """Instructions of two kinds: ``easy`` ones (group 0), whose target the model ranks first, and twins (group
    1), whose words fit the target and a copy the model ranks above it half the time at a lower likelihood."""
    liks, targets, groups = [], [], []
    for _ in range(n):
        lik, t, twin = rng.beta(1, 8, size=n_cand), int(rng.integers(n_cand)), rng.random() < 0.3
        lik[t] = rng.beta(8, 1.5)
        if twin:
            lik[(t + 1) % n_cand] = lik[t] * (rng.uniform(1.2, 2.5) if rng.random() < 0.5 else rng.uniform(0.4, 0.8))
            lik = np.clip(lik, 0, 1)
        liks.append(lik)
        targets.append(t)
        groups.append(int(twin))
    return liks, targets, groups


def test_instructions_whose_words_leave_a_look_alike_untold_take_their_own_quantile():
    from mtcm_viz.reliability.conformal import GROUPS, min_rows

    rng = np.random.default_rng(5)
    liks, targets, groups = twin_scenes(rng, 2000)  # about 600 twins: the group quantile is stable
    plain = fit_conformal(liks, targets)
    conf = plain.grouped(liks, targets, groups)
    assert sorted(conf.present) == sorted(plain.present) and len(conf.groups) == len(conf.present)
    q_all = conf.quantiles(0.9)[0]
    q_rest, q_twin = (conf.quantiles(0.9, group=g)[0] for g in range(len(GROUPS)))
    assert q_rest < q_all < q_twin  # the twins' runner-up target needs a wider set than the easy ones
    # each group's coverage holds on fresh draws; the marginal quantile falls short on the twins
    test_l, test_t, test_g = twin_scenes(rng, 3000)
    by_group = conf.sets(test_l, 0.9, groups=test_g)
    marginal = conf.sets(test_l, 0.9)
    for g in (0, 1):
        idx = [i for i, x in enumerate(test_g) if x == g]
        assert np.mean([test_t[i] in by_group[i] for i in idx]) >= 0.87
    twins = [i for i, x in enumerate(test_g) if x == 1]
    assert np.mean([test_t[i] in marginal[i] for i in twins]) < 0.85
    assert conf.sets(test_l, 0.9) == plain.sets(test_l, 0.9)  # without groups: the marginal sets
    # stored and read back; forged groups refused
    d = conf.to_dict()
    assert Conformal.from_dict(d) == conf and d["group_quantiles"]["untold"] == pytest.approx(q_twin)
    for bad in ([2] * len(d["groups"]), d["groups"][:-1], [True] * len(d["groups"])):
        with pytest.raises(ValueError, match="conformal.groups"):
            Conformal.from_dict({**d, "groups": bad})
    # "every set is the top candidate alone" holds only where it holds in every group
    assert plain.top_only(0.5) and conf.top_only(0.5)  # at 0.5 the top-1 reaches it in both groups
    assert plain.top_only(0.75) and not conf.top_only(0.75)  # in all, but not among the twins
    # a group too small for the coverage takes the quantile over all
    few = conf.grouped(liks, targets, [1] * (min_rows(0.9) - 1) + [0] * (len(liks) - min_rows(0.9) + 1))
    assert few.quantiles(0.9, group=1) == few.quantiles(0.9)
