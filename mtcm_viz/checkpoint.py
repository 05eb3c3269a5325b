"""Checkpoints: a folder with model.safetensors + config.json (+ optimizer state). Never pickle."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import torch

from mtcm_model import MTCMConfig, build_model
from mtcm_viz.errors import UserError
from mtcm_viz.features.encoders import EncoderSpec
from mtcm_viz.io import atomic_path, write_text_atomic

FORMAT: Final = "mtcm-viz-checkpoint/1"
PICKLE_SUFFIXES: Final = (".pt", ".pth", ".pkl", ".pickle", ".bin", ".ckpt", ".tar")
MODEL_FILE: Final = "model.safetensors"
CONFIG_FILE: Final = "config.json"
OPTIM_FILE: Final = "optimizer.safetensors"


@dataclass
class Checkpoint:
    path: Path
    model_config: MTCMConfig
    encoders: EncoderSpec
    source_context: bool
    vocab: dict[str, int] | None
    info: dict[str, Any] = field(default_factory=dict)  # epoch, seed, data hashes, metrics

    def build(self, device: str = "cpu") -> torch.nn.Module:
        """The model with its trained weights, in eval mode."""
        from safetensors.torch import load_file

        model = build_model(self.model_config)
        if self.model_config.text_finetune:  # the fine-tuned encoder's architecture, then its weights
            import copy

            from mtcm_viz.features.encoders import load_text_encoder

            model.backbone.text.attach_bert(copy.deepcopy(load_text_encoder(self.encoders.text_encoder)[1]))
        state = load_file(str(self.path / MODEL_FILE), device="cpu")
        try:
            model.load_state_dict(state, strict=True)
        except RuntimeError as e:
            first = str(e).splitlines()[0]
            raise UserError(f"{self.path / MODEL_FILE}: weights do not fit its config.json ({first})") from None
        return model.to(device).eval()


def _check_safetensors(path: Path) -> None:
    from safetensors import safe_open

    head = path.read_bytes()[:8] if path.is_file() else b""
    if head[:1] == b"\x80" or head[:2] == b"PK":  # a pickle protocol marker or a zip (torch.save)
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
        raise UserError(f"{path}: {path.suffix} checkpoints are pickles and are refused; an mtcm-viz "
                        f"checkpoint is a folder with {MODEL_FILE} and {CONFIG_FILE}")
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
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise UserError(f"{cfg_path}: not an mtcm-viz checkpoint config (expected format {FORMAT!r})")
    try:
        cfg = MTCMConfig.from_dict(meta["model_config"])
        spec = EncoderSpec(**meta["encoders"])
    except (KeyError, TypeError, ValueError) as e:
        raise UserError(f"{cfg_path}: model_config / encoders: {e}") from None
    return Checkpoint(path, cfg, spec, bool(meta.get("source_context", False)), meta.get("vocab"),
                      meta.get("info", {}))


def save_checkpoint(out: Path, model: torch.nn.Module, cfg: MTCMConfig, spec: EncoderSpec, *,
                    source_context: bool, vocab: dict[str, int] | None, info: dict[str, Any],
                    optimizers: dict[str, torch.optim.Optimizer] | None = None) -> Path:
    """Write model.safetensors, config.json and optimizer.safetensors (each atomically)."""
    from safetensors.torch import save_file

    out.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    with atomic_path(out / MODEL_FILE) as tmp:
        save_file(state, str(tmp), metadata={"format": FORMAT})
    if optimizers:
        tensors, groups = _flatten_optimizers(optimizers)
        with atomic_path(out / OPTIM_FILE) as tmp:
            save_file(tensors, str(tmp), metadata={"param_groups": json.dumps(groups)})
    meta = {"format": FORMAT, "model_config": cfg.to_dict(), "encoders": spec.to_dict(),
            "source_context": source_context, "vocab": vocab, "info": info}
    write_text_atomic(out / CONFIG_FILE, json.dumps(meta, indent=1, ensure_ascii=False))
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
