"""The source an instruction names, read against the scene's own source names (WRS style)."""

from __future__ import annotations

import numpy as np

from mtcm_viz.data import load_split
from mtcm_viz.inputs import named_by_words
from mtcm_viz.triage.samples import categorize
from mtcm_viz.words.source_names import alike, read_source_names
from tests.conftest import obj, write_image, write_split

NAMES = ["white shelf", "wooden table", "gray sofa"]


def reads(text: str, names=NAMES) -> tuple[int, float]:
    p = read_source_names(text, names)
    return int(np.argmax(p)), float(p.max())


def test_spellings_a_viewer_reads_as_the_name():
    assert alike("grey", "gray") and alike("wood", "wooden") and alike("brwon", "brown") and alike("tabel", "table")
    assert not alike("box", "bed") and not alike("cup", "cap") and not alike("shelf", "sofa")
    assert reads("Carry the flask from the wood table to the bottomleft box.")[0] == 1
    assert reads("take the cup on the grey sofa")[0] == 2
    assert reads("take the cup on the tabel")[0] == 1


def test_the_objects_own_colour_does_not_outweigh_the_furniture_noun():
    k, p = reads("Transfer the large white mug from the sofa to the bottom left basket.")
    assert k == 2 and p > 0.95
    # the colour alone is a weak reading: triage's calibrated confidence keeps it out
    k, p = reads("Give me the flask from the white rack.")
    assert k == 0 and p < 0.9


def test_words_that_name_no_source_read_uniform():
    p = read_source_names("bring me the red can and put it in the top left box", NAMES, n_sources=4)
    assert np.allclose(p[:3], 1 / 3) and p[3] == 0


def test_the_reading_follows_the_name_wherever_the_scene_puts_it(tmp_path):
    root = tmp_path / "wrs"
    lines = []
    for image, order in (("a.png", ["white shelf", "wooden table"]), ("b.png", ["wooden table", "white shelf"])):
        write_image(root / "image_file" / image, size=(100, 80))
        boxes = [{"x": 0, "y": 0, "width": 50, "height": 80}, {"x": 50, "y": 0, "width": 50, "height": 80}]
        lines.append(
            {
                "image_file": image,
                "sources": [{"name": n, "bbox": b} for n, b in zip(order, boxes)],
                "objects": [obj(5, 5, 10, 10, "the red can on the white shelf", "the red can", source=0)],
            }
        )
    write_split(root, lines)
    ds = load_split(root, "validation")
    read = named_by_words(ds)
    assert read is not None
    assert [int(np.argmax(p)) for p in read[::2]] == [0, 1]  # "white shelf": first in a.png, second in b.png
    assert np.allclose(read[1], 0.5)  # "the red can" names nothing
    # a wrong source: the words name the shelf, the only candidate that fits lies on the table (b.png)
    cat = categorize(
        np.array([0.9]), 0, 0.5, candidate_sources=[0], named_source=read[2], members=[0], source_confidence=0.9
    )
    assert cat.category == "wrong_source"


def test_bins_keep_the_named_source_head(pfn):
    assert named_by_words(load_split(pfn, "validation")) is None


def test_a_model_on_named_sources_is_calibrated_and_triaged_on_the_names(tmp_path):
    import json

    from mtcm_viz.data.synth import generate
    from mtcm_viz.inference import prepare_inference
    from tests.conftest import cli_train

    data, run = tmp_path / "wrs", tmp_path / "run"
    generate(data, scenes=10, val_scenes=2, seed=5, layout="wrs")
    cli_train(data, run, tmp_path / "cache", epochs=1)
    cal = json.loads((run / "config.json").read_text())["calibration"]
    assert cal["named_source_share"] > 0  # the names were read confidently on the calibration split
    inf = prepare_inference(run, data, cache_dir=tmp_path / "cache")
    sc = inf.score()
    want = named_by_words(inf.ds)
    assert want is not None and all(np.array_equal(a, b) for a, b in zip(sc.named_source, want))
