"""Triage categories on hand-made likelihood tables, reports, comparison, and bad recordings."""

from __future__ import annotations

import csv
import io
import json
import re

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.main import app
from mtcm_viz.reliability.conformal import NONE
from mtcm_viz.triage.samples import agreement, categorize, triage_samples
from tests.conftest import cli_predict, cli_train, predict_args

runner = CliRunner()
SRC = [0, 0, 1, 2]  # candidate sources


def cat(lik, target, source_probs=None, threshold=0.5, members=None):
    return categorize(
        np.array(lik),
        target,
        threshold,
        candidate_sources=SRC,
        source_probs=None if source_probs is None else np.array(source_probs),
        members=members,
    ).category


def test_every_branch():
    # without a conformal calibration the set is the likely candidates (>= the threshold)
    assert cat([0.9, 0.1, 0.2, 0.3], 0) == "correct"
    assert cat([0.9, 0.85, 0.2, 0.3], 0) == "ambiguous"  # another candidate in the set
    assert cat([0.85, 0.9, 0.2, 0.3], 0) == "ambiguous"  # ... also when it is on top
    assert cat([0.2, 0.1, 0.2, 0.3], 0) == "none_likely"  # the set is empty
    assert cat([0.2, 0.9, 0.1, 0.3], 0) == "misclassified"  # the set holds others, not the target
    # the set decides, not the likelihoods' order: a target outside a set of others (0.9 is not likely at 0.95)
    assert cat([0.9, 0.1, 0.2, 0.3], 0, members=[1], threshold=0.95) == "misclassified"
    assert cat([0.9, 0.6, 0.2, 0.3], 0, members=[0], threshold=0.95) == "correct"
    assert cat([0.9, 0.6, 0.2, 0.3], 0, members=[0, 1], threshold=0.95) == "ambiguous"
    assert cat([0.9, 0.6, 0.2, 0.3], 0, members=[NONE]) == "none_likely"  # only "none of these"
    assert cat([0.9, 0.6, 0.2, 0.3], 0, members=[0, NONE], threshold=0.95) == "correct"
    # a likely candidate outside the set fits too: the set {target} with a likely look-alike is not "correct"
    assert cat([0.9, 0.6, 0.2, 0.3], 0, members=[0]) == "ambiguous"
    assert cat([0.9, 0.1, 0.2, 0.3], 0, members=[1]) == "ambiguous"  # the target is likely, #1 in the set
    # MLP-S at the top candidate (source 0) confidently reads source 1, where no set member lies
    assert cat([0.9, 0.1, 0.2, 0.3], 0, source_probs=[[0, 1, 0, 0]] * 4) == "wrong_source"
    assert cat([0.2, 0.1, 0.9, 0.3], 0, source_probs=[[0, 0, 0, 1]] * 4) == "wrong_source"  # top in 1, reads 3
    # an empty set: the top candidate's source is compared
    assert cat([0.2, 0.1, 0.3, 0.3], 0, source_probs=[[0, 0, 0, 1]] * 4) == "wrong_source"
    assert cat([0.3, 0.1, 0.2, 0.2], 0, source_probs=[[1, 0, 0, 0]] * 4) == "none_likely"
    # the words name a source that a set member lies in: the other categories
    assert cat([0.9, 0.1, 0.2, 0.3], 0, source_probs=[[1, 0, 0, 0]] * 4) == "correct"
    assert cat([0.9, 0.1, 0.2, 0.3], 0, source_probs=[[0.4, 0.45, 0.15, 0]] * 4) == "correct"  # unsure: not read
    assert cat([0.2, 0.1, 0.9, 0.3], 0, source_probs=[[0, 1, 0, 0]] * 4) == "misclassified"
    # a look-alike in another source does not make words that name the target's source ambiguous
    assert cat([0.9, 0.1, 0.8, 0.3], 0, source_probs=[[1, 0, 0, 0]] * 4) == "correct"
    assert cat([0.9, 0.8, 0.2, 0.3], 0, source_probs=[[1, 0, 0, 0]] * 4) == "ambiguous"  # same source
    # a source head that was not reliable on the calibration split is not read
    unread = categorize(
        np.array([0.9, 0.1, 0.2, 0.3]),
        0,
        0.5,
        candidate_sources=SRC,
        source_probs=np.array([[0, 1, 0, 0]] * 4),
        read_sources=False,
    )
    assert unread.category == "correct" and unread.predicted_source == 1

    assert cat([0.2, 0.1, 0.3, 0.3], None) == "correct_reject"
    assert cat([0.2, 0.1, 0.7, 0.3], None) == "false_accept"
    assert cat([0.2, 0.1, 0.7, 0.3], None, members=[NONE]) == "correct_reject"


