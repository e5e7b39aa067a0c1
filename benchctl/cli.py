"""The command line: the only layer that prints errors and chooses exit codes.

Each sub-command is a module in :mod:`benchctl.commands` exposing ``NAME``, ``HELP``,
``add_arguments(parser)`` and ``run(args) -> int``. Modules listed in
``COMMAND_MODULES`` that do not exist yet are simply not offered. When the command
line names a command first (``benchctl dry-run PLAN``), only that command's module is
imported (the module of ``x-y`` is ``x_y``): the others' imports (the report's
matplotlib, the recording readers) are a part of a second of start-up. Anything
else (``--help``, ``--version``, no or an unknown command) gets the full parser.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from benchctl import __version__
from benchctl.errors import EXIT_BAD_INPUT, EXIT_FAILURE, BenchError

COMMAND_MODULES = ("analyze", "validate", "dry_run", "run", "resume", "restore", "report")


def _load_commands(names: Sequence[str] = COMMAND_MODULES) -> list:
    modules = []
    for name in names:
        try:
            modules.append(importlib.import_module(f"benchctl.commands.{name}"))
        except ModuleNotFoundError as exc:
            if exc.name != f"benchctl.commands.{name}":
                raise
    return modules


def _named_command(argv: Sequence[str]) -> str | None:
    """The module of the command ``argv`` starts with, if it is one (else None)."""
    if not argv:
        return None
    module = argv[0].replace("-", "_")
    if argv[0].startswith("-") or module not in COMMAND_MODULES:
        return None
    loaded = _load_commands((module,))
    return module if loaded and loaded[0].NAME == argv[0] else None


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """Build the ``benchctl`` argument parser with every available sub-command.

    Parameters
    ----------
    only : str, optional
        Offer this command module (an entry of ``COMMAND_MODULES``) alone.
    """
    parser = argparse.ArgumentParser(
        prog="benchctl",
        description="Live stability-margin sweeps on an engine test bench over XCP.",
    )
    parser.add_argument("--version", action="version", version=f"benchctl {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for module in _load_commands(COMMAND_MODULES if only is None else (only,)):
        p = sub.add_parser(module.NAME, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run benchctl; return the process exit status.

    Exit status: 0 success, 1 failure, 2 bad input, 3 sweep stopped early.
    """
    hook = sys.excepthook
    arguments = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(_named_command(arguments))
    args = parser.parse_args(arguments)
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
