"""Format-1 config.json files (one flat config) migrate on read: today's demo config, GAN and Classic runs."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from mtcm_viz.checkpoint import FORMAT, load_checkpoint, migrate_v1
from mtcm_viz.predict import demo_checkpoint_path
from tests.conftest import cli_train

V1_DEMO = Path(__file__).parent.parent / "fixtures" / "demo_config_v1.json"


def test_demo_config_v1_migrates(tmp_path):
    """A copy of the format-1 demo config.json (before the per-model configs) loads with the values it had,
    and weights saved for it load back exactly."""
    from safetensors.torch import save_file

    from mtcm_model import MTCMConfig, TrainConfig, build_model

    old_meta = json.loads(V1_DEMO.read_text())
    assert old_meta["format"] == "mtcm-viz-checkpoint/1"
    run = tmp_path / "demo-v1"
    run.mkdir()
    shutil.copy(V1_DEMO, run / "config.json")
    flat = old_meta["model_config"]
    expect_model = MTCMConfig(**{k: flat[k] for k in MTCMConfig.__dataclass_fields__ if k in flat})
    expect_train = TrainConfig(
        epochs=25,
        batch_size=64,
        gamma=2,
        seed=0,
        calibration_fraction=0.0,
        lr=1e-3,
        betas=(0.9, 0.999),
        gan_lr=5e-4,
        gan_betas=(0.5, 0.9),
        negatives="random",
        stop_share=0.0,  # stored before early stopping had scenes of its own
    )
    net = build_model(expect_model)
    save_file({k: v.contiguous() for k, v in net.state_dict().items()}, str(run / "model.safetensors"))
    ck = load_checkpoint(run)
    assert ck.model_config == expect_model and ck.train_config == expect_train
    m = ck.model_config
    assert (m.text_dim, m.img_dim, m.lstm_hidden, m.mlp_i, m.lambda2) == (384, 1280, 128, (256, 256), 0.7)
    assert (m.fusion, m.lambda_list) == ("concat", 0.0)  # the recipe it was trained with
    assert (ck.model_type, ck.preset, ck.info["synth"]) == ("mtcm", "demo", old_meta["info"]["synth"])
    assert ck.calibration is None and ck.encoders.text_encoder == "minilm"
    for (k, v1), v2 in zip(ck.build().state_dict().items(), net.state_dict().values()):
        assert v1.equal(v2), k
    assert json.loads((demo_checkpoint_path() / "config.json").read_text())["format"] == FORMAT


def _v1_of(meta: dict) -> dict:
    """What format 1 wrote for the same run: one flat MTCMConfig-shaped dict."""
    flat = {}
    cfg = meta["model_config"]
    flat.update(cfg.get("mtcm", {}))
    not_in_v1 = ("mtcm", "adversarial_pairs", "spectral_norm", "real_label", "d_fusion", "d_trains_mtcm")
    flat.update({k: v for k, v in cfg.items() if k not in not_in_v1})
    t = meta["train_config"]
    flat.update({k: t[k] for k in ("lr", "betas", "epochs", "gamma", "gan_lr", "gan_betas")})
    gan = meta["model_type"] == "mtcm-gan"
    flat.update(
        model=meta["model_type"],
        preset=meta["preset"],
        extra={},
        batch_size=128 if gan else t["batch_size"],
        gan_batch_size=t["batch_size"] if gan else 64,
    )
    flat.setdefault("margin", 0.1)
    rest = {k: v for k, v in meta.items() if k not in ("model_type", "preset", "model_config", "train_config", "files")}
    return {**rest, "format": "mtcm-viz-checkpoint/1", "model_config": flat}


@pytest.mark.parametrize("model", ["mtcm-gan", "classic"])
def test_v1_runs_of_every_model_still_load_and_score_the_same(synth_data, tmp_path, model):
    out = tmp_path / model
    cache = tmp_path / "cache"
    # format 1's D took the plain pair (the demo preset's D now also sees o_I * o_V)
    extra = {"classic": ["--text-encoder", "word"], "mtcm-gan": ["--d-fusion", "concat"]}[model]
    cli_train(synth_data, out, cache, "--model", model, *extra, epochs=1)
    meta = json.loads((out / "config.json").read_text())
    v1 = _v1_of(meta)
    from mtcm_model import config_class

    cls = config_class(model)  # fields format 1 never had take their defaults
    assert cls.from_dict(migrate_v1(v1)["model_config"]) == cls.from_dict(meta["model_config"])
    old = tmp_path / f"{model}-v1"
    old.mkdir()
    (old / "config.json").write_text(json.dumps(v1))
    if model == "mtcm-gan":  # format 1 stored the MTCM part's weights at the top level
        from safetensors.torch import load_file, save_file

        state = load_file(out / "model.safetensors")
        save_file({k.removeprefix("mtcm."): v for k, v in state.items()}, str(old / "model.safetensors"))
    else:
        shutil.copy(out / "model.safetensors", old)
    from mtcm_viz.inference import prepare_inference

    a = prepare_inference(out, synth_data, cache_dir=cache).score()
    b = prepare_inference(old, synth_data, cache_dir=cache).score()
    for x, y in zip(a.likelihood, b.likelihood):
        np.testing.assert_array_equal(x, y)
