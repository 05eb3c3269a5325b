"""Colour histograms of candidate crops, for the look-alike test (``mtcm_viz.reliability.lookalikes``, which
compares them).

The pretrained image encoders see a kind's shape better than its colour: to them a red cup and a blue cup are
close. A coarse RGB histogram of each crop (``COLOUR_BINS`` levels per channel: robust to lighting and to the
few background pixels a box holds) says what they miss. Read from the scene's image when asked, never trained.
"""

from __future__ import annotations

from pathlib import Path
from typing import Final

import numpy as np

from mtcm_viz.features.cache import pixel_box

COLOUR_BINS: Final = 4  # levels per channel: a 64-bin RGB histogram


def crop_histograms(image: np.ndarray, boxes) -> np.ndarray:
    """(n, COLOUR_BINS ** 3) histograms, each summing to 1, of the crops ``boxes`` (x, y, w, h in pixels) of
    ``image`` (H, W, 3 uint8); a box with no pixel inside the image gets a uniform histogram."""
    h_img, w_img = image.shape[:2]
    out = np.full((len(boxes), COLOUR_BINS**3), 1.0 / COLOUR_BINS**3)
    for k, box in enumerate(boxes):
        x0, y0, x1, y1 = pixel_box(box, w_img, h_img)
        if x1 <= x0 or y1 <= y0:
            continue
        q = image[y0:y1, x0:x1].reshape(-1, 3).astype(np.int64) * COLOUR_BINS // 256
        counts = np.bincount((q[:, 0] * COLOUR_BINS + q[:, 1]) * COLOUR_BINS + q[:, 2], minlength=COLOUR_BINS**3)
        out[k] = counts / counts.sum()
    return out


def scene_histograms(image_path: Path, boxes) -> np.ndarray:
    """``crop_histograms`` of the candidates ``boxes`` of one scene image."""
    from PIL import Image

    with Image.open(image_path) as im:
        rgb = np.asarray(im.convert("RGB"))
    return crop_histograms(rgb, boxes)
