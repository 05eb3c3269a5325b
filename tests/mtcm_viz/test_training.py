"""Feature cache, training, checkpoints (no pickle), resume, determinism, DDP with 2 processes."""

from __future__ import annotations

import json
import os
import pickle
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from cli.main import app
from mtcm_viz.checkpoint import load_checkpoint
from mtcm_viz.errors import UserError
from mtcm_viz.evaluate import evaluate
from tests.conftest import cli_train

runner = CliRunner()


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("cache")


def _train(data, out, cache, *extra):
    return cli_train(data, out, cache, *extra)


def test_feature_cache_is_reused_and_keyed(synth_data, cache):
    from mtcm_viz.data import load_split
    from mtcm_viz.features.cache import cache_key, get_features
    from mtcm_viz.features.encoders import EncoderSpec

    ds = load_split(synth_data, "validation")
    spec = EncoderSpec(image_encoder="tiny")
    a = get_features(ds, spec, cache_dir=cache)
    path = cache / "features" / f"{a.key}.safetensors"
    assert path.is_file()
    mtime = path.stat().st_mtime_ns
    b = get_features(ds, spec, cache_dir=cache)
    assert path.stat().st_mtime_ns == mtime  # read, not recomputed
    assert torch.allclose(a.img, b.img, atol=1e-2) and len(b.text) == len(ds.samples)
    assert a.img.shape == (sum(s.n_candidates for s in ds.scenes), 128)
    assert cache_key(ds, EncoderSpec(image_encoder="tiny", text_layer="embeddings")) != a.key


@pytest.mark.parametrize("model", ["mtcm", "mtcm-gan", "classic"])
def test_train_cli_writes_safetensors_checkpoint(synth_data, cache, tmp_path, model):
    out = tmp_path / model
    extra = ["--text-encoder", "word"] if model == "classic" else []
    res = _train(synth_data, out, cache, "--model", model, "--rrd", str(tmp_path / "train.rrd"), *extra)
    assert "checkpoint:" in res.output
    assert sorted(p.name for p in out.iterdir()) == ["config.json", "model.safetensors", "optimizer.safetensors"]
    meta = json.loads((out / "config.json").read_text())
    assert meta["model_type"] == model and meta["encoders"]["image_encoder"] == "tiny"
    assert meta["info"]["train_hash"] and len(meta["info"]["history"]) == 2
    # every epoch's calibration log-loss (what early stopping reads), in its history row and its printed line
    nlls = [row["calibration_nll"] for row in meta["info"]["history"]]
    flat = " ".join(res.output.split())  # the lines wrap to the terminal
    assert all(v > 0 for v in nlls) and all(f"calibration log-loss {v:.4f}" in flat for v in nlls)
    from rerun.chunk import RrdReader

    cols = {c.name for c in RrdReader(tmp_path / "train.rrd").stream().collect().schema()}
    assert any(c.startswith("/train/loss") for c in cols) and any(c.startswith("/validation/top1") for c in cols)
    gan_cols = [c for c in cols if c.startswith("/discriminator/")]
    if model != "mtcm-gan":
        assert not gan_cols
        return
    # D's real / fake accuracy: in the curves, in every epoch's line and history row, and G's Frechet distance
    assert any("real_accuracy" in c for c in gan_cols) and any("fake_accuracy" in c for c in gan_cols)
    assert flat.count("discriminator real accuracy") == 2 and "discriminator fake accuracy" in flat
    for row in meta["info"]["history"]:
        assert 0 <= row["discriminator/real_accuracy"] <= 1 and 0 <= row["discriminator/fake_accuracy"] <= 1
    res = runner.invoke(
        app, ["evaluate", str(out), str(synth_data), "--cache-dir", str(cache), "--json", str(tmp_path / "e.json")]
    )
    fd = json.loads((tmp_path / "e.json").read_text())["frechet_distance"]
    assert res.exit_code == 0 and fd > 0 and f"pairs {fd:.2f}" in res.output


