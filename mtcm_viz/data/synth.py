"""The synthetic tabletop benchmark, written in exactly the PFN-PIC layout.

``bins``: a top view of four bins (tl, tr, bl, br), like PFN-PIC; sources are derived from the box
centre, so the JSONL carries no source keys. ``wrs``: furniture sources (shelf, table, sofa, ...)
with their own boxes, written with the WRS-VS-style ``sources`` / ``source`` keys.
Deterministic for a seed: the same seed writes byte-identical files.
"""

from __future__ import annotations

import io
import json
import math
import os
import random
import shutil
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Final

from PIL import Image, ImageDraw, ImageFilter

from mtcm_viz.data.grammar import (
    CATEGORIES,
    COLOURS,
    FURNITURE,
    PATTERNS,
    PHRASINGS,
    SIZES,
    Desc,
    InstructionSpec,
    Obj,
    Realiser,
    describe,
    matches,
    misspell,
    phrase_tags,
)
from mtcm_viz.data.schema import BIN_NAMES
from mtcm_viz.errors import UserError

WIDTH: Final = 400
HEIGHT: Final = 300
OBJ_PX: Final = {"small": 26, "large": 40}
LAYOUTS: Final = ("bins", "wrs")
MANIFEST: Final = "synth.json"  # generator parameters (the loader ignores this file)
_M: Final = 10  # the bins' margin
BIN_BOXES: Final = (  # the four bins of the "bins" layout, x, y, w, h (in BIN_NAMES' order)
    (_M, _M, WIDTH / 2 - 1.5 * _M, HEIGHT / 2 - 1.5 * _M),
    (WIDTH / 2 + _M / 2, _M, WIDTH / 2 - 1.5 * _M, HEIGHT / 2 - 1.5 * _M),
    (_M, HEIGHT / 2 + _M / 2, WIDTH / 2 - 1.5 * _M, HEIGHT / 2 - 1.5 * _M),
    (WIDTH / 2 + _M / 2, HEIGHT / 2 + _M / 2, WIDTH / 2 - 1.5 * _M, HEIGHT / 2 - 1.5 * _M),
)
MAX_SCENES: Final = 20_000  # images per data set: PFN-PIC has 1,180; a bound on time and disk


@dataclass
class SynthScene:
    """One generated image's layout: its sources and objects."""

    image_file: str
    source_names: list[str]
    source_boxes: list[tuple[float, float, float, float]]
    objects: list[Obj]
    instructions: list[list[InstructionSpec]]  # per object
    unmatched: list[InstructionSpec]
    png: bytes


STREAMS: Final = ("apart", "after")  # how the splits draw their scenes (``iter_scenes``)
LABEL_NOISE_TAG: Final = "label_noise"  # the instruction was moved to another object of its image