def test_priority_order_and_the_threshold_keeps_the_boxes():
    # wrong_source wins over ambiguous: the source phrase is checked first
    assert cat([0.9, 0.85, 0.2, 0.3], 0, source_probs=[[0, 0, 1, 0]] * 4) == "wrong_source"
    # without sets the threshold decides the set
    assert cat([0.6, 0.1, 0.4, 0.3], 0, threshold=0.5) == "correct"
    assert cat([0.6, 0.1, 0.4, 0.3], 0, threshold=0.7) == "none_likely"
    assert cat([0.6, 0.55, 0.4, 0.3], 0, threshold=0.5) == "ambiguous"
    # with a set the threshold only colours the boxes: TP / TN / FP / FN
    t = categorize(np.array([0.6, 0.1, 0.9, 0.3]), 0, 0.5, candidate_sources=SRC, members=[0, 2])
    assert t.category == "ambiguous" and t.outcomes == [0, 1, 2, 1] and t.top_fp_likelihood == pytest.approx(0.9)
    t = categorize(np.array([0.6, 0.1, 0.9, 0.3]), 0, 0.95, candidate_sources=SRC, members=[0, 2])
    assert t.category == "ambiguous" and t.outcomes == [3, 1, 1, 1]


def test_agreement_precision_recall():
    a = agreement(
        ["ambiguous", "ambiguous", "correct", "none_likely"],
        [("ambiguous",), (), ("ambiguous",), ()],
        "ambiguous",
        "ambiguous",
    )
    assert (a["tp"], a["precision"], a["recall"]) == (1, 0.5, 0.5)


@pytest.fixture(scope="module")
def two_runs(synth_data, tmp_path_factory):
    root = tmp_path_factory.mktemp("tri")
    cache = root / "cache"
    paths = []
    for seed in ("1", "2"):
        out = root / f"run{seed}"
        cli_train(synth_data, out, cache, "--seed", seed)
        rrd = root / f"run{seed}.rrd"
        cli_predict(out, synth_data, rrd, cache)
        paths.append(rrd)
    return paths, root, cache


