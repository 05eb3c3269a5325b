"""`predict` recordings, read back with Rerun's own reader; safe writing; the real viewer."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.main import app
from mtcm_viz.errors import UserError
from mtcm_viz.inference import prepare_inference
from mtcm_viz.triage.samples import ERROR_CATEGORIES, OUTCOMES, outcomes
from tests.conftest import blueprint_values, cli_predict, cli_train, predict_args, screenshot

runner = CliRunner()


@pytest.fixture(scope="module")
def run(synth_data, tmp_path_factory):
    """A small trained checkpoint (tiny CNN) and its cache."""
    root = tmp_path_factory.mktemp("pred")
    cache, out = root / "cache", root / "run"
    cli_train(synth_data, out, cache, epochs=3)
    return out, cache


def _predict(run, synth_data, path, *extra):
    out, cache = run
    return cli_predict(out, synth_data, path, cache, *extra)


def _col(field: str) -> str:
    """The reader's column of a samples field (its group's entity)."""
    from mtcm_viz.viz import schema

    return schema.column(schema.entity_of(field), field)


def _table(path, contents):
    from rerun.chunk import RrdReader

    return RrdReader(path).stream().collect().reader(index="sample", contents=contents).to_arrow_table().to_pylist()


def test_recording_content(run, synth_data, tmp_path):
    path = tmp_path / "run.rrd"
    res = _predict(run, synth_data, path, "--threshold", "0.4")
    assert "open it with: mtcm-viz open" in res.output and str(path.resolve()) in res.output
    inf = prepare_inference(run[0], synth_data, cache_dir=run[1])
    sc = inf.score()
    n = len(inf.ds.samples)
    rows = _table(path, "/scene/candidates")
    assert [r["sample"] for r in rows] == list(range(n))  # one step per instruction, in order (by scene)
    for r, s, lik in zip(rows, inf.ds.samples, sc.likelihood):
        assert r["/scene/candidates:Boxes2D:class_ids"] == outcomes(lik, s.target, 0.4)
        radii = np.array(r["/scene/candidates:Boxes2D:radii"])
        assert np.array_equal(radii < -2, lik >= 0.4)  # predicted-positive boxes drawn thicker
    images = [r for r in _table(path, "/scene/image") if r.get("/scene/image:EncodedImage:blob") is not None]
    assert len(images) == len(inf.ds.scenes)  # logged once per scene, not per sample
    samples = _table(path, "/samples/**")
    assert {r[_col("category")][0] for r in samples} <= {
        "correct",
        "ambiguous",
        "unsure",
        "none_likely",
        "wrong_source",
        "misclassified",
        "correct_reject",
        "false_accept",
    }
    np.testing.assert_allclose(
        [r[_col("top_likelihood")][0] for r in samples], [float(np.max(l)) for l in sc.likelihood], atol=5e-4
    )
    cal = inf.calibration
    sets = inf.candidate_sets(sc, 0.9, 0.4)  # as predict computes them (grouped)
    assert cal.sets is not None  # trained with candidate sets
    for r, m, lik in zip(rows, sets, sc.likelihood):  # every set member's label says so
        labels = r["/scene/candidates:Boxes2D:labels"]
        assert [k for k, lab in enumerate(labels) if lab.endswith(" ✔")] == [k for k in m if k >= 0]
        for k, (lab, o) in enumerate(zip(labels, r["/scene/candidates:Boxes2D:class_ids"])):
            ruled_out = OUTCOMES[o] == "TN" and k not in m  # only its index: crowded bins stay legible
            assert lab == f"#{k}" if ruled_out else lab.startswith(f"#{k} 0.") or lab.startswith(f"#{k} 1.")
    assert [r[_col("set_size")][0] for r in samples] == [len([k for k in m if k >= 0]) for m in sets]
    # the predicted and the ground-truth source are named at the middle of their box's top edge, where no
    # candidate's label (under its box) lands; the boxes themselves carry no label, the other sources no name
    names = _table(path, "/scene/sources/names")
    assert len(names) == len(samples)
    for r, row, s in zip(names, samples, inf.ds.samples):
        shown = {row[_col("predicted_source")][0], row[_col("target_source")][0]} - {"-"}
        labels = r["/scene/sources/names:Points2D:labels"]
        assert sorted(lab.split()[0] for lab in labels) == sorted(shown)
        boxes = {x.name: x.box.as_xywh() for x in s.scene.sources}
        for lab, pos in zip(labels, r["/scene/sources/names:Points2D:positions"]):
            x, y, w, h = boxes[lab.split()[0]]
            np.testing.assert_allclose(pos, [x + w / 2, y], rtol=1e-5)
    box_labels = [r.get("/scene/sources:Boxes2D:labels") or [] for r in _table(path, "/scene/sources")]
    assert box_labels and all(lab == "" for labs in box_labels for lab in labs)
    expect_in = [
        (s.target in m) if s.target is not None else not [k for k in m if k >= 0] for s, m in zip(inf.ds.samples, sets)
    ]
    assert [r[_col("target_in_set")][0] for r in samples] == expect_in
    texts = _table(path, "/instruction")
    assert all("candidate set (90% coverage)" in t["/instruction:TextDocument:text"][0] for t in texts)
    assert inf.ds.samples[0].instruction.split()[0] in texts[0]["/instruction:TextDocument:text"][0]
    first = texts[0]["/instruction:TextDocument:text"][0].split("\n")[2]  # the table's header row: never empty
    assert first.startswith("| sample 0 | scene ") and "| |" not in first
    from rerun.chunk import RrdReader

    assert RrdReader(path).blueprints(), "the default blueprint must be stored in the file"
    cols = {c.name for c in RrdReader(path).stream().collect().schema()}
    assert {"/metrics/top1:Scalars:scalars", "property:summary:top1", "property:run:checkpoint"} <= cols
    assert {"property:run:coverage", "property:calibration:json", "property:summary:set_coverage"} <= cols
    from mtcm_viz.viz.stream import viewer_executable

    rerun_exe = viewer_executable()
    verify = subprocess.run([rerun_exe, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120)
    assert verify.returncode == 0, verify.stderr


def test_only_errors_and_limit(run, synth_data, tmp_path):
    path = tmp_path / "err.rrd"
    _predict(run, synth_data, path, "--only", "errors", "--limit", "40")
    cats = [r[_col("category")][0] for r in _table(path, "/samples/**")]
    assert len(cats) <= 40 and "correct" not in cats and "correct_reject" not in cats


def test_interrupted_write_leaves_nothing_at_the_path(run, synth_data, tmp_path):
    from mtcm_viz.predict import run_properties
    from mtcm_viz.triage.samples import triage_samples
    from mtcm_viz.viz.predict_log import log_predictions
    from mtcm_viz.viz.stream import Sink

    inf = prepare_inference(run[0], synth_data, cache_dir=run[1])
    sc = inf.score()
    tri = triage_samples(inf.ds.samples, sc, 0.5)
    props = run_properties(inf, threshold=0.5, only_errors=False)
    path = tmp_path / "torn.rrd"
    seen = []

    def boom(_):
        seen.append(1)
        if len(seen) == 5:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        log_predictions(inf.ds, sc, tri, Sink(save=path), run=props, progress=lambda desc, total: boom)
    assert not path.exists() and list(tmp_path.iterdir()) == []


def test_sigterm_during_predict(run, synth_data, tmp_path):
    path = tmp_path / "killed.rrd"
    code = (
        "import time, mtcm_viz.viz.predict_log as p\n"
        "orig = p._Columns.add\n"
        "def slow(*a, **k):\n    time.sleep(0.05)\n    return orig(*a, **k)\n"
        "p._Columns.add = slow\n"
        "import sys\nfrom cli.main import main\nsys.argv = ['mtcm-viz'] + sys.argv[1:]\nmain()\n"
    )
    proc = subprocess.Popen(
        [
            sys.executable,
            "-c",
            code,
            "predict",
            "--checkpoint",
            str(run[0]),
            "--data",
            str(synth_data),
            "--save",
            str(path),
            "--cache-dir",
            str(run[1]),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.time() + 120
    while not list(tmp_path.glob(".killed.rrd.*.partial")) and time.time() < deadline:
        time.sleep(0.02)
    time.sleep(0.2)
    proc.terminate()
    _, err = proc.communicate(timeout=60)
    assert proc.returncode != 0
    assert "interrupted" in err and "nothing was written" in err
    assert not path.exists() and not list(tmp_path.glob("*.partial")) and not list(tmp_path.glob(".*partial"))


def test_bad_outputs_and_inputs(run, synth_data, tmp_path):
    out, cache = run
    res = runner.invoke(app, predict_args(out, synth_data, "/nonexistent/dir/run.rrd", cache))
    assert res.exit_code == 1 and "folder /nonexistent/dir does not exist" in res.stderr
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "en.validation.jsonl").write_text("\n\n")
    res = runner.invoke(
        app,
        [
            "predict",
            "--checkpoint",
            str(out),
            "--data",
            str(empty),
            "--save",
            str(tmp_path / "e.rrd"),
            "--cache-dir",
            str(cache),
        ],
    )
    assert res.exit_code == 1 and "no valid samples" in res.stderr and "Traceback" not in res.output
    res = runner.invoke(app, ["predict", "--save", str(tmp_path / "a.rrd"), "--spawn"])
    assert res.exit_code == 1 and "exactly one of" in res.stderr
    with pytest.raises(UserError, match="--threshold"):
        from mtcm_viz.predict import predict
        from mtcm_viz.viz.stream import Sink

        predict(checkpoint=out, data=synth_data, sink=Sink(save=tmp_path / "t.rrd"), threshold=1.5)


def test_open_without_display_says_how(tmp_path, monkeypatch):
    f = tmp_path / "x.rrd"
    f.write_bytes(b"")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    res = runner.invoke(app, ["open", str(f)])
    assert res.exit_code == 1 and "no display" in res.stderr and "mtcm-viz open x.rrd" in res.stderr


def _xvfb_ready():
    return shutil.which("Xvfb") is not None


@pytest.mark.skipif(not _xvfb_ready() and os.environ.get("CI") != "true", reason="Xvfb not installed")
def test_real_viewer_renders_the_recording(run, synth_data, tmp_path):
    path = tmp_path / "view.rrd"
    _predict(run, synth_data, path, "--limit", "20")
    img = screenshot(path, tmp_path / "shot.png", display=":97")
    assert img.shape[0] >= 600 and img.shape[1] >= 1000
    assert img.std() > 10  # not blank
    colours = {tuple(c) for c in img.reshape(-1, 3)[::37]}
    assert len(colours) > 50
    # one table per error category (and the suspects), each filtered to that category's samples
    filters = {f[0]["column"]["entity_path"] for f in blueprint_values(path, "filter_is_not_null")}
    assert filters == {f"/triage/{c}" for c in ("suspects", *ERROR_CATEGORIES)}
    names = {n[0] for n in blueprint_values(path, "ViewBlueprint:display_name")}
    assert {"samples", "categories", "precision-recall", *ERROR_CATEGORIES} <= names


@pytest.mark.skipif(not _xvfb_ready() and os.environ.get("CI") != "true", reason="Xvfb not installed")
def test_open_puts_the_viewer_at_the_first_error(run, synth_data, tmp_path, monkeypatch):
    """`mtcm-viz open` starts the real viewer paused at the recording's start sample (the first sample of the
    first error category with samples), or at --at; the viewer reports where its time cursor is."""
    import signal
    import subprocess
    import time

    from rerun.experimental import ViewerClient

    from mtcm_viz.triage.samples import ERROR_CATEGORIES
    from mtcm_viz.viz.readback import read_run, start_sample
    from mtcm_viz.viz.stream import open_in_viewer

    path = tmp_path / "view.rrd"
    _predict(run, synth_data, path, "--limit", "30")
    rec = read_run(path)
    first = next(
        min(s["step"] for s in rec.samples if s["category"] == c)
        for c in ERROR_CATEGORIES
        if any(s["category"] == c for s in rec.samples)
    )
    assert start_sample(path) == first
    xvfb = subprocess.Popen(["Xvfb", ":95", "-screen", "0", "1280x720x24"], stderr=subprocess.DEVNULL)
    try:
        time.sleep(1.0)
        for k, v in {"DISPLAY": ":95", "WGPU_BACKEND": "vulkan", "RERUN_TELEMETRY_ENABLED": "false"}.items():
            monkeypatch.setenv(k, v)
        for at in (first, 7):
            proc = open_in_viewer(path, at)
            try:
                port = proc.args[proc.args.index("--port") + 1]
                client = ViewerClient.connect(f"rerun+http://127.0.0.1:{port}/proxy")
                state = client.get_state()
                assert [(r.current_timeline, r.current_time) for r in state.recordings] == [("sample", at)]
            finally:  # the cursor is the subject, not how the viewer shuts down: kill it if SIGINT is slow
                proc.send_signal(signal.SIGINT)
                try:
                    proc.wait(timeout=15)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait(timeout=15)
    finally:
        xvfb.terminate()
        xvfb.wait(timeout=10)


def _data_warnings(output: str) -> list[str]:
    """The warning lines about the data (the tiny test models also get the weak-model one)."""
    return [ln for ln in output.splitlines() if ln.startswith("warning:") and "calibration split is" not in ln]


def test_embedded_demo_runs_with_no_arguments(tmp_path, monkeypatch):
    """The Quickstart's main job: the shipped checkpoint on the demo split, real offline encoders."""
    monkeypatch.setenv("MTCM_VIZ_CACHE", str(tmp_path / "cache"))
    monkeypatch.chdir(tmp_path)
    res = runner.invoke(app, ["predict", "--save", "run.rrd"])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "run.rrd").is_file() and "open it with: mtcm-viz open run.rrd" in res.output
    rows = _table(tmp_path / "run.rrd", "/samples/**")
    from mtcm_viz.checkpoint import load_checkpoint
    from mtcm_viz.data import load_split
    from mtcm_viz.data.synth import generate
    from mtcm_viz.features.encoders import word_tokens
    from mtcm_viz.predict import demo_checkpoint_path

    info = load_checkpoint(demo_checkpoint_path()).info
    generate(tmp_path / "d", **info["synth"])
    assert len(rows) == len(load_split(tmp_path / "d", "validation").samples)
    words = {w for s in load_split(tmp_path / "d", "train").samples for w in word_tokens(s.instruction)}
    assert set(info["training_words"]) <= words and len(info["training_words"]) > 50  # its training split's
    assert all(r[_col("unseen_words")] == [""] for r in rows)  # the demo's split is in its training phrasing
    top1 = float(res.output.split("top-1 ")[1].split(" %")[0])
    assert top1 > 20  # far above chance (1 in ~18 candidates): the shipped weights are trained


