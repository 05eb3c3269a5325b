"""Recordings open on the whole run: every step in the plots' view, the training curves' cursor at the end."""

from __future__ import annotations

from tests.conftest import blueprint_values, cli_predict, cli_train, screenshot


def test_training_curves_open_on_the_whole_run_at_the_end(synth_data, tmp_path):
    rrd = tmp_path / "train.rrd"
    cli_train(synth_data, tmp_path / "run", tmp_path / "cache", "--rrd", str(rrd), epochs=2)
    ranges = blueprint_values(rrd, "VisibleTimeRanges:ranges")
    assert len(ranges) == 2  # losses and validation
    for r in ranges:  # unbounded on both sides: the whole timeline, not a window around the cursor
        assert r == [{"timeline": "step", "range": {"start": None, "end": None}}]
    states = blueprint_values(rrd, "TimePanelBlueprint:play_state")
    assert states and all(s == [3] for s in states)  # Following: the cursor at the end
    img = screenshot(rrd, tmp_path / "train.png")
    assert img.std() > 10 and len({tuple(c) for c in img.reshape(-1, 3)[::37]}) > 20

    cli_predict(tmp_path / "run", synth_data, tmp_path / "p.rrd", tmp_path / "cache")
    metrics = blueprint_values(tmp_path / "p.rrd", "VisibleTimeRanges:ranges")
    assert metrics == [[{"timeline": "sample", "range": {"start": None, "end": None}}]]
    played = blueprint_values(tmp_path / "p.rrd", "TimePanelBlueprint:play_state")
    assert played and all(p == [1] for p in played)  # Paused: a predict recording opens still, at sample 0