def generate(
    out: Path | str,
    *,
    scenes: int = 80,
    val_scenes: int = 10,
    seed: int = 0,
    layout: str = "bins",
    label_noise: float = 0.0,
    phrasing: str = "default",
    streams: str = "apart",
) -> dict[str, int]:
    """Write ``en.train.jsonl``, ``en.validation.jsonl`` and ``image_file/`` under ``out``.

    ``label_noise`` P: each instruction, with probability P, is filed under another (random) object
    of its image, tagged ``label_noise``: annotation errors for the suspects ranking to find.
    Objects keep at least one instruction of their own. P = 0 writes the same bytes as before.
    ``phrasing`` "other": the same meanings in source phrases, verbs and relation words the default grammar
    never writes (a check on phrasing nobody designed on). ``streams``: ``iter_scenes``' (each split its own
    seed stream; "after" regenerates data sets written before).
    """
    if phrasing not in PHRASINGS:
        raise ValueError(f"phrasing must be one of {PHRASINGS}, got {phrasing!r}")
    if not 0 <= label_noise < 1:
        raise ValueError(f"label_noise must be in [0, 1), got {label_noise}")
    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {LAYOUTS}, got {layout!r}")
    if scenes < 1 or val_scenes < 1:
        raise ValueError(f"scenes and val_scenes must be >= 1, got {scenes} and {val_scenes}")
    if scenes + val_scenes > MAX_SCENES:
        raise UserError(
            f"--scenes + --val-scenes is {scenes + val_scenes:,}: at most {MAX_SCENES:,} images "
            f"(about {MAX_SCENES // 150:,} s and {MAX_SCENES * 6 // 1000:,} MB; PFN-PIC has 1,180)"
        )
    final = Path(out)
    _check_target(final)
    # written into a fresh folder beside the target and swapped in when complete: a kill leaves no partial data set
    out = final.with_name(f".{final.name}.{os.getpid()}.partial")
    shutil.rmtree(out, ignore_errors=True)
    (out / "image_file").mkdir(parents=True)
    try:
        lines: dict[str, list[str]] = {"train": [], "validation": []}
        noise = random.Random(f"{seed}-label-noise")
        moved = 0
        splits = iter_scenes(
            scenes=scenes, val_scenes=val_scenes, seed=seed, layout=layout, phrasing=phrasing, streams=streams
        )
        for split, sc in splits:
            if label_noise > 0:
                moved += _move_labels(sc, noise, label_noise)
            (out / "image_file" / sc.image_file).write_bytes(sc.png)
            lines[split].append(json.dumps(to_record(sc, layout), ensure_ascii=False))
        for split, rows in lines.items():
            (out / f"en.{split}.jsonl").write_text("\n".join(rows) + "\n", encoding="utf-8")
        counts = {split: len(rows) for split, rows in lines.items()}
        manifest = {
            "generator": "mtcm-viz dataset synth",
            "scenes": scenes,
            "val_scenes": val_scenes,
            "seed": seed,
            "layout": layout,
            **({"label_noise": label_noise, "moved_instructions": moved} if label_noise > 0 else {}),
            **({"phrasing": phrasing} if phrasing != "default" else {}),
            "streams": streams,
        }
        (out / MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n", encoding="utf-8")
    except BaseException:  # Ctrl-C, a kill (SIGTERM in the CLI), a full disk: no partial folder left
        shutil.rmtree(out, ignore_errors=True)
        raise
    old = final.with_name(f".{final.name}.{os.getpid()}.old")
    if final.exists():
        final.rename(old)
    out.rename(final)
    shutil.rmtree(old, ignore_errors=True)
    return counts


def _check_target(final: Path) -> None:
    """A one-line error unless ``final`` is new, empty, or a benchmark ``generate`` wrote (a rerun replaces it)."""
    if final.exists() and not final.is_dir():
        raise UserError(f"{final}: exists and is not a folder")
    ours = {"en.train.jsonl", "en.validation.jsonl", "image_file", MANIFEST}  # what a rerun may replace
    held = sorted(p.name for p in final.iterdir()) if final.is_dir() else []
    if held and (read_manifest(final) is None or set(held) - ours):
        raise UserError(
            f"{final}: holds files not written by dataset synth ({', '.join(held[:3])}{', ...' if len(held) > 3 else ''}); "
            "choose an empty or new folder"
        )


def _move_labels(sc: SynthScene, rng: random.Random, p: float) -> int:
    """File a share ``p`` of the scene's instructions under another object (tagged); returns how many."""
    n = len(sc.objects)
    if n < 2:
        return 0
    moves = []
    for k, specs in enumerate(sc.instructions):
        keep = list(specs)
        for spec in specs:
            if len(keep) > 1 and rng.random() < p:
                keep.remove(spec)
                j = rng.choice([i for i in range(n) if i != k])
                moves.append((j, replace(spec, tags=[*spec.tags, LABEL_NOISE_TAG])))
        sc.instructions[k] = keep
    for j, spec in moves:
        sc.instructions[j].append(spec)
    return len(moves)


def iter_scenes(
    *, scenes: int, val_scenes: int, seed: int, layout: str, phrasing: str = "default", streams: str = "apart"
):
    """(split, SynthScene) in file order: what ``generate`` writes, with the generator's own descriptions.
    ``streams`` "apart": each split draws from a seed stream of its own, so that no size ever puts one image in
    two splits (a validation image of 80 training scenes is not the 81st training image of 1,060); "after"
    (data sets written before, and the shipped demo): the validation scenes follow the training ones in one
    stream."""
    if streams not in STREAMS:
        raise ValueError(f"streams must be one of {', '.join(STREAMS)}, got {streams!r}")
    rng = random.Random(seed)
    n = 0
    for split, count in (("train", scenes), ("validation", val_scenes)):
        if split == "validation" and streams == "apart":
            rng = random.Random(f"{seed}-validation")
        for _ in range(count):
            n += 1
            yield split, make_scene(random.Random(rng.getrandbits(64)), f"{n}.png", layout, phrasing)


def regenerated(root: Path, split: str) -> list[SynthScene] | None:
    """The scenes of ``root``'s ``split`` as the generator made them, with its descriptions (for measuring
    against what it meant), regenerated from synth.json; None for a folder that ``dataset synth`` did not write."""
    params = read_manifest(root)
    if params is None:
        return None
    return [sc for sp, sc in iter_scenes(**params) if sp == split]


def read_manifest(root: Path) -> dict | None:
    """The generator parameters of a synthetic benchmark folder (None for other data sets)."""
    try:
        m = json.loads((Path(root) / MANIFEST).read_text(encoding="utf-8"))
        return (
            {k: m[k] for k in ("scenes", "val_scenes", "seed", "layout")}
            | ({"phrasing": m["phrasing"]} if "phrasing" in m else {})
            | {"streams": m.get("streams", "after")}  # written before the split streams: one stream
        )
    except (OSError, ValueError, KeyError, TypeError):
        return None


def to_record(sc: SynthScene, layout: str) -> dict:
    """The PFN-PIC JSON line of a scene."""
    rec: dict = {"image_file": sc.image_file, "pcd_file": sc.image_file.replace(".png", ".pcd")}
    if layout == "wrs":
        rec["sources"] = [{"name": n, "bbox": _bbox(b)} for n, b in zip(sc.source_names, sc.source_boxes)]
    objects = []
    for o, specs in zip(sc.objects, sc.instructions):
        entry: dict = {
            "bbox": _bbox(o.box),
            "dest_box": specs[0].destination or "tl",
            "instructions": [s.text for s in specs],
        }
        if layout == "wrs":
            entry["source"] = o.source
        entry["instruction_tags"] = [sorted(s.tags) for s in specs]
        objects.append(entry)
    rec["objects"] = objects
    if sc.unmatched:
        rec["unmatched_instructions"] = [{"instruction": s.text, "tags": sorted(s.tags)} for s in sc.unmatched]
    return rec


def _bbox(b: tuple[float, float, float, float]) -> dict[str, float]:
    return {"x": round(b[0], 1), "y": round(b[1], 1), "width": round(b[2], 1), "height": round(b[3], 1)}


# --- scenes -----------------------------------------------------------------------------------


def make_scene(rng: random.Random, image_file: str, layout: str, phrasing: str = "default") -> SynthScene:
    """A random scene of the given layout (bins or wrs)."""
    if layout == "bins":
        names = list(BIN_NAMES)
        boxes = list(BIN_BOXES)
        per_source = (3, 6)
    else:
        names = rng.sample(sorted(FURNITURE), 3)
        boxes = [(10, 20, 180, 120), (210, 20, 180, 120), (60, 160, 280, 125)]
        per_source = (2, 5)
    objs: list[Obj] = []
    for k, sb in enumerate(boxes):
        for _ in range(rng.randint(*per_source)):
            if rng.random() < 0.3 and objs:  # a deliberate near-duplicate of an earlier object
                base = rng.choice(objs)
                attrs = dict(
                    category=base.category,
                    colour=base.colour,
                    size=base.size if rng.random() < 0.7 else rng.choice(sorted(SIZES)),
                    pattern=base.pattern,
                )
            else:
                attrs = dict(
                    category=rng.choice(sorted(CATEGORIES)),
                    colour=rng.choice(sorted(COLOURS)),
                    size=rng.choice(sorted(SIZES)),
                    pattern=rng.choice(("plain", "plain", "plain", "striped", "dotted")),
                )
            box = _place(rng, sb, OBJ_PX[attrs["size"]], attrs["category"], [o.box for o in objs])
            if box is not None:
                objs.append(Obj(source=k, box=box, **attrs))
    png = render(layout, names, boxes, objs)
    sc = SynthScene(image_file, names, boxes, objs, [], [], png)
    real = Realiser(rng, names, layout, phrasing)
    for t in range(len(objs)):
        n_ins = 3 if rng.random() < 0.6 else 2
        sc.instructions.append([_instruction(rng, real, objs, t) for _ in range(n_ins)])
    for _ in range(rng.choice((0, 1, 1, 2))):
        spec = _absent(rng, real, objs)
        if spec is not None:
            sc.unmatched.append(spec)
    return sc


def _place(rng, sb, size, category, taken) -> tuple[float, float, float, float] | None:
    w, h = size, size
    if category in ("bottle", "book"):
        w = size * 0.55
    elif category == "sandal":
        h = size * 0.5
        w = size * 1.1
    w += rng.uniform(-2, 2)
    h += rng.uniform(-2, 2)
    for _ in range(40):
        x = rng.uniform(sb[0] + 4, sb[0] + sb[2] - w - 4)
        y = rng.uniform(sb[1] + 4, sb[1] + sb[3] - h - 4)
        if all(x + w + 3 < tx or tx + tw + 3 < x or y + h + 3 < ty or ty + th + 3 < y for tx, ty, tw, th in taken):
            return (x, y, w, h)
    return None


def _instruction(rng: random.Random, real: Realiser, objs: list[Obj], t: int) -> InstructionSpec:
    o = objs[t]
    dest = rng.choice([b for b in BIN_NAMES]) if rng.random() < 0.7 else None
    tags: list[str] = []
    roll = rng.random()
    twins = [j for j in matches(Desc(category=o.category, colour=o.colour), objs) if j != t]
    if roll < 0.1 and twins:
        desc = Desc(category=o.category, colour=o.colour)  # the words fit the twins too
    elif 0.1 <= roll < 0.16 and len(set(x.source for x in objs)) > 1:
        desc = describe(rng, objs, t, with_source=False)
        wrong = [
            k for k in range(len(real.source_names)) if k != o.source and not matches(replace(desc, source=k), objs)
        ]
        if wrong and matches(desc, objs) == [t]:
            desc = replace(desc, source=rng.choice(wrong))
            tags.append("wrong_source")
        else:
            desc = describe(rng, objs, t)
    else:
        desc = describe(rng, objs, t, with_source=True if rng.random() < 0.4 else None)
    if "wrong_source" not in tags and len(matches(desc, objs, ties=True)) > 1:  # as a viewer reads the words
        tags.append("ambiguous")
    text = real.sentence(desc, dest)
    if rng.random() < 0.12:
        bad = misspell(rng, text)
        if bad is not None:
            text = bad
            tags.append("misspelled")
    return InstructionSpec(text, t, desc, tags + phrase_tags(desc, dest), dest)


def _absent(rng: random.Random, real: Realiser, objs: list[Obj]) -> InstructionSpec | None:
    for _ in range(30):
        desc = Desc(category=rng.choice(sorted(CATEGORIES)), colour=rng.choice(sorted(COLOURS)))
        if not matches(desc, objs):
            dest = rng.choice(BIN_NAMES)
            return InstructionSpec(real.sentence(desc, dest), None, desc, ["absent", *phrase_tags(desc, dest)], dest)
    return None


# --- rendering --------------------------------------------------------------------------------


def render(layout: str, names: list[str], boxes, objs: list[Obj]) -> bytes:
    """A top view: floor, sources, objects; PNG bytes (deterministic)."""
    img = Image.new("RGB", (WIDTH, HEIGHT), (196, 188, 172))
    d = ImageDraw.Draw(img)
    for name, (x, y, w, h) in zip(names, boxes):
        if layout == "bins":
            d.rectangle([x, y, x + w, y + h], fill=(222, 214, 196), outline=(110, 90, 60), width=4)
        else:
            d.rectangle([x, y, x + w, y + h], fill=FURNITURE[name][0], outline=(70, 60, 50), width=3)
    for o in objs:
        _draw_object(img, o)
    buf = io.BytesIO()
    img.save(buf, format="PNG", optimize=False, compress_level=6)
    return buf.getvalue()


def _draw_object(img: Image.Image, o: Obj) -> None:
    x, y, w, h = o.box
    W, H = int(math.ceil(w)) + 1, int(math.ceil(h)) + 1
    mask = Image.new("L", (W, H), 0)
    md = ImageDraw.Draw(mask)
    c = o.category
    if c == "cup":  # a round body and a ring handle that sticks out: a cup must not look like a ball
        md.ellipse([0, 0, w * 0.78, h], fill=255)
        md.ellipse([w * 0.62, h * 0.28, w, h * 0.72], fill=255)
        md.ellipse([w * 0.8, h * 0.4, w * 0.92, h * 0.6], fill=0)
    elif c in ("can", "ball"):
        md.ellipse([0, 0, w, h], fill=255)
    elif c == "bottle":
        md.rounded_rectangle([0, h * 0.15, w, h], radius=w * 0.3, fill=255)
        md.rectangle([w * 0.3, 0, w * 0.7, h * 0.2], fill=255)
    elif c == "sandal":
        md.ellipse([0, 0, w, h], fill=255)
    elif c == "toy":
        cx, cy, r = w / 2, h / 2, min(w, h) / 2
        pts = [
            (
                cx + (r if k % 2 == 0 else r * 0.45) * math.cos(math.pi * k / 5 - math.pi / 2),
                cy + (r if k % 2 == 0 else r * 0.45) * math.sin(math.pi * k / 5 - math.pi / 2),
            )
            for k in range(10)
        ]
        md.polygon(pts, fill=255)
    else:  # box, book
        md.rectangle([0, 0, w, h], fill=255)
    rgb = COLOURS[o.colour]
    layer = Image.new("RGB", (W, H), rgb)
    ld = ImageDraw.Draw(layer)
    contrast = (20, 20, 20) if sum(rgb) > 380 else (235, 235, 235)
    if o.pattern == "striped":
        for k in range(-H, W, 7):
            ld.line([k, 0, k + H, H], fill=contrast, width=2)
    elif o.pattern == "dotted":
        for yy in range(3, H, 7):
            for xx in range(3, W, 7):
                ld.ellipse([xx - 1.5, yy - 1.5, xx + 1.5, yy + 1.5], fill=contrast)
    if c == "box":
        ld.line([0, H / 2, W, H / 2], fill=(150, 120, 80), width=3)
    elif c == "book":
        ld.line([3, 0, 3, H], fill=contrast, width=2)
    elif c == "can":
        ld.ellipse([W * 0.2, H * 0.2, W * 0.8, H * 0.8], outline=contrast, width=1)
    elif c == "bottle":
        ld.rectangle([W * 0.3, 0, W * 0.7, H * 0.2], fill=(40, 40, 40) if sum(rgb) > 200 else (200, 200, 200))
    elif c == "sandal":
        ld.line([W * 0.35, 0, W * 0.35, H], fill=contrast, width=2)
    edge = Image.new("RGB", (W, H), tuple(int(v * 0.6) for v in rgb))
    at = (int(round(x)), int(round(y)))
    img.paste(layer, at, mask)
    img.paste(edge, at, mask.filter(ImageFilter.FIND_EDGES))


__all__ = ["generate", "make_scene", "to_record", "LAYOUTS", "PATTERNS"]
