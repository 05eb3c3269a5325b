"""The `mtcm-viz` app: one sub-app or command per file, joined here."""

from __future__ import annotations

import typer

from cli import dataset, evaluate, features, predict, train

app = typer.Typer(
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="MTCM / MTCM-GAN target-source classification with Rerun recordings for error triage.",
)
app.add_typer(dataset.app, name="dataset")
app.add_typer(features.app, name="features")
app.command()(train.train)
app.command()(evaluate.evaluate)
app.command()(predict.predict)
app.command("open")(predict.open_)


def _stub(name: str) -> None:
    def command() -> None:
        typer.echo(f"error: `mtcm-viz {name}` is not implemented yet", err=True)
        raise typer.Exit(code=1)

    command.__doc__ = f"({name}: not implemented yet)"
    app.command(name, context_settings={"ignore_unknown_options": True,
                                        "allow_extra_args": True})(command)


for _name in ("triage",):
    _stub(_name)


def main() -> None:
    app()
