"""`mtcm-viz dataset`: synthesise, summarise and view data sets."""

from __future__ import annotations

import json
from enum import Enum
from pathlib import Path
from typing import Annotated, Optional

import typer

from cli.common import check_outputs, progress_bars, user_errors
from cli.options import DataArg, Lang, LangOpt, SkipOpt

app = typer.Typer(no_args_is_help=True, rich_markup_mode=None, help="Synthesise, summarise and view data sets.")


class Size(str, Enum):
    """Benchmark sizes: ``default`` (80 + 10 images) and ``pfn-pic`` (1,060 + 20, PFN-PIC's)."""

    default = "default"
    pfn_pic = "pfn-pic"


SIZES = {Size.default: (80, 10), Size.pfn_pic: (1060, 20)}  # training, validation images


class Phrasing(str, Enum):
    """Instruction phrasings of the synthetic benchmark."""

    default = "default"
    other = "other"


class Layout(str, Enum):
    """Scene layouts of the synthetic benchmark."""

    bins = "bins"
    wrs = "wrs"


@app.command()
def synth(
    out: Annotated[Path, typer.Argument(metavar="OUT", help="Folder to write the benchmark into.")],
    size: Annotated[Size, typer.Option(help="default: 80 + 10 images; pfn-pic: 1,060 + 20 (PFN-PIC's).")] = (
        Size.default
    ),
    scenes: Annotated[Optional[int], typer.Option(min=1, help="Training images (default: the size's).")] = None,
    val_scenes: Annotated[Optional[int], typer.Option(min=1, help="Validation images (default: the size's).")] = None,
    seed: Annotated[int, typer.Option(help="Random seed; same seed, same bytes.")] = 0,
    layout: Annotated[Layout, typer.Option(help="bins: four bins (PFN-PIC); wrs: furniture.")] = Layout.bins,
    label_noise: Annotated[
        float,
        typer.Option(
            min=0.0, max=0.99, help="File this share of instructions under another object (tagged label_noise)."
        ),
    ] = 0.0,
    phrasing: Annotated[
        Phrasing, typer.Option(help="other: source phrases, verbs and relation words the default never writes.")
    ] = Phrasing.default,
) -> None:
    """Write a synthetic benchmark in the PFN-PIC layout.

    Same seed, same bytes.

    Examples:

    \b
      mtcm-viz dataset synth data/synth
      mtcm-viz dataset synth data/pfn --size pfn-pic --seed 11
      mtcm-viz dataset synth data/wrs --layout wrs --phrasing other
    """
    from mtcm_viz.data.synth import generate

    n_train, n_val = SIZES[size]
    with user_errors():
        counts = generate(
            out,
            scenes=scenes or n_train,
            val_scenes=val_scenes or n_val,
            seed=seed,
            layout=layout.value,
            label_noise=label_noise,
            phrasing=phrasing.value,
        )

    typer.echo(f"wrote {counts['train']} train and {counts['validation']} validation images to {out}")


def _report_skipped(ds) -> None:
    for msg in ds.skipped:
        typer.echo(f"skipped: {msg}", err=True)
    if ds.skipped:
        typer.echo(f"skipped {len(ds.skipped)} invalid line(s) in {ds.split}", err=True)
    if ds.truncated:
        typer.echo(f"truncated {ds.truncated} over-long instruction(s) in {ds.split}", err=True)


