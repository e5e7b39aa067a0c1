"""The command line: the only layer that prints errors and chooses exit codes.

Each sub-command is a module in :mod:`benchctl.commands` exposing ``NAME``, ``HELP``,
``add_arguments(parser)`` and ``run(args) -> int``. Modules listed in
``COMMAND_MODULES`` that do not exist yet are simply not offered.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from benchctl import __version__
from benchctl.errors import EXIT_BAD_INPUT, EXIT_FAILURE, BenchError

COMMAND_MODULES = ("analyze", "validate", "dry_run", "run", "resume", "restore", "report")


def _load_commands() -> list:
    modules = []
    for name in COMMAND_MODULES:
        try:
            modules.append(importlib.import_module(f"benchctl.commands.{name}"))
        except ModuleNotFoundError as exc:
            if exc.name != f"benchctl.commands.{name}":
                raise
    return modules


def build_parser() -> argparse.ArgumentParser:
    """Build the ``benchctl`` argument parser with every available sub-command."""
    parser = argparse.ArgumentParser(
        prog="benchctl",
        description="Live stability-margin sweeps on an engine test bench over XCP.",
    )
    parser.add_argument("--version", action="version", version=f"benchctl {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for module in _load_commands():
        p = sub.add_parser(module.NAME, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run benchctl; return the process exit status.

    Exit status: 0 success, 1 failure, 2 bad input, 3 sweep stopped early.
    """
    hook = sys.excepthook
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args._run(args))
    except BenchError as exc:
        print(f"benchctl: error: {exc}", file=sys.stderr)
        return exc.exit_status
    except KeyboardInterrupt:
        print("benchctl: interrupted", file=sys.stderr)
        return EXIT_FAILURE
    except OSError as exc:
        name = getattr(exc, "filename", None)
        prefix = f"{name}: " if name else ""
        print(f"benchctl: error: {prefix}{exc.strerror or exc}", file=sys.stderr)
        return EXIT_BAD_INPUT if isinstance(exc, FileNotFoundError) else EXIT_FAILURE
    finally:
        # pyxcp and pya2l install rich traceback hooks on import; keep ours.
        sys.excepthook = hook


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
