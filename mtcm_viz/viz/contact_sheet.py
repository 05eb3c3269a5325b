"""A contact sheet of a predict recording's most confident errors: one PNG grid, no viewer needed.

Each tile: the scene cropped around the annotated and the preferred candidate, every candidate's box
in the recording's TP / FP / TN / FN colours (likely ones thick), then the instruction, the category
and the likelihoods. Read from the recording alone (images and boxes latest-at each sample's step).
"""

from __future__ import annotations

import io
import textwrap
from pathlib import Path
from typing import Final

import numpy as np

from mtcm_viz.errors import UserError
from mtcm_viz.io import atomic_path
from mtcm_viz.triage import CATEGORIES, ERROR_CATEGORIES
from mtcm_viz.viz import schema
from mtcm_viz.viz.readback import read_run

COLOURS: Final = {0: (0, 255, 0), 1: (0, 110, 40), 2: (255, 40, 40), 3: (140, 0, 0)}  # TP TN FP FN (predict_log)
TILE: Final = (300, 200)  # scene part of a tile, pixels
TEXT_H: Final = 92  # caption height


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

    rec = read_run(recording)
    chosen = pick(rec.samples, category, n)
    if not chosen:
        raise UserError(f"{recording}: no {category or 'error'} samples to put on a sheet")
    from rerun.chunk import RrdReader

    store = RrdReader(recording).stream().collect()
    table = store.reader(
        index=schema.TIMELINE,
        contents=[f"/{schema.SCENE_IMAGE}", f"/{schema.CANDIDATES}"],
        fill_latest_at=True,
        using_index_values=np.array(sorted(s["step"] for s in chosen), dtype=np.int64),
    ).to_arrow_table()
    by_step = {r[schema.TIMELINE]: r for r in table.to_pylist()}
    font = ImageFont.load_default()
    w, h = TILE
    rows = (len(chosen) + cols - 1) // cols
    sheet = Image.new("RGB", (cols * w, rows * (h + TEXT_H)), (24, 24, 24))
    for k, s in enumerate(chosen):
        r = by_step.get(s["step"], {})
        blob = r.get(f"/{schema.SCENE_IMAGE}:EncodedImage:blob")
        centers = r.get(f"/{schema.CANDIDATES}:Boxes2D:centers") or []
        halves = r.get(f"/{schema.CANDIDATES}:Boxes2D:half_sizes") or []
        classes = r.get(f"/{schema.CANDIDATES}:Boxes2D:class_ids") or []
        if not blob:
            raise UserError(f"{recording}: no scene image logged at step {s['step']}")
        img = Image.open(io.BytesIO(bytes(blob[0]))).convert("RGB")
        draw = ImageDraw.Draw(img)
        boxes = [(c[0] - hs[0], c[1] - hs[1], c[0] + hs[0], c[1] + hs[1]) for c, hs in zip(centers, halves)]
        for b, cid in zip(boxes, classes):
            draw.rectangle(b, outline=COLOURS.get(int(cid), (200, 200, 200)), width=4 if cid in (0, 2) else 1)
        focus = [boxes[i] for i in {s["target"], s["top_candidate"]} if 0 <= i < len(boxes)] or boxes
        x0, y0 = min(b[0] for b in focus), min(b[1] for b in focus)
        x1, y1 = max(b[2] for b in focus), max(b[3] for b in focus)
        pad = 0.35 * max(x1 - x0, y1 - y0, 40)
        crop = img.crop((max(0, x0 - pad), max(0, y0 - pad), min(img.width, x1 + pad), min(img.height, y1 + pad)))
        scale = min(w / crop.width, h / crop.height)  # fill the tile, up or down
        crop = crop.resize((max(1, int(crop.width * scale)), max(1, int(crop.height * scale))))
        ox, oy = (k % cols) * w, (k // cols) * (h + TEXT_H)
        sheet.paste(crop, (ox + (w - crop.width) // 2, oy + (h - crop.height) // 2))
        tl = "-" if s["target_likelihood"] is None else f"{s['target_likelihood']:.2f}"
        fp = "-" if s["top_fp_likelihood"] is None else f"{s['top_fp_likelihood']:.2f}"
        lines = [f"#{s['index']} {s['category']}", f"target {tl}  best other {fp}"]
        lines += textwrap.wrap(s["instruction"], width=46)[:4]
        ImageDraw.Draw(sheet).multiline_text((ox + 6, oy + h + 4), "\n".join(lines), fill=(235, 235, 235), font=font)
    with atomic_path(out) as tmp:
        sheet.save(tmp, format="PNG")
    return len(chosen)
