"""`ambiguous` is the words' doubt, `unsure` the model's: two identical objects that "the red cup" fits are
`ambiguous` for a trained model; a weak model's doubt among objects that do not look alike goes to `unsure`."""

from __future__ import annotations

import random
from pathlib import Path

import numpy as np
import pytest

from mtcm_viz.data.grammar import CATEGORIES, COLOURS, Obj
from mtcm_viz.data.schema import BIN_NAMES
from mtcm_viz.data.synth import BIN_BOXES, OBJ_PX, _place, render
from mtcm_viz.features.colour import crop_histograms
from mtcm_viz.reliability.lookalikes import colour_overlap, joined, lookalike_cut, lookalike_pairs, parsed
from tests.conftest import cli_predict, write_split


def scene(rng: random.Random, root: Path, name: str, *, twin: bool) -> dict:
    """A bins scene of objects of distinct kinds (no look-alikes: the pretrained encoders tell kinds apart better
    than colours), plus, with ``twin``, an exact copy of the first object in its bin; each object's instructions
    name its colour and kind only."""
    objs: list[Obj] = []
    for category in rng.sample(sorted(CATEGORIES), len(CATEGORIES)):
        colour, size = rng.choice(sorted(COLOURS)), rng.choice(sorted(OBJ_PX))
        k = len(objs) % 4
        box = _place(rng, BIN_BOXES[k], OBJ_PX[size], category, [o.box for o in objs])
        if box is not None:
            objs.append(Obj(category, colour, size, "plain", k, box))
    if twin:
        o = objs[0]
        box = _place(rng, BIN_BOXES[o.source], OBJ_PX[o.size], o.category, [x.box for x in objs])
        assert box is not None
        objs.append(Obj(o.category, o.colour, o.size, o.pattern, o.source, (*box[:2], *o.box[2:])))
    (root / "image_file").mkdir(parents=True, exist_ok=True)
    (root / "image_file" / name).write_bytes(render("bins", list(BIN_NAMES), BIN_BOXES, objs))
    said = lambda o: [
        f"bring me the {o.colour} {CATEGORIES[o.category][0]}",
        f"pick up the {o.colour} one, the {CATEGORIES[o.category][0]}",
    ]
    objects = [
        {
            "bbox": dict(zip(("x", "y", "width", "height"), (round(v, 1) for v in o.box))),
            "dest_box": "tl",
            "instructions": said(o),
            "instruction_tags": [["ambiguous"] if twin and (k == 0 or k == len(objs) - 1) else []] * 2,
        }
        for k, o in enumerate(objs)
    ]
    return {"image_file": name, "pcd_file": name.replace(".png", ".pcd"), "objects": objects}


def data_set(root: Path, seed: int, *, twins: bool) -> Path:
    rng = random.Random(seed)
    train = [scene(rng, root, f"{k}.png", twin=False) for k in range(40)]
    val = [scene(rng, root, f"v{k}.png", twin=twins) for k in range(8)]
    write_split(root, train, split="train")
    write_split(root, val)
    return root


def train(data: Path, out: Path, cache: Path, epochs: int) -> None:
    """`mtcm-viz train` with the default (pretrained) image encoder: look-alikes are read from its features."""
    from typer.testing import CliRunner

    from cli.main import app

    args = ["train", str(data), "--out", str(out), "--epochs", str(epochs), "--cache-dir", str(cache)]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("lookalike")
    data = data_set(root / "twins", 3, twins=True)
    run, cache = root / "run", root / "cache"
    train(data, run, cache, 6)
    return data, run, cache, root


def test_look_alikes_are_close_pairs_and_the_cut_is_a_quantile():
    img = np.array([[1, 0], [0.99, 0.1], [0, 1], [0.97, -0.25], [0, 1]], dtype=np.float32)
    pairs = lookalike_pairs(img, np.array([0, 4, 5]), 0.95)
    assert pairs == [[[1, 3], [0], [], [0]], [[]]]  # #1 and #3 are both like #0, not like each other: no chains
    assert parsed(joined(pairs[0]), 4) == pairs[0] and joined(None) == "" and parsed("", 4) is None
    with pytest.raises(ValueError, match="out of range"):
        parsed("1;0;;7", 4)
    pairs = np.array([[1.0, 0.0]] * 3 + [[0.0, 1.0]] * 4)  # 7 candidates of one scene
    cut = lookalike_cut(pairs, np.array([0, 7]), [0], share=0.5)
    assert cut == pytest.approx(0.0)  # 9 of the 21 pairs are alike (1.0), 12 orthogonal (0.0): the median is 0
    assert lookalike_cut(pairs[:3], np.array([0, 3]), [0]) is None  # 3 pairs: too few for a cut


