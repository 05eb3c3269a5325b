"""Checkpoints: a folder with model.safetensors + config.json (+ optimizer state). Never pickle.

config.json (format 2) holds the model type, its architecture config, the TrainConfig, the preset
name, the encoders and provenance. Format-1 files (one flat config for every model, before the
per-model configs) are migrated on read.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import logging
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import torch

from mtcm_model import ModelConfig, TrainConfig, build_model, config_class
from mtcm_viz.errors import UserError
from mtcm_viz.features.encoders import EncoderSpec
from mtcm_viz.io import CONFIG_FILE, MODEL_FILE, OPTIM_FILE, atomic_path, write_text_atomic
from mtcm_viz.reliability.calibration import Calibration

log = logging.getLogger(__name__)
FORMAT: Final = "mtcm-viz-checkpoint/2"
FORMAT_V1: Final = "mtcm-viz-checkpoint/1"
PICKLE_SUFFIXES: Final = (".pt", ".pth", ".pkl", ".pickle", ".bin", ".ckpt", ".tar")
MAX_PARAMETERS: Final = 500_000_000  # values in model.safetensors (2 GB of float32; bert-large fine-tuned with
# the paper's MTCM-GAN is 0.42e9): larger is refused, and so is more than a quarter of this machine's memory


def max_parameters() -> int:
    """The most values a checkpoint may hold here: MAX_PARAMETERS, or what a quarter of the machine's
    memory holds as float32 when that is less (loading briefly needs about twice the weights)."""
    try:
        ram = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return MAX_PARAMETERS
    return min(MAX_PARAMETERS, ram // 16)


@dataclass
class Checkpoint:
    """A run folder's configs and provenance; ``build()`` gives the trained model."""

    path: Path
    model_config: ModelConfig
    train_config: TrainConfig
    preset: str
    encoders: EncoderSpec
    source_context: bool
    vocab: dict[str, int] | None
    info: dict[str, Any] = field(default_factory=dict)  # epoch, seed, data hashes, history
    calibration: Calibration | None = None  # fitted on the calibration split carved from training
    files: dict[str, str] = field(default_factory=dict)  # file name -> sha256 of the weights written with it

    @property
    def model_type(self) -> str:
        return self.model_config.model_type

    def with_info(self, **info: Any) -> Checkpoint:
        return dataclasses.replace(self, info={**self.info, **info})

    def load_weights(self, model: torch.nn.Module) -> torch.nn.Module:
        """Load model.safetensors into ``model`` (strict); a one-line error when they do not fit."""
        from safetensors.torch import load_file

        self.verify(MODEL_FILE)
        state = load_file(str(self.path / MODEL_FILE), device="cpu")
        for name, t in state.items():
            if t.is_floating_point() and not bool(torch.isfinite(t).all()):
                raise UserError(f"{self.path / MODEL_FILE}: {name} holds NaN or infinite values; refused")
        try:
            model.load_state_dict(state, strict=True)
        except RuntimeError as e:
            first = str(e).splitlines()[0]
            raise UserError(f"{self.path / MODEL_FILE}: weights do not fit its config.json ({first})") from None
        return model

    def check_header(self) -> None:
        """The config's model, built on the meta device (no memory), against the names and shapes in the
        safetensors header (no data read): a one-line error before anything large is allocated."""
        from safetensors import safe_open

        file = self.path / MODEL_FILE
        with safe_open(str(file), framework="pt") as f:
            header = {k: tuple(f.get_slice(k).get_shape()) for k in f.keys()}
        n = sum(math.prod(s) for s in header.values())
        cap = max_parameters()
        if n > cap:
            raise UserError(
                f"{file}: holds {n:,} values, more than the {cap:,} a checkpoint may have on this machine "
                f"(at most {MAX_PARAMETERS:,}, and a quarter of its memory)"
            )
        st = file.stat()
        if st.st_size > 64 << 20 and st.st_blocks * 512 < st.st_size // 8:  # holes: a written checkpoint has none
            raise UserError(
                f"{file}: {st.st_size:,} bytes long but only {st.st_blocks * 512:,} stored on disk (a sparse "
                "file, not written by train); refused"
            )
        if self.model_config.backbone_config.text_finetune:
            return  # the fine-tuned encoder's architecture comes from its own config: checked on load
        try:
            with torch.device("meta"):
                meta_model = build_model(self.model_config)
            want = {k: tuple(v.shape) for k, v in meta_model.state_dict().items()}
        except (ValueError, TypeError, RuntimeError) as e:
            raise UserError(f"{self.path / CONFIG_FILE}: model_config does not describe a model ({e})") from None
        migrate = getattr(meta_model, "migrate_key", None)
        if migrate is not None:
            header = {migrate(k): s for k, s in header.items()}
        for k in sorted(set(want) | set(header)):
            if want.get(k) != header.get(k):
                what = "missing" if k not in header else "unexpected" if k not in want else f"shape {header[k]}"
                raise UserError(
                    f"{file}: {k} is {what}, but {CONFIG_FILE} describes "
                    f"{want[k] if k in want else 'no such tensor'}: the weights do not fit the config"
                )

    def build(self, device: str = "cpu") -> torch.nn.Module:
        """The model with its trained weights, in eval mode (the header is checked first)."""
        self.check_header()
        model = build_model(self.model_config)
        if self.model_config.backbone_config.text_finetune:  # the fine-tuned encoder's architecture first
            from mtcm_viz.features.encoders import load_text_encoder

            model.attach_text_encoder(copy.deepcopy(load_text_encoder(self.encoders.text_encoder)[1]))
        return self.load_weights(model).to(device).eval()

    def to_json(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "model_type": self.model_type,
            "preset": self.preset,
            "model_config": self.model_config.to_dict(),
            "train_config": self.train_config.to_dict(),
            "encoders": self.encoders.to_dict(),
            "source_context": self.source_context,
            "vocab": self.vocab,
            "info": self.info,
            "calibration": self.calibration.to_dict() if self.calibration is not None else None,
            "files": self.files,
        }

    def verify(self, name: str) -> None:
        """A one-line error unless ``name`` is the file written with this config.json (no torn run folder)."""
        want = self.files.get(name)
        if want is not None and file_sha256(self.path / name) != want:
            raise UserError(
                f"{self.path / name}: does not match {CONFIG_FILE} (a write of this run folder was interrupted "
                f"between its files); retrain, or resume from a complete run folder"
            )


