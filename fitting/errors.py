"""Errors of a fit request: one line, fit for a terminal (the CLI exits non-zero)."""

from __future__ import annotations

from diffgz.errors import ArgumentError, DiffgzError


class FitError(DiffgzError):
    """A fit that cannot be set up: unknown parameter, init out of range, bad target."""


class FitArgumentError(FitError, ArgumentError):
    """A fit request with a bad argument value (what to fit, an init, a solver, a mode): the
    command line exits 2."""
