"""Where a recording goes (``Sink``) and the one way to open a RecordingStream for it."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from mtcm_viz.io import atomic_path


@dataclass
class Sink:
    """A file (written atomically), a spawned viewer, a gRPC URL, or a served web viewer."""

    save: Path | None = None
    spawn: bool = False
    connect: str | None = None
    serve_web: bool = False


@contextlib.contextmanager
def open_stream(sink: Sink, *, application_id: str, recording_id: str | None = None, blueprint=None) -> Iterator:
    """An explicit ``rr.RecordingStream`` for the sink, flushed and closed on exit.

    A file goes to a temporary name beside the target and is renamed only when complete: an
    exception (Ctrl-C included) leaves nothing at the path. A served web viewer stays open: the
    caller disconnects the stream when done.
    """
    import rerun as rr

    rec = rr.RecordingStream(application_id, recording_id=recording_id)
    if sink.save is not None:
        with atomic_path(sink.save) as tmp:
            rec.save(tmp, default_blueprint=blueprint)
            try:
                yield rec
                rec.flush()
            finally:
                rec.disconnect()
        return
    if sink.spawn:
        rec.spawn(default_blueprint=blueprint)
    elif sink.connect:
        rec.connect_grpc(sink.connect, default_blueprint=blueprint)
    else:
        uri = rec.serve_grpc(default_blueprint=blueprint)
        rr.serve_web_viewer(connect_to=uri, open_browser=False)
    yield rec
    rec.flush()
    if not sink.serve_web:
        rec.disconnect()
