"""A contact sheet of a predict recording's most confident errors: one PNG grid, no viewer needed.

Each tile, all of one size: the scene cropped around the annotated and the preferred candidate, every
candidate's box in the recording's TP / FP / TN / FN colours (likely ones thick), the annotated target
outlined in white with a "T #k" tag and the candidate the model prefers in magenta with "P #k", then the
sample, its category, both likelihoods and the instruction. Read from the recording alone (images and
boxes latest-at each sample's step).
"""

from __future__ import annotations

import io
import textwrap
from pathlib import Path
from typing import Final

import numpy as np

from mtcm_viz.errors import UserError
from mtcm_viz.io import atomic_path
from mtcm_viz.triage.samples import CATEGORIES, ERROR_CATEGORIES
from mtcm_viz.viz import schema
from mtcm_viz.viz.predict_log import CANDIDATE_CLASSES
from mtcm_viz.viz.readback import pylist, read_run

COLOURS: Final = {cid: colour for cid, _, colour in CANDIDATE_CLASSES}  # TP TN FP FN, as in the viewer
TARGET_COLOUR: Final = (255, 255, 255)  # "T": the annotated target
PREFERRED_COLOUR: Final = (255, 0, 255)  # "P": the candidate the model prefers
TILE: Final = (300, 200)  # scene part of a tile, pixels
TEXT_H: Final = 92  # caption height
GAP: Final = 6  # between tiles
MAX_TILES: Final = 400  # a sheet of 6 x 67 tiles is 1836 x 19,500 pixels: more is not a contact sheet
MAX_PIXELS: Final = 40_000_000  # a scene image larger than this is refused (40 MP: 120 MB decoded)


def pick(samples: list[dict], category: str | None, n: int) -> list[dict]:
    """The ``n`` most confident errors (of ``category``): highest likelihood given to the wrong answer."""
    if category is not None and category not in CATEGORIES:
        raise UserError(f"--category: unknown category {category!r} (choose from {', '.join(CATEGORIES)})")
    wanted = (category,) if category else ERROR_CATEGORIES
    errs = [s for s in samples if s["category"] in wanted]
    return sorted(errs, key=lambda s: (-(s["top_fp_likelihood"] or 0.0), s["index"]))[:n]


