"""Colour histograms of candidate crops: for the look-alike test (``mtcm_viz.reliability.lookalikes``, which
compares them) and, as the model configs' ``colour_bins`` ask, as image features a model reads.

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


def crop_histograms(image: np.ndarray, boxes, bins: int = COLOUR_BINS) -> np.ndarray:
    """(n, bins ** 3) histograms, each summing to 1, of the crops ``boxes`` (x, y, w, h in pixels) of
    ``image`` (H, W, 3 uint8), ``bins`` levels per channel; a box with no pixel inside the image gets a uniform
    histogram."""
    h_img, w_img = image.shape[:2]
    out = np.full((len(boxes), bins**3), 1.0 / bins**3)
    for k, box in enumerate(boxes):
        x0, y0, x1, y1 = pixel_box(box, w_img, h_img)
        if x1 <= x0 or y1 <= y0:
            continue
        q = image[y0:y1, x0:x1].reshape(-1, 3).astype(np.int64) * bins // 256
        counts = np.bincount((q[:, 0] * bins + q[:, 1]) * bins + q[:, 2], minlength=bins**3)
        out[k] = counts / counts.sum()
    return out


def scene_histograms(image_path: Path, boxes, bins: int = COLOUR_BINS) -> np.ndarray:
    """``crop_histograms`` of the candidates ``boxes`` of one scene image."""
    from PIL import Image

    with Image.open(image_path) as im:
        rgb = np.asarray(im.convert("RGB"))
    return crop_histograms(rgb, boxes, bins)


def colour_features(scenes, bins: int) -> np.ndarray:
    """(candidates of all ``scenes``, bins ** 3) float32: each candidate's crop histogram, square-rooted (the
    Hellinger map: a bin's share becomes comparable across bins, and a dot product of two is their
    Bhattacharyya coefficient), in the scenes' order; read from the images, a few milliseconds each."""
    rows = [scene_histograms(sc.image_path, [b.as_xywh() for b in sc.candidates], bins) for sc in scenes]
    return np.sqrt(np.concatenate(rows) if rows else np.zeros((0, bins**3))).astype(np.float32)
