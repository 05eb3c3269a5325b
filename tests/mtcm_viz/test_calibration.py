"""Calibration: Platt scaling recovers known parameters, the split is carved from training scenes only,
the checkpoint stores it and evaluate / predict use it."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.main import app
from mtcm_viz.metrics import brier, ece
from mtcm_viz.reliability.calibration import (
    IDENTITY,
    Calibration,
    best_f1_threshold,
    best_region_threshold,
    calibration_scenes,
    fit_calibration,
    fit_platt,
)
from tests.conftest import cli_predict, cli_train

runner = CliRunner()


def test_platt_recovers_known_parameters_and_lowers_ece():
    rng = np.random.default_rng(0)
    x = rng.normal(0, 2, 20000)  # raw logits: the model is over-confident by 2x and biased by +1
    p_raw = 1 / (1 + np.exp(-x))
    y = (rng.random(len(x)) < 1 / (1 + np.exp(-(0.5 * x - 1)))).astype(np.int64)
    a, b = fit_platt(p_raw, y)
    assert a == pytest.approx(0.5, abs=0.05) and b == pytest.approx(-1.0, abs=0.08)
    q = Calibration(a=a, b=b).apply(p_raw)
    assert ece(q, y) < 0.02 < ece(p_raw, y) and brier(q, y) < brier(p_raw, y)


def test_best_f1_threshold_and_fit_on_tables():
    p = np.array([0.9, 0.8, 0.7, 0.3, 0.2])
    y = np.array([1, 1, 0, 0, 0])
    assert 0.7 < best_f1_threshold(p, y) < 0.8  # exactly the two targets above it
    liks = [np.array([0.9, 0.6, 0.1]), np.array([0.2, 0.95, 0.3]), np.array([0.4, 0.3, 0.2])]
    cal = fit_calibration(liks, [0, 1, None], rule="test")
    assert cal.method == "platt" and cal.fit["pairs"] == 9 and cal.fit["samples"] == 3 and 0 < cal.threshold < 1
    assert Calibration.from_dict(json.loads(json.dumps(cal.to_dict()))) == cal
    with pytest.raises(ValueError, match="threshold in"):
        Calibration.from_dict({**cal.to_dict(), "threshold": 1.5})


def _expected_region_accuracy(liks, targets, gamma, th):
    """The protocol's region-wise accuracy averaged over every draw: the slow way."""
    right = total = 0.0
    for lik, t in zip(liks, targets):
        others = [lik[j] for j in range(len(lik)) if j != t]
        right += (lik[t] >= th) + gamma * np.mean([p < th for p in others])
        total += 1 + gamma
    return right / total


def test_region_threshold_is_the_best_for_its_gamma():
    """The region-wise protocol pairs each target with gamma others: its best threshold lies below the
    all-pairs F1 one and rises with gamma, and no threshold does better on the expected accuracy."""
    rng = np.random.default_rng(1)
    liks, targets = [], []
    for _ in range(300):  # ten candidates: the target mostly ahead, but often below 0.5
        n = 10
        lik = rng.beta(0.5, 8, n)
        t = int(rng.integers(n))
        lik[t] = rng.beta(2, 3)
        liks.append(lik)
        targets.append(t)
    liks.append(np.array([0.4]))  # a lone candidate and a target-absent instruction do not count
    targets.append(0)
    liks.append(np.array([0.9, 0.8]))
    targets.append(None)
    th = {g: best_region_threshold(liks, targets, g) for g in (1, 10)}
    p, y = np.concatenate(liks[:300]), np.concatenate([np.arange(10) == t for t in targets[:300]])
    assert th[1] < th[10] and th[1] < best_f1_threshold(p, y.astype(np.int64))
    for g in (1, 10):
        best = _expected_region_accuracy(liks[:300], targets[:300], g, th[g])
        grid = np.linspace(0.001, 0.999, 400)
        assert best >= max(_expected_region_accuracy(liks[:300], targets[:300], g, x) for x in grid) - 1e-12
    assert best_region_threshold([np.array([0.4])], [0], 1) is None
    cal = fit_calibration(liks, targets)
    assert set(cal.region_thresholds) == {"1", "2", "4", "5", "10"}
    assert cal.region_thresholds["1"] == pytest.approx(best_region_threshold([cal.apply(x) for x in liks], targets, 1))
    with pytest.raises(ValueError, match="region_thresholds"):
        Calibration.from_dict({**cal.to_dict(), "region_thresholds": {"1": 2.0}})