def test_colour_tells_apart_two_of_a_kind_that_the_encoder_finds_alike():
    import io

    from PIL import Image

    rng, objs = random.Random(0), []
    for colour in ("red", "blue", "red"):  # a red cup, a blue cup, a copy of the red one
        box = _place(rng, BIN_BOXES[0], OBJ_PX["large"], "cup", [o.box for o in objs])
        objs.append(Obj("cup", colour, "large", "plain", 0, box))
    png = render("bins", list(BIN_NAMES), BIN_BOXES, objs)
    hists = crop_histograms(np.asarray(Image.open(io.BytesIO(png)).convert("RGB")), [o.box for o in objs])
    assert np.allclose(hists.sum(1), 1)
    overlap = colour_overlap(hists)
    assert overlap[0, 2] > 0.95 and overlap[0, 1] < 0.6 and overlap[1, 2] < 0.6
    same_shape = np.ones((3, 4), dtype=np.float32)  # what an encoder that sees shape alone gives three cups
    offsets = np.array([0, 3])
    assert lookalike_pairs(same_shape, offsets, 0.9) == [[[1, 2], [0, 2], [0, 1]]]
    assert lookalike_pairs(same_shape, offsets, 0.9, lambda k: hists) == [[[2], [], [0]]]
    assert crop_histograms(np.zeros((4, 4, 3), np.uint8), [[10, 10, 2, 2]])[0] == pytest.approx(1 / 64)


def test_two_identical_objects_are_ambiguous_for_a_trained_model(trained, tmp_path):
    from mtcm_viz.checkpoint import load_checkpoint
    from mtcm_viz.viz.readback import read_run

    data, run, cache, _ = trained
    cal = load_checkpoint(run).calibration
    assert cal.lookalike_similarity is not None  # the cut is in the checkpoint
    assert 1 in cal.sets.groups and 0 in cal.sets.groups  # the twins' instructions are calibrated apart
    rrd = tmp_path / "twins.rrd"
    cli_predict(run, data, rrd, cache)
    rows = read_run(rrd).samples
    twins = [s for s in rows if "ambiguous" in s["tags"]]
    for s in twins:  # the copy (the scene's last candidate) looks like the original (its first)
        n = len(s["likelihoods"].split(","))
        assert n - 1 in parsed(s["candidate_lookalikes"], n)[0]
    called = [s["category"] for s in twins]
    assert called.count("ambiguous") >= 0.8 * len(called), called
    others = [s["category"] for s in rows if "ambiguous" not in s["tags"]]
    assert others.count("ambiguous") <= 0.2 * max(1, others.count("ambiguous") + others.count("unsure")), others


def test_a_weak_model_puts_its_doubt_in_unsure_not_in_ambiguous(trained, tmp_path):
    from mtcm_viz.inference import prepare_inference
    from mtcm_viz.triage.samples import triage_samples

    _, _, cache, root = trained
    data = data_set(root / "plain", 4, twins=False)  # no look-alikes anywhere
    run = root / "weak"
    train(data, run, cache, 1)
    inf = prepare_inference(run, data, cache_dir=cache)
    cal, sc = inf.calibration, inf.score()
    assert len(cal.sets.groups) == len(cal.sets.present)  # one epoch, the last one kept: its sets grouped too
    sets = inf.candidate_sets(sc, cal.coverage)  # as predict groups them
    tri = triage_samples(inf.ds.samples, sc, cal.threshold, sets=sets, **inf.triage_options())
    cats = [t.category for t in tri]
    doubt = cats.count("ambiguous") + cats.count("unsure")
    assert doubt >= 10, cats  # a model trained one epoch doubts
    # most of it goes to unsure (the cut lets the closest tenth of a scene's pairs look alike, and a weak model
    # doubts most between the candidates that look most alike: with other seeds 70 to 85 %) ...
    assert cats.count("unsure") >= 0.6 * doubt, cats
    assert all(t.told_by == "appearance" for t in tri if t.category == "unsure")  # the words alone tell nothing
    # ... where the words alone (no look-alikes: checkpoints calibrated before the cut) call all of it ambiguous
    words_only = [t.category for t in triage_samples(inf.ds.samples, sc, cal.threshold, sets=sets)]
    assert words_only.count("ambiguous") == doubt and "unsure" not in words_only


