"""Extract text and image features once per (data set content, encoder config); cache as safetensors."""

from __future__ import annotations

import hashlib
import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Final

import numpy as np
import torch

from mtcm_model.modeling_common import token_features
from mtcm_viz.data.schema import Dataset
from mtcm_viz.features.encoders import (
    IMAGE_ENCODERS,
    EncoderSpec,
    load_image_encoder,
    load_text_encoder,
)
from mtcm_viz.io import atomic_path

log = logging.getLogger(__name__)
CACHE_VERSION: Final = 2
Progress = Callable[[int], None]
ProgressFactory = Callable[[str, int], Progress]  # (description, total) -> advance(n)


def default_cache_dir() -> Path:
    """``$MTCM_VIZ_CACHE`` or ``~/.cache/mtcm-viz``."""
    return Path(os.environ.get("MTCM_VIZ_CACHE", Path.home() / ".cache" / "mtcm-viz"))


@dataclass
class Features:
    """Per-sample text features and per-candidate / per-source image features of one split."""

    key: str
    spec: EncoderSpec
    text: list[torch.Tensor] | None  # per sample (T_i, D) float32; None for word-level text
    img: torch.Tensor  # (N_candidates_total, D_img), scenes in dataset order
    src_img: torch.Tensor  # (N_sources_total, D_img)
    cand_offset: np.ndarray  # (n_scenes + 1,) start of each scene's candidates in `img`
    src_offset: np.ndarray  # (n_scenes + 1,)

    @property
    def text_dim(self) -> int:
        return int(self.text[0].shape[-1]) if self.text else 0

    @property
    def img_dim(self) -> int:
        return int(self.img.shape[-1])


def cache_key(ds: Dataset, spec: EncoderSpec, with_text: bool = True) -> str:
    """A hash of the data set's content, the split and the encoder config."""
    blob = json.dumps(
        {
            "v": CACHE_VERSION,
            "data": ds.content_hash,
            "split": ds.split,
            "lang": ds.lang,
            "n": len(ds.samples),
            "spec": spec.to_dict(),
            "text": with_text,
        },
        sort_keys=True,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:24]


def cache_path(ds: Dataset, spec: EncoderSpec, *, cache_dir: Path | None = None, with_text: bool = True) -> Path:
    """Where the features of a split under an encoder config are cached."""
    return (cache_dir or default_cache_dir()) / "features" / f"{cache_key(ds, spec, with_text)}.safetensors"


def get_features(
    ds: Dataset,
    spec: EncoderSpec,
    *,
    cache_dir: Path | None = None,
    device: str = "cpu",
    batch_size: int = 64,
    progress: ProgressFactory | None = None,
    use_cache: bool = True,
    with_text: bool = True,
) -> Features:
    """Features of a split: from the cache when the data and encoders are unchanged, else computed.

    ``with_text=False`` skips the text features (when the text encoder is fine-tuned).
    """
    from safetensors.torch import load_file, save_file

    key = cache_key(ds, spec, with_text)
    path = cache_path(ds, spec, cache_dir=cache_dir, with_text=with_text)
    if use_cache and path.is_file():
        try:
            from safetensors import safe_open

            with safe_open(str(path), framework="pt") as f:
                stored = (f.metadata() or {}).get("sha256")
            tensors = load_file(path)
            if stored != _digest(tensors):  # changed in place (same size, other values), or written before sums
                raise ValueError("its checksum does not match its contents")
            return _unpack(key, spec, tensors)
        except Exception as e:  # a torn, damaged or foreign file: recompute
            log.warning("ignoring feature cache %s (%s): recomputing", path, e)
    text = (
        None
        if spec.text_encoder == "word" or not with_text
        else extract_text(
            [s.instruction for s in ds.samples],
            spec,
            device=device,
            batch_size=batch_size,
            progress=progress("text features", len(ds.samples)) if progress else None,
        )
    )
    img, src_img, cand_off, src_off = extract_images(
        ds,
        spec.image_encoder,
        device=device,
        batch_size=batch_size,
        progress=progress("image features", sum(s.n_candidates + len(s.sources) for s in ds.scenes))
        if progress
        else None,
    )
    packed = _pack(Features(key, spec, text, img, src_img, cand_off, src_off))
    if use_cache:
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(path) as tmp:
            meta = {"spec": json.dumps(spec.to_dict()), "key": key, "sha256": _digest(packed)}
            save_file(packed, str(tmp), metadata=meta)
    return _unpack(key, spec, packed)  # the cache's float16 values: a cold run sees what a warm one reads


