"""The one quantizer of the project: rounding a sensor value to the nearest multiple of the
ADC or encoder step, halves up, in the order of operations the generated C code uses."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["quantize"]


def quantize(x, q: float):
    """Round ``x`` to the nearest multiple of ``q``, halves up: ``q * floor(x / q + 1/2)``.

    Parameters
    ----------
    x : float or ndarray
        Value(s) to quantize.
    q : float
        Quantization step (> 0); ``q = 0`` leaves ``x`` unchanged.

    Returns
    -------
    float or ndarray
        Same type as ``x``. Infinite and NaN values propagate.

    Notes
    -----
    The scalar and the array path perform the same IEEE double operations (a division,
    an addition, ``floor``, a multiplication), as the co-simulation runner and the HIL
    target do in C, so every engine quantizes bit for bit alike.
    """
    if q == 0:
        return x
    if isinstance(x, np.ndarray):
        return q * np.floor(x / q + 0.5)
    t = x / q + 0.5
    if t - t == 0.0:  # finite (math.floor refuses inf and NaN)
        return q * float(math.floor(t))
    return q * t