def test_predict_says_in_the_recording_when_the_data_are_unlike_the_calibration_split(run, synth_data, tmp_path):
    import json

    from mtcm_viz.viz.readback import read_run

    out, cache = run
    plain = tmp_path / "plain.rrd"
    res = _predict(run, synth_data, plain)
    assert not _data_warnings(res.output) and read_run(plain).run["warnings"] == "none"
    assert not any(
        "unlike the calibration split" in t["/instruction:TextDocument:text"][0] for t in _table(plain, "/instruction")
    )
    moved = tmp_path / "moved"
    shutil.copytree(out, moved)
    meta = json.loads((moved / "config.json").read_text())
    # as if its calibration split had been read with confidence 0.0 (every reading sure) on 5 % of instructions
    meta["calibration"].update(named_source_confidence=0.0, named_source_share=0.05)
    (moved / "config.json").write_text(json.dumps(meta))
    rrd = tmp_path / "moved.rrd"
    res = cli_predict(moved, synth_data, rrd, cache)
    said = " ".join(res.output.split())
    assert (
        "warning: the source reader is sure which source the words name for 100 % of these instructions, against 5 %"
        in said
    )
    assert "source reader" in read_run(rrd).run["warnings"]
    texts = [t["/instruction:TextDocument:text"][0] for t in _table(rrd, "/instruction")]
    assert texts and all("These data are unlike the calibration split" in t for t in texts)
    res = runner.invoke(app, ["triage", str(rrd)])  # triage re-derives the same check from the recording
    assert res.exit_code == 0 and "against 5 % on its calibration split" in " ".join(res.output.split())
    e = tmp_path / "e.json"
    res = runner.invoke(app, ["evaluate", str(moved), str(synth_data), "--cache-dir", str(cache), "--json", str(e)])
    assert res.exit_code == 0 and "against 5 % on its calibration split" in " ".join(res.output.split())
    assert json.loads(e.read_text())["shift"]["source_reader"]["differs"]  # evaluate says it too
    res = runner.invoke(app, ["evaluate", str(out), str(synth_data), "--cache-dir", str(cache)])
    assert res.exit_code == 0 and not _data_warnings(res.output)  # the unedited run