def test_calibration_scenes_are_seeded_and_a_strict_subset():
    a, b = calibration_scenes(50, 0.1, seed=3), calibration_scenes(50, 0.1, seed=3)
    assert np.array_equal(a, b) and len(a) == 5 and len(set(a.tolist())) == 5
    assert not np.array_equal(a, calibration_scenes(50, 0.1, seed=4))
    assert len(calibration_scenes(6, 0.1, seed=0)) == 1 and len(calibration_scenes(1, 0.5, seed=0)) == 0
    assert len(calibration_scenes(10, 0.0, seed=0)) == 0


def test_training_calibrates_on_held_out_training_scenes(synth_data, tmp_path):
    from mtcm_viz.checkpoint import load_checkpoint
    from mtcm_viz.data import load_split
    from mtcm_viz.evaluate import evaluate
    from mtcm_viz.inference import prepare_inference, split_training_samples

    out, cache = tmp_path / "run", tmp_path / "cache"
    res = cli_train(synth_data, out, cache)
    ck = load_checkpoint(out)
    cal = ck.calibration
    assert cal is not None and cal.method == "platt" and "training scenes" in cal.rule
    assert 0 <= cal.source_accuracy <= 1 and cal.reads_sources == (cal.source_accuracy >= 0.9)

    # the calibration samples are whole training scenes that were not trained on
    inf = prepare_inference(out, synth_data, split="train", cache_dir=cache)
    train_idx, calib_idx = split_training_samples(inf.fs, len(inf.ds.scenes), ck.train_config)
    assert len(calib_idx) == cal.fit["samples"] == ck.info["calibration_samples"] > 0
    assert len(train_idx) == ck.info["train_samples"] == len(load_split(synth_data, "train").samples) - len(calib_idx)
    assert not set(inf.fs.sample_scene[calib_idx]) & set(inf.fs.sample_scene[train_idx])
    # maximum likelihood: on its own split the calibrated log-loss is not above the raw one
    raw, calibrated = inf.score(calibrated=False), inf.score()
    y = np.concatenate([np.arange(len(raw.likelihood[s])) == inf.ds.samples[s].target for s in calib_idx])
    pairs = lambda sc: np.concatenate([sc.likelihood[s] for s in calib_idx])
    nll = lambda p: -np.mean(np.log(np.clip(np.where(y, p, 1 - p), 1e-6, 1)))
    assert nll(pairs(calibrated)) <= nll(pairs(raw)) + 1e-6
    # evaluate reports ECE / Brier before and after and uses the calibrated threshold
    res = runner.invoke(
        app, ["evaluate", str(out), str(synth_data), "--cache-dir", str(cache), "--json", str(tmp_path / "e.json")]
    )
    assert res.exit_code == 0, res.output
    assert "ECE" in res.output
    ev = json.loads((tmp_path / "e.json").read_text())
    assert ev["threshold"] == pytest.approx(cal.threshold) and ev["calibration"]["a"] == pytest.approx(cal.a)
    assert {"ece", "ece_uncalibrated", "brier", "brier_uncalibrated"} <= set(ev) and 0 <= ev["ece"] <= 1
    # region-wise also at the calibration split's threshold for each gamma, with the same draws
    own = ev["region_gamma_threshold"]
    assert set(own) == set(ev["region"]) and "at γ's thr." in res.output
    for g, r in own.items():
        assert r["threshold"] == pytest.approx(cal.region_thresholds[g])
        ev_at = evaluate(out, synth_data, gammas=[int(g)], trials=5, threshold=r["threshold"], cache_dir=cache)
        assert ev_at["region"][g]["values"] == pytest.approx(r["values"])
    assert sum(v["n"] for t, v in ev["top1_by_tag"].items() if t == "colour") > 0
    # candidate sets at the default coverage: the share of targets in their sets, as the stored scores give it
    cs, conf = ev["candidate_sets"], cal.sets
    fitted = sorted(
        1 - float(calibrated.likelihood[s][inf.ds.samples[s].target])
        for s in calib_idx
        if inf.ds.samples[s].target is not None
    )
    assert conf.scores == pytest.approx(fitted, abs=1e-5)  # fitted on the calibration split, nothing else
    val = prepare_inference(out, synth_data, cache_dir=cache)
    vsc = val.score()
    sets = val.candidate_sets(vsc, 0.9)  # as evaluate takes them: each instruction at its group's quantile
    with_t = [(m, s.target) for m, s in zip(sets, val.ds.samples) if s.target is not None]
    assert cs["coverage"] == 0.9 and "candidate sets at coverage 90.0 %" in res.output
    assert cs["empirical_coverage"] == pytest.approx(np.mean([t in m for m, t in with_t]))
    assert "scores" not in ev["calibration"]["conformal"] and ev["calibration"]["conformal"]["n"] == len(conf.scores)
    # predict records the threshold it used: the calibrated one unless --threshold says otherwise
    from mtcm_viz.viz.readback import read_run

    for extra, expect in (([], cal.threshold), (["--threshold", "0.3"], 0.3)):
        rrd = tmp_path / "p.rrd"
        res = cli_predict(out, synth_data, rrd, cache, *extra)
        rec = read_run(rrd)
        assert float(rec.run["threshold"]) == pytest.approx(expect)
        assert rec.calibration == cal  # the checkpoint's calibration, whole, read back by Calibration itself


