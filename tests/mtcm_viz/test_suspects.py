"""Suspect labels: `dataset synth --label-noise`, `triage --suspects N` ranked by margin, triage/suspects."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from cli.main import app
from mtcm_viz.data import load_split
from mtcm_viz.data.synth import LABEL_NOISE_TAG, generate
from tests.conftest import cli_predict, cli_train

runner = CliRunner()


def test_label_noise_moves_instructions_to_other_objects_and_tags_them(tmp_path):
    clean, noisy = tmp_path / "clean", tmp_path / "noisy"
    generate(clean, scenes=4, val_scenes=2, seed=9)
    res = runner.invoke(
        app,
        ["dataset", "synth", str(noisy), "--scenes", "4", "--val-scenes", "2", "--seed", "9", "--label-noise", "0.3"],
    )
    assert res.exit_code == 0, res.output
    a, b = load_split(clean, "train"), load_split(noisy, "train")
    target_of = {(s.scene.scene_id, s.instruction): s.target for s in a.samples}
    moved = [s for s in b.samples if LABEL_NOISE_TAG in s.tags]
    assert 0 < len(moved) < len(b.samples) and len(a.samples) == len(b.samples)
    assert all(target_of[(s.scene.scene_id, s.instruction)] != s.target for s in moved)  # filed elsewhere
    assert all(target_of[(s.scene.scene_id, s.instruction)] == s.target for s in b.samples if s not in moved)
    manifest = json.loads((noisy / "synth.json").read_text())
    n_moved = len(moved) + sum(LABEL_NOISE_TAG in s.tags for s in load_split(noisy, "validation").samples)
    assert manifest["label_noise"] == 0.3 and manifest["moved_instructions"] == n_moved


def test_suspects_are_ranked_by_margin_and_marked_in_the_recording(tmp_path):
    data, cache, run, rrd = tmp_path / "d", tmp_path / "c", tmp_path / "r", tmp_path / "p.rrd"
    generate(data, scenes=6, val_scenes=3, seed=4, label_noise=0.2)
    cli_train(data, run, cache, epochs=3)
    cli_predict(run, data, rrd, cache)
    res = runner.invoke(app, ["triage", str(rrd), "--suspects", "5", "--json", str(tmp_path / "t.json")])
    assert res.exit_code == 0, res.output
    rep = json.loads((tmp_path / "t.json").read_text())
    sus = rep["suspects"]
    assert 0 < len(sus) <= 5 and "suspect labels" in res.output
    assert all({"scene", "instruction", "annotated", "preferred"} <= set(r) for r in sus)
    assert all(r["preferred"] != r["annotated"] for r in sus)
    assert [r["margin"] for r in sus] == sorted((r["margin"] for r in sus), reverse=True)
    rows = {r["index"]: r for r in rep["rows"]}
    assert all(rows[r["index"]]["instruction"] == r["instruction"] for r in sus)
    assert rep["suspects_precision"]["k"] == sum("label_noise" in r["tags"].split(",") for r in rep["rows"])

    from rerun.chunk import RrdReader

    marked = (
        RrdReader(rrd)
        .stream()
        .collect()
        .reader(index="sample", contents="/triage/suspects")
        .to_arrow_table()
        .to_pylist()
    )
    texts = [r["/triage/suspects:TextLog:text"][0] for r in marked if r.get("/triage/suspects:TextLog:text")]
    big = [r for r in sus if r["margin"] >= 0.5]
    assert all(any(t.startswith(f"sample {r['index']}: ") for t in texts) for r in big)
