"""`mtcm-viz audit` and `mtcm-viz dataset fix` on small synthetic data with moved labels (the real CLI, the real
trainer with the tiny CNN, real recordings read back)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.main import app

runner = CliRunner()
ARGS = ["--folds", "3", "--image-encoder", "tiny", "--epochs", "8"]


@pytest.fixture(scope="module")
def noisy(tmp_path_factory) -> Path:
    """24 training images, a share of whose instructions were moved to another object (tagged label_noise)."""
    from mtcm_viz.data.synth import generate

    root = tmp_path_factory.mktemp("noisy") / "data"
    generate(root, scenes=24, val_scenes=2, seed=5, label_noise=0.04)
    return root


@pytest.fixture(scope="module")
def audited(noisy, tmp_path_factory) -> tuple[Path, Path, str]:
    out = tmp_path_factory.mktemp("audit") / "a"
    cache = tmp_path_factory.mktemp("audit-cache")
    res = runner.invoke(app, ["audit", str(noisy), "--out", str(out), *ARGS, "--cache-dir", str(cache)])
    assert res.exit_code == 0, res.output
    return out, cache, res.output


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, encoding="utf-8") as f:
        return list(csv.DictReader(f))


def test_moved_labels_rank_first_out_of_sample(noisy, audited):
    from mtcm_viz.data import load_split
    from mtcm_viz.triage.audit import COLUMNS

    out, _, output = audited
    assert "fold 3 of 3 done" in output and "suspects:" in output
    rows = _rows(out / "suspects.csv")
    ds = load_split(noisy, "train")
    assert list(rows[0]) == list(COLUMNS)
    assert len(rows) == sum(s.target is not None for s in ds.samples)  # every training instruction, once
    scores = [float(r["score"]) for r in rows]
    assert scores == sorted(scores, reverse=True) and all(r["action"] == "" for r in rows)
    moved = {(s.scene.scene_id, s.instruction, s.target) for s in ds.samples if "label_noise" in s.tags}
    hit = np.array([(r["scene"], r["instruction"], int(r["annotated"])) in moved for r in rows])
    k = len(moved)
    assert k >= 20
    # the moved labels sit at the top: at K, several times their share of all instructions (the tiny CNN, 16
    # images per fold model; bench/audit.py measures the real encoders)
    assert hit[:k].mean() >= 5 * hit.mean(), (hit[:k].mean(), hit.mean())
    assert np.mean(np.flatnonzero(hit)) < 0.3 * len(rows)
    # out of sample: each instruction's fold model never trained on its image
    folds = json.loads((out / "audit.json").read_text())
    assert folds["folds"] == 3
    for f in range(3):
        info = json.loads((out / f"fold{f}" / "config.json").read_text())["info"]
        assert info["excluded_scenes"] == 8
        held = json.loads((out / f"fold{f}" / "heldout.json").read_text())
        with_target = [i for i in held["samples"] if ds.samples[i].target is not None]
        assert len(with_target) == sum(int(r["fold"]) == f for r in rows) > 0


def test_the_audit_recording_is_predicts_layout_with_a_tab_per_kind(audited):
    from rerun.chunk import RrdReader

    from mtcm_viz.viz.readback import read_run

    out, _, _ = audited
    rec = read_run(out / "audit.rrd")
    rows = _rows(out / "suspects.csv")
    suspects = [r for r in rows if r["kind"] != "ok"][:200]
    assert len(rec.samples) == len(suspects) and sorted(s["instruction"] for s in rec.samples) == sorted(
        r["instruction"] for r in suspects
    )
    assert rec.run["split"] == "train" and rec.run["audit"] == "True"
    entities = {c.name.split(":")[0] for c in RrdReader(out / "audit.rrd").stream().collect().schema()}
    kinds = {r["kind"] for r in suspects}
    assert all(f"/triage/{k}" in entities for k in kinds)
    res = runner.invoke(app, ["triage", str(out / "audit.rrd")])
    assert res.exit_code == 0, res.output


def test_an_interrupted_audit_resumes_at_its_fold(noisy, audited, tmp_path):
    from mtcm_viz.features.encoders import EncoderSpec
    from mtcm_viz.training.trainer import TrainOptions
    from mtcm_viz.triage.audit import audit

    _, cache, _ = audited
    out = tmp_path / "a"
    opts = TrainOptions(train_overrides={"epochs": 2}, encoders=EncoderSpec(image_encoder="tiny"), cache_dir=cache)

    def stop_after_one(done, k, seconds, eta):
        if done == 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        audit(noisy, out, opts, folds=3, on_fold=stop_after_one)
    first = (out / "fold0" / "heldout.json").read_text()
    assert not (out / "fold1" / "heldout.json").exists() and not (out / "suspects.csv").exists()
    res = runner.invoke(app, ["audit", str(noisy), "--out", str(out), *ARGS])  # without --resume: refused
    assert res.exit_code == 1 and "--resume" in res.output and "Traceback" not in res.output
    res = audit(noisy, out, opts, folds=3, resume=True)
    assert res.resumed == 1 and len(res.fold_seconds) == 2  # fold 0 read back, folds 1 and 2 trained
    fold0 = json.loads(first)["seconds"]  # what the stopped run's fold took counts in the total
    assert res.folds_seconds == pytest.approx(fold0 + sum(round(t, 1) for t in res.fold_seconds), abs=0.5)
    assert (out / "fold0" / "heldout.json").read_text() == first
    assert len(_rows(out / "suspects.csv")) == len(res.rows)
    res = runner.invoke(
        app, ["audit", str(noisy), "--out", str(out), "--folds", "4", "--resume", "--image-encoder", "tiny"]
    )
    assert res.exit_code == 1 and "folds 3, not 4" in res.output


def test_an_audit_refuses_too_few_images_and_an_out_inside_the_data(synth_data, tmp_path):
    res = runner.invoke(app, ["audit", str(synth_data), "--out", str(tmp_path / "a"), "--folds", "4"])
    assert res.exit_code == 1 and "6 images, too few for 4 folds" in res.output and "Traceback" not in res.output
    assert not (tmp_path / "a").exists()
    res = runner.invoke(app, ["audit", str(synth_data), "--out", str(synth_data / "audit")])
    assert res.exit_code == 1 and "inside the data set" in res.output


def test_dataset_fix_applies_exactly_the_reviewed_actions(noisy, audited, tmp_path):
    from mtcm_viz.data import load_split

    out, _, _ = audited
    rows, seen = _rows(out / "suspects.csv"), {}
    for r in rows:  # the first rows whose words are said once in their image
        seen[(r["scene"], r["instruction"])] = seen.get((r["scene"], r["instruction"]), 0) + 1
    rows = [r for r in rows if seen[(r["scene"], r["instruction"])] == 1]
    rows[0]["action"], rows[1]["action"], rows[2]["action"] = "drop", "relabel", "keep"
    reviewed = tmp_path / "reviewed.csv"
    with open(reviewed, "w", encoding="utf-8", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    before = (noisy / "en.train.jsonl").read_bytes()
    fixed = tmp_path / "fixed"
    res = runner.invoke(app, ["dataset", "fix", str(noisy), str(reviewed), "--out", str(fixed)])
    assert res.exit_code == 0, res.output
    assert "1 dropped, 1 relabelled, 1 kept" in res.output
    assert (noisy / "en.train.jsonl").read_bytes() == before  # DATA is never edited
    old, new = load_split(noisy, "train"), load_split(fixed, "train")
    key = lambda s: (s.scene.scene_id, s.instruction)
    targets = lambda ds: sorted((key(s), s.target) for s in ds.samples)
    expect = [t for t in targets(old) if t != ((rows[0]["scene"], rows[0]["instruction"]), int(rows[0]["annotated"]))]
    relabel = ((rows[1]["scene"], rows[1]["instruction"]), int(rows[1]["annotated"]))
    expect = sorted([(k, int(rows[1]["suggested"])) if (k, t) == relabel else (k, t) for k, t in expect])
    assert targets(new) == expect  # the drop and the relabel, nothing else
    assert load_split(fixed, "validation").content_hash == load_split(noisy, "validation").content_hash
    assert sorted(p.name for p in (fixed / "image_file").iterdir()) == sorted(
        p.name for p in (noisy / "image_file").iterdir()
    )
    # errors: one line naming the row; nothing written
    rows[3]["action"], rows[3]["instruction"] = "drop", "no such instruction"
    with open(reviewed, "w", encoding="utf-8", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    res = runner.invoke(app, ["dataset", "fix", str(noisy), str(reviewed), "--out", str(tmp_path / "f2")])
    assert res.exit_code == 1 and "row 5: no instruction 'no such instruction'" in res.output
    assert "Traceback" not in res.output and not (tmp_path / "f2").exists()
    for bad in (noisy, noisy / "inside"):
        res = runner.invoke(app, ["dataset", "fix", str(noisy), str(reviewed), "--out", str(bad)])
        assert res.exit_code == 1 and "is or lies inside" in res.output
    res = runner.invoke(app, ["dataset", "fix", str(noisy), str(reviewed), "--out", str(fixed)])
    assert res.exit_code == 1 and "not an empty folder" in res.output
