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


def cli_predict(checkpoint: Path, data: Path, save: Path, cache: Path, *extra: str):
    """`mtcm-viz predict --save` of a checkpoint on DATA; must succeed."""
    from typer.testing import CliRunner

    from cli.main import app

    args = ["predict", "--checkpoint", str(checkpoint), "--data", str(data), "--save", str(save)]
    res = CliRunner().invoke(app, [*args, "--cache-dir", str(cache), *extra])
    assert res.exit_code == 0, res.output
    return res