@app.command()
def stats(
    data: DataArg,
    split: Annotated[Optional[list[str]], typer.Option(help="Split(s); default: all present.")] = None,
    lang: LangOpt = Lang.en,
    json_out: Annotated[Optional[Path], typer.Option("--json", help="Also write the numbers as JSON.")] = None,
    skip_invalid: SkipOpt = False,
) -> None:
    """Check a data set and print its statistics.

    Images, candidates, instructions, words per instruction, candidates per image and tags, per
    split; a malformed line gets one line naming the file, the line and the field.

    Examples:

    \b
      mtcm-viz dataset stats DATA
      mtcm-viz dataset stats DATA --skip-invalid --json stats.json
    """
    from rich.console import Console
    from rich.table import Table

    from mtcm_viz.data.stats import dataset_stats
    from mtcm_viz.io import write_text_atomic

    check_outputs([data], json=json_out)
    with user_errors():
        rows, loaded = dataset_stats(data, splits=split, lang=lang.value, skip_invalid=skip_invalid)
        for ds in loaded:
            _report_skipped(ds)
        table = Table(title=f"{data} ({lang.value})")
        for col in ("split", "images", "candidates", "instructions", "words/instr", "cand/image"):
            table.add_column(col, justify="left" if col == "split" else "right")
        for r in rows:
            table.add_row(
                r["split"],
                str(r["images"]),
                str(r["candidates"]),
                str(r["instructions"]),
                f"{r['mean_words_per_instruction']:.1f}",
                f"{r['candidates_per_image']:.1f}",
            )
        tags = Table(title="tags (instructions)")
        tags.add_column("tag")
        for r in rows:
            tags.add_column(r["split"], justify="right")
        for tag in sorted({t for r in rows for t in r["tags"]}):
            tags.add_row(tag, *(str(r["tags"].get(tag, 0)) for r in rows))
        console = Console()
        console.print(table)
        if tags.row_count:
            console.print(tags)
        else:
            console.print("tags: no tags in this data (instruction_tags and unmatched_instructions carry them)")
        if json_out:
            write_text_atomic(json_out, json.dumps({"data": str(data), "lang": lang.value, "splits": rows}, indent=2))
            typer.echo(f"wrote the statistics (JSON) to {json_out}")


@app.command()
def view(
    data: DataArg,
    save: Annotated[Path, typer.Option(help="Recording to write (.rrd).")],
    split: Annotated[str, typer.Option(help="Split to view.")] = "validation",
    lang: LangOpt = Lang.en,
    skip_invalid: SkipOpt = False,
) -> None:
    """Write a split's ground truth as a Rerun recording.

    One step per instruction on the `sample` timeline.

    Examples:

    \b
      mtcm-viz dataset view DATA --save data.rrd
    """
    from mtcm_viz.viz.dataset_view import view_split

    check_outputs([data], save=save)
    with user_errors():
        with progress_bars() as progress:
            ds = view_split(data, save, split=split, lang=lang.value, skip_invalid=skip_invalid, progress=progress)
        _report_skipped(ds)
    typer.echo(f"wrote {len(ds.samples)} samples to {save}; open it with: mtcm-viz open {save}")


@app.command()
def fix(
    data: DataArg,
    reviewed: Annotated[
        Path, typer.Argument(metavar="REVIEWED.csv", help="audit's suspects.csv with the action column filled.")
    ],
    out: Annotated[Path, typer.Option(help="Folder for the fixed data set (new or empty; never DATA).")],
    lang: LangOpt = Lang.en,
) -> None:
    """Write a data set with the reviewed drops and relabels applied.

    Reads the action column of `mtcm-viz audit`'s suspects.csv (keep, drop, or relabel: the instruction goes to
    the suggested candidate; empty: keep) and writes a new PFN-PIC-layout folder: the train split with those
    changes, every other file copied, the images hard-linked where the file system allows. DATA is never edited.

    Examples:

    \b
      mtcm-viz dataset fix DATA audit/suspects.csv --out DATA-fixed
    """
    from mtcm_viz.triage.audit import fix_dataset

    with user_errors():
        rep = fix_dataset(data, reviewed, out, lang=lang.value)
    typer.echo(
        f"wrote {rep.out}: {rep.dropped} dropped, {rep.relabelled} relabelled, {rep.kept} kept as reviewed "
        f"({rep.rows} reviewed rows; every other instruction as it was)"
    )
