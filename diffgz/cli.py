"""The ``diffgz`` command line.

    diffgz render [SCENE.json] [-o OUT.ppm|OUT.png] [--interp flat|color|normals]

With no scene it renders the built-in default (a generated torus under Application4's
camera, lights and material). Errors print one line and exit non-zero.
"""

from __future__ import annotations

import argparse
import sys
import time

from .errors import ArgumentError, DiffgzError
from .defaults import INTERP_MODES


class OneLineParser(argparse.ArgumentParser):
    """Argument errors in one line, exit 2, as for any bad input (also ``python -m fitting``)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def dispatch(parser, run, argv, name: str) -> int:
    """Parse, turn on the compilation cache (``diffgz.cache``) unless --no-cache, run the
    command, and turn a DiffgzError into one line and exit 1 (2 for a bad argument value,
    ``errors.ArgumentError``)."""
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    if not args.no_cache:
        from .cache import enable_compilation_cache

        enable_compilation_cache()
    try:
        return run(args)
    except DiffgzError as err:
        print(f"{name}: error: {err}", file=sys.stderr)
        return 2 if isinstance(err, ArgumentError) else 1


def exit_with(main, argv=None):
    """End the process with ``main(argv)``'s exit status, as ``sys.exit`` would, but without
    waiting for JAX's own clean-up at exit (its backends and compiled programs freed one by
    one: a tenth of a warm fit's wall time, for nothing a command line needs). Output is
    flushed first; every file a command writes is closed by then.
    For the command lines' entry points only: a test calls ``main`` itself."""
    import os

    try:
        code = main(argv)
    except SystemExit as stop:  # --help, --version and argument errors
        code = stop.code
    if code is None:
        code = 0
    elif not isinstance(code, int):
        print(code, file=sys.stderr)
        code = 1
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def package_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("diffgz")
    except PackageNotFoundError:  # a source tree that was not installed
        return "unknown (not installed)"


def common_options() -> argparse.ArgumentParser:
    """Options every command of both command lines takes (argparse parents)."""
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument(
        "--no-cache",
        action="store_true",
        help="do not keep compiled programs on disk (also: DIFFGZ_CACHE=0); see diffgz.cache",
    )
    return common


def _parser():
    parser = OneLineParser(
        prog="diffgz", description="Differentiable CSCI 580 Gz (HW4) renderer in JAX."
    )
    parser.add_argument("--version", action="version", version=f"diffgz {package_version()}")
    commands = parser.add_subparsers(dest="command", parser_class=OneLineParser)
    p = commands.add_parser(
        "render",
        parents=[common_options()],
        help="render a scene file (or the built-in default) to an image",
    )
    p.add_argument("scene", nargs="?", help="scene .json (default: the built-in torus scene)")
    p.add_argument(
        "-o", "--output", default="render.png", help="output .ppm or .png (default render.png)"
    )
    p.add_argument("--interp", choices=INTERP_MODES, help="override the scene's interpolation mode")
    return parser


def _render(args) -> int:
    from . import programs
    from .pipeline import display, render  # after argument parsing: --help stays fast
    from .images import write_image
    from .presets import default_scene
    from .scene import load_scene

    t0 = time.perf_counter()
    if args.scene is None:
        scene, what = default_scene(), "built-in torus scene"
    else:
        scene, what = load_scene(args.scene), args.scene
    if args.interp is not None:
        scene = scene.replace(interp=args.interp)
    # One program, read back from disk where an earlier run stored it (diffgz.programs).
    out = write_image(args.output, programs.run("render", lambda s: display(render(s)), scene))
    elapsed = time.perf_counter() - t0
    from .cache import cache_summary

    print(
        f"wrote {out} ({scene.width}x{scene.height}, {scene.interp}, "
        f"{scene.mesh.positions.shape[0]} triangles, {what}) in {elapsed:.2f} s; {cache_summary()}"
    )
    return 0


def main(argv=None) -> int:
    return dispatch(_parser(), _render, argv, "diffgz")


def entry():
    """The ``diffgz`` console command (``exit_with``)."""
    exit_with(main)


if __name__ == "__main__":
    entry()
