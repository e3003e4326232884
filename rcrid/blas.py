"""BLAS thread control for the small, many linear-algebra calls of the numerics.

:func:`one_blas_thread` limits every BLAS library loaded in the process to one thread and
restores their settings on exit (measurements in its Notes).
"""

from __future__ import annotations

import contextlib

__all__ = ["one_blas_thread"]

_LIBS = None


class _OneThread:
    """Context: set each library to one thread on entry, restore it on exit."""

    def __init__(self, libs):
        self.libs = libs
        self.saved = []

    def __enter__(self):
        self.saved = [lib.get_num_threads() for lib in self.libs]
        for lib, n in zip(self.libs, self.saved, strict=True):
            if n != 1:
                lib.set_num_threads(1)
        return self

    def __exit__(self, *exc):
        for lib, n in zip(self.libs, self.saved, strict=True):
            if n != 1:
                lib.set_num_threads(n)
        return False


def one_blas_thread():
    """A context manager running the enclosed code with single-threaded BLAS.

    Nested use is fine; the settings in force on entry are restored on exit, also after an
    exception. The setting is process-wide (BLAS libraries keep one thread count).

    Notes
    -----
    The frequency responses (:mod:`rcrid.frf`) and the identification solver (:mod:`rcrid.fit`)
    work on small or tall-and-thin matrices. On them a multi-threaded BLAS spends more time
    starting, spin-waiting and joining threads than computing, badly so on a loaded machine.
    Measured on 2 cores:

    - the SISO nx = 6 fit on 1000 lines: 7.0 -> 2.6 ms;
    - the 3x3 reticle block at nx = 12: 0.24 -> 0.13 s;
    - the 6x6 block at nx = 12: 7.4 -> 4.9 s. Even its 72000 x 80 QR factorizations run faster
      on one thread.

    numpy's and scipy's OpenBLAS are separate libraries (the solver's QR runs in scipy's), so
    every library is limited. The library handles come from threadpoolctl, looked up once;
    entering and leaving costs a few microseconds. Where threadpoolctl finds no BLAS library
    it is a no-op.
    """
    global _LIBS
    if _LIBS is None:
        try:
            import numpy  # noqa: F401 - load numpy's and scipy's BLAS before looking
            import scipy.linalg  # noqa: F401
            from threadpoolctl import ThreadpoolController

            libs = ThreadpoolController().select(user_api="blas").lib_controllers
            _LIBS = list(libs) if libs else False
        except Exception:  # noqa: BLE001 - optional speed-up only
            _LIBS = False
    if _LIBS is False:
        return contextlib.nullcontext()
    return _OneThread(_LIBS)
