"""`mtcm-viz triage` and `mtcm-viz compare`: error analysis read back from predict recordings."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from cli.common import check_outputs, grid, plain, user_errors
from mtcm_viz.defaults import ABSENT_ERROR
from mtcm_viz.triage.categories import CATEGORIES

CATEGORY_LIMIT = 10  # --category lists this many samples by default: one screen

RecordingArg = Annotated[Path, typer.Argument(metavar="RECORDING", help="A recording written by predict.")]
JsonOpt = Annotated[Optional[Path], typer.Option("--json", help="Write the report as JSON.")]


def triage(
    recording: RecordingArg,
    category: Annotated[
        Optional[str],
        typer.Option(metavar="CATEGORY", help=f"List the samples of this category: {', '.join(CATEGORIES)}."),
    ] = None,
    json_out: JsonOpt = None,
    csv_out: Annotated[Optional[Path], typer.Option("--csv", help="Write the report as CSV.")] = None,
    threshold: Annotated[
        Optional[float], typer.Option(help="Re-triage at this threshold from the stored likelihoods (no model).")
    ] = None,
    coverage: Annotated[
        Optional[float],
        typer.Option(help="Re-derive the candidate sets at this coverage from the stored likelihoods (no model)."),
    ] = None,
    absent_error: Annotated[
        Optional[float],
        typer.Option(
            help="Re-derive the sets with this share of instructions with a target allowed to be called target "
            f"absent (no model; default: the recorded one, {ABSENT_ERROR})."
        ),
    ] = None,
    with_sweep: Annotated[bool, typer.Option("--sweep", help="Categories and region metrics over thresholds.")] = False,
    sheet: Annotated[
        Optional[Path], typer.Option(help="Write a PNG contact sheet of the most confident errors (of --category).")
    ] = None,
    n: Annotated[int, typer.Option(min=1, help="Tiles on the contact sheet.")] = 24,
    n_suspects: Annotated[
        Optional[int],
        typer.Option("--suspects", min=1, help="List the N samples whose label the model most disputes."),
    ] = None,
    limit: Annotated[int, typer.Option(min=1, help="--category: list at most N samples.")] = CATEGORY_LIMIT,
) -> None:
    """Error categories of a recording, without the model.

    Counts per category, crossed with the data's tags and the facets of the words; re-triage at
    another --threshold or --coverage, a threshold --sweep, suspect labels, a contact sheet.

    Examples:

    \b
      mtcm-viz triage run.rrd
      mtcm-viz triage run.rrd --category ambiguous
      mtcm-viz triage run.rrd --coverage 0.95 --json report.json
      mtcm-viz triage run.rrd --sheet errors.png --n 24
    """
    from rich.console import Console

    from mtcm_viz.triage.report import triage_recording

    check_outputs([recording], json=json_out, csv=csv_out, sheet=sheet)
    with user_errors():
        rep = triage_recording(
            recording,
            category=category,
            json_out=json_out,
            csv_out=csv_out,
            n_suspects=n_suspects,
            threshold=threshold,
            coverage=coverage,
            absent_error=absent_error,
            with_sweep=with_sweep,
        )
    console = Console()
    say = lambda text: console.print(plain(text), markup=False, highlight=False)  # text from the recording
    for what, path in (("the report (JSON)", json_out), ("one row per sample (CSV)", csv_out)):
        if path is not None:
            say(f"wrote {what} to {path}")
    if sheet is not None:
        from mtcm_viz.viz.contact_sheet import contact_sheet

        with user_errors():
            tiles = contact_sheet(recording, sheet, category=category, n=n)
        say(f"wrote {sheet} ({tiles} tiles)")
    if rep.selected is not None:  # the category's samples, not the whole report again
        _selected(say, recording, rep, limit)
        return
    _summary(console, say, recording, rep)
    _crosstabs(console, rep)
    _agreement(console, say, rep)
    if rep.sweep is not None:
        _sweep(console, rep)
    if rep.suspects is not None:
        _suspects(console, say, rep)


def _selected(say, recording: Path, rep, limit: int) -> None:
    """--category C: each of its samples, step, instruction and set (ids and likelihoods), ``limit`` at most."""
    import shutil
    import textwrap

    from mtcm_viz.triage.report import set_text

    sel, cat = rep.selected["samples"], rep.selected["category"]
    width = min(shutil.get_terminal_size((80, 24)).columns, 100)
    say(f"{recording.name}: {cat}, {len(sel)} of {rep.samples} samples (step, instruction, set, target)")
    for s in sel[:limit]:
        target = "absent" if s["target"] < 0 else f"#{s['target']}"
        for k, line in enumerate(textwrap.wrap(s["instruction"], width - 8) or [""]):
            say(f"{s['step']:>6}  {line}" if k == 0 else f"{'':>6}  {line}")
        members = textwrap.shorten(f"set {set_text(s['set'])}; target {target}", width - 8, placeholder=" ...")
        say(f"{'':>6}  {members}")
    if len(sel) > limit:
        say(f"... {len(sel) - limit} more (--limit {len(sel)} lists them all; --csv writes every sample)")


def _summary(console, say, recording: Path, rep) -> None:
    """The run, the count per category, the candidate sets' coverage, and whether the data behave like the
    calibration split."""
    from rich import box
    from rich.table import Table

    from mtcm_viz.reliability.conformal import TOP_ONLY_NOTE
    from mtcm_viz.reliability.shift import warnings

    say(f"{recording.name}: {rep.samples} samples, {rep.run.get('model', '?')} on {rep.run.get('split', '?')}")
    t = Table(box=box.SIMPLE_HEAD, pad_edge=False)
    t.add_column("category")
    t.add_column("count", justify="right")
    t.add_column("share", justify="right")
    for c, v in rep.categories.items():
        t.add_row(c, str(v["count"]), f"{100 * v['share']:.1f} %")
    console.print(t)
    cov = rep.coverage
    if cov is not None and cov["nominal"] is not None:
        pct = lambda v: "-" if v is None else f"{100 * v:.1f} %"
        say(
            f"candidate sets at coverage {pct(cov['nominal'])}: the target is in its set for {pct(cov['empirical'])} "
            f"of samples with a target; mean set size {cov['mean_set_size'] or 0:.2f}; empty sets {pct(cov['empty_sets'])}"
            f" (absent targets with an empty set: {pct(cov['n_acc'])}"
            + (f"; absent test at error {pct(cov['absent_error'])})" if cov.get("absent_error") else ")")
        )
        if cov.get("top_only"):
            say("  " + TOP_ONLY_NOTE)
    elif cov is not None:
        console.print("candidate sets: the likely candidates (the checkpoint has no conformal calibration)")
    for line in (rep.run.get("overlap_warning"), rep.model_warning):
        if line:
            say("warning: " + line)
    for line in warnings(rep.shift or {}):
        say("warning: " + line)
    if rep.run.get("only_errors") == "True" and rep.run.get("warnings", "none") != "none":
        say("warning (from predict, over every sample): " + rep.run["warnings"])
    words = rep.unseen_words
    if words is not None and words["samples"]:
        cal = (
            ""
            if words["calibration_share"] is None
            else f"; calibration split {100 * words['calibration_share']:.1f} %"
        )
        common = ", ".join(f"{w} ({n})" for w, n in words["most_common"])
        say(
            f"words no training instruction uses: in {words['samples']} samples ({100 * words['share']:.1f} %{cal}); "
            f"most often {common}"
        )


def _crosstabs(console, rep) -> None:
    """Data set tags and facets of the words, each against the categories, fitted to the terminal."""
    cats = list(rep.crosstab)
    if rep.tags:
        tags = [*rep.tags, "(no tag)"]
        rows = [
            (tag, [str(rep.crosstab[c].get(tag, 0)) for c in cats] + [str(rep.tags.get(tag, {}).get("count", ""))])
            for tag in tags
        ]
        for x in grid("\ndataset tag x category (samples; all = samples with the tag)", "tag", [*cats, "all"], rows):
            console.print(x)
    rows = [(f, [str(rep.facet_crosstab[c].get(f, 0)) for c in cats]) for f in [*rep.facets, "(none)"]]
    if rep.unseen_words is not None:  # not a facet of the words alone: against the checkpoint's training words
        rows.append(("unseen words", [str(rep.unseen_words["by_category"].get(c, 0)) for c in cats]))
    for x in grid("\nfacet (from the words) x category", "facet", cats, rows):
        console.print(x)


def _agreement(console, say, rep) -> None:
    """Each category against the tag it should find (only where the data has tags)."""
    if not rep.tags:  # PFN-PIC and most user data: agreement with tags would read "0.0 %"
        console.print("tag agreement: no tags in this data (nothing to compare the categories with)", markup=False)
        return
    for name, a in rep.agreement.items():
        if not a["tagged"]:
            say(f"{name}: no sample carries this tag in this data")
            continue
        p = "-" if a["precision"] is None else f"{100 * a['precision']:.1f} %"
        r = "-" if a["recall"] is None else f"{100 * a['recall']:.1f} %"
        say(f"{name}: precision {p}, recall {r} ({a['tp']} of {a['predicted']} predicted, {a['tagged']} tagged)")


def _sweep(console, rep) -> None:
    rows = [
        (
            f"{r['threshold']:.2f}",
            [f"{100 * r['region_accuracy']:.1f}", f"{r['f1']:.3f}"] + [str(r["categories"][c]) for c in rep.categories],
        )
        for r in rep.sweep
    ]
    for x in grid(
        "\nthreshold sweep (from the stored likelihoods; region-wise in %)",
        "threshold",
        ["region", "F1", *rep.categories],
        rows,
    ):
        console.print(x)


def _suspects(console, say, rep) -> None:
    console.print(
        f"[bold]suspect labels[/bold]: the model prefers another candidate (top {len(rep.suspects)} by margin; "
        "step, scene, annotated -> preferred, likelihoods, instruction)"
    )
    for r in rep.suspects:
        say(
            f"  {r['step']:>5}  {r['scene']}  #{r['annotated']} -> #{r['preferred']}  "
            f"{r['annotated_likelihood']:.2f} vs {r['preferred_likelihood']:.2f}  {r['instruction']}"
        )
    sp = rep.suspects_precision
    if sp is not None:
        say(
            f"suspects vs tag {sp['tag']}: precision@{sp['k']} {100 * sp['precision_at_k']:.1f} % "
            f"({sp['hits']} of the top {sp['k']})"
        )


def compare(
    a: Annotated[Path, typer.Argument(metavar="A", help="Recording A (written by predict).")],
    b: Annotated[Path, typer.Argument(metavar="B", help="Recording B, on the same split.")],
    json_out: JsonOpt = None,
    from_: Annotated[
        Optional[str], typer.Option("--from", metavar="CATEGORY", help="List the samples that left this category of A.")
    ] = None,
    to: Annotated[
        Optional[str], typer.Option(metavar="CATEGORY", help="List the samples that reached this category of B.")
    ] = None,
) -> None:
    """Two recordings of one split side by side.

    Categories of A and B, how many samples moved from each category to each other (the transitions
    matrix), and the samples B fixed or broke; --from / --to list the samples behind one cell.

    Examples:

    \b
      mtcm-viz compare mtcm.rrd gan.rrd
      mtcm-viz compare mtcm.rrd gan.rrd --from ambiguous --to correct
      mtcm-viz compare mtcm.rrd gan.rrd --json cmp.json
    """
    from rich import box
    from rich.console import Console
    from rich.table import Table

    from mtcm_viz.triage.compare import compare_recordings

    check_outputs([a, b], json=json_out)
    with user_errors():
        cmp = compare_recordings(a, b, json_out=json_out, moved=(from_, to))
    console = Console()
    say = lambda text: console.print(plain(text), markup=False, highlight=False)  # text from the recording
    if json_out is not None:
        say(f"wrote the comparison (JSON) to {json_out}")
    say(f"{cmp['samples']} samples: A = {cmp['a']['model']} ({a.name}), B = {cmp['b']['model']} ({b.name})")
    t = Table(box=box.SIMPLE_HEAD, pad_edge=False)
    for col in ("category", "A", "B", "B - A"):
        t.add_column(col, justify="left" if col == "category" else "right")
    for c, v in cmp["categories"].items():
        t.add_row(c, str(v["a"]), str(v["b"]), f"{v['b'] - v['a']:+d}")
    console.print(t)
    used = [c for c, v in cmp["categories"].items() if v["a"] or v["b"]]
    cells = [(c, [str(cmp["transitions"][c][d]) for d in used]) for c in used]
    for x in grid("\ntransitions (samples; rows: category in A, columns: in B)", "A \\ B", used, cells):
        console.print(x)
    if from_ is not None or to is not None:
        rows = cmp["moved"]
        say(f"{from_ or 'any'} -> {to or 'any'}: {len(rows)} samples (step in B, A -> B, instruction)")
        for r in rows:
            say(f"  step {r['step_b']:>4}  {r['category_a']} -> {r['category_b']}  {r['instruction']}")
        return
    for name in ("fixed", "broken"):
        rows = cmp[name]
        console.print(f"[bold]{name}[/bold] ({len(rows)}): " + ("" if rows else "none"))
        for r in rows[:30]:
            say(f"  step {r['step_b']:>4}  {r['category_a']} -> {r['category_b']}  {r['instruction']}")
        if len(rows) > 30:
            console.print(f"  ... {len(rows) - 30} more (see --json)")
