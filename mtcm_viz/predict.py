"""`predict`: score a split with a checkpoint and log everything to one Rerun recording."""

from __future__ import annotations

import contextlib
import tempfile
from pathlib import Path
from typing import Final

from mtcm_viz.checkpoint import load_checkpoint
from mtcm_viz.errors import UserError
from mtcm_viz.inference import prepare_inference
from mtcm_viz.viz.predict_log import PredictSummary, Sink, log_predictions

DEMO_DIR: Final = Path(__file__).parent / "demo"


def demo_checkpoint_path() -> Path:
    return DEMO_DIR


@contextlib.contextmanager
def demo_data(ck_info: dict):
    """The synthetic benchmark the demo checkpoint was trained on, generated on the fly."""
    from mtcm_viz.data.synth import generate

    synth = ck_info.get("synth") or {"scenes": 80, "val_scenes": 10, "seed": 0, "layout": "bins"}
    with tempfile.TemporaryDirectory(prefix="mtcm-viz-demo-") as tmp:
        generate(tmp, **synth)
        yield Path(tmp)


def predict(*, checkpoint: Path | None, data: Path | None, sink: Sink, split: str = "validation",
            lang: str = "en", threshold: float = 0.5, limit: int | None = None, only_errors: bool = False,
            device: str = "cpu", cache_dir: Path | None = None, progress=None,
            log_progress=None) -> PredictSummary:
    if not 0 < threshold < 1:
        raise UserError(f"--threshold must be in (0, 1), got {threshold}")
    ck = load_checkpoint(checkpoint or demo_checkpoint_path())
    props = {"embedded_demo": str(checkpoint is None)}
    if data is None and checkpoint is not None:
        saved = ck.info.get("data")
        if not saved or not Path(saved).is_dir():
            raise UserError(f"--data is required: the data set of {checkpoint} ({saved}) is not here")
        data = Path(saved)
    ctx = demo_data(ck.info) if data is None else contextlib.nullcontext(data)
    with ctx as root:
        inf = prepare_inference(ck, root, split=split, lang=lang, device=device, cache_dir=cache_dir,
                                progress=progress, limit=limit)
        scores = inf.score()
        if data is None:
            props["dataset_note"] = "synthetic demo split, generated on the fly"
        return log_predictions(inf, scores, sink, threshold=threshold, only_errors=only_errors,
                               properties=props, progress=log_progress)
