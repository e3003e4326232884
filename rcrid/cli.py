"""The ``rcrid`` command-line interface.

Each subcommand lives in its own module under :mod:`rcrid.commands` and exposes
``register(subparsers)``, which adds its parser and sets ``func`` to a callable taking the
parsed arguments and returning an exit status; :func:`main` maps errors to the exit
statuses listed in its Notes.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
import traceback

from rcrid import __version__
from rcrid.errors import RcridError
from rcrid.logsetup import setup_logging
from rcrid.progress import set_quiet

#: subcommand modules, in the order they appear in ``--help``
COMMAND_MODULES: list[str] = [
    "run", "demo", "sweep", "study", "build_fmus", "codegen", "cosim", "cexp", "hil",
]

EXIT_OS_ERROR = 1
EXIT_USAGE = 2
EXIT_VERIFY_FAILED = 3  # the value of rcrid.verify.EXIT_VERIFY_FAILED
EXIT_INTERNAL = 70
EXIT_INTERRUPTED = 130

log = logging.getLogger(__name__)


def _add_common(parser: argparse.ArgumentParser, suppress: bool) -> None:
    """--debug/--verbose/--quiet, accepted before and after the subcommand."""
    default = argparse.SUPPRESS if suppress else False
    parser.add_argument(
        "--debug", action="store_true", default=default,
        help="show debug messages, and the traceback on errors",
    )
    parser.add_argument(
        "--verbose", action="store_true", default=default,
        help="also show the INFO log lines (always in a run folder's log.txt)",
    )
    parser.add_argument(
        "--quiet", action="store_true", default=default,
        help="no progress bars and no stage lines; only warnings and errors",
    )


def _unavailable(name: str, exc: BaseException):
    def run(args):
        raise RcridError(
            f"command {name!r} is not available in this installation: "
            f"{type(exc).__name__}: {exc}"
        )

    return run


def build_parser() -> argparse.ArgumentParser:
    """The ``rcrid`` argument parser with every command module's subcommand registered."""
    parser = argparse.ArgumentParser(
        prog="rcrid",
        description=(
            "Robust-control-relevant identification and robust control for motion systems: "
            "FRF -> model set -> low-order robust controller -> C code and FMUs -> "
            "co-simulation and HIL rehearsal."
        ),
        epilog="Run 'rcrid COMMAND --help' for the options of a command.",
    )
    parser.add_argument("--version", action="version", version=f"rcrid {__version__}")
    _add_common(parser, suppress=False)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(f"rcrid.commands.{name}")
        except Exception as exc:  # a broken command must not take the whole CLI down
            p = sub.add_parser(name, help=f"(unavailable: {type(exc).__name__})")
            p.set_defaults(func=_unavailable(name, exc))
            continue
        module.register(sub)
    for p in sub.choices.values():
        _add_common(p, suppress=True)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the ``rcrid`` command with ``argv`` (default ``sys.argv[1:]``); return the exit status.

    Notes
    -----
    Exit status: 0 success; 2 a user error (an :class:`~rcrid.errors.RcridError`, or bad
    command-line usage), or the ``exit_code`` of the error class; 1 an operating-system error
    (file not found, permission denied, ...); 3 a ``[verify]`` criterion failed (``rcrid run``,
    ``cosim``, ``hil``; results and report are written, see :mod:`rcrid.verify`); 70 an
    internal error (a bug: please report it with the ``--debug`` traceback); 130 interrupted.
    Errors are printed as one line on stderr; the traceback is shown only with ``--debug``.
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv == ["--version"]:  # answer without importing the command modules
        print(f"rcrid {__version__}")
        return 0
    parser = build_parser()
    args = parser.parse_args(argv)
    debug = bool(getattr(args, "debug", False))
    quiet = bool(getattr(args, "quiet", False))
    verbose = bool(getattr(args, "verbose", False))
    setup_logging(quiet=quiet, debug=debug, verbose=verbose)
    set_quiet(quiet)
    if not getattr(args, "func", None):
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    try:
        return int(args.func(args) or 0)
    except RcridError as exc:
        return _fail(f"error: {exc}", exc.exit_code, debug)
    except KeyboardInterrupt:
        print("rcrid: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        # the reader of stdout stopped (`rcrid study --list | head -1`): not an error, and
        # nothing more to say; stdout goes to the null device so that the final flush at
        # exit does not fail again
        try:
            import os

            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        except (OSError, ValueError):
            pass
        return 0
    except OSError as exc:
        return _fail(f"error: {exc}", EXIT_OS_ERROR, debug)
    except Exception as exc:
        hint = "" if debug else " (run with --debug for the traceback, and please report it)"
        return _fail(f"internal error: {type(exc).__name__}: {exc}{hint}", EXIT_INTERNAL, debug)


def _fail(message: str, code: int, debug: bool) -> int:
    if debug:
        traceback.print_exc(file=sys.stderr)
    first = message.splitlines()[0] if message else "error"
    print(f"rcrid: {first}", file=sys.stderr)
    return code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