def file_sha256(path: Path) -> str:
    """The sha256 of a file, read in 1 MiB blocks."""
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _check_safetensors(path: Path) -> None:
    from safetensors import safe_open

    head, size = b"", 0
    if path.is_file():
        size = path.stat().st_size
        with open(path, "rb") as f:  # 9 bytes, not the whole file
            head = f.read(9)
    # safetensors: a little-endian u64 header length, then the JSON header's "{"; a header length whose low byte
    # is 0x80 or "PK" is still safetensors, so the pickle / zip markers count only when that shape is absent
    shaped = len(head) == 9 and head[8:9] == b"{" and 8 + int.from_bytes(head[:8], "little") <= size
    if not shaped and (head[:1] == b"\x80" or head[:2] == b"PK"):  # a pickle protocol marker or a zip (torch.save)
        raise UserError(f"{path}: is a pickle / torch.save file, not safetensors; refused (never unpickled)")
    try:
        with safe_open(str(path), framework="pt") as f:
            list(f.keys())
    except Exception:
        raise UserError(f"{path}: not a valid safetensors file; refused") from None


def load_checkpoint(path: Path | str) -> Checkpoint:
    """Open a checkpoint folder (or its model.safetensors); refuse pickles without reading them."""
    path = Path(path)
    if path.suffix.lower() in PICKLE_SUFFIXES:
        raise UserError(
            f"{path}: {path.suffix} checkpoints are pickles and are refused; an mtcm-viz "
            f"checkpoint is a folder with {MODEL_FILE} and {CONFIG_FILE}"
        )
    if path.is_file() and path.name.endswith(".safetensors"):
        path = path.parent
    if not path.is_dir():
        raise UserError(f"{path}: no such checkpoint folder")
    cfg_path, model_path = path / CONFIG_FILE, path / MODEL_FILE
    if not model_path.is_file():
        pickles = sorted(p.name for p in path.iterdir() if p.suffix.lower() in PICKLE_SUFFIXES)
        hint = f" (found {', '.join(pickles)}: pickles are refused)" if pickles else ""
        raise UserError(f"{path}: no {MODEL_FILE}{hint}")
    if not cfg_path.is_file():
        raise UserError(f"{path}: no {CONFIG_FILE}")
    _check_safetensors(model_path)
    try:
        meta = json.loads(cfg_path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise UserError(f"{cfg_path}: not valid JSON ({e})") from None
    return checkpoint_from_json(meta, path, where=cfg_path)


def checkpoint_from_json(meta: Any, path: Path, *, where: Path | str) -> Checkpoint:
    """The Checkpoint that a config.json describes (format 1 migrated); one-line errors."""
    if isinstance(meta, dict) and meta.get("format") == FORMAT_V1:
        try:
            meta = migrate_v1(meta)
        except (KeyError, TypeError, AttributeError) as e:
            raise UserError(f"{where}: model_config: cannot migrate a format-1 config ({e})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise UserError(f"{where}: not an mtcm-viz checkpoint config (expected format {FORMAT!r})")
    try:
        cfg = config_class(meta["model_type"]).from_dict(meta["model_config"])
        train = TrainConfig.from_dict({"stop_share": 0.0, **meta["train_config"]})  # before it: one split
        spec = EncoderSpec(**meta["encoders"])
        cal = Calibration.from_dict(meta["calibration"]) if meta.get("calibration") is not None else None
    except (KeyError, TypeError, ValueError) as e:
        raise UserError(f"{where}: model_config / train_config / encoders / calibration: {e}") from None
    if meta.get("calibration") == {}:
        log.warning("%s: calibration is empty: identity (no Platt scaling), threshold %.1f", where, cal.threshold)
    info = meta.get("info", {})
    problem = _info_problem(info, train)
    if problem:
        raise UserError(f"{where}: info.{problem}")
    return Checkpoint(
        path,
        cfg,
        train,
        str(meta.get("preset", "")),
        spec,
        bool(meta.get("source_context", False)),
        meta.get("vocab"),
        info,
        cal,
        files=meta.get("files") if isinstance(meta.get("files"), dict) else {},
    )


def _info_problem(info: Any, train: TrainConfig) -> str | None:
    """What is wrong with a checkpoint's ``info`` (training provenance), or None."""
    if not isinstance(info, dict):
        return f"expected an object, got {type(info).__name__}"
    integer = lambda v: isinstance(v, int) and not isinstance(v, bool)
    for k in ("epoch", "seed", "stopped_early"):
        if k in info and info[k] is not None and not (integer(info[k]) and info[k] >= 0):
            return f"{k}: expected a non-negative integer, got {info[k]!r}"
    if integer(info.get("epoch")) and info["epoch"] > max(train.epochs, 0) + 10**6:
        return f"epoch: {info['epoch']} is not an epoch this run trained"
    history = info.get("history", [])
    if not isinstance(history, list) or not all(isinstance(h, dict) for h in history):
        return "history: expected a list of objects (one per epoch)"
    words = info.get("training_words")
    if words is not None and not (isinstance(words, list) and all(isinstance(w, str) for w in words)):
        return "training_words: expected a list of words (strings)"
    share = info.get("calibration_unseen_share")
    if share is not None and not (isinstance(share, (int, float)) and not isinstance(share, bool) and 0 <= share <= 1):
        return f"calibration_unseen_share: expected a number in [0, 1] or null, got {share!r}"
    for k in ("data", "data_hash", "synth"):
        if k in info and info[k] is not None and not isinstance(info[k], (str, dict)):
            return f"{k}: expected a string or an object, got {type(info[k]).__name__}"
    return None


_TRAIN_V1: Final = ("epochs", "gamma", "lr", "betas", "gan_lr", "gan_betas")
_GAN_V1: Final = ("conditioning", "z_dim", "g_hidden", "d_hidden", "gan_lambda")


def migrate_v1(meta: dict[str, Any]) -> dict[str, Any]:
    """Format 1 -> 2: split the one flat config into the model's architecture config and a TrainConfig."""
    old = dict(meta["model_config"])
    model_type = old.pop("model", "mtcm")
    preset = old.pop("preset", "")
    old.pop("extra", None)
    train = {k: old.pop(k) for k in _TRAIN_V1 if k in old}
    batch, gan_batch = old.pop("batch_size", 128), old.pop("gan_batch_size", 64)
    train["batch_size"] = gan_batch if model_type == "mtcm-gan" else batch  # G and D had their own batch
    train["seed"] = int(meta.get("info", {}).get("seed", 0))
    train["calibration_fraction"] = 0.0  # format 1 trained on every training scene

    gan = {k: old.pop(k) for k in _GAN_V1 if k in old}
    margin = old.pop("margin", 0.1)
    model = (
        {"mtcm": old, **gan}
        if model_type == "mtcm-gan"
        else {**old, "margin": margin}
        if model_type == "classic"
        else old
    )
    return {
        **{k: v for k, v in meta.items() if k != "model_config"},
        "format": FORMAT,
        "model_type": model_type,
        "preset": preset,
        "model_config": model,
        "train_config": train,
    }


def save_checkpoint(
    ck: Checkpoint, model: torch.nn.Module, optimizers: dict[str, torch.optim.Optimizer] | None = None
) -> Path:
    """Write model.safetensors, optimizer.safetensors, then config.json to ``ck.path``, each atomically.

    config.json, written last, records the sha256 of the weights written with it, and loading checks
    them: a kill between the files leaves a folder that refuses to load instead of mixing epochs.
    """
    from safetensors.torch import save_file

    out = ck.path
    out.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    files = {}
    with atomic_path(out / MODEL_FILE) as tmp:
        save_file(state, str(tmp), metadata={"format": FORMAT})
        files[MODEL_FILE] = file_sha256(tmp)
    if optimizers:
        tensors, groups = _flatten_optimizers(optimizers)
        with atomic_path(out / OPTIM_FILE) as tmp:
            save_file(tensors, str(tmp), metadata={"param_groups": json.dumps(groups)})
            files[OPTIM_FILE] = file_sha256(tmp)
    ck = dataclasses.replace(ck, files=files)
    write_text_atomic(out / CONFIG_FILE, json.dumps(ck.to_json(), indent=1, ensure_ascii=False))
    return out


def _flatten_optimizers(optimizers: dict[str, torch.optim.Optimizer]):
    tensors: dict[str, torch.Tensor] = {}
    groups: dict[str, Any] = {}
    for name, opt in optimizers.items():
        sd = opt.state_dict()
        for idx, st in sd["state"].items():
            for key, val in st.items():
                t = val if torch.is_tensor(val) else torch.tensor(val)
                tensors[f"{name}.{idx}.{key}"] = t.detach().cpu().contiguous()
        groups[name] = sd["param_groups"]
    return tensors, groups


def load_optimizers(path: Path, optimizers: dict[str, torch.optim.Optimizer]) -> None:
    """Restore optimizer state written by save_checkpoint (for --resume)."""
    from safetensors import safe_open

    file = path / OPTIM_FILE
    _check_safetensors(file)
    with safe_open(str(file), framework="pt") as f:
        groups = json.loads(f.metadata()["param_groups"])
        flat = {k: f.get_tensor(k) for k in f.keys()}
    for name, opt in optimizers.items():
        state: dict[int, dict[str, torch.Tensor]] = {}
        for k, v in flat.items():
            n, idx, key = k.split(".", 2)
            if n == name:
                state.setdefault(int(idx), {})[key] = v
        opt.load_state_dict({"state": state, "param_groups": groups[name]})
