"""User-facing errors: the CLI prints their message on one line and exits 1, no traceback."""

from __future__ import annotations


class UserError(Exception):
    """A mistake in what the user handed us (a file, a flag); the message says what and where."""


class DatasetError(UserError):
    """A data set file is malformed; the message names the file, the line and the field."""