def _digest(tensors: dict[str, torch.Tensor]) -> str:
    """sha256 over every tensor's name, dtype, shape and bytes, in name order: what the cache file must hold."""
    h = hashlib.sha256()
    for k in sorted(tensors):
        t = tensors[k].contiguous()
        h.update(f"{k}:{t.dtype}:{tuple(t.shape)};".encode())
        h.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def _pack(f: Features) -> dict[str, torch.Tensor]:
    out = {
        "img": f.img.half().contiguous(),
        "src_img": f.src_img.half().contiguous(),
        "cand_offset": torch.from_numpy(f.cand_offset),
        "src_offset": torch.from_numpy(f.src_offset),
    }
    if f.text is not None:
        lens = torch.tensor([0] + [t.shape[0] for t in f.text])
        out["text_flat"] = torch.cat(f.text).half().contiguous()
        out["text_offset"] = torch.cumsum(lens, 0)
    return out


def _unpack(key: str, spec: EncoderSpec, t: dict[str, torch.Tensor]) -> Features:
    text = None
    if "text_flat" in t:
        flat, off = t["text_flat"].float(), t["text_offset"].tolist()
        text = [flat[off[i] : off[i + 1]] for i in range(len(off) - 1)]
    return Features(
        key, spec, text, t["img"].float(), t["src_img"].float(), t["cand_offset"].numpy(), t["src_offset"].numpy()
    )


# --- text -------------------------------------------------------------------------------------


def extract_text(
    texts: list[str], spec: EncoderSpec, *, device: str = "cpu", batch_size: int = 64, progress: Progress | None = None
) -> list[torch.Tensor]:
    """Token features per text, (T_i, D): contextual last hidden states or input embeddings."""
    tok, model = load_text_encoder(spec.text_encoder)
    model.to(device)
    order = sorted(range(len(texts)), key=lambda i: len(texts[i]))  # similar lengths batch together
    out: list[torch.Tensor | None] = [None] * len(texts)
    with torch.inference_mode():
        for start in range(0, len(order), batch_size):
            idx = order[start : start + batch_size]
            enc = tok(
                [texts[i] for i in idx], padding=True, truncation=True, max_length=spec.max_tokens, return_tensors="pt"
            ).to(device)
            hidden = token_features(model, enc["input_ids"], enc["attention_mask"], spec.text_layer)  # (B, T, D)
            lens = enc["attention_mask"].sum(-1).tolist()
            for row, i in enumerate(idx):
                out[i] = hidden[row, : lens[row]].float().cpu().clone()
            if progress:
                progress(len(idx))
    return out  # type: ignore[return-value]


# --- images -----------------------------------------------------------------------------------


def pixel_box(box, width: int, height: int) -> tuple[int, int, int, int]:
    """The whole pixels (x0, y0, x1, y1) an xywh box covers, clipped to a ``width`` x ``height`` image (empty
    when the box lies outside it: x1 <= x0 or y1 <= y0)."""
    x, y, w, h = box
    x0, y0 = max(int(np.floor(x)), 0), max(int(np.floor(y)), 0)
    return x0, y0, min(int(np.ceil(x + w)), width), min(int(np.ceil(y + h)), height)


def crops_of(image, boxes: list[list[float]], size: int) -> np.ndarray:
    """(N, size, size, 3) uint8 crops of xywh boxes, resized (bilinear)."""
    from PIL import Image

    out = np.empty((len(boxes), size, size, 3), dtype=np.uint8)
    for k, box in enumerate(boxes):
        x0, y0, x1, y1 = pixel_box(box, image.width, image.height)
        x1, y1 = max(x1, x0 + 1), max(y1, y0 + 1)
        out[k] = np.asarray(image.crop((x0, y0, x1, y1)).resize((size, size), Image.BILINEAR))
    return out


