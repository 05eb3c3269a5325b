"""Loader for the PFN-PIC layout (Hatori et al., ICRA 2018) and its WRS-VS-style extension.

A data set is a folder with ``{lang}.{split}.jsonl`` files and ``image_file/N.png``. Each line
is one image::

    {"image_file": "1.png", "pcd_file": "1.pcd",
     "objects": [{"bbox": {"x": .., "y": .., "width": .., "height": ..},
                  "dest_box": "tl", "instructions": ["...", ...]}]}

One sample per instruction; the candidates of a sample are all objects of its image.

Sources. PFN-PIC does not annotate the bin an object lies in: it is derived from the box centre
relative to the image centre (tl / tr / bl / br, the four bins of the top view). Optional keys
override it: a per-image ``"sources": [{"name": .., "bbox": {..}}]`` list of named boxes (then an
object lies in the source box that contains its centre, else the nearest), and a per-object
``"source"`` (an index into the sources, or a name). WRS-VS-style scenes use both, plus
``"instruction_tags"`` (a list parallel to ``"instructions"``, each a list of strings) and a
per-image ``"unmatched_instructions"`` list (instructions whose target is not in the scene;
strings, or objects ``{"instruction": .., "tags": [..]}``). Unknown keys are ignored;
``pcd_file`` is never read.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import math
import warnings
from pathlib import Path
from typing import Any, Final

from PIL import Image

from mtcm_viz.data.schema import (
    BIN_NAMES,
    Box,
    Dataset,
    Sample,
    Scene,
    Source,
    bin_sources,
    derive_bin,
    nearest_source,
)
from mtcm_viz.errors import DatasetError, UserError

log = logging.getLogger(__name__)
MAX_INSTRUCTION_CHARS: Final = 2000  # longer instructions are truncated (PFN-PIC's are a sentence)
MAX_IMAGE_PIXELS: Final = 50_000_000  # refuse images whose header claims more (decompression bombs)
BOX_TOLERANCE_PX: Final = 1.0  # boxes may poke this far outside the image (annotation rounding)
SPLITS: Final = ("train", "validation", "test")


class _LineError(Exception):
    """A problem with one line; turned into a DatasetError with file and line."""


def split_path(root: Path, split: str, lang: str) -> Path:
    """The JSONL file of a split: ``ROOT/<lang>.<split>.jsonl``."""
    return Path(root) / f"{lang}.{split}.jsonl"


def available_splits(root: Path, lang: str = "en") -> list[str]:
    """Splits present in a data set folder, in a stable order."""
    found = [p.name[len(lang) + 1 : -len(".jsonl")] for p in Path(root).glob(f"{lang}.*.jsonl")]
    return sorted(found, key=lambda s: (SPLITS.index(s) if s in SPLITS else len(SPLITS), s))


def load_split(
    root: Path | str,
    split: str = "validation",
    *,
    lang: str = "en",
    skip_invalid: bool = False,
) -> Dataset:
    """Load one split; raise DatasetError naming file, line and field for malformed input."""
    root = Path(root)
    if not root.is_dir():
        raise UserError(f"{root}: not a data set folder (expected {lang}.{split}.jsonl inside)")
    path = split_path(root, split, lang)
    if not path.is_file():
        have = ", ".join(available_splits(root, lang)) or "none"
        raise UserError(f"{path}: no such file (splits for --lang {lang} here: {have})")
    raw = path.read_bytes()
    if raw.startswith(b"\xef\xbb\xbf"):
        raw = raw[3:]
    digest = hashlib.sha256(raw)
    scenes: list[Scene] = []
    samples: list[Sample] = []
    skipped: list[str] = []
    image_cache: dict[str, tuple[int, int, str]] = {}
    for lineno, line_bytes in enumerate(raw.split(b"\n"), start=1):
        line_bytes = line_bytes.rstrip(b"\r")
        if not line_bytes.strip():
            continue
        try:
            scene, scene_samples, img_hash = _parse_line(line_bytes, root, image_cache)
        except _LineError as e:
            msg = f"{path}:{lineno}: {e}"
            if not skip_invalid:
                raise DatasetError(msg) from None
            skipped.append(msg)
            continue
        for s in scene_samples:
            s.line = lineno
        scene.image_hash = img_hash
        digest.update(img_hash.encode())
        scenes.append(scene)
        samples.extend(scene_samples)
    if not samples:
        raise DatasetError(f"{path}: no valid samples in this split")
    truncated = 0
    for s in samples:  # no encoder reads more: a 50 MB "instruction" must not reach the tokenizer whole
        if len(s.instruction) > MAX_INSTRUCTION_CHARS:
            s.instruction = s.instruction[:MAX_INSTRUCTION_CHARS]
            truncated += 1
    if truncated:
        first = next(s.line for s in samples if len(s.instruction) == MAX_INSTRUCTION_CHARS)
        log.warning(
            "%s: %d instruction(s) longer than %d characters truncated to that length (first on line %d)",
            path,
            truncated,
            MAX_INSTRUCTION_CHARS,
            first,
        )
    return Dataset(root, split, lang, scenes, samples, skipped, digest.hexdigest()[:16], truncated=truncated)


# --- one line -------------------------------------------------------------------------------


def _parse_line(
    line_bytes: bytes, root: Path, image_cache: dict[str, tuple[int, int, str]]
) -> tuple[Scene, list[Sample], str]:
    try:
        text = line_bytes.decode("utf-8")
    except UnicodeDecodeError as e:
        raise _LineError(f"not valid UTF-8 (byte {e.start})") from None
    try:
        rec = json.loads(text)
    except json.JSONDecodeError as e:
        raise _LineError(f"malformed JSON: {e.msg} at column {e.colno}") from None
    if not isinstance(rec, dict):
        raise _LineError(f"expected a JSON object, got {_kind(rec)}")
    image_file = rec.get("image_file")
    if not isinstance(image_file, str) or not image_file.strip():
        raise _LineError("image_file: missing or not a string")
    if "\x00" in image_file or len(image_file.encode("utf-8", "replace")) > 1024:
        raise _LineError("image_file: not a usable file name (a NUL byte, or longer than 1024 bytes)")
    width, height, img_hash = _check_image(root, image_file, image_cache)
    if "objects" not in rec:
        raise _LineError("missing field 'objects'")
    objects = rec["objects"]
    if not isinstance(objects, list) or not objects:
        raise _LineError("objects: expected a non-empty list")

    if "sources" in rec:
        sources = _parse_sources(rec["sources"], width, height)
        explicit_sources = True
    else:
        sources = bin_sources(width, height)
        explicit_sources = False

    boxes, cand_src, dests, per_obj = _parse_objects(objects, sources, explicit_sources, width, height)
    scene = Scene(image_file, root / "image_file" / image_file, width, height, boxes, cand_src, sources, dests)
    samples: list[Sample] = []
    for k, (instructions, tags) in enumerate(per_obj):
        for text_, tag in zip(instructions, tags):
            samples.append(Sample(scene, text_, k, cand_src[k], dests[k], tag))
    for text_, tag in _parse_unmatched(rec.get("unmatched_instructions")):
        samples.append(Sample(scene, text_, None, None, None, tuple(dict.fromkeys(("absent", *tag)))))
    if not samples:  # an object may be a candidate only ("instructions": []), an image needs one instruction
        raise _LineError("no instruction: every objects[].instructions is empty and none is unmatched")
    return scene, samples, img_hash


def _parse_objects(objects: list, sources, explicit_sources: bool, width: int, height: int):
    """The line's candidates: their boxes, the source each lies in (given, the nearest named source, or the
    bin its centre is in), their destinations, and each one's instructions with their tags."""
    boxes: list[Box] = []
    cand_src: list[int] = []
    dests: list[str | None] = []
    per_obj: list[tuple[list[str], list[tuple[str, ...]]]] = []
    for k, obj in enumerate(objects):
        where = f"objects[{k}]"
        if not isinstance(obj, dict):
            raise _LineError(f"{where}: expected an object, got {_kind(obj)}")
        box = _parse_box(obj.get("bbox"), f"{where}.bbox", width, height)
        boxes.append(box)
        if "source" in obj:
            cand_src.append(_parse_source_ref(obj["source"], sources, f"{where}.source"))
        elif explicit_sources:
            cand_src.append(nearest_source(box, sources))
        else:
            cand_src.append(derive_bin(box, width, height))
        dest = obj.get("dest_box")
        if dest is not None and not isinstance(dest, str):
            raise _LineError(f"{where}.dest_box: expected a string, got {_kind(dest)}")
        dests.append(dest)
        instructions = _parse_instructions(obj.get("instructions"), f"{where}.instructions")
        tags = _parse_tags(obj.get("instruction_tags"), len(instructions), where)
        per_obj.append((instructions, tags))
    return boxes, cand_src, dests, per_obj


