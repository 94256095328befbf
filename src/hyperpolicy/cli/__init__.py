"""The ``hyperpolicy`` command line.

Each command group lives in its own module that exposes ``register(subparsers)``; this file only
collects them. A command handler receives the parsed ``argparse.Namespace`` and returns an exit code.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import sys

# Modules under hyperpolicy.cli that add subcommands, in the order shown by --help.
COMMAND_MODULES = ("quickstart", "robots", "train", "experts", "distill", "demos", "vla", "lora", "bench", "analysis")
# In a command group's help, replaced by the names of the subcommands it registered.
SUBCOMMANDS = "{subcommands}"


def package_version() -> str:
    """The installed distribution's version (``pyproject.toml``), or a note when running from a bare source tree."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("hyperpolicy")
    except PackageNotFoundError:
        return "unknown (not installed; pip install -e . records the version)"


class CLIError(Exception):
    """A user-facing error: printed without a traceback, exit code 2."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hyperpolicy",
        description="Generalist robot policies with hypernetworks.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {package_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        module = importlib.import_module(f"hyperpolicy.cli.{name}")
        module.register(sub)
    _list_subcommands(sub)
    return parser


def _list_subcommands(sub: argparse._SubParsersAction) -> None:
    """Fill ``{subcommands}`` in each command group's one-line help with the subcommands it registered."""
    for row in sub._choices_actions:  # the rows of the COMMAND list in --help
        group = sub.choices[row.dest]
        names = [c for a in group._actions if isinstance(a, argparse._SubParsersAction) for c in a.choices]
        if row.help and SUBCOMMANDS in row.help:
            if not names:
                raise AssertionError(f"'{row.dest}' help names {SUBCOMMANDS} but it has no subcommands")
            row.help = row.help.replace(SUBCOMMANDS, ", ".join(names))


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from hyperpolicy.runs.lock import RunStopped

    try:
        code = int(args.func(args) or 0)
        sys.stdout.flush()  # a closed pipe shows here, inside the handler below, not at interpreter exit
        return code
    except BrokenPipeError:
        # the reader went away (``hyperpolicy robots info DIR | head -1``): stop quietly, as the Python docs'
        # SIGPIPE note does: point stdout at devnull so that the interpreter's final flush does not fail again
        with contextlib.suppress(OSError, ValueError):  # a stdout without a file descriptor (captured in tests)
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except RunStopped as e:
        print(f"hyperpolicy {args.command}: {e}", file=sys.stderr)
        return 143  # 128 + SIGTERM, as a process ended by the signal reports it
    except CLIError as e:
        print(f"hyperpolicy {args.command}: error: {e}", file=sys.stderr)
        return 2
    except (ValueError, FileNotFoundError, OSError) as e:
        # Library errors (MorphologyError, DatasetError, ...) derive from ValueError and carry
        # the file and field in their message; a failed write of an output is a WriteError naming the file.
        print(f"hyperpolicy {args.command}: error: {type(e).__name__}: {e}{_disk_full_note(e)}", file=sys.stderr)
        return 2
    except Exception as e:
        if type(e).__name__ != "SafetensorError":  # a bug: its traceback is the report
            raise
        # safetensors' own error type (no OSError) from a write that no writer named (they raise WriteError)
        print(f"hyperpolicy {args.command}: error: {type(e).__name__}: {e}{_disk_full_note(e)}", file=sys.stderr)
        return 2


def _disk_full_note(e: BaseException) -> str:
    """" (the disk is full)" after an error of a full disk that does not say so itself, else ""."""
    from hyperpolicy.utils.io import DISK_FULL, WriteError, errno_of

    return " (the disk is full)" if errno_of(e) in DISK_FULL and not isinstance(e, WriteError) else ""


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