def test_triage_read_back_equals_what_predict_computed(two_runs, synth_data, tmp_path):
    from mtcm_viz.inference import prepare_inference

    (a, _), root, cache = two_runs
    res = runner.invoke(
        app,
        [
            "triage",
            str(a),
            "--json",
            str(tmp_path / "t.json"),
            "--csv",
            str(tmp_path / "t.csv"),
            "--category",
            "correct",
        ],
    )
    assert res.exit_code == 0, res.output
    rep = json.loads((tmp_path / "t.json").read_text())
    inf = prepare_inference(root / "run1", synth_data, cache_dir=cache)
    cal = inf.calibration  # what predict used
    sc = inf.score()
    sets = inf.candidate_sets(sc, 0.9)  # as predict computes them (grouped)
    tri = triage_samples(inf.ds.samples, sc, cal.threshold, sets=sets, **inf.triage_options())
    assert [r["category"] for r in rep["rows"]] == [t.category for t in tri]
    assert [r["set_size"] for r in rep["rows"]] == [len(t.set_candidates) for t in tri]
    assert [r["index"] for r in rep["rows"]] == list(range(len(tri)))
    assert sum(v["count"] for v in rep["categories"].values()) == rep["samples"] == len(tri)
    assert rep["tags"]["absent"]["count"] == sum("absent" in s.tags for s in inf.ds.samples)
    assert len(rep["selected"]["samples"]) == rep["categories"]["correct"]["count"]
    assert set(rep["rows"][0]) == {
        "index",
        "scene",
        "instruction",
        "category",
        "tags",
        "target_likelihood",
        "top_fp_likelihood",
        "predicted_source",
        "facets",
        "unseen_words",
        "set_size",
        "target_in_set",
        "set_members",
    }
    with_t = [(r, s) for r, s in zip(rep["rows"], inf.ds.samples) if s.target is not None]
    assert rep["coverage"]["nominal"] == 0.9 and rep["coverage"]["rule"] == "conformal"
    assert rep["coverage"]["empirical"] == pytest.approx(np.mean([r["target_in_set"] for r, _ in with_t]))
    from mtcm_viz.words.facets import facet_names, facets

    assert [r["facets"] for r in rep["rows"]] == [",".join(facet_names(facets(s.instruction))) for s in inf.ds.samples]
    assert sum(sum(row.values()) for row in rep["facet_crosstab"].values()) >= len(tri)
    rows = list(csv.DictReader(io.StringIO((tmp_path / "t.csv").read_text())))
    assert len(rows) == len(tri) and "kind" not in rows[0]  # one row per sample, one kind of row
    assert [r["category"] for r in rows] == [t.category for t in tri]
    assert [r["facets"] for r in rows] == [r["facets"] for r in rep["rows"]]
    assert [int(r["set_size"]) for r in rows] == [r["set_size"] for r in rep["rows"]]
    assert [r["target_in_set"] for r in rows] == [str(r["target_in_set"]) for r in rep["rows"]]
    for r, t, lik in zip(rows, tri, sc.likelihood):  # the set: its members' ids and likelihoods
        cells = [c for c in r["set_members"].split() if c != "none"]
        assert sorted(int(c.split(":")[0]) for c in cells) == sorted(t.set_candidates)
        assert all(abs(float(c.split(":")[1]) - lik[int(c.split(":")[0])]) < 1e-4 for c in cells)
        assert ("none" in r["set_members"].split()) == (-1 in t.members)
    for col in ("index", "set_size"):  # one type per column, as a spreadsheet or read_csv reads it
        assert all(r[col].isdigit() for r in rows)
    assert all(r["target_likelihood"] == "" or float(r["target_likelihood"]) >= 0 for r in rows)
    ask, tags = rep["asking"], [s.tags for s in inf.ds.samples]  # KnowNo's help / over-ask / over-step rates
    rows_t = [(r, "ambiguous" in g) for r, g, s in zip(rep["rows"], tags, inf.ds.samples) if s.target is not None]
    several = [r for r, f in rows_t if f]
    one = [r for r, f in rows_t if not f]
    assert several and one and ask["n"] == len(rows_t) and ask["n_tagged"] == len(several)
    asks = ("ambiguous", "unsure")  # the robot asks at a set of several, whether the words' or the model's
    assert ask["help_rate"] == pytest.approx(np.mean([r["category"] in asks for r, _ in rows_t]))
    assert ask["over_ask"] == pytest.approx(np.mean([r["category"] in asks for r in one]))
    assert ask["over_step"] == pytest.approx(np.mean([r["category"] not in asks for r in several]))
    right = [r["target_in_set"] and (r["set_size"] > 1) == f and r["set_size"] >= 1 for r, f in rows_t]
    assert ask["set_size_correct"] == pytest.approx(np.mean(right))