def _check_image(root: Path, image_file: str, cache: dict[str, tuple[int, int, str]]) -> tuple[int, int, str]:
    if image_file in cache:
        return cache[image_file]
    rel = Path(image_file)
    if rel.is_absolute() or image_file.startswith(("/", "\\")) or ".." in rel.parts:
        raise _LineError(f"image_file: {image_file!r} leaves the dataset folder (refused)")
    folder = (root / "image_file").resolve()
    path = (folder / rel).resolve()
    if not path.is_relative_to(folder):
        raise _LineError(f"image_file: {image_file!r} leaves the dataset folder (refused)")
    shown = f"image_file/{image_file}"
    if not path.is_file():
        raise _LineError(f"image_file: {shown} does not exist")
    data = path.read_bytes()
    if not data:
        raise _LineError(f"image_file: {shown} is empty")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            with Image.open(io.BytesIO(data)) as im:
                w, h = im.size
                if w * h > MAX_IMAGE_PIXELS:
                    raise _LineError(
                        f"image_file: {shown} claims {w}x{h} pixels, more than the "
                        f"{MAX_IMAGE_PIXELS:,} allowed (decompression bomb?)"
                    )
                im.verify()
    except _LineError:
        raise
    except (Image.DecompressionBombError, Image.DecompressionBombWarning):
        raise _LineError(f"image_file: {shown} claims an enormous size (decompression bomb?)") from None
    except Exception as e:  # PIL raises many types for corrupt files
        raise _LineError(f"image_file: {shown} cannot be read as an image ({type(e).__name__})") from None
    if w < 1 or h < 1:
        raise _LineError(f"image_file: {shown} has no pixels")
    result = (w, h, hashlib.sha256(data).hexdigest())
    cache[image_file] = result
    return result


