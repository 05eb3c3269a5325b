"""The triage categories' names, in the order reports list them (what each means: ``mtcm_viz.triage.samples``). No imports, so that
the command line can list them in its help without loading numpy."""

from __future__ import annotations

from typing import Final

CATEGORIES: Final = (
    "correct",
    "ambiguous",
    "unsure",
    "none_likely",
    "wrong_source",
    "misclassified",
    "correct_reject",
    "false_accept",
)
ERROR_CATEGORIES: Final = ("ambiguous", "unsure", "none_likely", "wrong_source", "misclassified", "false_accept")
