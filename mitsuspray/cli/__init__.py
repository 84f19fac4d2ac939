"""The ``mitsuspray`` command. Only this package parses arguments.

One module per subcommand, each with ``add_parser(subparsers)`` and ``run(args)``; ``run``
calls library functions and prints. Argument types and option groups shared by several
subcommands live in :mod:`mitsuspray.cli.options`. Library errors (``ValueError`` and its
subclasses, missing files, no usable libLLVM) become one clear line and exit code 2; running out
of memory is one line too; a warning prints as one line ``mitsuspray: warning: ...`` (not
Python's two lines with the category and the source line that raised it).
"""

from __future__ import annotations

import argparse
import sys
import warnings

from mitsuspray._llvm import LLVMNotFoundError
from mitsuspray._plugins import PluginError
from mitsuspray._version import __version__
from mitsuspray.cli import batch, compare, demo, figure, info, mie, penetration, render, validate
from mitsuspray.cli.options import cli_phrasing

__all__ = ["build_parser", "main", "show_warning"]

# Pipeline order in --help: main job first, then read -> render -> validate -> batch.
SUBCOMMANDS = (demo, info, penetration, render, validate, compare, batch, mie, figure)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mitsuspray",
        description="Turn Lagrangian spray CFD snapshots into the Mie-scattering image a camera records.",
    )
    parser.add_argument("--version", action="version", version=f"mitsuspray {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    for command in SUBCOMMANDS:
        command.add_parser(sub)
    return parser


def show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """``warnings.showwarning`` of the command: one line, the message only."""
    text = " ".join(str(message).split())  # one line, whatever the message's own layout
    print(f"mitsuspray: warning: {text}", file=sys.stderr if file is None else file)


def main(argv: list[str] | None = None) -> int:
    with warnings.catch_warnings():  # restored on return (main may be called in-process)
        warnings.showwarning = show_warning
        return _main(argv)


def _main(argv: list[str] | None) -> int:
    try:
        parser = build_parser()  # consults the registries: a bad MITSUSPRAY_PLUGINS file fails here
    except PluginError as exc:
        print(f"mitsuspray: error: {exc}", file=sys.stderr)
        return 2
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # a bad argument (exit 2, message printed) or --help (exit 0)
        return exc.code if isinstance(exc.code, int) else 2
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError, NotADirectoryError, LLVMNotFoundError) as exc:
        print(f"mitsuspray {args.command}: error: {cli_phrasing(str(exc))}", file=sys.stderr)
        return 2
    except MemoryError:  # render names the scene's budget (cli.render); elsewhere, say what to lower
        print(f"mitsuspray {args.command}: error: out of memory; lower the scene's "
              "grid.memory_limit_MB (inputs past it are refused before they are allocated) or "
              "camera.resolution", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
