"""Progress bars for loops that can take more than a few seconds.

Use :func:`progress` instead of ``tqdm`` directly. Bars are written to stderr; they are off
when stderr is not a terminal (CI, pipes, log files) and with the CLI's ``--quiet``
(:func:`set_quiet`). The environment variable ``RCRID_PROGRESS`` overrides both: ``0`` turns
bars off, ``1`` forces them on.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterable
from typing import Any

from tqdm.auto import tqdm

__all__ = ["progress", "set_quiet", "is_quiet", "enabled"]

_quiet = False


def set_quiet(quiet: bool) -> None:
    """Switch progress bars off (``True``) or back to automatic (``False``)."""
    global _quiet
    _quiet = bool(quiet)


def is_quiet() -> bool:
    """Whether :func:`set_quiet` turned progress output off."""
    return _quiet


def enabled(stream: Any = None) -> bool:
    """Whether a bar written to ``stream`` (default stderr) would be shown."""
    env = os.environ.get("RCRID_PROGRESS", "").strip()
    if env == "0":
        return False
    if env == "1":
        return True
    if _quiet:
        return False
    stream = sys.stderr if stream is None else stream
    isatty = getattr(stream, "isatty", None)
    try:
        return bool(isatty and isatty())
    except ValueError:  # closed stream
        return False


def progress(
    iterable: Iterable | None = None,
    desc: str | None = None,
    total: int | float | None = None,
    **kwargs: Any,
) -> tqdm:
    """A tqdm bar over ``iterable`` that respects ``--quiet`` and non-terminal output.

    Parameters
    ----------
    iterable : iterable, optional
        What to iterate over. Without it, use the returned bar as a context manager and
        call ``.update(n)``.
    desc : str, optional
        Short label shown before the bar.
    total : int or float, optional
        Number of expected iterations, if ``len(iterable)`` is not available.
    **kwargs
        Passed on to :class:`tqdm.tqdm` (e.g. ``unit``, ``leave``).

    Returns
    -------
    tqdm.tqdm
        Iterates exactly like ``iterable`` whether or not the bar is shown.

    Examples
    --------
    ::

        from rcrid.progress import progress
        for nx in progress(orders, desc="identification", unit="order"):
            ...
    """
    file = kwargs.pop("file", sys.stderr)
    kwargs.setdefault("dynamic_ncols", True)
    kwargs.setdefault("leave", False)
    return tqdm(iterable, desc=desc, total=total, file=file, disable=not enabled(file), **kwargs)