def test_train_cli_turns_the_none_recipe_and_early_stopping_on_and_off(synth_data, cache, tmp_path):
    cli_train(
        synth_data,
        tmp_path / "ctx",
        cache,
        *("--model", "mtcm-ctx", "--absent-copies", "0", "--no-list-none", "--patience", "2"),
        epochs=1,
    )
    ck = load_checkpoint(tmp_path / "ctx")
    assert ck.train_config.absent_copies == 0 and not ck.model_config.list_none  # mtcm-ctx's preset has both
    assert ck.train_config.patience == 2 and ck.train_config.stops_on_own_split  # its preset trains every epoch
    cli_train(synth_data, tmp_path / "mtcm", cache, "--absent-copies", "0.5", "--patience", "0", epochs=1)
    ck = load_checkpoint(tmp_path / "mtcm")
    assert ck.train_config.absent_copies == 0.5 and ck.model_config.list_none  # MTCM's demo preset: 0.25, "none"
    assert ck.train_config.patience == 0  # and patience 3
    cli_train(synth_data, tmp_path / "paper", cache, "--preset", "paper", "--list-none", epochs=0)  # no training
    assert load_checkpoint(tmp_path / "paper").model_config.list_none  # the paper's MTCM has no "none" of its own
    res = runner.invoke(app, ["train", str(synth_data), "--out", str(tmp_path / "x"), "--patience", "-1"])
    assert res.exit_code == 2 and "--patience" in res.output and not (tmp_path / "x").exists()


def test_early_stopping_keeps_the_best_calibration_epoch():
    from mtcm_viz.reliability.calibration import Calibration
    from mtcm_viz.training.trainer import Dist, EarlyStopping

    model = torch.nn.Linear(2, 1)
    stop = EarlyStopping(2)
    one = Dist(0, 1, "cpu")
    decisions = []
    for epoch, nll in enumerate([0.5, 0.4, 0.45, 0.41], start=1):
        with torch.no_grad():
            model.weight.fill_(epoch)
        decisions.append(stop.stop(epoch, nll, Calibration(fit={"nll_after": nll}), model, one))
    assert decisions == [False, False, False, True]  # two epochs without a better NLL than epoch 2's
    assert stop.best_epoch == 2 and float(stop.state["weight"][0, 0]) == 2.0
    assert stop.calibration.fit["nll_after"] == 0.4
    never = EarlyStopping(0)
    assert not any(never.stop(e, 1.0 * e, Calibration(), model, one) for e in range(1, 6))


def test_target_removed_copies_are_instructions_of_their_own(synth_data, cache):
    import numpy as np

    from mtcm_viz.data import load_split
    from mtcm_viz.features.encoders import EncoderSpec
    from mtcm_viz.inputs import build_inputs, make_batch
    from mtcm_viz.training.pairs import absent_copy_pairs

    fs, _ = build_inputs(load_split(synth_data, "train"), EncoderSpec(image_encoder="tiny"), cache_dir=cache)
    samples = np.flatnonzero(fs.sample_target >= 0)[:6]
    ps, pc, yt, ys = absent_copy_pairs(fs, samples, 1.0, np.random.default_rng(0))
    assert set(ps) == set(samples) and not yt.any()  # every pair incorrect
    for s in samples:  # every candidate of the scene but the target
        assert sorted(pc[ps == s]) == sorted(set(fs.scene_candidates(s)) - {fs.sample_target[s]})
    assert (ys == fs.sample_source[ps]).all()
    s = samples[0]
    c = fs.scene_candidates(s)
    both = make_batch(
        fs,
        np.r_[np.full(len(c), s), ps[ps == s]],
        np.r_[c, pc[ps == s]],
        pair_copy=np.r_[np.zeros(len(c)), np.ones((ps == s).sum())].astype(int),
    )
    assert len(both.text_len) == 2  # the original and its copy: two instructions with the same words
    assert torch.equal(both.text[0], both.text[1])
    assert len(absent_copy_pairs(fs, samples, 0.0, np.random.default_rng(0))[0]) == 0