def test_predict_and_triage_mark_the_words_no_training_instruction_uses(run, synth_data, tmp_path):
    import json

    from mtcm_model import TrainConfig
    from mtcm_viz.data import load_split
    from mtcm_viz.data.synth import generate
    from mtcm_viz.features.encoders import word_tokens
    from mtcm_viz.reliability.calibration import calibration_scenes
    from mtcm_viz.viz.readback import read_run

    out, cache = run
    info = json.loads((out / "config.json").read_text())["info"]
    train = load_split(synth_data, "train")
    cfg = TrainConfig.from_dict(json.loads((out / "config.json").read_text())["train_config"])
    held = set(calibration_scenes(len(train.scenes), cfg.calibration_fraction, cfg.data_seed).tolist())
    rank = {id(sc): k for k, sc in enumerate(train.scenes)}
    fit = [s.instruction for s in train.samples if rank[id(s.scene)] not in held]
    calib = [s.instruction for s in train.samples if rank[id(s.scene)] in held]
    assert held and info["training_words"] == sorted({w for t in fit for w in word_tokens(t)})  # not the held-out
    known = set(info["training_words"])
    assert info["calibration_unseen_share"] == sum(any(w not in known for w in word_tokens(t)) for t in calib) / len(
        calib
    )

    other = tmp_path / "other"  # another grammar: "the northwest crate", "could you get me"
    generate(other, scenes=1, val_scenes=2, seed=4, phrasing="other")
    rrd = tmp_path / "other.rrd"
    cli_predict(out, other, rrd, cache)
    samples = read_run(rrd).samples
    expect = [[w for w in dict.fromkeys(word_tokens(s["instruction"])) if w not in known] for s in samples]
    assert [s["unseen_words"] for s in samples] == expect and sum(map(bool, expect)) > len(samples) / 2
    texts = [t["/instruction:TextDocument:text"][0] for t in _table(rrd, "/instruction")]
    k = next(i for i, e in enumerate(expect) if e)
    assert f"| words not in the training instructions | **{expect[k][0]}**" in texts[k]
    heading = texts[k].splitlines()[0].lower()  # and in italics in place, in the instruction's heading
    assert heading.startswith("### ") and all(f"*{w}*" in heading for w in expect[k])
    res = runner.invoke(app, ["triage", str(rrd), "--json", str(tmp_path / "t.json"), "--csv", str(tmp_path / "t.csv")])
    assert res.exit_code == 0, res.output
    rep = json.loads((tmp_path / "t.json").read_text())["unseen_words"]
    assert rep["samples"] == sum(map(bool, expect)) and rep["calibration_share"] == info["calibration_unseen_share"]
    assert sum(rep["by_category"].values()) == rep["samples"] and rep["most_common"][0][1] >= rep["most_common"][-1][1]
    said = " ".join(res.output.split())
    assert f"words no training instruction uses: in {rep['samples']} samples" in said and "unseen words" in said
    import csv

    rows = list(csv.DictReader((tmp_path / "t.csv").open()))  # one row per sample
    assert [r["unseen_words"] for r in rows] == [",".join(e) for e in expect]

    older = tmp_path / "older"  # a checkpoint trained before the words were stored: nothing marked, nothing said
    shutil.copytree(out, older)
    meta = json.loads((older / "config.json").read_text())
    del meta["info"]["training_words"], meta["info"]["calibration_unseen_share"]
    (older / "config.json").write_text(json.dumps(meta))
    rrd = tmp_path / "older.rrd"
    cli_predict(older, other, rrd, cache)
    assert all(not s["unseen_words"] for s in read_run(rrd).samples)
    assert _col("unseen_words") not in _table(rrd, "/samples/**")[0]
    assert not any(
        "words not in the training" in t["/instruction:TextDocument:text"][0] for t in _table(rrd, "/instruction")
    )
    res = runner.invoke(app, ["triage", str(rrd)])
    assert res.exit_code == 0 and "words no training instruction uses" not in res.output


