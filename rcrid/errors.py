"""Exception hierarchy of rcrid.

Every error that a user can cause derives from :class:`RcridError`, so that the
CLI can print it as one line and exit with a non-zero status. Each subclass
also derives from the matching built-in (``ValueError``, ``RuntimeError``) so
that callers who catch the built-ins keep working.
"""

from __future__ import annotations


class RcridError(Exception):
    """Base class of all errors raised on purpose by rcrid."""

    #: process exit status used by the CLI for this error class
    exit_code = 2


class InputError(RcridError, ValueError):
    """An argument, array or file has the wrong shape, type or value."""


class StudyError(InputError):
    """A study file is malformed: unknown key, wrong type or value out of range."""


class FRFError(InputError):
    """Frequency-response data is malformed (grid, shape, finiteness, file format)."""


class StabilityError(RcridError, RuntimeError):
    """A stability assumption does not hold (e.g. a controller does not stabilize the plant)."""


class IdentificationError(RcridError, RuntimeError):
    """Identification failed or was asked for something inadmissible."""


class SynthesisError(RcridError, RuntimeError):
    """Controller synthesis failed (H-infinity assumptions, Riccati, D-scale fit)."""


class CodegenError(RcridError, RuntimeError):
    """Discretization or code/FMU generation cannot produce a trustworthy artifact."""


class RunFolderError(RcridError, OSError):
    """A run folder cannot be used (exists and is not empty, or is not writable)."""


class HILError(RcridError, RuntimeError):
    """The hardware-in-the-loop rehearsal failed or was misconfigured."""