def test_a_model_that_reads_colour_gets_each_crops_histogram_after_its_crop_features(synth_data, cache):
    import numpy as np

    from mtcm_viz.data import load_split
    from mtcm_viz.features.colour import scene_histograms
    from mtcm_viz.features.encoders import EncoderSpec
    from mtcm_viz.inputs import build_inputs

    ds, spec = load_split(synth_data, "train"), EncoderSpec(image_encoder="tiny")
    plain, d0 = build_inputs(ds, spec, cache_dir=cache)
    col, d2 = build_inputs(ds, spec, colour_bins=2, cache_dir=cache)  # 2 levels per channel: 8 bins
    assert d2.img_dim == d0.img_dim + 8 and col.colour_dim == 8 and plain.colour_dim == 0
    assert torch.equal(col.img[:, : d0.img_dim], plain.img)  # the crop features first, unchanged
    assert torch.equal(col.appearance, plain.appearance)  # the look-alike test reads the encoder's alone
    for k in (0, len(ds.scenes) - 1):
        sc, (a, b) = ds.scenes[k], col.cand_offset[k : k + 2]
        hist = scene_histograms(sc.image_path, [c.as_xywh() for c in sc.candidates], 2)
        assert np.allclose(col.img[a:b, -8:].numpy(), np.sqrt(hist), atol=1e-6)
    assert (col.img[:, -8:].numpy().std(0) > 0).sum() >= 3  # the crops differ in colour, and it shows


def test_checkpoint_round_trip_gives_identical_outputs(synth_data, cache, tmp_path):
    out = tmp_path / "run"
    _train(synth_data, out, cache)
    a = evaluate(out, synth_data, gammas=[1, 2], trials=2, cache_dir=cache)
    b = evaluate(out, synth_data, gammas=[1, 2], trials=2, cache_dir=cache)
    assert a["region"] == b["region"] and a["top1"] == b["top1"]
    ck = load_checkpoint(out)
    assert ck.model_config.colour_bins == 8  # the demo preset reads colour, and predict reads what it stored
    m1, m2 = ck.build(), ck.build()
    for (k, v1), v2 in zip(m1.state_dict().items(), m2.state_dict().values()):
        assert torch.equal(v1, v2), k


def test_same_seed_same_metrics_other_seed_differs(synth_data, cache, tmp_path):
    _train(synth_data, tmp_path / "a", cache, "--seed", "3")
    _train(synth_data, tmp_path / "b", cache, "--seed", "3")
    _train(synth_data, tmp_path / "c", cache, "--seed", "4")
    ev = lambda p: evaluate(p, synth_data, gammas=[1], trials=2, cache_dir=cache)
    a, b, c = ev(tmp_path / "a"), ev(tmp_path / "b"), ev(tmp_path / "c")
    assert a["region"] == b["region"] and a["top1"] == b["top1"]
    assert a["region"] != c["region"] or a["top1"] != c["top1"]


def test_resume_continues_from_the_saved_epoch(synth_data, cache, tmp_path):
    out = tmp_path / "r"
    _train(synth_data, out, cache)
    _train(synth_data, out, cache, "--resume", "--epochs", "3", "--patience", "0")  # when to stop may change
    meta = json.loads((out / "config.json").read_text())
    assert meta["info"]["epoch"] == 3 and [h["epoch"] for h in meta["info"]["history"]] == [1, 2, 3]
    assert meta["train_config"]["patience"] == 0  # the preset's 3 before


class _Boom:
    def __reduce__(self):
        return (os.system, (f"touch {MARKER}",))


MARKER = Path("/tmp/mtcm_viz_pickle_ran")