def test_a_relation_tells_look_alikes_apart_only_where_one_of_them_is_next_to_the_landmark():
    from mtcm_viz.triage.samples import categorize
    from mtcm_viz.words.facets import both_next_to, landmark_phrase

    assert landmark_phrase("Grab the red cup right next to the blue box that is in the left bin.") == "the blue box"
    assert landmark_phrase("the cup beside green bottle, then put it in the right box") == "the green bottle"
    assert landmark_phrase("bring me the red cup from the left box") is None  # no relation
    words = "bring me the red cup next to the blue box"
    lik, alike = np.array([0.9, 0.8, 0.1, 0.05]), [[1], [0], [], []]  # two red cups (0, 1), a box (2), a ball (3)
    flank = [(10, 10, 10, 10), (50, 10, 10, 10), (30, 10, 10, 10), (90, 90, 10, 10)]  # a cup either side of it
    apart = [(10, 10, 10, 10), (80, 80, 10, 10), (30, 10, 10, 10), (95, 95, 10, 10)]  # the other cup by the ball

    def triage(boxes, landmarks):
        kw = dict(candidate_sources=[0] * 4, words=words, candidate_boxes=boxes, lookalikes=alike)
        return categorize(lik, 0, 0.5, landmarks=landmarks, **kw)

    assert both_next_to(0, 1, [2], flank) and not both_next_to(0, 1, [2], apart)
    assert triage(flank, [2]).category == "ambiguous"  # "next to the blue box" fits both cups
    t = triage(apart, [2])
    assert (t.category, t.told_by) == ("unsure", "relation")  # it fits one: the model's doubt
    assert triage(flank, None).told_by == "relation"  # no landmark found: the words alone tell
    pair = [(10, 10, 10, 10), (25, 10, 10, 10), (60, 60, 10, 10), (90, 90, 10, 10)]  # two cups side by side
    assert both_next_to(0, 1, [0, 1], pair)  # "the cup next to the cup": each is the other's landmark


def relation_data(data: Path, tmp_path: Path) -> tuple[Path, list[int]]:
    """``data``'s validation scenes with each object's instruction "bring me the red cup next to the blue box",
    the nearest object the words tell apart from it for the landmark (and that landmark's index, per sample)."""
    import json
    import os

    rel = tmp_path / "relations"
    rel.mkdir()
    os.symlink(data / "image_file", rel / "image_file")
    os.symlink(data / "en.train.jsonl", rel / "en.train.jsonl")
    scenes, named = [], []
    for line in (data / "en.validation.jsonl").read_text().splitlines():
        sc = json.loads(line)
        objs = sc["objects"]
        said = [o["instructions"][0].removeprefix("bring me ") for o in objs]  # "the red cup"
        centre = lambda o: np.array([o["bbox"]["x"] + o["bbox"]["width"] / 2, o["bbox"]["y"] + o["bbox"]["height"] / 2])
        for k, o in enumerate(objs):
            others = [j for j in range(len(objs)) if said[j] != said[k]]
            nb = min(others, key=lambda j: np.linalg.norm(centre(objs[j]) - centre(o)))
            o["instructions"], o["instruction_tags"] = [f"bring me {said[k]} next to {said[nb]}"], [["relation"]]
            named.append(nb)
        scenes.append(sc)
    write_split(rel, scenes)
    return rel, named