def test_platt_stays_finite_and_helps_on_nearly_separable_pairs():
    from mtcm_viz.metrics import ece
    from mtcm_viz.reliability.calibration import fit_platt

    rng = np.random.default_rng(0)
    y = (rng.random(7000) < 0.05).astype(np.int64)
    p = np.where(y == 1, rng.uniform(0.6, 0.99, len(y)), rng.uniform(0.0, 0.3, len(y)))  # separable
    a, b = fit_platt(p, y)
    assert np.isfinite(a) and np.isfinite(b) and abs(a) < 1e3 and abs(b) < 1e3
    q = 1 / (1 + np.exp(-(a * np.log(p / (1 - p)) + b)))
    assert ece(q, y) <= ece(p, y) + 1e-9


def test_calibration_keeps_the_order_of_tiny_likelihoods():
    """A scene whose raw likelihoods all lie far below 1e-6 keeps its ranking (and so its top-1)."""
    raw = np.array([3e-7, 2e-9, 5e-12, 1e-20, 0.7], dtype=np.float32)
    for cal in (Calibration(method="platt", a=0.34, b=1.56, threshold=0.04), IDENTITY):
        out = cal.apply(raw)
        assert np.all(np.diff(out[:4]) < 0) and out[4] > out[0], cal.method


def test_the_source_reader_is_trusted_down_to_where_its_marginal_readings_stay_right():
    from mtcm_viz.reliability.calibration import named_source_reliability

    # 300 sure readings (one in 20 wrong: a wrong-source instruction), then 120 weak ones tied at 0.79, half
    # wrong (a name's colour word said of the object): the cumulative share stays above 0.8 with them all
    sure = [np.array([0.99, 0.01, 0.0])] * 300
    weak = [np.array([0.79, 0.11, 0.1])] * 120
    sources = [0 if k % 20 else 1 for k in range(300)] + [0 if k % 2 else 2 for k in range(120)]
    right = [s == 0 for s in sources]
    assert np.mean(right) > 0.8  # what the cumulative rule alone would have accepted at 0.79
    out = named_source_reliability(sure + weak, sources)
    assert out["named_source_confidence"] == 0.99
    assert out["named_source_share"] == 300 / 420
    # readings that stay right all the way down are all trusted
    out = named_source_reliability(sure + weak, [0] * 420)
    assert out["named_source_confidence"] == 0.79 and out["named_source_share"] == 1.0


def test_a_few_wrong_source_instructions_among_the_surest_readings_do_not_end_the_scan():
    from mtcm_viz.reliability.calibration import named_source_reliability

    # the two surest readings name a source the target is not in (wrong-source instructions), then 398 right
    named = [np.array([1.0 - 1e-4 * k, 1e-4 * k, 0.0]) for k in range(400)]
    sources = [1, 1] + [0] * 398
    out = named_source_reliability(named, sources)
    assert out["named_source_share"] == 1.0