def test_pickle_payloads_are_refused_and_never_run(synth_data, cache, tmp_path):
    MARKER.unlink(missing_ok=True)
    payload = pickle.dumps(_Boom())
    run = tmp_path / "evil"
    _train(synth_data, run, cache)
    for name in ("model.pt", "model.pkl", "model.bin"):
        (tmp_path / name).write_bytes(payload)
        with pytest.raises(UserError, match="pickles and are refused"):
            load_checkpoint(tmp_path / name)
        res = runner.invoke(app, ["evaluate", str(tmp_path / name), str(synth_data), "--cache-dir", str(cache)])
        assert res.exit_code == 1 and "refused" in res.stderr and "Traceback" not in res.output
    (run / "model.safetensors").write_bytes(payload)  # a pickle under the right name
    with pytest.raises(UserError, match="pickle.*refused"):
        load_checkpoint(run)
    torch.save({"w": torch.zeros(2)}, run / "model.safetensors")  # torch.save zip under the right name
    with pytest.raises(UserError, match="refused"):
        load_checkpoint(run)
    (run / "model.safetensors").write_bytes(b"garbage that is not safetensors")
    with pytest.raises(UserError, match="not a valid safetensors file"):
        load_checkpoint(run)
    assert not MARKER.exists()


def test_checkpoint_that_does_not_fit_the_data(synth_data, cache, tmp_path):
    out = tmp_path / "run"
    _train(synth_data, out, cache)
    meta = json.loads((out / "config.json").read_text())
    meta["encoders"]["image_encoder"] = "efficientnet-lite0"  # 1280-d + 512 colour bins, the model wants 128 + 512
    (out / "config.json").write_text(json.dumps(meta))
    res = runner.invoke(app, ["evaluate", str(out), str(synth_data), "--cache-dir", str(cache)])
    assert res.exit_code == 1 and "does not fit" in res.stderr and "1792-d, the model expects 640-d" in res.stderr


def test_evaluate_states_and_takes_the_absent_test(synth_data, cache, tmp_path):
    out = tmp_path / "run"
    _train(synth_data, out, cache)
    res = runner.invoke(
        app, ["evaluate", str(out), str(synth_data), "--cache-dir", str(cache), "--json", str(tmp_path / "e.json")]
    )
    cs = json.loads((tmp_path / "e.json").read_text())["candidate_sets"]
    assert res.exit_code == 0 and cs["absent_error"] == 0.01 and f"< {cs['absent_cut']:.3f}" in res.output
    args = ["evaluate", str(out), str(synth_data), "--cache-dir", str(cache), "--absent-error"]
    res = runner.invoke(app, [*args, "0.3", "--coverage", "0.7", "--json", str(tmp_path / "f.json")])  # reachable
    loose = json.loads((tmp_path / "f.json").read_text())["candidate_sets"]
    assert res.exit_code == 0 and loose["absent_error"] == 0.3 and loose["absent_cut"] >= cs["absent_cut"]
    res = runner.invoke(app, [*args, "1.5"])
    assert res.exit_code == 1 and "--absent-error" in res.stderr and "Traceback" not in res.output


@pytest.mark.parametrize("model", ["mtcm", "mtcm-ctx"])
def test_torchrun_two_cpu_processes(synth_data, cache, tmp_path, model):
    exe = shutil.which("mtcm-viz") or str(Path(sys.executable).parent / "mtcm-viz")
    out = tmp_path / "ddp"
    _train(synth_data, tmp_path / "warm", cache)  # features cached
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc-per-node",
        "2",
        "--no-python",
        exe,
        "train",
        str(synth_data),
        "--out",
        str(out),
        "--image-encoder",
        "tiny",
        "--epochs",
        "1",
        "--model",
        model,
        "--cache-dir",
        str(cache),
    ]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert res.returncode == 0, res.stderr[-3000:]
    meta = json.loads((out / "config.json").read_text())
    assert meta["info"]["world_size"] == 2 and meta["model_type"] == model
    ck = load_checkpoint(out)
    assert ck.build() is not None


def test_finetune_text_encoder_end_to_end(synth_data, cache, tmp_path):
    """--finetune-text trains the MiniLM weights with the model; the checkpoint carries them."""
    from mtcm_viz.features.encoders import load_text_encoder

    out = tmp_path / "ft"
    _train(synth_data, out, cache, "--finetune-text", "--epochs", "1")
    ck = load_checkpoint(out)
    assert ck.model_config.text_finetune and ck.model_config.text_dim == 384
    model = ck.build()
    pretrained = load_text_encoder("minilm")[1].state_dict()
    tuned = model.backbone.text.bert.state_dict()
    changed = [k for k in pretrained if not torch.equal(pretrained[k], tuned[k])]
    assert len(changed) > 10  # the encoder itself was trained
    res = evaluate(out, synth_data, gammas=[1], trials=1, cache_dir=cache)
    assert 0 <= res["region"]["1"]["mean"] <= 1


