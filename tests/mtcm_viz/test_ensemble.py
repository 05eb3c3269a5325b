"""Deep ensembles: members' likelihoods averaged, calibrated on the calibration split they all held out."""

from __future__ import annotations

import numpy as np
from typer.testing import CliRunner

from cli.main import app
from mtcm_viz.inference import prepare_inference
from mtcm_viz.viz.readback import read_run
from tests.conftest import cli_train

runner = CliRunner()


def test_ensemble_averages_its_members_and_calibrates_on_their_shared_split(synth_data, tmp_path):
    cache = tmp_path / "cache"
    a, b, other = tmp_path / "s0", tmp_path / "s1", tmp_path / "s2"
    cli_train(synth_data, a, cache, "--seed", "0", "--split-seed", "5", epochs=1)
    cli_train(synth_data, b, cache, "--seed", "1", "--split-seed", "5", epochs=1)
    ia, ib = (prepare_inference(r, synth_data, cache_dir=cache) for r in (a, b))
    ie = prepare_inference([a, b], synth_data, cache_dir=cache)
    for x, y, z in zip(*(i.score(calibrated=False).likelihood for i in (ia, ib, ie))):
        np.testing.assert_allclose(z, (x + y) / 2, atol=1e-5)  # the members' likelihoods averaged per pair
    # its own calibration, fitted on the split both members held out (the same instructions as theirs)
    assert ie.calibration.fit["samples"] == ia.calibration.fit["samples"] == ib.calibration.fit["samples"]
    assert (ie.calibration.a, ie.calibration.b) != (ia.calibration.a, ia.calibration.b)
    assert "shared by 2 ensemble members" in ie.calibration.rule and ie.calibration.sets is not None

    # on other data (held-out images) it is calibrated on the data its members recorded, as on their own
    from mtcm_viz.data.synth import generate

    generate(tmp_path / "other", scenes=1, val_scenes=2, seed=9)
    io = prepare_inference([a, b], tmp_path / "other", cache_dir=cache)
    assert (io.calibration.a, io.calibration.b) == (ie.calibration.a, ie.calibration.b) and len(io.ds.samples)

    rrd = tmp_path / "e.rrd"
    args = ["predict", "--checkpoint", str(a), "--checkpoint", str(b), "--data", str(synth_data)]
    res = runner.invoke(app, [*args, "--save", str(rrd), "--cache-dir", str(cache)])
    assert res.exit_code == 0, res.output
    run = read_run(rrd).run
    assert run["model"] == "ensemble of 2 mtcm" and run["checkpoint"] == f"{a} + {b}"
    res = runner.invoke(app, ["evaluate", str(a), str(synth_data), "--ensemble", str(b), "--cache-dir", str(cache)])
    assert res.exit_code == 0 and "ensemble of 2 mtcm" in res.output

    # a member that trained on the others' calibration split (its own split seed) is refused in one line
    cli_train(synth_data, other, cache, "--seed", "2", epochs=1)
    res = runner.invoke(app, ["evaluate", str(a), str(synth_data), "--ensemble", str(other), "--cache-dir", str(cache)])
    assert res.exit_code == 1 and "different calibration splits" in res.stderr and "--split-seed" in res.stderr
    assert "Traceback" not in res.output and len(res.stderr.strip().splitlines()) == 1