def test_predict_says_when_every_set_is_the_top_candidate_alone(run, synth_data, tmp_path):
    """Where the model's top-1 on its calibration split reaches the coverage, no set can hold a look-alike and the
    `ambiguous` tab stays empty: predict says why, in its output, the run properties and the instruction panel."""
    from mtcm_viz.viz.readback import read_run

    out, cache = run
    sets = prepare_inference(out, synth_data, cache_dir=cache).calibration.sets
    top = np.mean([t >= m for t, m in sets.present])  # calibration instructions whose target is the top one
    assert top >= 0.01  # (the tiny test model is weak: a few per cent)
    for cover, alone in ((round(top / 2, 3), True), (0.9, False)):
        rrd = tmp_path / f"c{cover}.rrd"
        res = _predict(run, synth_data, rrd, "--coverage", str(cover))
        said = " ".join(res.output.split())
        assert ("note: the model's top-1 on its calibration split reaches this coverage" in said) is alone
        rec = read_run(rrd)
        assert rec.run["top_only"] == str(alone)
        texts = [t["/instruction:TextDocument:text"][0] for t in _table(rrd, "/instruction")]
        assert texts and all(("coverage, top-1 only)" in t) is alone for t in texts)
        if alone:
            assert all(s["set_size"] <= 1 for s in rec.samples)
        res = runner.invoke(app, ["triage", str(rrd)])  # triage reads the same from the recording
        assert res.exit_code == 0 and ("most likely candidate alone" in " ".join(res.output.split())) is alone


def test_a_coverage_the_sets_cannot_reach_is_refused_in_one_line(run, synth_data, tmp_path):
    """The absent test empties the sets of up to absent_error of instructions with a target: predict and triage
    refuse a coverage above 1 - absent_error (one line, exit 1, nothing written) instead of giving a smaller one."""
    out, cache = run
    rrd = tmp_path / "r.rrd"
    res = runner.invoke(app, [*predict_args(out, synth_data, rrd, cache), "--coverage", "0.995"])
    assert res.exit_code == 1 and not rrd.exists()
    assert res.output.strip().splitlines() == [
        "error: --coverage 0.995 cannot be reached with an absent error of 0.01: the absent test may empty the sets "
        "of 1 % of instructions with a target; ask for at most 0.99 or a lower --absent-error"
    ]
    _predict(run, synth_data, rrd)
    res = runner.invoke(app, ["triage", str(rrd), "--coverage", "0.995"])
    assert res.exit_code == 1 and "cannot be reached" in res.output and len(res.output.strip().splitlines()) == 1
    res = runner.invoke(app, ["triage", str(rrd), "--coverage", "0.995", "--absent-error", "0.004"])
    assert res.exit_code == 0, res.output