def test_a_last_batch_of_one_instruction_joins_the_one_before():
    """MLP-I's batch normalisation cannot train on one instruction (it crashed MTCM-GAN's seed 1 on the
    PFN-PIC-sized set): every epoch batch holds at least two, and the step count agrees."""
    from mtcm_model import TrainConfig
    from mtcm_viz.training.trainer import batches_per_epoch, epoch_chunks

    assert epoch_chunks(9, 4) == [slice(0, 4), slice(4, 9)]
    assert epoch_chunks(10, 4) == [slice(0, 4), slice(4, 8), slice(8, 10)]
    assert epoch_chunks(1, 4) == [slice(0, 1)]
    for n in range(2, 40):
        chunks = epoch_chunks(n, 4)
        assert sum(c.stop - c.start for c in chunks) == n and min(c.stop - c.start for c in chunks) >= 2
        assert batches_per_epoch(n, TrainConfig(batch_size=8, gamma=1), 1) == len(chunks)


def test_training_that_reaches_its_last_epoch_keeps_the_best_one(synth_data, cache, tmp_path):
    from mtcm_viz.features.encoders import EncoderSpec
    from mtcm_viz.inference import refit_calibration
    from mtcm_viz.training.trainer import TrainOptions, train

    out = tmp_path / "cap"
    over = {"epochs": 5, "patience": 9, "lr": 0.05}  # patience 9: it never stops before the cap
    enc = EncoderSpec(image_encoder="tiny")
    # mtcm-ctx: the same curve at 1 and 2 threads (MTCM's LSTM is not), and at this rate it turns up at the end
    opts = dict(model="mtcm-ctx", train_overrides=over, model_overrides={"colour_bins": 0}, encoders=enc)
    res = train(synth_data, out, TrainOptions(**opts, cache_dir=cache))  # without colour: the curve below
    nll = [h["calibration_nll"] for h in res.history]
    best = 1 + nll.index(min(nll))
    assert best < 5, nll  # (0.2097 at epoch 4, then 0.2113)
    ck = load_checkpoint(out)
    assert (res.best_epoch, res.stopped_early) == (best, 5) and ck.info["epoch"] == best
    assert ck.calibration.fit["nll_after"] == min(nll)  # the best epoch's calibration ...
    again = refit_calibration([ck], ck.build(), synth_data, cache_dir=cache)
    assert again.fit["nll_after"] == pytest.approx(min(nll), rel=1e-6)  # ... and its weights, not the last epoch's
    from safetensors.torch import load_file

    optim = load_file(str(out / "optimizer.safetensors"))
    steps = {float(v) for k, v in optim.items() if k.endswith(".step")}
    assert steps == {res.steps / 5 * best}, steps  # ... and its optimiser state (Adam's step count), for --resume
    over = {**over, "epochs": 6, "patience": 0}
    opts = {**opts, "train_overrides": over}
    res = train(synth_data, out, TrainOptions(**opts, cache_dir=cache, resume=True))
    assert [h["epoch"] for h in res.history] == [*range(1, best + 1), *range(best + 1, 7)]  # on from the best epoch