def test_compare_two_runs(two_runs, tmp_path):
    from mtcm_viz.viz.readback import read_run

    (a, b), _, _ = two_runs
    res = runner.invoke(app, ["compare", str(a), str(b), "--json", str(tmp_path / "c.json")])
    assert res.exit_code == 0, res.output
    cmp = json.loads((tmp_path / "c.json").read_text())
    ra, rb = read_run(a), read_run(b)
    ok = lambda s: s["category"] in ("correct", "correct_reject")
    expect_fixed = [s["index"] for s, t in zip(ra.samples, rb.samples) if not ok(s) and ok(t)]
    expect_broken = [s["index"] for s, t in zip(ra.samples, rb.samples) if ok(s) and not ok(t)]
    assert [r["index"] for r in cmp["fixed"]] == expect_fixed
    assert [r["index"] for r in cmp["broken"]] == expect_broken
    assert sum(v["a"] for v in cmp["categories"].values()) == len(ra.samples)
    # the transitions matrix: samples per (category in A, category in B), in the JSON and the terminal
    pairs = [(s["category"], t["category"]) for s, t in zip(ra.samples, rb.samples)]
    for c, row in cmp["transitions"].items():
        for d, n in row.items():
            assert n == pairs.count((c, d)), (c, d)
    assert "transitions (samples; rows: category in A, columns: in B)" in res.output
    (c, d), n = max(((p, pairs.count(p)) for p in set(pairs) if p[0] != p[1]), key=lambda x: x[1])
    res = runner.invoke(app, ["compare", str(a), str(b), "--from", c, "--to", d])
    assert res.exit_code == 0, res.output
    assert f"{c} -> {d}: {n} samples" in res.output and res.output.count(f"  {c} -> {d}  ") == n
    assert "fixed (" not in res.output  # the cell's samples, not the lists again
    res = runner.invoke(app, ["compare", str(a), str(b), "--from", "nonsense"])
    assert res.exit_code == 1 and "--from: unknown category 'nonsense'" in res.output


def test_compare_refuses_different_data(two_runs, tmp_path, synth_data):
    (a, _), root, cache = two_runs
    other = tmp_path / "other.rrd"
    res = runner.invoke(
        app,
        [
            "predict",
            "--checkpoint",
            str(root / "run1"),
            "--data",
            str(synth_data),
            "--split",
            "train",
            "--limit",
            "30",
            "--save",
            str(other),
            "--cache-dir",
            str(cache),
        ],
    )
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["compare", str(a), str(other)])
    assert res.exit_code == 1 and "different data" in res.stderr


