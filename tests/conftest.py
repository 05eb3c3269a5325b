"""Fixtures: tiny data sets written by the tests themselves in the exact PFN-PIC layout."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from PIL import Image


def write_image(path: Path, size=(64, 48), mode="RGB") -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.new(mode, size, 128 if mode == "L" else (120, 100, 80, 255)[: len(mode)]).save(path)
    return path


def obj(x, y, w, h, *instructions, dest="tl", **extra) -> dict:
    return {
        "bbox": {"x": x, "y": y, "width": w, "height": h},
        "dest_box": dest,
        "instructions": list(instructions),
        **extra,
    }


def write_split(root: Path, lines: list, split="validation", lang="en", raw: bytes | None = None) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    path = root / f"{lang}.{split}.jsonl"
    if raw is not None:
        path.write_bytes(raw)
    else:
        path.write_text(
            "\n".join(l if isinstance(l, str) else json.dumps(l, ensure_ascii=False) for l in lines) + "\n",
            encoding="utf-8",
        )
    return path


@pytest.fixture
def pfn(tmp_path) -> Path:
    """A two-image PFN-PIC-layout folder (64x48 images) with four objects."""
    root = tmp_path / "pfn"
    write_image(root / "image_file" / "1.png")
    write_image(root / "image_file" / "2.png")
    write_split(
        root,
        [
            {
                "image_file": "1.png",
                "pcd_file": "1.pcd",
                "objects": [
                    obj(2, 2, 10, 10, "take the red can", "grab the red can", dest="br"),  # centre (7, 7): tl
                    obj(40, 30, 8, 8, "move the blue cup", dest="tl"),  # centre (44, 34): br
                ],
            },
            {
                "image_file": "2.png",
                "objects": [
                    obj(40.5, 3.25, 12, 6, "the bottle in the upper right box", dest="bl"),  # tr
                    obj(5, 30, 6, 6, "bring the ball"),  # bl
                ],
                "some_unknown_key": 3,
            },
        ],
    )
    write_split(root, [{"image_file": "1.png", "objects": [obj(2, 2, 10, 10, "赤い缶を取って")]}], lang="ja")
    return root


@pytest.fixture(scope="session")
def synth_data(tmp_path_factory) -> Path:
    """A small synthetic benchmark (bins layout)."""
    from mtcm_viz.data.synth import generate

    root = tmp_path_factory.mktemp("synth")
    generate(root, scenes=6, val_scenes=3, seed=3)
    return root


def cli_train(data: Path, out: Path, cache: Path, *extra: str, epochs: int = 2):
    """`mtcm-viz train` with the tiny CNN (the encoder is not the subject) and a feature cache; must succeed."""
    from typer.testing import CliRunner

    from cli.main import app

    args = ["train", str(data), "--out", str(out), "--image-encoder", "tiny", "--epochs", str(epochs)]
    res = CliRunner().invoke(app, [*args, "--cache-dir", str(cache), *extra])
    assert res.exit_code == 0, res.output
    return res


def predict_args(checkpoint: Path, data: Path, save: Path | str, cache: Path) -> list[str]:
    """The arguments of `mtcm-viz predict --save` of a checkpoint on DATA with a feature cache."""
    return [
        "predict",
        "--checkpoint",
        str(checkpoint),
        "--data",
        str(data),
        "--save",
        str(save),
        "--cache-dir",
        str(cache),
    ]


def cli_predict(checkpoint: Path, data: Path, save: Path, cache: Path, *extra: str):
    """`mtcm-viz predict --save` of a checkpoint on DATA; must succeed."""
    from typer.testing import CliRunner

    from cli.main import app

    res = CliRunner().invoke(app, [*predict_args(checkpoint, data, save, cache), *extra])
    assert res.exit_code == 0, res.output
    return res


def screenshot(rrd: Path, shot: Path, display: str = ":96"):
    """The real viewer's screenshot of a recording (Xvfb + Vulkan), as an RGB array."""
    import os
    import subprocess
    import time

    import numpy as np

    xvfb = subprocess.Popen(
        ["Xvfb", display, "-screen", "0", "1280x720x24"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    try:
        time.sleep(1.0)
        from mtcm_viz.viz.stream import viewer_executable

        exe = viewer_executable()
        env = {**os.environ, "DISPLAY": display, "WGPU_BACKEND": "vulkan", "RERUN_TELEMETRY_ENABLED": "false"}
        res = subprocess.run(
            [exe, str(rrd), "--screenshot-to", str(shot), "--window-size", "1280x720"],
            env=env,
            capture_output=True,
            text=True,
            timeout=240,
        )
        assert shot.is_file(), res.stderr[-3000:]
        return np.asarray(Image.open(shot).convert("RGB"), dtype=np.int32)
    finally:
        xvfb.terminate()
        xvfb.wait(timeout=10)


def blueprint_values(rrd: Path, suffix: str) -> list:
    """The values of every blueprint column ending in ``suffix`` (e.g. ``VisibleTimeRanges:ranges``)."""
    from rerun.chunk import RrdReader

    r = RrdReader(rrd)
    store = r.stream(store=r.blueprints()[0]).collect()
    table = store.reader(index="log_time", contents="/**").to_arrow_table()
    return [v for c in table.column_names if c.endswith(suffix) for v in table.column(c).to_pylist() if v is not None]
