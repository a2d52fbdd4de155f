"""Errors of a fit request: one line, fit for a terminal (the CLI exits non-zero)."""

from __future__ import annotations

from diffgz.errors import DiffgzError


class FitError(DiffgzError):
    """A fit that cannot be set up: unknown parameter, init out of range, bad target."""
