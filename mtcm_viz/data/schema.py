"""The one dataset model: scenes with candidate boxes and source boxes, samples with instructions."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

BIN_NAMES: tuple[str, ...] = ("tl", "tr", "bl", "br")
BIN_LABELS: dict[str, str] = {
    "tl": "top left box",
    "tr": "top right box",
    "bl": "bottom left box",
    "br": "bottom right box",
}


@dataclass(frozen=True)
class Box:
    """An axis-aligned box in pixels: top-left corner (x, y), width w, height h."""

    x: float
    y: float
    w: float
    h: float

    @property
    def center(self) -> tuple[float, float]:
        return (self.x + self.w / 2.0, self.y + self.h / 2.0)

    def contains(self, px: float, py: float) -> bool:
        return self.x <= px <= self.x + self.w and self.y <= py <= self.y + self.h

    def as_xywh(self) -> list[float]:
        return [self.x, self.y, self.w, self.h]


@dataclass(frozen=True)
class Source:
    """A source candidate: a bin, a shelf, a table, with its name and its box."""

    name: str
    box: Box


IMAGE_KEY = 16  # hex digits of an image's sha256 a checkpoint stores per training image (overlap checks)


@dataclass
class Scene:
    """One image with its candidate objects and its source candidates."""

    scene_id: str  # the image file name relative to image_file/, e.g. "12.png"
    image_path: Path
    width: int
    height: int
    candidates: list[Box]
    candidate_sources: list[int]  # index into `sources` for each candidate
    sources: list[Source]
    destinations: list[str | None] = field(default_factory=list)
    image_hash: str = ""  # sha256 of the image file's bytes (the loader's; what tells two splits share an image)

    @property
    def n_candidates(self) -> int:
        return len(self.candidates)

    def x_rel(self) -> np.ndarray:
        """Relational features [x/W, y/H, w/W, h/H, wh/(WH)] per candidate (paper §IV-B)."""
        return x_rel(self.candidates, self.width, self.height)


@dataclass
class Sample:
    """One instruction about one scene."""

    scene: Scene
    instruction: str
    target: int | None  # candidate index, None when the target is absent from the scene
    target_source: int | None  # source index of the target (None when absent)
    destination: str | None = None
    tags: tuple[str, ...] = ()
    line: int = 0  # line of the JSONL file the sample came from (for messages)


@dataclass
class Dataset:
    """One split of a data set."""

    root: Path
    split: str
    lang: str
    scenes: list[Scene]
    samples: list[Sample]
    skipped: list[str] = field(default_factory=list)  # messages of skipped lines (--skip-invalid)
    content_hash: str = ""
    truncated: int = 0  # instructions cut to MAX_INSTRUCTION_CHARS at load time

    def subset(self, samples: list[Sample], content_hash: str) -> Dataset:
        """These samples of the split and the scenes they use, in the split's order, under ``content_hash``."""
        keep = {id(s.scene) for s in samples}
        scenes = [sc for sc in self.scenes if id(sc) in keep]
        return Dataset(self.root, self.split, self.lang, scenes, samples, self.skipped, content_hash)


def x_rel(boxes: list[Box], width: float, height: float) -> np.ndarray:
    """Relational features [x/W, y/H, w/W, h/H, wh/(WH)] for a list of boxes, shape (N, 5)."""
    out = np.zeros((len(boxes), 5), dtype=np.float32)
    for i, b in enumerate(boxes):
        out[i] = (b.x / width, b.y / height, b.w / width, b.h / height, b.w * b.h / (width * height))
    return out


def bin_sources(width: int, height: int) -> list[Source]:
    """The four PFN-PIC bins as sources: the image quadrants tl, tr, bl, br."""
    hw, hh = width / 2.0, height / 2.0
    return [
        Source("tl", Box(0.0, 0.0, hw, hh)),
        Source("tr", Box(hw, 0.0, width - hw, hh)),
        Source("bl", Box(0.0, hh, hw, height - hh)),
        Source("br", Box(hw, hh, width - hw, height - hh)),
    ]


def derive_bin(box: Box, width: int, height: int) -> int:
    """Source of a PFN-PIC object: the quadrant (tl=0, tr=1, bl=2, br=3) of its box centre.

    PFN-PIC does not annotate the bin an object lies in; the four bins fill the four quadrants
    of the top-view image, so the box centre relative to the image centre gives it.
    """
    cx, cy = box.center
    right = cx >= width / 2.0
    bottom = cy >= height / 2.0
    return (2 if bottom else 0) + (1 if right else 0)


def nearest_source(box: Box, sources: list[Source]) -> int:
    """Index of the source whose box contains the candidate's centre, else the nearest one."""
    cx, cy = box.center
    best, best_d = 0, float("inf")
    for k, s in enumerate(sources):
        if s.box.contains(cx, cy):
            return k
        sx, sy = s.box.center
        d = (sx - cx) ** 2 + (sy - cy) ** 2
        if d < best_d:
            best, best_d = k, d
    return best
