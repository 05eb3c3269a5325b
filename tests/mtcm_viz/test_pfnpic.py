"""The PFN-PIC / WRS-style loader on fixtures in the exact layout."""

from __future__ import annotations

import numpy as np
import pytest

from mtcm_viz.data import load_split
from mtcm_viz.data.schema import Box, derive_bin
from mtcm_viz.errors import DatasetError
from tests.conftest import obj, write_image, write_split


def test_one_sample_per_instruction_and_all_objects_are_candidates(pfn):
    ds = load_split(pfn, "validation")
    assert [s.instruction for s in ds.samples] == [
        "take the red can",
        "grab the red can",
        "move the blue cup",
        "the bottle in the upper right box",
        "bring the ball",
    ]
    assert [s.target for s in ds.samples] == [0, 0, 1, 0, 1]
    assert ds.samples[0].scene is ds.samples[2].scene
    assert ds.samples[0].scene.n_candidates == 2
    assert ds.samples[0].destination == "br"
    assert ds.samples[0].scene.width == 64 and ds.samples[0].scene.height == 48


def test_source_is_derived_from_box_centre(pfn):
    ds = load_split(pfn, "validation")
    assert [s.target_source for s in ds.samples] == [0, 0, 3, 1, 2]  # tl, tl, br, tr, bl
    assert [src.name for src in ds.scenes[0].sources] == ["tl", "tr", "bl", "br"]
    assert derive_bin(Box(0, 0, 10, 10), 100, 100) == 0
    assert derive_bin(Box(60, 60, 10, 10), 100, 100) == 3


def test_x_rel_is_the_papers_relational_feature(pfn):
    sc = load_split(pfn, "validation").scenes[0]
    np.testing.assert_allclose(sc.x_rel()[0], [2 / 64, 2 / 48, 10 / 64, 10 / 48, 100 / (64 * 48)], rtol=1e-6)
    assert sc.x_rel().shape == (2, 5)


def test_japanese_split(pfn):
    ds = load_split(pfn, "validation", lang="ja")
    assert ds.samples[0].instruction == "赤い缶を取って"


def test_wrs_keys_sources_tags_unmatched(tmp_path):
    root = tmp_path / "wrs"
    write_image(root / "image_file" / "a.png", size=(100, 80))
    write_split(
        root,
        [
            {
                "image_file": "a.png",
                "sources": [
                    {"name": "left table", "bbox": {"x": 0, "y": 0, "width": 50, "height": 80}},
                    {"name": "white shelf", "bbox": {"x": 50, "y": 0, "width": 50, "height": 80}},
                ],
                "objects": [
                    obj(
                        5,
                        5,
                        10,
                        10,
                        "the can on the shelf",
                        "the can",
                        source="white shelf",
                        instruction_tags=[["wrong_source"], []],
                    ),
                    obj(60, 5, 10, 10, "the cup", source=0),
                    obj(70, 50, 10, 10, "the ball"),  # no source key: the source box containing it
                ],
                "unmatched_instructions": ["bring me the green banana", {"instruction": "the pen", "tags": ["x"]}],
            }
        ],
    )
    ds = load_split(root, "validation")
    assert [s.target_source for s in ds.samples[:4]] == [1, 1, 0, 1]
    assert ds.samples[0].tags == ("wrong_source",) and ds.samples[1].tags == ()
    absent = ds.samples[4:]
    assert [s.target for s in absent] == [None, None]
    assert absent[0].tags == ("absent",) and absent[1].tags == ("absent", "x")
    assert ds.scenes[0].sources[0].name == "left table"


def test_tolerated_input(tmp_path):
    root = tmp_path / "ok"
    write_image(root / "image_file" / "g.png", mode="L")
    write_image(root / "image_file" / "r.png", mode="RGBA")
    long = "take the " + "very " * 300 + "red can 🥫"  # 1,518 characters: kept whole (the cap is 2,000)
    lines = [
        {"image_file": "g.png", "objects": [obj(1, 1, 5, 5, long)]},
        {"image_file": "r.png", "objects": [obj(1, 1, 5, 5, "赤い缶")]},
    ]
    import json

    body = "\r\n\r\n".join(json.dumps(l, ensure_ascii=False) for l in lines).encode()
    write_split(root, [], raw=b"\xef\xbb\xbf" + body + b"\r\n\r\n")
    ds = load_split(root, "validation")
    assert len(ds.samples) == 2 and ds.samples[0].instruction.endswith("🥫")
    assert ds.scenes[0].n_candidates == 1


def test_skip_invalid_keeps_going(pfn):
    path = pfn / "en.validation.jsonl"
    path.write_text(path.read_text() + "{not json\n")
    with pytest.raises(DatasetError, match=r"en\.validation\.jsonl:3: malformed JSON"):
        load_split(pfn, "validation")
    ds = load_split(pfn, "validation", skip_invalid=True)
    assert len(ds.samples) == 5 and len(ds.skipped) == 1 and ":3:" in ds.skipped[0]


def test_content_hash_changes_with_images(pfn):
    h1 = load_split(pfn, "validation").content_hash
    write_image(pfn / "image_file" / "2.png", size=(64, 48), mode="L")
    assert load_split(pfn, "validation").content_hash != h1