def _parse_box(raw: Any, where: str, width: int, height: int) -> Box:
    if not isinstance(raw, dict):
        raise _LineError(f"{where}: expected an object with x, y, width, height")
    vals = []
    for key in ("x", "y", "width", "height"):
        if key not in raw:
            raise _LineError(f"{where}.{key}: missing")
        v = raw[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise _LineError(f"{where}.{key}: expected a number, got {_kind(v)}")
        if not math.isfinite(v):
            raise _LineError(f"{where}.{key}: not a finite number ({v})")
        vals.append(float(v))
    x, y, w, h = vals
    if w <= 0 or h <= 0:
        raise _LineError(f"{where}: width and height must be positive, got {w:g} x {h:g}")
    tol = BOX_TOLERANCE_PX
    if x < -tol or y < -tol or x + w > width + tol or y + h > height + tol:
        raise _LineError(f"{where}: box ({x:g}, {y:g}, {w:g}, {h:g}) lies outside the {width}x{height} image")
    return Box(x, y, w, h)


def _parse_sources(raw: Any, width: int, height: int) -> list[Source]:
    if not isinstance(raw, list) or not raw:
        raise _LineError("sources: expected a non-empty list of {name, bbox}")
    out = []
    for k, s in enumerate(raw):
        if not isinstance(s, dict) or not isinstance(s.get("name"), str):
            raise _LineError(f"sources[{k}].name: missing or not a string")
        out.append(Source(s["name"], _parse_box(s.get("bbox"), f"sources[{k}].bbox", width, height)))
    return out


def _parse_source_ref(raw: Any, sources: list[Source], where: str) -> int:
    if isinstance(raw, bool):
        raise _LineError(f"{where}: expected an index or a name, got {_kind(raw)}")
    if isinstance(raw, int):
        if not 0 <= raw < len(sources):
            raise _LineError(f"{where}: index {raw} out of range (scene has {len(sources)} sources)")
        return raw
    if isinstance(raw, str):
        names = [s.name for s in sources]
        if raw in names:
            return names.index(raw)
        if raw in BIN_NAMES and len(sources) == 4:
            return BIN_NAMES.index(raw)
        raise _LineError(f"{where}: unknown source {raw!r} (sources: {', '.join(names)})")
    raise _LineError(f"{where}: expected an index or a name, got {_kind(raw)}")


def _parse_instructions(raw: Any, where: str) -> list[str]:
    if raw is None:
        raise _LineError(f"{where}: missing")
    if not isinstance(raw, list):
        raise _LineError(f"{where}: expected a list of strings, got {_kind(raw)}")
    for k, t in enumerate(raw):
        if not isinstance(t, str):
            raise _LineError(f"{where}[{k}]: expected a string, got {_kind(t)}")
        if not t.strip():
            raise _LineError(f"{where}[{k}]: empty instruction")
    return [t.strip() for t in raw]


def _parse_tags(raw: Any, n: int, where: str) -> list[tuple[str, ...]]:
    if raw is None:
        return [()] * n
    if not isinstance(raw, list) or len(raw) != n:
        raise _LineError(f"{where}.instruction_tags: expected a list of {n} tag lists (one per instruction)")
    out = []
    for k, tags in enumerate(raw):
        if not isinstance(tags, list) or not all(isinstance(t, str) for t in tags):
            raise _LineError(f"{where}.instruction_tags[{k}]: expected a list of strings")
        out.append(tuple(tags))
    return out


def _parse_unmatched(raw: Any) -> list[tuple[str, tuple[str, ...]]]:
    if raw is None:
        return []
    if not isinstance(raw, list):
        raise _LineError(f"unmatched_instructions: expected a list, got {_kind(raw)}")
    out = []
    for k, item in enumerate(raw):
        where = f"unmatched_instructions[{k}]"
        if isinstance(item, str):
            text, tags = item, ()
        elif isinstance(item, dict) and isinstance(item.get("instruction"), str):
            text, tags_raw = item["instruction"], item.get("tags", [])
            if not isinstance(tags_raw, list) or not all(isinstance(t, str) for t in tags_raw):
                raise _LineError(f"{where}.tags: expected a list of strings")
            tags = tuple(tags_raw)
        else:
            raise _LineError(f"{where}: expected a string or {{instruction, tags}}, got {_kind(item)}")
        if not text.strip():
            raise _LineError(f"{where}: empty instruction")
        out.append((text.strip(), tags))
    return out


def _kind(v: Any) -> str:
    if v is None:
        return "null"
    return {
        bool: "a boolean",
        int: "a number",
        float: "a number",
        str: "a string",
        list: "a list",
        dict: "an object",
    }.get(type(v), type(v).__name__)
