"""The `mtcm-viz` app: one sub-app or command per file, joined here.

Commands are built on first use (``LazyCommands``): `mtcm-viz --help` lists them from ``COMMANDS`` without
importing their modules or building their options, so it costs little more than importing typer.
"""

from __future__ import annotations

import importlib
from typing import Annotated, Final

import typer
import typer.main
from typer.core import TyperGroup

# name -> (module, attribute: a command function or a sub-app, one-line summary for the listing); the summary is
# the command's own first help line (a test holds the two together)
COMMANDS: Final = {
    "train": ("cli.train", "train", "Train a model on a data set's train split."),
    "evaluate": ("cli.evaluate", "evaluate", "The paper's protocol: top-1, region-wise, F1, AUC."),
    "predict": ("cli.predict", "predict", "Predict a split and write a Rerun recording to review."),
    "open": ("cli.predict", "open_", "Open a recording in the viewer, at a chosen sample."),
    "triage": ("cli.triage", "triage", "Error categories of a recording, without the model."),
    "compare": ("cli.triage", "compare", "Two recordings of one split side by side."),
    "audit": ("cli.audit", "audit", "Find the label errors of a training split, out of sample."),
    "dataset": ("cli.dataset", "app", "Synthesise, summarise and view data sets."),
    "features": ("cli.features", "app", "Compute and cache encoder features."),
}


def build_command(name: str):
    """The click command of ``COMMANDS[name]``, built from its module's typer function or sub-app."""
    module, attr, _ = COMMANDS[name]
    obj = getattr(importlib.import_module(module), attr)
    if isinstance(obj, typer.Typer):  # a sub-app stays a group, also with one command (`features extract`)
        cmd = typer.main.get_group(obj)
    else:  # a command function: a one-command app gives its click command
        one = typer.Typer(rich_markup_mode=None)
        one.command(name)(obj)
        cmd = typer.main.get_command(one)
    cmd.name = name
    readable_metavars(cmd)
    return cmd


def readable_metavars(cmd) -> None:
    """Options without a metavar of their own show one a person reads (N, X, PATH, TEXT) instead of typer's
    type placeholders (``<int range>``, ``<list[Path]>``); choices keep their list of values."""
    from pathlib import Path
    from typing import get_args

    for sub in getattr(cmd, "commands", {}).values():
        readable_metavars(sub)
    for p in cmd.params:
        desc = getattr(p, "type_descriptor", None)
        if type(p).__name__ == "TyperArgument" and p.metavar is not None:  # DATA, RECORDING: no "<path>" after
            p.display_type_rich = lambda ctx: None
            continue
        if type(p).__name__ != "TyperOption" or desc is None or p.is_flag or p.metavar is not None or desc.is_choice:
            continue
        inner = get_args(desc.annotation)[0] if desc.is_list and get_args(desc.annotation) else desc.annotation
        p.metavar = {int: "N", float: "X", str: "TEXT", Path: "PATH"}.get(inner, "PATH" if desc.is_path else "TEXT")


class LazyCommands(TyperGroup):
    """A group whose sub-commands are imported and built only when one is run (or its help asked for)."""

    def list_commands(self, ctx) -> list[str]:
        return list(COMMANDS)

    def get_command(self, ctx, cmd_name: str):
        if cmd_name not in self.commands and cmd_name in COMMANDS:
            self.commands[cmd_name] = build_command(cmd_name)
        return self.commands.get(cmd_name)

    def format_commands(self, ctx, formatter) -> None:
        with formatter.section("Commands"):
            formatter.write_dl([(name, summary) for name, (_, _, summary) in COMMANDS.items()])


app = typer.Typer(
    cls=LazyCommands,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # plain click help: `mtcm-viz --help` stays as fast as importing typer
    help="MTCM / MTCM-GAN target-source classification with Rerun recordings for error triage.",
)


def _version(value: bool) -> None:
    if value:
        from mtcm_viz import __version__

        typer.echo(f"mtcm-viz {__version__}")
        raise typer.Exit()


@app.callback()
def _options(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version and exit.")
    ] = False,
) -> None:
    pass


def main() -> None:
    """The `mtcm-viz` console script."""
    app()
