"""``python -m fitting``: the fitting command line (``fitting.cli``)."""

from diffgz.cli import exit_with

from .cli import main

exit_with(main)
