"""The synthetic benchmark: layout, determinism, and that its tags are true."""

from __future__ import annotations

import random
import re

from mtcm_viz.data import load_split
from mtcm_viz.data.grammar import CATEGORIES, COLOUR_WORDS, MISSPELLINGS, PHRASE_TAGS, Desc, Obj, matches
from mtcm_viz.data.synth import generate, make_scene


def _files(root):
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_same_seed_same_bytes_other_seed_other_bytes(tmp_path):
    generate(tmp_path / "a", scenes=3, val_scenes=2, seed=7)
    generate(tmp_path / "b", scenes=3, val_scenes=2, seed=7)
    generate(tmp_path / "c", scenes=3, val_scenes=2, seed=8)
    a, b, c = _files(tmp_path / "a"), _files(tmp_path / "b"), _files(tmp_path / "c")
    assert set(a) == {
        "en.train.jsonl",
        "en.validation.jsonl",
        "synth.json",
        *(f"image_file/{i}.png" for i in range(1, 6)),
    }
    assert a == b
    assert a["en.train.jsonl"] != c["en.train.jsonl"]


def test_loads_with_the_pfnpic_loader(synth_data):
    tr = load_split(synth_data, "train")
    va = load_split(synth_data, "validation")
    assert len(tr.scenes) == 6 and len(va.scenes) == 3
    assert all(s.scene.n_candidates >= 8 for s in va.samples)
    # bins layout writes no source keys: the loader's derived bin must equal the generator's bin
    line = (synth_data / "en.train.jsonl").read_text().splitlines()[0]
    assert '"source"' not in line


def test_bins_derived_source_matches_generator():
    sc = make_scene(random.Random(5), "1.png", "bins")
    from mtcm_viz.data.schema import Box, derive_bin

    assert all(derive_bin(Box(*o.box), 400, 300) == o.source for o in sc.objects)


def _words_in(text: str, words) -> bool:
    low = text.lower()
    return any(w in low or MISSPELLINGS.get(w, "\0") in low for w in words)


def test_tags_are_true_by_the_words():
    seen = set()
    for seed in range(12):
        for layout in ("bins", "wrs"):
            sc = make_scene(random.Random(seed), "1.png", layout)
            for t, specs in enumerate(sc.instructions):
                for spec in specs:
                    d = spec.desc
                    assert _words_in(spec.text, CATEGORIES[d.category])
                    if d.colour:
                        assert _words_in(spec.text, COLOUR_WORDS[d.colour])
                    fit, seen_fit = matches(d, sc.objects), matches(d, sc.objects, ties=True)
                    seen.update(spec.tags)
                    if len(fit) == 1 and len(seen_fit) > 1:
                        seen.add("near tie")  # written as if exact, tagged as a viewer reads it
                    if "wrong_source" in spec.tags:
                        assert fit == [] and sc.objects[t].source != d.source
                        from dataclasses import replace

                        assert matches(replace(d, source=None), sc.objects) == [t]
                    elif "ambiguous" in spec.tags:
                        assert len(seen_fit) >= 2 and t in fit
                    else:
                        assert fit == seen_fit == [t], spec.text
                    if "misspelled" in spec.tags:
                        assert any(bad in spec.text.lower() for bad in MISSPELLINGS.values())
                    _check_phrase_tags(spec)
            for spec in sc.unmatched:
                assert spec.tags == ["absent", "colour", "destination"] and matches(spec.desc, sc.objects) == []
                _check_phrase_tags(spec)
    assert seen >= {"ambiguous", "wrong_source", "misspelled", "near tie", *PHRASE_TAGS}


def _obj(x: float, y: float, w: float = 20.0, category: str = "book", colour: str = "black") -> Obj:
    return Obj(category, colour, "large", "plain", 0, (x, y, w, 40.0))


