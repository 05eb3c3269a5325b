"""Training curves in a Rerun recording (`train --rrd`): losses per step, validation metrics per epoch."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path

from mtcm_viz.viz.stream import Sink, open_stream


class TrainingCurves:
    """Scalars on a ``step`` timeline: ``train/<loss part>`` and ``validation/<metric>``; a step's number whose
    name already has a folder (MTCM-GAN's ``discriminator/real_accuracy``) is logged under that name."""

    def __init__(self, rec) -> None:
        import rerun as rr

        self._rr = rr
        self.rec = rec

    def log_losses(self, step: int, losses: dict[str, float]) -> None:
        self.rec.set_time("step", sequence=step)
        for k, v in losses.items():
            self.rec.log(k if "/" in k else f"train/{k}", self._rr.Scalars(v))

    def log_validation(self, step: int, metrics: dict[str, float]) -> None:
        self.rec.set_time("step", sequence=step)
        for k, v in metrics.items():
            self.rec.log(f"validation/{k}", self._rr.Scalars(v))


def whole_timeline(timeline: str):
    """A view's visible time range covering the whole ``timeline`` (not a window around the cursor)."""
    import rerun.blueprint as rrb

    inf = rrb.TimeRangeBoundary.infinite()
    return rrb.VisibleTimeRange(timeline, start=inf, end=inf)


@contextlib.contextmanager
def training_curves(path: Path, *, model_type: str, preset: str) -> Iterator[TrainingCurves]:
    """A curves recording written atomically to ``path``."""
    import rerun as rr
    import rerun.blueprint as rrb

    whole = whole_timeline("step")
    views = [
        rrb.TimeSeriesView(name="losses", origin="train", time_ranges=whole),
        rrb.TimeSeriesView(name="validation", origin="validation", time_ranges=whole),
    ]
    if model_type == "mtcm-gan":  # D's real / fake accuracy: both near 1 means G lost, near 0.5 that D is fooled
        views.append(
            rrb.TimeSeriesView(name="discriminator: real / fake accuracy", origin="discriminator", time_ranges=whole)
        )
    bp = rrb.Blueprint(  # every step in view and the time cursor at the end, as TensorBoard and W&B open
        rrb.Vertical(*views),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline="step", play_state="following"),
    )
    with open_stream(Sink(save=path), application_id="mtcm-viz-train", blueprint=bp) as rec:
        rec.send_property("config", rr.AnyValues(model=model_type, preset=preset))
        if model_type == "mtcm-gan":  # two colours a reader tells apart (the default palette may repeat one)
            from mtcm_model.modeling_gan import FAKE_ACCURACY, REAL_ACCURACY

            for key, name, colour in (
                (REAL_ACCURACY, "real pairs", 0x4CAF50FF),
                (FAKE_ACCURACY, "generated pairs", 0xFF9800FF),
            ):
                rec.log(key, rr.SeriesLines(colors=colour, names=name), static=True)
        yield TrainingCurves(rec)
