"""The bench harness: ``python -m bench`` lists every benchmark, a result keeps how it was made, and what a
print-only benchmark printed is stored as tables."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_python_m_bench_lists_every_benchmark_module():
    res = subprocess.run([sys.executable, "-m", "bench"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    names = {p.stem for p in (ROOT / "bench").glob("*.py")} - {"__init__", "__main__", "harness", "report"}
    listed = {ln.strip() for ln in res.stdout.splitlines() if ln.startswith("  ") and not ln.startswith("   ")}
    assert names <= listed
    bad = subprocess.run([sys.executable, "-m", "bench", "nope"], cwd=ROOT, capture_output=True, text=True)
    assert bad.returncode == 2 and "no benchmark 'nope'" in bad.stderr


def test_write_json_keeps_other_labels_and_says_how_it_was_made(tmp_path):
    from bench.harness import stored_rows, write_json

    out = tmp_path / "r.json"
    write_json(out, "a", {"rows": [{"x": 1}]})
    write_json(out, "b", {"rows": [{"x": 2}]})
    data = json.loads(out.read_text())
    assert set(data) == {"a", "b"} and {"command", "commit", "machine", "date"} <= set(data["a"])
    assert stored_rows(out) == [{"x": 1}, {"x": 2}]
    old = tmp_path / "old.json"  # a list, as the scripts wrote before the harness
    old.write_text(json.dumps([{"x": 3}]))
    assert stored_rows(old) == [{"x": 3}]


def test_printed_tables_are_the_printed_cells():
    from bench.harness import printed_tables
    from bench.report import _generic

    text = "run seed 0\n| kind | n | P |\n|---|---|---|\n| ordinal | 51 | 58.8 |\n| relation | 35 | 48.6 |\n\ndone\n"
    res = printed_tables(text)
    assert res["lines"] == ["run seed 0", "done"]
    assert res["tables"] == [
        {"columns": ["kind", "n", "P"], "rows": [["ordinal", "51", "58.8"], ["relation", "35", "48.6"]]}
    ]
    md = _generic(res)
    assert "| ordinal | 51 | 58.8 |" in md and "- run seed 0" in md


def test_train_run_trains_again_a_run_a_stopped_job_left_and_reuses_a_finished_one(synth_data, tmp_path):
    from bench.harness import stopped_short, train_run
    from mtcm_viz.features.encoders import EncoderSpec

    run, opts = tmp_path / "run", dict(encoders=EncoderSpec(image_encoder="tiny"), cache_dir=tmp_path / "cache")
    opts |= dict(train_overrides={"epochs": 2, "patience": 0})
    _, first = train_run(synth_data, run, **opts)
    assert first > 0 and not stopped_short(run)
    config = json.loads((run / "config.json").read_text())
    config["info"]["epoch"] = 1  # what a job stopped after its first epoch leaves
    (run / "config.json").write_text(json.dumps(config))
    assert stopped_short(run)
    _, again = train_run(synth_data, run, **opts)  # trained again from the start, not measured half-trained
    assert again > 0 and json.loads((run / "config.json").read_text())["info"]["epoch"] == 2
    assert train_run(synth_data, run, **opts) == (run, 0.0)  # finished: reused


def test_the_grid_keeps_an_earlier_sittings_rows_only_while_their_code_and_data_size_stand(tmp_path, monkeypatch):
    from bench import ambiguity_grid, harness

    repo = tmp_path / "repo"
    (repo / "mtcm_viz").mkdir(parents=True)
    git = lambda *a: subprocess.run(["git", *a], cwd=repo, capture_output=True, text=True, check=True).stdout.strip()  # noqa: E731
    git("init", "-q")
    git("config", "user.email", "t@t"), git("config", "user.name", "t")
    (repo / "mtcm_viz" / "a.py").write_text("x = 1\n")
    git("add", "."), git("commit", "-qm", "one")
    monkeypatch.setattr(harness, "ROOT", repo)
    first = harness.code_state(ambiguity_grid.MEASURED_BY)
    assert first == git("rev-parse", "--short", "HEAD")
    size = {"scenes": 400, "val_scenes": 40}
    row = lambda seed, commit, **kw: {"variation": "v", "model": "m", "seed": seed, "commit": commit, **size, **kw}  # noqa: E731
    stored = tmp_path / "grid.json"
    rows = [row(0, first), row(1, first, scenes=60), row(2, first + "+changes")]
    stored.write_text(json.dumps({"g": {"rows": rows, "notes": ["how"]}}))
    kept, notes = ambiguity_grid.carried(stored, "g", size)
    assert [r["seed"] for r in kept] == [0] and notes == ["how"]  # other size, unclean code: dropped
    assert ambiguity_grid.carried(stored, "other label", size) == ([], [])
    (repo / "mtcm_viz" / "a.py").write_text("x = 2\n")  # the library changes: the row measured before no longer stands
    assert harness.code_state(ambiguity_grid.MEASURED_BY).endswith("+changes")
    assert ambiguity_grid.carried(stored, "g", size) == ([], [])  # no row stands: nor do the notes
    git("commit", "-qam", "two")
    assert not harness.same_code(first, ambiguity_grid.MEASURED_BY)
    assert harness.same_code(harness.code_state(ambiguity_grid.MEASURED_BY), ambiguity_grid.MEASURED_BY)


def test_the_grid_keeps_a_dropped_rows_training_minutes_by_run_folder(tmp_path):
    from bench import ambiguity_grid

    stored = tmp_path / "grid.json"
    rows = [{"run": "/r/a", "train_minutes": 21.5}, {"run": "/r/b", "train_minutes": 0.0}]
    stored.write_text(json.dumps({"g": {"rows": rows, "train_minutes": {"/r/c": 36.1}}, "x": {"rows": rows[:1]}}))
    assert ambiguity_grid._stored_minutes(stored, "g")[1] == {"/r/a": 21.5, "/r/c": 36.1}  # a row dropped before: kept
    stored.write_text(json.dumps({"g": {"rows": [], "train_minutes": {"/r/a": 21.5}}}))  # the row itself dropped
    assert ambiguity_grid._stored_minutes(stored, "g")[0] == {"/r/a": 21.5}
