"""The `mtcm-viz` app: one sub-app or command per file, joined here."""

from __future__ import annotations

from typing import Annotated

import typer

from cli import dataset, evaluate, features, predict, train, triage

app = typer.Typer(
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


app.add_typer(dataset.app, name="dataset")
app.add_typer(features.app, name="features")
app.command()(train.train)
app.command()(evaluate.evaluate)
app.command()(predict.predict)
app.command("open")(predict.open_)
app.command()(triage.triage)
app.command()(triage.compare)


def main() -> None:
    """The `mtcm-viz` console script."""
    app()
