"""mtcm-ctx through the CLI: train, resume, evaluate, predict with its attention lines, triage; read back."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.main import app
from mtcm_viz.inference import prepare_inference
from mtcm_viz.viz import schema
from mtcm_viz.viz.readback import read_run
from tests.conftest import cli_predict, cli_train

runner = CliRunner()


def _table(path, contents):
    from rerun.chunk import RrdReader

    return RrdReader(path).stream().collect().reader(index="sample", contents=contents).to_arrow_table().to_pylist()


def test_ctx_trains_resumes_predicts_and_logs_what_it_attended_to(synth_data, tmp_path, monkeypatch):
    out, cache, rrd = tmp_path / "run", tmp_path / "cache", tmp_path / "ctx.rrd"
    cli_train(synth_data, out, cache, "--model", "mtcm-ctx", epochs=1)
    cli_train(synth_data, out, cache, "--model", "mtcm-ctx", "--resume", epochs=2)
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["model_type"] == "mtcm-ctx" and cfg["info"]["epoch"] == 2
    assert cfg["train_config"]["absent_copies"] == 0.25 and cfg["model_config"]["list_none"]  # the preset's "none"

    res = runner.invoke(
        app, ["evaluate", str(out), str(synth_data), "--cache-dir", str(cache), "--json", str(tmp_path / "e.json")]
    )
    assert res.exit_code == 0, res.output
    assert 0 <= json.loads((tmp_path / "e.json").read_text())["top1"] <= 1

    inf = prepare_inference(out, synth_data, cache_dir=cache)
    sc = inf.score()
    tops = [int(np.argmax(lik)) for lik in sc.likelihood]
    # two epochs on the tiny set leave the relationship module's votes small: draw the stronger half
    min_vote = float(np.median([v[t] - np.median(v) for v, t in zip(sc.landmark_vote, tops, strict=True)]))
    monkeypatch.setattr(schema, "LANDMARK_MIN_VOTE", min_vote)
    cli_predict(out, synth_data, rrd, cache)
    rec = read_run(rrd)
    assert rec.run["model"] == "mtcm-ctx"
    for row in rec.samples:  # the top candidate's most-attended other candidate, as the model computed it
        i, top = row["index"], row["top_candidate"]
        assert row["attended"] == int(sc.attended[i][top]) != top
        assert row["attention"] == pytest.approx(float(sc.attention[i][top]), abs=5e-4)  # shown to 3 decimals
        # the neighbour the relationship module matched, and what it added to the top candidate's logit
        assert row["landmark"] == int(sc.landmark[i][top]) != top and row["landmark"] >= 0
        assert row["landmark_vote"] == np.float32(sc.landmark_vote[i][top] - np.median(sc.landmark_vote[i]))
    lines = [r for r in _table(rrd, "/scene/context") if r.get("/scene/context:LineStrips2D:strips")]
    assert len(lines) == len(rec.samples)
    assert all(not any(r.get("/scene/context:LineStrips2D:labels") or []) for r in lines)  # off the boxes' labels
    first = rec.samples[0]
    boxes = [b.as_xywh() for b in inf.ds.samples[first["index"]].scene.candidates]
    centre = lambda k: [boxes[k][0] + boxes[k][2] / 2, boxes[k][1] + boxes[k][3] / 2]
    strip = lines[0]["/scene/context:LineStrips2D:strips"][0]
    np.testing.assert_allclose(strip, [centre(first["top_candidate"]), centre(first["attended"])], rtol=1e-5)
    # a landmark line exactly where the match added at least LANDMARK_MIN_VOTE
    drawn = {r["sample"] for r in _table(rrd, "/scene/landmark") if r.get("/scene/landmark:LineStrips2D:strips")}
    strong = {row["step"] for row in rec.samples if row["landmark_vote"] >= min_vote}
    assert drawn == strong and 0 < len(strong) < len(rec.samples)

    res = runner.invoke(app, ["triage", str(rrd)])
    assert res.exit_code == 0 and "correct" in res.output


def test_ctx_refuses_random_negatives(synth_data, tmp_path):
    args = ["train", str(synth_data), "--out", str(tmp_path / "r"), "--model", "mtcm-ctx", "--negatives", "random"]
    res = runner.invoke(app, [*args, "--image-encoder", "tiny", "--cache-dir", str(tmp_path / "c")])
    assert res.exit_code == 1 and "--negatives must be all" in res.output
