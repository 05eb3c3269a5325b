"""Candidate sets: the conformal quantile, coverage on exchangeable draws, "none", stored and refused fields."""

from __future__ import annotations

import numpy as np
import pytest

from mtcm_viz.calibration import Calibration, fit_calibration
from mtcm_viz.conformal import (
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
    hits, none_hits = [], []
    for trial in range(40):  # the guarantee is marginal over calibration and test draws: average over both
        rng = np.random.default_rng(trial)
        conf = fit_conformal(*scenes(rng, 300, absent_share=0.2))
        assert conf.none_from == "absent instructions" and len(conf.none_scores) >= MIN_NONE
        test_l, test_t = scenes(rng, 300, absent_share=0.2)
        for lik, t in zip(test_l, test_t):
            m = conf.members(lik, coverage)
            (hits if t is not None else none_hits).append(t in m if t is not None else NONE in m)
    assert coverage - 0.01 <= np.mean(hits) <= coverage + 0.03
    assert coverage - 0.02 <= np.mean(none_hits) <= coverage + 0.05
    rep = coverage_report(test_l, test_t, conf, coverage)
    assert rep["mean_set_size"] >= 1 and 0 <= rep["n_acc"] <= 1 and rep["t_acc"] >= coverage - 0.05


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
