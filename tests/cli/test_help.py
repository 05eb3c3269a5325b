"""`mtcm-viz --help` lists every command without importing them; the commands' choices come from mtcm_model."""

from __future__ import annotations

import subprocess
import sys

from typer.testing import CliRunner

from cli.main import COMMANDS, app, build_command
from mtcm_model.configuration_gan import D_FUSIONS
from mtcm_model.configuration_train import NEGATIVES
from mtcm_model.presets import PRESETS
from mtcm_model.registry import MODEL_TYPES

SCRIPT = """
import sys
from cli.main import main
sys.argv = ["mtcm-viz", "--help"]
try:
    main()
except SystemExit:
    pass
print("imported:", sorted(m for m in sys.modules if m.startswith(("cli.", "mtcm_model", "mtcm_viz", "torch"))))
"""


def test_top_level_help_lists_every_command_without_building_one():
    out = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, check=True).stdout
    for name, (_, _, summary) in COMMANDS.items():
        assert f"{name}  " in out and summary in out
    assert out.strip().endswith("imported: ['cli.main']")  # no command module, no mtcm_model, no torch


def test_each_listed_summary_is_the_commands_own_first_help_line():
    for name, (_, _, summary) in COMMANDS.items():
        assert build_command(name).get_short_help_str(limit=200) == summary, name


def test_train_choices_are_the_registrys():
    res = CliRunner().invoke(app, ["train", "--help"], terminal_width=200)
    assert res.exit_code == 0
    for values in (MODEL_TYPES, tuple(PRESETS), NEGATIVES, D_FUSIONS):
        assert "<" + "|".join(values) + ">" in res.output
    res = CliRunner().invoke(app, ["train", "x", "--out", "y", "--model", "nope"])
    assert res.exit_code == 2 and "mtcm-ctx" in res.output


def test_help_shows_metavars_a_person_reads_and_fits_80_columns():
    import re

    runner = CliRunner()
    names = [[n] for n in COMMANDS if n not in ("dataset", "features")]
    names += [["dataset", n] for n in ("synth", "stats", "view", "fix")] + [["features", "extract"]]
    for name in names:
        res = runner.invoke(app, [*name, "--help"], env={"COLUMNS": "80"}, terminal_width=80)
        assert res.exit_code == 0, (name, res.output)
        placeholders = [m for m in re.findall(r"<[^<>|]+>", res.output) if m not in ("<errors>",)]
        assert not placeholders, (name, placeholders)  # no <int range>, <list[Path]>, <float>, <path>
        assert max(len(line) for line in res.output.splitlines()) <= 80, name
