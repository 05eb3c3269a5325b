"""`mtcm-viz dataset`: bad input gives one clear line naming file and line, never a traceback."""

from __future__ import annotations

import json
import struct
import zlib

import pytest
from typer.testing import CliRunner

from cli.main import app
from tests.conftest import obj, write_image, write_split

runner = CliRunner()
GOOD = {"image_file": "1.png", "objects": [obj(2, 2, 10, 10, "take the can")]}


def _bad(tmp_path, lines=None, raw=None):
    root = tmp_path / "d"
    write_image(root / "image_file" / "1.png")
    write_split(root, lines or [], raw=raw)
    return root


def _box(**kw):
    b = {"x": 2, "y": 2, "width": 10, "height": 10} | kw
    return {"image_file": "1.png", "objects": [{"bbox": b, "instructions": ["x"]}]}


def _huge_png(path):
    """A valid PNG whose header claims 100000 x 100000 pixels."""
    ihdr = struct.pack(">IIBBBBB", 100_000, 100_000, 8, 2, 0, 0, 0)
    chunk = lambda t, d: struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d))
    path.write_bytes(
        b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 10)) + chunk(b"IEND", b"")
    )


CASES = {
    "malformed_json": ([json.dumps(GOOD), '{"image_file": "1.png",'], r":2: malformed JSON"),
    "not_object": ([json.dumps([1, 2])], r":1: expected a JSON object, got a list"),
    "missing_objects": ([{"image_file": "1.png"}], r":1: missing field 'objects'"),
    "box_non_numeric": ([_box(x="3")], r":1: objects\[0\]\.bbox\.x: expected a number"),
    "box_nan": (
        [
            '{"image_file": "1.png", "objects": [{"bbox": {"x": NaN, "y": 1, "width": 2, "height": 2}, '
            '"instructions": ["a"]}]}'
        ],
        r":1: objects\[0\]\.bbox\.x: not a finite number",
    ),
    "box_zero": ([_box(width=0)], r":1: objects\[0\]\.bbox: width and height must be positive"),
    "box_negative": ([_box(height=-4)], r":1: objects\[0\]\.bbox: width and height must be positive"),
    "box_outside": ([_box(x=60)], r":1: objects\[0\]\.bbox: box .* lies outside the 64x48 image"),
    "instruction_not_string": (
        [{"image_file": "1.png", "objects": [obj(1, 1, 4, 4, "ok", 5)]}],
        r":1: objects\[0\]\.instructions\[1\]: expected a string, got a number",
    ),
    "empty_instructions": (  # an object may be a candidate only, but an image needs an instruction
        [{"image_file": "1.png", "objects": [obj(1, 1, 4, 4)]}],
        r":1: no instruction: every objects\[\]\.instructions is empty",
    ),
    "missing_image": (
        [{"image_file": "9.png", "objects": [obj(1, 1, 4, 4, "a")]}],
        r":1: image_file: image_file/9\.png does not exist",
    ),
    "dotdot": (
        [{"image_file": "../1.png", "objects": [obj(1, 1, 4, 4, "a")]}],
        r":1: image_file: .* leaves the dataset folder",
    ),
    "absolute": (
        [{"image_file": "/etc/passwd", "objects": [obj(1, 1, 4, 4, "a")]}],
        r":1: image_file: .* leaves the dataset folder",
    ),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_line_one_clear_error(tmp_path, case):
    lines, pattern = CASES[case]
    root = _bad(tmp_path, lines)
    res = runner.invoke(app, ["dataset", "stats", str(root), "--split", "validation"])
    assert res.exit_code == 1, res.output
    assert res.exception is None or isinstance(res.exception, SystemExit)
    err = res.stderr.strip()
    assert "Traceback" not in res.output and len(err.splitlines()) == 1, err
    assert "en.validation.jsonl" in err
    import re

    assert re.search(pattern, err), err


def test_non_utf8(tmp_path):
    root = _bad(tmp_path, raw=json.dumps(GOOD).encode() + b'\n{"image_file": "\xff\xfe"}\n')
    res = runner.invoke(app, ["dataset", "stats", str(root)])
    assert res.exit_code == 1 and "en.validation.jsonl:2: not valid UTF-8" in res.stderr


@pytest.mark.parametrize(
    "kind, pattern",
    [
        ("empty", "is empty"),
        ("corrupt", "cannot be read as an image"),
        ("truncated", "cannot be read as an image"),
        ("bomb", "decompression bomb"),
    ],
)
def test_bad_images(tmp_path, kind, pattern):
    root = _bad(tmp_path, [GOOD])
    img = root / "image_file" / "1.png"
    if kind == "empty":
        img.write_bytes(b"")
    elif kind == "corrupt":
        img.write_bytes(b"this is not a png at all")
    elif kind == "truncated":
        img.write_bytes(img.read_bytes()[:40])
    else:
        _huge_png(img)
    res = runner.invoke(app, ["dataset", "stats", str(root)])
    assert res.exit_code == 1, res.output
    assert "en.validation.jsonl:1: image_file: image_file/1.png" in res.stderr and pattern in res.stderr
    assert "Traceback" not in res.output


def test_skip_invalid_reports_and_continues(tmp_path):
    root = _bad(tmp_path, [GOOD, "[1]", _box(width=0), GOOD])
    res = runner.invoke(app, ["dataset", "stats", str(root), "--skip-invalid", "--json", str(tmp_path / "s.json")])
    assert res.exit_code == 0, res.output
    assert "skipped 2 invalid line(s)" in res.stderr and ":2:" in res.stderr and ":3:" in res.stderr
    stats = json.loads((tmp_path / "s.json").read_text())["splits"][0]
    assert stats["images"] == 2 and stats["skipped_lines"] == 2


def test_missing_split_file(tmp_path):
    res = runner.invoke(app, ["dataset", "stats", str(tmp_path), "--split", "train"])
    assert res.exit_code == 1 and "en.train.jsonl: no such file" in res.stderr


def test_synth_stats_json(tmp_path):
    out = tmp_path / "syn"
    res = runner.invoke(app, ["dataset", "synth", str(out), "--scenes", "2", "--val-scenes", "2", "--seed", "1"])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["dataset", "stats", str(out), "--json", str(tmp_path / "s.json")])
    assert res.exit_code == 0, res.output
    splits = {r["split"]: r for r in json.loads((tmp_path / "s.json").read_text())["splits"]}
    assert splits["train"]["images"] == 2 and splits["validation"]["images"] == 2
    assert splits["validation"]["candidates_per_image"] > 5
    assert splits["validation"]["mean_words_per_instruction"] > 4


def test_view_writes_ground_truth_recording(tmp_path, pfn):
    from rerun.chunk import RrdReader

    out = tmp_path / "data.rrd"
    res = runner.invoke(app, ["dataset", "view", str(pfn), "--save", str(out)])
    assert res.exit_code == 0, res.output
    table = RrdReader(out).stream().collect().reader(index="sample", contents="/scene/candidates").to_arrow_table()
    rows = table.select(["sample", "/scene/candidates:Boxes2D:class_ids"]).to_pylist()  # not log_time (ns)
    assert [r["sample"] for r in rows] == [0, 1, 2, 3, 4]
    # the target of each sample is the highlighted box (class id 1)
    assert [r["/scene/candidates:Boxes2D:class_ids"] for r in rows] == [[1, 0], [1, 0], [0, 1], [1, 0], [0, 1]]
