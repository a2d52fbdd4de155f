"""``python -m diffgz`` is the ``diffgz`` command."""

from .cli import entry

entry()