def test_a_near_tie_fits_both_objects_as_a_viewer_reads_it():
    leftmost = Desc(category="book", ordinal="leftmost")
    stacked = [_obj(100, 0), _obj(109, 60), _obj(300, 0)]  # x-extents overlap by more than half
    apart = [_obj(100, 0), _obj(125, 60), _obj(300, 0)]  # beside each other
    assert matches(leftmost, stacked) == [0] and matches(leftmost, stacked, ties=True) == [0, 1]
    assert matches(leftmost, apart) == matches(leftmost, apart, ties=True) == [0]
    beside_cup = Desc(category="book", near=Desc(category="cup", colour="red"))
    cup = _obj(200, 0, category="cup", colour="red")
    both_near = [_obj(140, 0), _obj(260, 10), cup, _obj(310, 10, category="ball")]  # book 1's neighbour: the ball
    one_near = [_obj(140, 0), _obj(260, 10), cup, _obj(282, 10, category="ball")]
    assert matches(beside_cup, both_near) == [0] and matches(beside_cup, both_near, ties=True) == [0, 1]
    assert matches(beside_cup, one_near) == matches(beside_cup, one_near, ties=True) == [0]


def _check_phrase_tags(spec) -> None:
    """Each phrase-type tag is there exactly when the sentence has such a phrase."""
    from mtcm_viz.data.grammar import BIN_PHRASES, FURNITURE, PATTERNS, SIZES

    low, tags = spec.text.lower(), set(spec.tags)
    near = any(f" {w} the " in low for w in ("next to", "beside", "near"))
    assert ("relation" in tags) == near, spec.text
    assert ("ordinal" in tags) == any(w in low for w in ("leftmost", "rightmost")), spec.text
    assert ("destination" in tags) == bool(re.search(r"(?<!next) to the |put it in the ", low)), spec.text
    sources = [p for ps in BIN_PHRASES.values() for p in ps] + [p for _, ps in FURNITURE.values() for p in ps]
    if "source_phrase" in tags:
        bad = lambda p: " ".join(MISSPELLINGS.get(w, w) for w in p.split())
        assert any(p in low or bad(p) in low for p in sources), spec.text
    if "size" in tags:
        assert _words_in(spec.text, [w for ws in SIZES.values() for w in ws]), spec.text
    if "pattern" in tags:
        assert _words_in(spec.text, [w for ws in PATTERNS.values() for w in ws] + ["stripes", "dots"]), spec.text
    if "colour" in tags and not near:
        assert _words_in(spec.text, [w for ws in COLOUR_WORDS.values() for w in ws]), spec.text


def test_validation_sized_split_is_one_flag_away(tmp_path):
    generate(tmp_path, scenes=1, val_scenes=20, seed=0)
    va = load_split(tmp_path, "validation")
    n_boxes = sum(s.n_candidates for s in va.scenes)
    assert len(va.scenes) == 20
    assert 300 <= n_boxes <= 420
    assert 750 <= len(va.samples) <= 1100


def test_every_category_is_its_own_picture():
    """Two categories drawn alike make the words fit two objects on screen while the tags say one (a cup
    was once a disc with its handle inside, the same picture as a ball): every pair must differ."""
    import numpy as np
    from PIL import Image

    from mtcm_viz.data.synth import Obj, _draw_object

    def picture(category: str) -> np.ndarray:
        w = 30 * (0.55 if category in ("bottle", "book") else 1.1 if category == "sandal" else 1.0)
        h = 30 * (0.5 if category == "sandal" else 1.0)  # the aspect `_place` gives them
        img = Image.new("RGB", (60, 60), (222, 214, 196))
        obj = Obj(source=0, box=(10, 10, w, h), category=category, colour="blue", size="small", pattern="plain")
        _draw_object(img, obj)
        return np.asarray(img, dtype=np.int16)

    pics = {c: picture(c) for c in CATEGORIES}
    for a in pics:
        for b in pics:
            if a < b:
                differ = (np.abs(pics[a] - pics[b]).sum(-1) > 40).mean()
                assert differ > 0.01, (a, b, differ)  # at least 36 of the 3,600 pixels (the old cup: ~0.3 %)
