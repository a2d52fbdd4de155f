"""Errors that users see: one line, naming the file, the line and the reason."""

from __future__ import annotations


class DiffgzError(Exception):
    """Any error diffgz raises on bad input. Its message is one line, fit for a terminal."""


class InputFileError(DiffgzError):
    """A file that cannot be read, or whose content is malformed.

    ``path`` and (where known) ``line`` say where; the message reads ``path:line: reason``.
    """

    def __init__(self, path, reason: str, line: int | None = None):
        self.path = str(path)
        self.line = line
        self.reason = reason
        where = self.path if line is None else f"{self.path}:{line}"
        super().__init__(f"{where}: {reason}")


class ArgumentError(DiffgzError):
    """A bad value of an argument: an unknown name, a malformed number, an option that
    contradicts another (the command lines exit 2 for it, as for a malformed command)."""


class SceneError(DiffgzError):
    """A scene (file or Python object) with a missing, mistyped or out-of-range field."""


class GzError(DiffgzError):
    """Misuse of the Gz-style API: unknown token, wrong value type, stack overflow."""