def test_early_stopping_and_calibration_read_scenes_of_their_own(synth_data, cache, tmp_path):
    import numpy as np

    from mtcm_viz.data import load_split
    from mtcm_viz.features.encoders import EncoderSpec
    from mtcm_viz.inference import held_out, prepare_inference, refit_calibration
    from mtcm_viz.training.trainer import TrainOptions, train

    out = tmp_path / "apart"
    over = {"epochs": 3, "patience": 2, "calibration_fraction": 0.5}  # 3 of the 6 scenes held out
    opts = TrainOptions(model="mtcm", train_overrides=over, encoders=EncoderSpec(image_encoder="tiny"), cache_dir=cache)
    res = train(synth_data, out, opts)
    ck = load_checkpoint(out)
    inf = prepare_inference(ck, synth_data, split="train", cache_dir=cache)
    split = held_out(inf.fs, len(load_split(synth_data, "train").scenes), ck.train_config)
    scenes = lambda idx: set(inf.fs.sample_scene[idx].tolist())
    assert split.stops_apart and scenes(split.stop) and scenes(split.calib)
    assert not scenes(split.stop) & scenes(split.calib)  # no scene both selects the model and calibrates it
    assert not (scenes(split.stop) | scenes(split.calib)) & scenes(split.train)  # and none of them is trained on
    assert (ck.info["stopping_samples"], ck.info["calibration_samples"]) == (len(split.stop), len(split.calib))
    assert "early-stop" in ck.calibration.rule
    assert all("stop_nll" in h and "calibration_nll" not in h for h in res.history)
    # the stored calibration is the calibration split's (refit there from the weights), not the early-stopping one's
    again = refit_calibration([ck], ck.build(), synth_data, cache_dir=cache)
    assert again.fit["nll_after"] == pytest.approx(ck.calibration.fit["nll_after"], rel=1e-6)
    assert again.fit["samples"] == len(split.calib) and np.isfinite(again.fit["nll_after"])
    assert ck.info["history"][ck.info["epoch"] - 1]["stop_nll"] == min(h["stop_nll"] for h in res.history)


def test_a_checkpoint_stored_before_the_early_stopping_split_keeps_one_split():
    from mtcm_viz.checkpoint import checkpoint_from_json
    from mtcm_viz.predict import demo_checkpoint_path

    meta = json.loads((demo_checkpoint_path() / "config.json").read_text())
    assert "stop_share" not in meta["train_config"]  # the shipped demo predates it
    meta["train_config"]["patience"] = 3
    ck = checkpoint_from_json(meta, demo_checkpoint_path(), where="config.json")
    assert ck.train_config.stop_share == 0.0 and not ck.train_config.stops_on_own_split  # it was calibrated that way
    from mtcm_model import TrainConfig

    assert TrainConfig(patience=3).stops_on_own_split and not TrainConfig().stops_on_own_split  # new runs split


def test_the_epoch_line_and_evaluate_give_one_region_wise_figure(synth_data, cache, tmp_path):
    out = tmp_path / "one"
    res = _train(synth_data, out, cache, "--patience", "0")  # the checkpoint is the last epoch's
    meta = json.loads((out / "config.json").read_text())
    last = meta["info"]["history"][-1]["val_region_g1"]
    assert f"region-wise (γ=1, calibrated) {100 * last:.1f} %" in " ".join(res.output.split())
    ev = evaluate(out, synth_data, cache_dir=cache)
    assert ev["region"]["1"]["mean"] == pytest.approx(last, abs=1e-9)  # same likelihoods, threshold and draws


def test_train_predict_evaluate_and_the_sweep_fit_80_columns(synth_data, cache, tmp_path):
    from tests.conftest import predict_args

    out, rrd, wide = tmp_path / "r", tmp_path / "r.rrd", {"COLUMNS": "80"}
    args = ["train", str(synth_data), "--out", str(out), "--image-encoder", "tiny", "--epochs", "2"]
    runs = [
        [*args, "--cache-dir", str(cache), "--patience", "1"],
        predict_args(out, synth_data, rrd, cache),
        ["evaluate", str(out), str(synth_data), "--cache-dir", str(cache)],
        ["triage", str(rrd), "--sweep"],
    ]
    for cmd in runs:
        res = runner.invoke(app, cmd, env=wide)
        assert res.exit_code == 0, res.output
        path = lambda ln: max([len(w) for w in ln.split() if "/" in w] or [0])  # a path is one word, never split
        long = [ln for ln in res.output.splitlines() if len(ln) > 80 and (not path(ln) or len(ln) - path(ln) > 80)]
        assert not long, (cmd[0], long)
