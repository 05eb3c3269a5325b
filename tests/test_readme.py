"""The README's promises a new user acts on first: the example data line loads, the Quickstart has two lines."""

from __future__ import annotations

import json
import re
from pathlib import Path

from PIL import Image

README = Path(__file__).resolve().parents[1] / "README.md"


def test_the_example_jsonl_line_is_valid_data(tmp_path):
    from mtcm_viz.data import load_split

    block = re.search(r"```json\n(.*?)```", README.read_text(encoding="utf-8"), re.S).group(1)
    line = json.loads(block)  # wrapped in the README, one line in a file
    (tmp_path / "image_file").mkdir()
    Image.new("RGB", (200, 150)).save(tmp_path / "image_file" / line["image_file"])
    (tmp_path / "en.validation.jsonl").write_text(json.dumps(line) + "\n", encoding="utf-8")
    ds = load_split(tmp_path, "validation")
    assert len(ds.scenes) == 1 and len(ds.scenes[0].candidates) == len(line["objects"])
    assert len(ds.samples) == sum(len(o["instructions"]) for o in line["objects"])


def test_quickstart_has_exactly_two_command_lines_and_the_readme_stays_a_guide():
    text = README.read_text(encoding="utf-8")
    quick = text.split("## Quickstart", 1)[1].split("```bash", 1)[1].split("```", 1)[0]
    lines = [ln for ln in quick.splitlines() if ln.strip()]
    assert len(lines) == 2 and "pytest" in lines[1] and "predict" in lines[0]
    assert len(text.splitlines()) <= 250 and not re.search(r"issues? \d", text)
