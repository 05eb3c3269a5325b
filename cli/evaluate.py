"""`mtcm-viz evaluate`: the paper's protocol on one split."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from cli.common import check_outputs, fail, user_errors
from cli.options import AbsentErrorOpt, CacheOpt, CoverageOpt, DataArg, Device, DeviceOpt, Lang, LangOpt, ThresholdOpt
from mtcm_viz.defaults import REGION_TRIALS


def evaluate(
    run_dir: Annotated[Path, typer.Argument(metavar="RUN", help="Checkpoint folder written by train.")],
    data: DataArg,
    ensemble: Annotated[
        Optional[list[Path]],
        typer.Option(
            "--ensemble", metavar="RUN", help="Another checkpoint averaged with RUN (repeat it: a deep ensemble)."
        ),
    ] = None,
    split: Annotated[str, typer.Option(help="Split to evaluate.")] = "validation",
    gammas: Annotated[
        Optional[str],
        typer.Option(metavar="G,G,...", help="Comma-separated gamma values (default: the paper's Table I)."),
    ] = None,
    trials: Annotated[int, typer.Option(help="Trials (seeds of negative sampling).")] = REGION_TRIALS,
    threshold: ThresholdOpt = None,
    coverage: CoverageOpt = None,
    absent_error: AbsentErrorOpt = None,
    json_out: Annotated[Optional[Path], typer.Option("--json", help="Write the results as JSON.")] = None,
    lang: LangOpt = Lang.en,
    device: DeviceOpt = Device.cpu,
    cache_dir: CacheOpt = None,
) -> None:
    """The paper's protocol: top-1, region-wise, F1, AUC.

    Region-wise accuracy, F1 and ROC AUC per gamma (mean ± std over negative draws), source
    accuracy, calibration and the candidate sets, on one split.

    Examples:

    \b
      mtcm-viz evaluate runs/mtcm DATA
      mtcm-viz evaluate runs/mtcm DATA --gammas 1,2 --json results.json
      mtcm-viz evaluate runs/s0 DATA --ensemble runs/s1 --ensemble runs/s2
    """
    from mtcm_viz.evaluate import evaluate as run_eval

    try:
        gamma_list = None if gammas is None else [int(g) for g in gammas.split(",") if g.strip()]
    except ValueError:
        raise fail(f"--gammas: expected comma-separated integers, got {gammas!r}") from None
    check_outputs([run_dir, *(ensemble or []), data], json=json_out)
    with user_errors():
        res = run_eval(
            [run_dir, *ensemble] if ensemble else run_dir,
            data,
            split=split,
            lang=lang.value,
            gammas=gamma_list,
            trials=trials,
            threshold=threshold,
            coverage=coverage,
            absent_error=absent_error,
            device=device.value,
            cache_dir=cache_dir,
            json_out=json_out,
        )
    print_table(res)


def print_table(res: dict) -> None:
    """The results as the paper's Table II shape, on stdout."""
    from rich.console import Console

    console = Console()
    say = lambda text: console.print(text, markup=False, highlight=False)  # wrapped to the terminal
    console.print(
        f"{res['model']} ({res['preset']}) on {Path(res['data']).name} [{res['split']}]: {res['samples']} samples, "
        f"{res['trials']} negative draws; top-1 {100 * res['top1']:.1f} %",
        markup=False,
        highlight=False,
    )
    console.print(_region_table(res))
    extra = (
        f"source accuracy at the target (MLP-S, the paper's) {100 * res['source_accuracy']:.1f} %"
        if res["source_accuracy"] is not None
        else "no source head"
    )
    absent = res["absent_rejection"]
    if absent is not None:
        extra += f"; target-absent instructions rejected {100 * absent:.1f} %"
    say(extra)
    cal = res["calibration"]
    fmt = lambda v: "-" if v is None else f"{v:.3f}"
    say(
        f"calibration {cal['method']} (threshold {res['threshold']:.3f}): ECE {fmt(res['ece_uncalibrated'])} -> "
        f"{fmt(res['ece'])}, Brier {fmt(res['brier_uncalibrated'])} -> {fmt(res['brier'])} (all pairs, 15 bins)"
    )
    near, nearness = cal.get("relation_weight", 0.0), cal.get("nearness_weight", 0.0)
    if near or nearness:  # the likelihoods above are read: say what the model alone gives
        say(
            f"relation reading: logit +{near:g} next to the landmark, +{nearness:g} times the nearness to it"
            f"{' (each by its share of the landmark likelihood)' if cal.get('landmark_weighing') == 'shares' else ''}; "
            f"top-1 {100 * res['top1']:.1f} %, the model alone {100 * res['top1_model']:.1f} %"
        )
    if res.get("frechet_distance") is not None:
        say(f"generator: Fréchet distance between real and generated (o_I, o_V) pairs {res['frechet_distance']:.2f}")
    if res.get("top1_similarity") is not None:
        say(f"top-1 by similarity matching cos(o_I, o_V): {100 * res['top1_similarity']:.1f} %")
    _candidate_sets(res.get("candidate_sets"), say)
    from mtcm_viz.reliability.shift import warnings

    for line in warnings(res.get("shift") or {}):  # as predict and triage say it
        say("warning: " + line)
    by_tag = res["top1_by_tag"]

    if len(by_tag) > 1:
        say("top-1 by tag: " + ", ".join(f"{t} {100 * v['top1']:.1f} % ({v['n']})" for t, v in by_tag.items()))


def _region_table(res: dict):
    """Region-wise accuracy, F1 and ROC AUC per γ (mean ± std over the draws), and at each γ's own threshold
    where the calibration chose one."""
    from rich import box
    from rich.table import Table

    pct = lambda d: "-" if d["mean"] is None else f"{100 * d['mean']:.1f} ± {100 * d['std']:.1f}"
    own = res["region_gamma_threshold"]  # the calibration chose a threshold per gamma
    t = Table(box=box.SIMPLE_HEAD, pad_edge=False, title="region-wise, the paper's Table II (%, mean ± std)")
    t.add_column("γ", justify="right")
    t.add_column("region-wise", justify="right")
    if own:
        t.add_column("at γ's thr.", justify="right")
        t.add_column("γ's thr.", justify="right")
    t.add_column("F1", justify="right")
    t.add_column("ROC AUC", justify="right")
    for x in res["region"]:
        at = [pct(own[x]) if x in own else "-", f"{own[x]['threshold']:.3f}" if x in own else "-"] if own else []
        t.add_row(str(x), pct(res["region"][x]), *at, pct(res["f1"][x]), pct(res["auc"][x]))
    return t


def _candidate_sets(cs: dict | None, say) -> None:
    """The candidate sets' lines: coverage got against asked, size, empty sets, and the absent test's cut."""
    if cs is not None:
        p = lambda v: "-" if v is None else f"{100 * v:.1f} %"
        say(
            f"candidate sets at coverage {p(cs['coverage'])}: target in set {p(cs['empirical_coverage'])}, mean size "
            f"{cs['mean_set_size'] or 0:.2f}, empty {p(cs['empty_sets'])}; N_acc {p(cs['n_acc'])}, T_acc {p(cs['t_acc'])}"
        )
        if cs.get("absent_cut") is not None:
            say(
                f"  empty (target absent) only when the best likelihood < {cs['absent_cut']:.3f}: at most "
                f"{p(cs['absent_error'])} of instructions with a target (--absent-error)"
            )
