"""`mtcm-viz predict` and `mtcm-viz open`: the main job and its viewer."""

from __future__ import annotations

import contextlib
from enum import Enum
from pathlib import Path
from typing import Annotated, Optional

import typer

from cli.common import check_outputs, echo_fit, fail, progress_bars, user_errors
from cli.options import CacheOpt, CoverageOpt, Device, DeviceOpt, Lang, LangOpt, ThresholdOpt


class Only(str, Enum):
    """Subsets of samples to log."""

    errors = "errors"


def predict(
    checkpoint: Annotated[
        Optional[list[Path]],
        typer.Option(help="Run folder (default: the embedded demo); repeat it for a deep ensemble of several."),
    ] = None,
    data: Annotated[Optional[Path], typer.Option(help="Data set folder (default: the demo split).")] = None,
    split: Annotated[str, typer.Option(help="Split to predict.")] = "validation",
    lang: LangOpt = Lang.en,
    save: Annotated[Optional[Path], typer.Option(help="Write the recording to this .rrd file.")] = None,
    spawn: Annotated[bool, typer.Option("--spawn", help="Stream to a new Rerun viewer.")] = False,
    connect: Annotated[Optional[str], typer.Option(help="Stream to a running viewer (gRPC URL).")] = None,
    serve_web: Annotated[
        bool, typer.Option("--serve-web", help="Serve a web viewer (on --bind, 127.0.0.1 unless told).")
    ] = False,
    bind: Annotated[
        str, typer.Option(help="--serve-web listens on this address only; 0.0.0.0 exposes it to the network.")
    ] = "127.0.0.1",
    threshold: ThresholdOpt = None,
    coverage: CoverageOpt = None,
    limit: Annotated[Optional[int], typer.Option(min=1, help="Only the first N samples.")] = None,
    only: Annotated[Optional[Only], typer.Option(help="errors: log only the samples triage calls errors.")] = None,
    device: DeviceOpt = Device.cpu,
    cache_dir: CacheOpt = None,
) -> None:
    """Predict a split and write a Rerun recording to review.

    TP / FP / TN / FN boxes, sources, candidate sets and triage categories per instruction. Without
    --checkpoint and --data: the embedded demo.

    Examples:

    \b
      mtcm-viz predict --save run.rrd
      mtcm-viz predict --checkpoint runs/ctx --data DATA --save run.rrd
      mtcm-viz predict --checkpoint runs/ctx --data DATA --serve-web
      mtcm-viz predict --checkpoint runs/s0 --checkpoint runs/s1 --data DATA \\
        --save ensemble.rrd
    """
    import tempfile

    from mtcm_viz.viz.stream import Sink, check_connect, check_serve

    if sum([save is not None, spawn, connect is not None, serve_web]) != 1:
        raise fail("choose exactly one of --save FILE, --spawn, --connect URL, --serve-web")
    check_outputs([*(checkpoint or []), data], save=save)
    with user_errors():  # before the prediction runs: a viewer that is not there, a port that is taken
        if connect is not None:
            check_connect(connect)
        if serve_web:
            check_serve(bind)
    with contextlib.ExitStack() as stack:
        target = save
        if serve_web:  # a recording file in a private folder, served by the viewer, removed afterwards
            target = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="mtcm-viz-serve-"))) / "predict.rrd"
        _predict(
            checkpoint,
            data,
            split,
            lang,
            Sink(target, spawn, connect),
            threshold,
            coverage,
            limit,
            only,
            device,
            cache_dir,
        )
        if save is not None:
            typer.echo(f"wrote {save.resolve()}")
            typer.echo(f"open it with: mtcm-viz open {save}")
        if serve_web:
            _serve(target, bind)


def _serve(path: Path, bind: str) -> None:
    import os
    import signal
    import subprocess

    from mtcm_viz.viz.stream import GRPC_PORT, WEB_PORT, serve_command

    host = "localhost" if bind in ("127.0.0.1", "localhost", "::1") else bind
    typer.echo(f"serving the web viewer at http://{host}:{WEB_PORT} on {bind} only (Ctrl-C to stop)")
    if host == "localhost":
        typer.echo(
            f"from another machine: ssh -L {WEB_PORT}:localhost:{WEB_PORT} -L {GRPC_PORT}:localhost:{GRPC_PORT} THIS_HOST"
        )
    proc = subprocess.Popen(serve_command(path, bind=bind), start_new_session=True)  # its own group: stopped as one
    old = signal.signal(signal.SIGTERM, lambda *_: os.killpg(proc.pid, signal.SIGTERM))
    try:
        code = proc.wait()
    except KeyboardInterrupt:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait()
        return
    finally:
        signal.signal(signal.SIGTERM, old)
    if code not in (0, -signal.SIGTERM, -signal.SIGINT, 130):
        raise fail(f"the viewer stopped serving (exit {code}): is port {WEB_PORT} or {GRPC_PORT} in use?")


def _predict(checkpoint, data, split, lang, sink, threshold, coverage, limit, only, device, cache_dir) -> None:
    from mtcm_viz.predict import predict as run_predict

    with user_errors():
        with progress_bars() as progress:
            res = run_predict(
                checkpoint=checkpoint,
                data=data,
                sink=sink,
                split=split,
                lang=lang.value,
                threshold=threshold,
                coverage=coverage,
                limit=limit,
                only_errors=only is Only.errors,
                device=device.value,
                cache_dir=cache_dir,
                progress=progress,
            )
    m = res.metrics
    pct = lambda v: "-" if v is None else f"{100 * v:.1f} %"
    echo_fit(
        f"{res.logged} samples over {res.scenes} scenes: top-1 {pct(m['top1'])}, region-wise "
        f"(all pairs) {pct(m['region_accuracy'])}, source at the top candidate {pct(m['source_accuracy'])}"
    )
    if res.sets:
        echo_fit(
            f"candidate sets ({res.sets['rule']}): the target is in its set for {pct(res.sets['target_in_set'])} of "
            f"samples with a target, mean size {res.sets['mean_set_size']:.2f}"
        )
    echo_fit("categories: " + ", ".join(f"{c} {n}" for c, n in res.categories.items() if n))
    for line in res.notes:
        echo_fit("note: " + line)
    for line in res.warnings:
        echo_fit("warning: " + line)


def open_(
    recording: Annotated[
        Path, typer.Argument(metavar="RECORDING", help="A .rrd recording.", exists=True, dir_okay=False)
    ],
    at: Annotated[
        Optional[int],
        typer.Option(
            "--at",
            min=0,
            metavar="STEP",
            help="Open at this sample step (default: the first sample of the first error category).",
        ),
    ] = None,
) -> None:
    """Open a recording in the viewer, at a chosen sample.

    The Rerun viewer of the installed rerun-sdk, paused at the first sample of the first error
    category (or --at).

    Examples:

    \b
      mtcm-viz open run.rrd
      mtcm-viz open run.rrd --at 21
    """
    import os
    import sys

    import rerun

    from mtcm_viz.viz.readback import start_sample
    from mtcm_viz.viz.stream import open_in_viewer, viewer_executable

    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise fail(
            f"no display here (DISPLAY is not set): copy {recording} to a machine with a screen and "
            f"run `mtcm-viz open {recording.name}` there, or stream with `mtcm-viz predict --serve-web`"
        )
    if not Path(viewer_executable()).exists():
        raise fail(f"the rerun viewer is not installed beside this Python (pip install rerun-sdk=={rerun.__version__})")
    with user_errors():
        step = at if at is not None else start_sample(recording)
        code = open_in_viewer(recording, step or None).wait()
    raise typer.Exit(code)
