"""Logging configuration shared by the CLI and the run folders.

rcrid logs through the standard :mod:`logging` module, each module with
``logging.getLogger(__name__)`` (so under the ``rcrid`` logger). The console handler
shows warnings and errors (INFO with ``--verbose``, DEBUG with ``--debug``); a run folder's
``log.txt`` always records DEBUG from rcrid and INFO from everything else, plus Python
warnings. Records logged with ``extra=FILE_ONLY`` (a failed stage, the end of a failed run)
go to the log file only: the CLI prints the error once, as its last line.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

__all__ = ["setup_logging", "attach_file", "detach_file", "FILE_FORMAT", "FILE_ONLY"]

CONSOLE_FORMAT = "%(levelname)s %(name)s: %(message)s"
FILE_FORMAT = "%(asctime)s.%(msecs)03d %(levelname)-7s %(name)s: %(message)s"
DATE_FORMAT = "%Y-%m-%dT%H:%M:%S"

_CONSOLE_TAG = "_rcrid_console"
#: ``extra=`` of a record meant for the log file only (the CLI reports the error itself)
FILE_ONLY = {"rcrid_file_only": True}


def _not_file_only(record: logging.LogRecord) -> bool:
    return not getattr(record, "rcrid_file_only", False)


class _StderrHandler(logging.StreamHandler):
    """Writes to whatever ``sys.stderr`` is at the time of each record.

    A handler that kept the stream object of the moment it was made would write into a
    closed stream after ``sys.stderr`` was swapped (test capture, redirection).
    """

    def __init__(self):
        super().__init__()

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, value):  # StreamHandler.__init__ and setStream assign it: ignore
        pass


def setup_logging(quiet: bool = False, debug: bool = False, stream=None,
                  verbose: bool = False) -> logging.Handler:
    """Configure the console handler on the root logger (idempotent).

    Parameters
    ----------
    quiet : bool
        Only warnings and errors on the console (the default level too; ``quiet`` is kept
        for callers that set it, the CLI's ``--quiet`` also silences progress output).
    debug : bool
        Everything down to DEBUG on the console (wins over ``quiet`` and ``verbose``).
    verbose : bool
        INFO records on the console too (wins over ``quiet``).
    stream : file-like, optional
        Console stream, default ``sys.stderr``.

    Returns
    -------
    logging.Handler
        The console handler.
    """
    root = logging.getLogger()
    for h in list(root.handlers):
        if getattr(h, _CONSOLE_TAG, False):
            root.removeHandler(h)
    handler = logging.StreamHandler(stream) if stream is not None else _StderrHandler()
    setattr(handler, _CONSOLE_TAG, True)
    handler.setFormatter(logging.Formatter(CONSOLE_FORMAT))
    handler.addFilter(_not_file_only)
    handler.setLevel(logging.DEBUG if debug else logging.INFO if verbose else logging.WARNING)
    root.addHandler(handler)
    # rcrid's own records reach every handler; third-party libraries stay at INFO
    root.setLevel(min(root.level or logging.WARNING, logging.INFO))
    logging.getLogger("rcrid").setLevel(logging.DEBUG)
    logging.captureWarnings(True)
    return handler


def attach_file(path: str | Path) -> logging.FileHandler:
    """Attach a UTF-8 file handler writing DEBUG and up to ``path`` (appending)."""
    handler = logging.FileHandler(path, mode="a", encoding="utf-8")
    handler.setFormatter(logging.Formatter(FILE_FORMAT, DATE_FORMAT))
    handler.setLevel(logging.DEBUG)
    root = logging.getLogger()
    root.addHandler(handler)
    if root.level == logging.NOTSET or root.level > logging.INFO:
        root.setLevel(logging.INFO)
    if logging.getLogger("rcrid").getEffectiveLevel() > logging.DEBUG:
        logging.getLogger("rcrid").setLevel(logging.DEBUG)
    logging.captureWarnings(True)
    return handler


def detach_file(handler: logging.Handler) -> None:
    """Flush, close and remove a handler returned by :func:`attach_file`."""
    logging.getLogger().removeHandler(handler)
    handler.flush()
    handler.close()