def extract_images(
    ds: Dataset, encoder: str, *, device: str = "cpu", batch_size: int = 64, progress: Progress | None = None
):
    """CNN features of every candidate crop and every source crop, batched across scenes; never more
    than ``batch_size`` crops in memory at once (a scene with thousands of objects included)."""
    from PIL import Image

    enc = IMAGE_ENCODERS[encoder]
    net = load_image_encoder(encoder).to(device)
    mean = torch.tensor(enc.mean, device=device).view(1, 3, 1, 1)
    std = torch.tensor(enc.std, device=device).view(1, 3, 1, 1)
    pending: list[np.ndarray] = []
    feats: list[torch.Tensor] = []
    n_pending = 0

    def flush() -> None:
        nonlocal n_pending
        if not pending:
            return
        x = torch.from_numpy(np.concatenate(pending)).to(device).permute(0, 3, 1, 2).float() / 255.0
        with torch.inference_mode():
            feats.append(net((x - mean) / std).float().cpu())  # (B <= batch_size, D_img)
        if progress:
            progress(n_pending)
        pending.clear()
        n_pending = 0

    cand_rows: list[int] = []  # rows of the interleaved output [scene0 cands, scene0 sources, ...]
    src_rows: list[int] = []
    row = 0
    for sc in ds.scenes:  # each image decoded once: its candidate crops, then its source crops
        with Image.open(sc.image_path) as im:
            rgb = im.convert("RGB")
        boxes = [b.as_xywh() for b in sc.candidates] + [s.box.as_xywh() for s in sc.sources]
        cand_rows.extend(range(row, row + sc.n_candidates))
        src_rows.extend(range(row + sc.n_candidates, row + len(boxes)))
        row += len(boxes)
        k = 0
        while k < len(boxes):  # crops of this image, as many as fill the batch
            take = boxes[k : k + batch_size - n_pending]
            pending.append(crops_of(rgb, take, enc.size))
            n_pending += len(take)
            k += len(take)
            if n_pending >= batch_size:
                flush()
    flush()
    allf = torch.cat(feats)
    cand_off = np.cumsum([0] + [sc.n_candidates for sc in ds.scenes]).astype(np.int64)
    src_off = np.cumsum([0] + [len(sc.sources) for sc in ds.scenes]).astype(np.int64)
    return allf[cand_rows], allf[src_rows], cand_off, src_off


# --- the `features extract` job ---------------------------------------------------------------


@dataclass
class Extracted:
    """One split's features, cached: what `features extract` reports."""

    split: str
    instructions: int
    candidates: int
    path: Path
    seconds: float


def extract_splits(
    data: Path,
    spec: EncoderSpec,
    *,
    splits: list[str] | None = None,
    lang: str = "en",
    device: str = "cpu",
    batch_size: int = 64,
    cache_dir: Path | None = None,
    progress: ProgressFactory | None = None,
) -> list[Extracted]:
    """Extract and cache the features of each split of DATA (all present splits by default)."""
    import time

    from mtcm_viz.data import load_split
    from mtcm_viz.data.pfnpic import available_splits
    from mtcm_viz.errors import UserError

    chosen = splits or available_splits(data, lang)
    if not chosen:
        raise UserError(f"{data}: no {lang}.*.jsonl files")
    done = []
    for split in chosen:
        ds = load_split(data, split, lang=lang)
        t0 = time.perf_counter()
        prefixed = (lambda desc, total, _s=split: progress(f"{_s}: {desc}", total)) if progress else None
        get_features(ds, spec, cache_dir=cache_dir, device=device, batch_size=batch_size, progress=prefixed)
        done.append(
            Extracted(
                split,
                len(ds.samples),
                sum(sc.n_candidates for sc in ds.scenes),
                cache_path(ds, spec, cache_dir=cache_dir),
                time.perf_counter() - t0,
            )
        )
    return done