def test_the_model_finds_a_relations_landmark_and_the_recording_keeps_it(trained, tmp_path):
    from mtcm_viz.inference import prepare_inference
    from mtcm_viz.triage.retriage import retriage
    from mtcm_viz.viz.readback import read_run

    data, run, cache, _ = trained
    rel, named = relation_data(data, tmp_path)
    found = prepare_inference(run, rel, cache_dir=cache).landmarks()
    assert all(f is not None for f in found) and len(found) == len(named)
    assert np.mean([nb in f for nb, f in zip(named, found)]) >= 0.8  # "the blue box" is found as a target is
    assert np.mean([len(f) for f in found]) < 2  # and not as every candidate of the scene
    rrd = tmp_path / "rel.rrd"
    cli_predict(run, rel, rrd, cache)
    rec = read_run(rrd)
    assert [[int(k) for k in s["phrase_landmarks"].split(",")] for s in rec.samples] == found
    assert [s["category"] for s in retriage(rec).samples] == [s["category"] for s in rec.samples]
    from rerun.chunk import RrdReader

    panels = RrdReader(rrd).stream().collect().reader(index="sample", contents="/instruction").to_arrow_table()
    texts = [t["/instruction:TextDocument:text"][0] for t in panels.to_pylist()]
    marks = [", ".join(f"#{k}" for k in f) for f in found]
    assert all("| landmark the words name | “the " in t and f"”: {m} |" in t for t, m in zip(texts, marks))
    assert not any("read: +" in t for t in texts)  # this checkpoint reads no relation


def test_the_relation_reading_raises_what_lies_next_to_the_landmark_and_predict_records_it(trained, tmp_path):
    import dataclasses
    import json
    import shutil

    from mtcm_viz.inference import prepare_inference, relation_masks
    from mtcm_viz.triage.retriage import recorded_floats
    from mtcm_viz.viz.readback import read_run

    data, run, cache, _ = trained
    rel, named = relation_data(data, tmp_path)
    plain = prepare_inference(run, rel, cache_dir=cache)
    assert plain.calibration.relation_weights == (0, 0)  # trained on plain instructions: nothing to fit weights on
    assert plain.calibration.fit["relation_reading"]["relations"] == 0
    reads = tmp_path / "reads"
    shutil.copytree(run, reads)
    meta = json.loads((reads / "config.json").read_text())
    reader = plain.calibration.landmark_reading()
    cal = dataclasses.replace(plain.calibration, relation_weight=3.0, nearness_weight=1.5, landmark_reader=reader)
    meta["calibration"] = cal.to_dict()
    (reads / "config.json").write_text(json.dumps(meta))
    inf = prepare_inference(reads, rel, cache_dir=cache)
    before, after = plain.score().likelihood, inf.score().likelihood
    marks, shares = inf.found_landmarks()
    assert marks == plain.landmarks()  # the stored reader finds the landmarks the fit saw
    assert np.mean([len(m) for m in marks]) < 2 and np.mean([nb in m for nb, m in zip(named, marks)]) >= 0.8
    near = relation_masks(inf.ds.samples, marks, shares)  # each candidate weighs the others by their likelihood
    assert np.mean([m[s.target, 0] for m, s in zip(near, inf.ds.samples)]) >= 0.5  # "next to the box" points there
    logit = lambda q: np.log(q / (1 - q))
    compared = 0
    for b, a, m in zip(before, after, near):
        up = m @ [3.0, 1.5]  # the logit each candidate gains
        assert (m[:, 1] <= m[:, 0]).all()  # what has the landmark nearest lies within reach of it
        assert (a[up > 0] >= b[up > 0]).all() and a[up == 0] == pytest.approx(b[up == 0], abs=1e-6)
        exact = (up > 0.01) & (a < 1 - 1e-4)  # a float32 likelihood raised to 1.0 has no logit left to compare
        compared += int(exact.sum())
        assert logit(a[exact]) - logit(b[exact]) == pytest.approx(cal.a * up[exact], rel=0.05)
    assert compared >= len(near) // 2  # the raise is measured on many raised candidates, not on none
    rrd, ev = tmp_path / "reads.rrd", tmp_path / "reads.json"
    cli_predict(reads, rel, rrd, cache)
    recorded = [recorded_floats(s["likelihoods"]) for s in read_run(rrd).samples]
    assert all(np.allclose(r, a, atol=1e-5) for r, a in zip(recorded, after))  # the viewer shows the read ones
    from rerun.chunk import RrdReader

    panels = RrdReader(rrd).stream().collect().reader(index="sample", contents="/instruction").to_arrow_table()
    texts = [t["/instruction:TextDocument:text"][0] for t in panels.to_pylist()]
    for t, m in zip(texts, near):  # the reviewer sees whose logit rose, and by how much
        said = t.split("read: ")[1].split(" |")[0]
        parts = [] if said == "no logit raised" else [part[1:].split(" on ") for part in said.split("; ")]
        shown = {int(k.strip(" #")): float(w) for w, ks in parts for k in ks.split(",")}
        up = m @ [3.0, 1.5]
        assert shown == {k: pytest.approx(up[k], abs=0.051) for k in np.flatnonzero(np.round(up, 1) > 0)}
    from typer.testing import CliRunner

    from cli.main import app

    res = CliRunner().invoke(app, ["evaluate", str(reads), str(rel), "--cache-dir", str(cache), "--json", str(ev)])
    assert res.exit_code == 0, res.output
    got = json.loads(ev.read_text())
    hits = lambda liks: np.mean([int(np.argmax(p)) == s.target for p, s in zip(liks, inf.ds.samples)])
    assert got["top1"] == pytest.approx(hits(after)) and got["top1_model"] == pytest.approx(hits(before))
    said = " ".join(res.output.split())  # rich wraps the line
    assert "relation reading: logit +3 next to the landmark, +1.5 times the nearness to it" in said