def contact_sheet(recording: Path, out: Path, *, category: str | None = None, n: int = 24, cols: int = 6) -> int:
    """Write the sheet to ``out`` (PNG, atomically); returns the number of tiles."""
    from PIL import Image, ImageDraw, ImageFont

    if not 1 <= n <= MAX_TILES:
        raise UserError(f"--n must be between 1 and {MAX_TILES}, got {n}")
    rec = read_run(recording)
    chosen = pick(rec.samples, category, n)
    if not chosen:
        raise UserError(f"{recording}: no {category or 'error'} samples to put on a sheet")
    by_step = _scene_rows(recording, [s["step"] for s in chosen])
    w, h = TILE
    rows = (len(chosen) + cols - 1) // cols
    sheet = Image.new("RGB", (cols * (w + GAP), rows * (h + TEXT_H)), (24, 24, 24))
    font = ImageFont.load_default()
    for k, s in enumerate(chosen):
        r = by_step.get(s["step"], {})
        img = _scene_image(recording, s["step"], r.get(f"/{schema.SCENE_IMAGE}:EncodedImage:blob"))
        ox, oy = (k % cols) * (w + GAP), (k // cols) * (h + TEXT_H)
        sheet.paste(_tile(img, r, s, font), (ox, oy))
        ImageDraw.Draw(sheet).multiline_text((ox + 6, oy + h + 4), _caption(s), fill=(235, 235, 235), font=font)
    with atomic_path(out) as tmp:
        sheet.save(tmp, format="PNG")
    return len(chosen)


def _scene_rows(recording: Path, steps: list[int]) -> dict[int, dict]:
    """The scene image and the candidate boxes at each of ``steps`` (latest-at: the image is logged once a
    scene), by step."""
    from rerun.chunk import RrdReader

    store = RrdReader(recording).stream().collect()
    table = store.reader(
        index=schema.TIMELINE,
        contents=[f"/{schema.SCENE_IMAGE}", f"/{schema.CANDIDATES}"],
        fill_latest_at=True,
        using_index_values=np.array(sorted(steps), dtype=np.int64),
    ).to_arrow_table()
    return {r[schema.TIMELINE]: r for r in pylist(table)}


def _scene_image(recording: Path, step: int, blob):
    """The step's scene image as RGB; a missing, unreadable or oversized one is the user's error, in a line."""
    from PIL import Image, UnidentifiedImageError

    if not blob:
        raise UserError(f"{recording}: no scene image logged at step {step}")
    try:
        with Image.open(io.BytesIO(bytes(blob[0]))) as im:
            if im.width * im.height > MAX_PIXELS:
                raise UserError(
                    f"{recording}: the scene image at step {step} is {im.width} x {im.height} pixels "
                    f"(more than {MAX_PIXELS // 1_000_000} MP): not drawn on a sheet"
                )
            return im.convert("RGB")
    except (UnidentifiedImageError, OSError, Image.DecompressionBombError) as e:
        raise UserError(f"{recording}: the scene image at step {step} is not a readable image ({e})") from None


def _tile(img, r: dict, s: dict, font):
    """One sample's tile: the crop around its target and the candidate the model preferred, every box in its
    outcome's colour, the two marked T and P."""
    from PIL import ImageDraw

    w, h = TILE
    centers = r.get(f"/{schema.CANDIDATES}:Boxes2D:centers") or []
    halves = r.get(f"/{schema.CANDIDATES}:Boxes2D:half_sizes") or []
    classes = r.get(f"/{schema.CANDIDATES}:Boxes2D:class_ids") or []
    clip = lambda v, hi: min(max(float(v), -hi), 2.0 * hi) if v == v else 0.0  # 1e30 or NaN: near the image
    boxes = [
        (
            clip(c[0] - hs[0], img.width),
            clip(c[1] - hs[1], img.height),
            clip(c[0] + hs[0], img.width),
            clip(c[1] + hs[1], img.height),
        )
        for c, hs in zip(centers, halves)
    ]
    target, preferred = s["target"], s["top_candidate"]
    region = _region([boxes[i] for i in {target, preferred} if 0 <= i < len(boxes)] or boxes, w / h)
    tile = img.crop(tuple(round(v) for v in region)).resize((w, h))  # outside the image: black
    scale = w / (region[2] - region[0])
    at = lambda b: tuple((b[j] - region[j % 2]) * scale for j in range(4))
    draw = ImageDraw.Draw(tile)
    for b, cid in zip(boxes, classes):
        draw.rectangle(at(b), outline=COLOURS.get(int(cid), (200, 200, 200)), width=3 if cid in (0, 2) else 1)
    for i, tag, colour in ((target, "T", TARGET_COLOUR), (preferred, "P", PREFERRED_COLOUR)):
        if not 0 <= i < len(boxes) or (tag == "P" and i == target):
            continue
        x0, y0, x1, y1 = at(boxes[i])
        draw.rectangle((x0 - 3, y0 - 3, x1 + 3, y1 + 3), outline=colour, width=3)
        label = f"{tag} #{i}"
        tx, ty = max(0, x0 - 3), max(0, y0 - 16)
        draw.rectangle((tx, ty, tx + 6 * len(label) + 6, ty + 13), fill=(0, 0, 0))
        draw.text((tx + 3, ty + 1), label, fill=colour, font=font)
    return tile


def _caption(s: dict) -> str:
    """The lines under a tile: sample and category, target and preferred with likelihoods, the instruction."""
    tl = "-" if s["target_likelihood"] is None else f"{s['target_likelihood']:.2f}"
    fp = "-" if s["top_fp_likelihood"] is None else f"{s['top_fp_likelihood']:.2f}"
    t_txt = "absent" if s["target"] < 0 else f"#{s['target']} {tl}"
    lines = [f"sample {s['index']}: {s['category']}", f"T {t_txt}   P #{s['top_candidate']}   best other {fp}"]
    return "\n".join(lines + textwrap.wrap(s["instruction"], width=46)[:4])


def _region(focus: list[tuple[float, float, float, float]], aspect: float) -> tuple[float, float, float, float]:
    """A crop around the ``focus`` boxes, padded, with the tile's aspect (width / height), so every tile has
    one size and one scale per tile."""
    x0, y0 = min(b[0] for b in focus), min(b[1] for b in focus)
    x1, y1 = max(b[2] for b in focus), max(b[3] for b in focus)
    pad = 0.35 * max(x1 - x0, y1 - y0, 40)
    cw, ch = x1 - x0 + 2 * pad, y1 - y0 + 2 * pad
    cw, ch = max(cw, ch * aspect), max(ch, cw / aspect)
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    return cx - cw / 2, cy - ch / 2, cx + cw / 2, cy + ch / 2