def test_bad_recordings_one_line_error(two_runs, tmp_path, pfn):
    (a, _), _, _ = two_runs
    not_rrd = tmp_path / "x.rrd"
    not_rrd.write_text("hello")
    trunc = tmp_path / "t.rrd"
    trunc.write_bytes(a.read_bytes()[: len(a.read_bytes()) // 2])
    gt = tmp_path / "gt.rrd"
    assert runner.invoke(app, ["dataset", "view", str(pfn), "--save", str(gt)]).exit_code == 0
    from mtcm_viz.viz.curves import training_curves

    curves = tmp_path / "curves.rrd"
    with training_curves(curves, model_type="mtcm", preset="demo") as c:
        c.log_losses(1, {"loss": 1.0})
        c.log_validation(1, {"top1": 0.5})
    for path, msg in (
        (not_rrd, "not a readable Rerun recording"),
        (trunc, "not a readable Rerun recording|incomplete recording"),  # where the cut falls decides which
        (gt, "not a predict recording (a data set view"),
        (curves, "not a predict recording (training curves"),
        (tmp_path / "nope.rrd", "no such file"),
    ):
        res = runner.invoke(app, ["triage", str(path)])
        assert res.exit_code == 1, (path, res.output)
        assert any(m in res.stderr for m in msg.split("|")), res.stderr
        assert len(res.stderr.strip().splitlines()) == 1 and "Traceback" not in res.output
    res = runner.invoke(app, ["triage", str(a), "--category", "nonsense"])
    assert res.exit_code == 1 and "unknown category" in res.stderr


def test_data_without_tags_says_so_instead_of_zero_precision(two_runs, tmp_path, pfn):
    _, root, cache = two_runs
    rrd = tmp_path / "untagged.rrd"
    cli_predict(root / "run1", pfn, rrd, cache)
    res = runner.invoke(app, ["triage", str(rrd)])
    assert res.exit_code == 0, res.output
    assert "no tags in this data" in res.output and "precision" not in res.output


def test_rethreshold_and_sweep_from_the_recording_match_the_model(two_runs, synth_data, tmp_path):
    from mtcm_viz.inference import prepare_inference

    (a, _), root, cache = two_runs
    inf = prepare_inference(root / "run1", synth_data, cache_dir=cache)
    cal = inf.calibration
    sc = inf.score()
    assert cal.sets.present  # the absent test is calibrated
    for th, cover, err in (
        (0.2, None, None),
        (0.7, None, None),
        (None, 0.95, None),
        (0.3, 0.6, None),
        (None, 0.7, 0.3),  # at most 1 - 0.3 is reachable
    ):
        args = [*(["--threshold", str(th)] if th else []), *(["--coverage", str(cover)] if cover else [])]
        args += ["--absent-error", str(err)] if err else []
        res = runner.invoke(app, ["triage", str(a), *args, "--json", str(tmp_path / "t.json")])
        assert res.exit_code == 0, res.output
        rep = json.loads((tmp_path / "t.json").read_text())
        t_used = th or cal.threshold
        sets = inf.candidate_sets(sc, cover or 0.9, t_used, err)  # as predict would (grouped)
        tri = triage_samples(inf.ds.samples, sc, t_used, sets=sets, **inf.triage_options())
        assert [r["category"] for r in rep["rows"]] == [t.category for t in tri]  # as if predict had used them
        assert [r["set_size"] for r in rep["rows"]] == [len(t.set_candidates) for t in tri]
        assert rep["coverage"]["nominal"] == (cover or 0.9)
        assert rep["coverage"]["absent_error"] == (err or 0.01) and rep["coverage"]["score"] == "ratio"
    assert cal.sets.absent_cut(0.3) > cal.sets.absent_cut()  # a looser absent test: a higher cut, the rows above
    conf = cal.sets
    top = np.mean([t >= m for t, m in conf.present])  # calibration instructions whose target is the top one
    assert top >= 0.01  # (the tiny test model is weak: its top-1 there is a few per cent)
    # below the top-1 share: single sets, unless a group of the sets never has its target on top (then its own
    # quantile keeps more than one at any coverage; test_conformal holds both cases)
    never = any(not any(t >= m for (t, m), g in zip(conf.present, conf.groups) if g == k) for k in set(conf.groups))
    for cover, alone in ((round(top / 2, 3), not never), (0.9, False)):
        res = runner.invoke(app, ["triage", str(a), "--coverage", str(cover), "--json", str(tmp_path / "t.json")])
        rep = json.loads((tmp_path / "t.json").read_text())
        assert rep["coverage"]["top_only"] is alone and ("most likely candidate alone" in res.output) is alone
        if alone:
            assert all(r["set_size"] <= 1 for r in rep["rows"])
    for flag in ("--coverage", "--absent-error"):
        res = runner.invoke(app, ["triage", str(a), flag, "1.5"])
        assert res.exit_code == 1 and flag in res.stderr and len(res.stderr.strip().splitlines()) == 1
    res = runner.invoke(app, ["triage", str(a), "--sweep", "--json", str(tmp_path / "s.json")])
    assert res.exit_code == 0 and "threshold sweep" in res.output
    sweep = json.loads((tmp_path / "s.json").read_text())["sweep"]
    assert [r["threshold"] for r in sweep] == [round(0.05 * k, 2) for k in range(1, 20)]
    assert all(r["categories"] == sweep[0]["categories"] for r in sweep)  # the sets decide, not the threshold
    from mtcm_viz.metrics import accuracy
    from mtcm_viz.reliability.calibration import pairs_of

    p, y = pairs_of(sc.likelihood, [s.target for s in inf.ds.samples])
    assert [r["region_accuracy"] for r in sweep] == pytest.approx(
        [accuracy(p, y, r["threshold"]) for r in sweep], abs=1e-4
    )


def test_triage_says_when_the_data_are_unlike_the_calibration_split(two_runs, tmp_path):
    from mtcm_viz.reliability.shift import (
        beta_binomial_lower_tail,
        binomial_lower_tail,
        coverage_check,
        coverage_warning,
        reader_check,
        reader_warning,
    )

    assert binomial_lower_tail(0, 10, 0.5) == pytest.approx(1 / 1024)
    assert binomial_lower_tail(3, 10, 0.5) == pytest.approx(176 / 1024) and binomial_lower_tail(10, 10, 0.5) == 1
    # Beta(1, 1) is uniform, and so is the count: P(X <= k) = (k + 1) / (n + 1)
    assert (
        beta_binomial_lower_tail(3, 10, 1, 1) == pytest.approx(4 / 11) and beta_binomial_lower_tail(10, 10, 1, 1) == 1
    )
    # a Beta that narrow is the binomial at its mean
    assert beta_binomial_lower_tail(850, 1000, 9e6, 1e6) == pytest.approx(binomial_lower_tail(850, 1000, 0.9), rel=0.01)
    short = coverage_check(1603, 1849, 0.9, 5000)  # 86.7 % of 1849 at 0.9: o13's in bench/RESULTS.md
    assert short["short"] and "86.7 % of the 1849 samples" in coverage_warning(short)
    assert not coverage_check(179, 200, 0.9, 5000)["short"]  # 89.5 % of 200: within chance
    assert not coverage_check(1722, 1849, 0.9, 5000)["short"]  # above what was asked
    # 87.0 % of 1620 held-out samples in the training phrasing (bench/RESULTS.md): beyond the binomial's chance
    # at 0.9, not beyond what a calibration split of 393 instructions leaves to chance
    assert coverage_check(1409, 1620, 0.9)["short"] and not coverage_check(1409, 1620, 0.9, 393)["short"]
    moved = reader_check(698, 1849, 0.70, 3800)  # 38 % sure against 70 % on the calibration split
    assert moved["differs"] and "38 % of these instructions, against 70 %" in reader_warning(moved)
    assert not reader_check(1965, 2801, 0.70, 3800)["differs"]  # 70 % against 70 %
    assert not reader_check(65_000, 100_000, 0.70, None)["differs"]  # beyond chance, but 5 points: not reported
    (a, _), _, _ = two_runs
    res = runner.invoke(app, ["triage", str(a), "--json", str(tmp_path / "t.json")])
    assert res.exit_code == 0, res.output
    rep = json.loads((tmp_path / "t.json").read_text())
    cov = rep["shift"]["coverage"]  # from the recording's own rows
    assert cov["empirical"] == rep["coverage"]["empirical"] and cov["nominal"] == rep["coverage"]["nominal"]
    assert ("warning: the target is in its set" in " ".join(res.output.split())) == cov["short"]
    assert set(rep["shift"]) == {"coverage", "source_reader"}


def test_contact_sheet_of_the_most_confident_errors(two_runs, tmp_path):
    from PIL import Image

    from mtcm_viz.viz.contact_sheet import COLOURS, GAP, PREFERRED_COLOUR, TARGET_COLOUR, TEXT_H, TILE, pick
    from mtcm_viz.viz.readback import read_run

    (a, _), _, _ = two_runs
    out = tmp_path / "errors.png"
    res = runner.invoke(app, ["triage", str(a), "--sheet", str(out), "--n", "4"])
    assert res.exit_code == 0, res.output
    m = re.search(r"\((\d+) tiles\)", " ".join(res.output.split()))
    assert m and 1 <= int(m.group(1)) <= 4
    img = np.asarray(Image.open(out).convert("RGB"))
    assert img.shape[0] == TILE[1] + TEXT_H and img.shape[1] == 6 * (TILE[0] + GAP)
    for k, s in enumerate(pick(read_run(a).samples, None, 4)):  # every tile: boxes, T and (when another) P marked
        x = k * (TILE[0] + GAP)
        tile = img[: TILE[1], x : x + TILE[0]].reshape(-1, 3)
        colours = {tuple(c) for c in tile}
        assert colours & set(COLOURS.values())
        marked = lambda c: int((tile == c).all(-1).sum()) >= 60  # a 3-px frame, not the resampled scene's odd pixel
        assert marked(TARGET_COLOUR) == (s["target"] >= 0)
        assert marked(PREFERRED_COLOUR) == (s["top_candidate"] != s["target"])
    res = runner.invoke(app, ["triage", str(a), "--sheet", str(tmp_path / "x.png"), "--category", "nonsense"])
    assert res.exit_code == 1 and not (tmp_path / "x.png").exists()


def test_a_set_of_several_is_ambiguous_only_when_nothing_in_the_words_tells_them_apart():
    from mtcm_viz.words.facets import telling_facet

    lik, members = np.array([0.8, 0.7, 0.1, 0.05]), [0, 1]  # the target #0 and #1 (both in source 0) in the set

    def triage(words, sources=SRC):
        t = categorize(lik, 0, 0.5, candidate_sources=sources, members=members, words=words)
        return t.category, t.told_by

    assert triage("bring me the red cup") == ("ambiguous", None)  # a kind and a colour: both can fit
    assert triage("bring me the red cup from the left box") == ("ambiguous", None)  # both lie in that box
    assert triage("bring me the red cup from the left box", [0, 1, 1, 2]) == ("unsure", "source")  # only one does
    assert triage("bring me the big red cup") == ("unsure", "size")  # written to single one out
    assert triage("the leftmost red cup") == ("unsure", "ordinal")
    assert triage("the red cup next to the bottle") == ("unsure", "relation")
    assert triage("the cup that is not red") == ("unsure", "negation")
    assert triage(None) == ("ambiguous", None)  # without the words: the set alone
    assert categorize(lik, 0, 0.75, candidate_sources=SRC, members=[0], words="the big cup").category == "correct"
    assert categorize(lik, 2, 0.5, candidate_sources=SRC, members=[0, 1], words="the big cup").category == (
        "misclassified"  # the target does not fit, and the words tell the two that do apart
    )
    # the words fit two others: ambiguous, whether or not the annotator's pick is among them
    assert categorize(lik, 2, 0.5, candidate_sources=SRC, members=[0, 1], words="the red cup").category == "ambiguous"
    assert telling_facet("pick the white bottle in the lower right box", 3, 3) is None
    assert telling_facet("pick the white bottle in the lower right box", 3, 1) == "source"


def test_size_words_and_ordinals_tell_two_candidates_apart_only_where_their_boxes_differ():
    from mtcm_viz.words.facets import telling_facet

    cup, same_size_below, twice_as_big, beside = (10, 10, 20, 20), (12, 60, 21, 19), (40, 10, 30, 28), (60, 12, 20, 20)
    assert telling_facet("the big red cup", 0, 0, cup, same_size_below) is None  # one size: "big" fits both
    assert telling_facet("the big red cup", 0, 0, cup, twice_as_big) == "size"
    assert telling_facet("the big red cup", 0, 0) == "size"  # without boxes: the words alone
    assert telling_facet("the leftmost red cup", 0, 0, cup, same_size_below) is None  # one above the other
    assert telling_facet("the leftmost red cup", 0, 0, cup, beside) == "ordinal"
    assert telling_facet("the larger red cup", 0, 0, cup, beside) is None  # a size comparative reads the sizes
    assert telling_facet("the larger red cup", 0, 0, cup, twice_as_big) == "ordinal"
    assert telling_facet("the nearest red cup", 0, 0, cup, same_size_below) == "ordinal"  # apart on some axis
    assert telling_facet("the red cup next to the bottle", 0, 0, cup, same_size_below) == "relation"  # always
    lik, boxes = np.array([0.8, 0.7, 0.1, 0.05]), [cup, same_size_below, twice_as_big, beside]
    words = "bring me the big red cup"
    t = categorize(lik, 0, 0.5, candidate_sources=SRC, members=[0, 1], words=words, candidate_boxes=boxes)
    assert (t.category, t.told_by) == ("ambiguous", None)
    t = categorize(lik[[0, 2, 1, 3]], 0, 0.5, candidate_sources=SRC, members=[0, 2], words=words, candidate_boxes=boxes)
    assert (t.category, t.told_by) == ("unsure", "size")  # the rival twice as big: "big" tells them apart


def test_triage_category_lists_its_samples_with_their_sets_on_one_screen(two_runs):
    import re

    from mtcm_viz.viz.readback import read_run

    (a, _), _, _ = two_runs
    rec = read_run(a)
    cat = max({s["category"] for s in rec.samples}, key=lambda c: sum(s["category"] == c for s in rec.samples))
    mine = [s for s in rec.samples if s["category"] == cat]
    assert len(mine) > 3
    res = runner.invoke(app, ["triage", str(a), "--category", cat, "--limit", "3"], env={"COLUMNS": "80"})
    assert res.exit_code == 0, res.output
    lines = res.output.splitlines()
    assert "count" not in res.output and "dataset tag x category" not in res.output  # not the report again
    assert lines[0].endswith(f"{cat}, {len(mine)} of {len(rec.samples)} samples (step, instruction, set, target)")
    sets = [ln for ln in lines if ln.strip().startswith("set ")]
    assert len(sets) == 3 and f"... {len(mine) - 3} more" in lines[-1]
    for s, line in zip(mine, sets):  # the members with their likelihoods, most likely first
        lik = [float(x) for x in s["likelihoods"].split(",")]
        members = sorted((int(k) for k in s["set_members"].split(",") if int(k) >= 0), key=lambda k: -lik[k])
        shown = [(int(k), float(p)) for k, p in re.findall(r"#(\d+) (\d\.\d\d)", line)]
        assert [k for k, _ in shown] == members[: len(shown)] and shown
        assert all(abs(p - lik[k]) <= 0.005 for k, p in shown)
    assert max(len(ln) for ln in lines) <= 80
    res = runner.invoke(app, ["triage", str(a), "--category", cat])
    assert sum(ln.strip().startswith("set ") for ln in res.output.splitlines()) == min(len(mine), 10)


def test_a_model_too_weak_for_the_categories_is_said_in_one_line(two_runs, synth_data):
    from mtcm_viz.checkpoint import load_checkpoint
    from mtcm_viz.predict import demo_checkpoint_path
    from mtcm_viz.reliability.calibration import calibration_top1, weak_model_warning
    from mtcm_viz.viz.readback import read_run

    (a, _), root, cache = two_runs
    rec = read_run(a)
    top = calibration_top1(rec.calibration)
    assert top is not None and top < 0.5  # the tiny test model
    res = runner.invoke(app, ["triage", str(a)])
    line = f"warning: the model's top-1 on its calibration split is {100 * top:.0f} %, below 50 %"
    assert res.exit_code == 0 and " ".join(res.output.split()).count(line) == 1
    res = runner.invoke(app, [*predict_args(root / "run1", synth_data, root / "again.rrd", cache)])
    assert res.exit_code == 0 and line in res.output
    demo = load_checkpoint(demo_checkpoint_path()).calibration
    assert calibration_top1(demo) > 0.5 and weak_model_warning(demo) is None  # a model the categories suit


def test_synthetic_sizes_never_put_one_image_in_two_splits(tmp_path):
    from mtcm_viz.data.synth import generate

    small, large = tmp_path / "small", tmp_path / "large"
    generate(small, scenes=4, val_scenes=2, seed=7)
    generate(large, scenes=7, val_scenes=3, seed=7)

    def images(root, split):
        lines = [json.loads(x) for x in (root / f"en.{split}.jsonl").read_text().splitlines()]
        return {(root / "image_file" / ln["image_file"]).read_bytes() for ln in lines}

    assert not images(small, "validation") & images(large, "train")  # before: the 5th and 6th training images
    assert not images(large, "validation") & images(small, "train")
    assert images(small, "train") <= images(large, "train")  # one size's split is the other's, shorter
    assert images(small, "validation") <= images(large, "validation")


def test_predict_warns_when_the_split_holds_images_the_checkpoint_trained_on(two_runs, synth_data, tmp_path):
    import shutil

    _, root, cache = two_runs
    mixed = tmp_path / "mixed"
    shutil.copytree(synth_data, mixed)
    train = (mixed / "en.train.jsonl").read_text().splitlines()
    val = (mixed / "en.validation.jsonl").read_text().splitlines()
    (mixed / "en.validation.jsonl").write_text("\n".join(val + train[:2]) + "\n")  # two training images
    rrd = tmp_path / "mixed.rrd"
    res = runner.invoke(app, predict_args(root / "run1", mixed, rrd, cache))
    line = f"2 of the {len(val) + 2} images of this validation split are images the checkpoint trained on"
    assert res.exit_code == 0 and line in res.output, res.output
    res = runner.invoke(app, ["triage", str(rrd)])
    assert res.exit_code == 0 and line in " ".join(res.output.split())  # (the console wraps it)
    res = runner.invoke(app, predict_args(root / "run1", synth_data, tmp_path / "clean.rrd", cache))
    assert "images the checkpoint trained on" not in res.output