def test_the_weight_is_fitted_on_the_held_out_relations_and_the_sets_on_what_predict_reads(trained, tmp_path):
    import os
    import shutil

    from mtcm_viz.inference import HeldOut, final_calibration, prepare_inference, relation_masks
    from mtcm_viz.inputs import score_all
    from mtcm_viz.reliability.calibration import fit_platt, pairs_of
    from mtcm_viz.reliability.relations import read_all

    data, run, cache, _ = trained
    rel, _ = relation_data(data, tmp_path)
    held = tmp_path / "held"  # the relation scenes as a training split, held out whole: even scenes stop, odd calibrate
    held.mkdir()
    os.symlink(data / "image_file", held / "image_file")
    for split in ("train", "validation"):
        shutil.copy(rel / "en.validation.jsonl", held / f"en.{split}.jsonl")
    inf = prepare_inference(run, held, split="train", cache_dir=cache)
    scene = inf.fs.sample_scene
    stop, calib = np.flatnonzero(scene % 2 == 0), np.flatnonzero(scene % 2 == 1)
    split = HeldOut(np.zeros(0, dtype=np.int64), stop, calib, "test: even scenes stop, odd calibrate")
    before = inf.calibration
    cal = final_calibration(before, inf.ck, inf.model, inf.ds, inf.fs, split, "cpu")
    info = cal.fit["relation_reading"]
    near = relation_masks(inf.ds.samples, *inf.found_landmarks())
    counted = [i for i in stop if near[i] is not None and near[i].any() and inf.ds.samples[i].target is not None]
    assert info["split"] == "early-stopping" and info["relations"] == len(counted) >= 20
    # the landmark tells the twins apart where the model cannot: a weight, and the target on top more often
    assert any(cal.relation_weights) and info["top1_read"] > max(info["top1_unread"], 0.5)  # unread: 0 with colour
    assert info["nll_read"] < info["nll_unread"]
    assert cal.landmark_reader == before.landmark_reading()  # predict finds the landmarks the fit saw
    assert cal.landmark_weighing == "shares"  # and weighs them as the fit did
    fitted = prepare_inference(run, held, split="train", cache_dir=cache)
    fitted.fitted = cal
    raw = score_all(fitted.model, fitted.fs, samples=calib)
    marks, shares = fitted.found_landmarks([int(i) for i in calib])
    masks = relation_masks([inf.ds.samples[i] for i in calib], [marks[i] for i in calib], [shares[i] for i in calib])
    p, y = pairs_of(read_all(raw.likelihood, masks, cal.relation_weights), [inf.ds.samples[i].target for i in calib])
    assert fit_platt(p, y) == pytest.approx((cal.a, cal.b), rel=1e-6)  # Platt is fitted on the read likelihoods
    read = fitted.calibrated(raw, calib).likelihood
    rows = [(float(p[s.target]), float(p.max())) for p, s in zip(read, (inf.ds.samples[i] for i in calib))]
    assert np.allclose(sorted(cal.sets.present), sorted(rows), atol=1e-6)  # the sets are fitted on what predict reads
