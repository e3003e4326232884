"""Experimental controller C_exp (thesis Table 7.1) and a PID in python-control form.

:func:`experimental_controller` sets the gain of the fixed shape :func:`cexp_shape` from the
plant (model or FRF); its Notes give the transfer function.
"""

from __future__ import annotations

import control
import numpy as np

from rcrid.errors import InputError
from rcrid.frf import FRF, freqresp, interp_frf

__all__ = ["experimental_controller", "cexp_shape", "plant_response_at", "pid_controller"]


def _w(f):
    return 2 * np.pi * f


def cexp_shape(fbw_hz: float) -> control.StateSpace:
    """Unit-gain (k_c = 1) shape of C_exp for one axis, as a 3-state StateSpace.

    Realized as a series connection of first-order sections (no polynomial expansion).
    """
    fbw = float(fbw_hz)
    if not np.isfinite(fbw) or fbw <= 0:
        raise InputError(f"bandwidth fBW must be a positive finite number of Hz, got {fbw_hz!r}")
    ft = 0.85 * fbw
    wi, wz, wp, wl = _w(ft / 10), _w(ft / 2), _w(2 * ft), _w(10 * ft)
    # (s + wi)/s  = 1 + wi/s
    integ = control.ss([[0.0]], [[1.0]], [[wi]], [[1.0]])
    # (s/wz + 1)/(s/wp + 1) = wp/wz + (1 - wp/wz) wp/(s + wp)
    leadlag = control.ss([[-wp]], [[wp]], [[1.0 - wp / wz]], [[wp / wz]])
    lowpass = control.ss([[-wl]], [[wl]], [[1.0]], [[0.0]])
    return control.series(integ, leadlag, lowpass)


def plant_response_at(plant, f_hz) -> np.ndarray:
    """Plant response at frequencies ``f_hz`` (shape (M, ny, nu)) from an LTI model or FRF."""
    f = np.atleast_1d(np.asarray(f_hz, float))
    if isinstance(plant, FRF):
        return interp_frf(plant.f_hz, plant.H, f)
    if isinstance(plant, control.StateSpace | control.TransferFunction):
        order = np.argsort(f)
        H = np.empty((f.size, plant.noutputs, plant.ninputs), complex)
        H[order] = freqresp(plant, f[order]) if np.all(np.diff(f[order]) > 0) else np.stack(
            [freqresp(plant, [fk])[0] for fk in f[order]]
        )
        return H
    raise InputError(
        "plant must be a python-control StateSpace/TransferFunction or an FRF, "
        f"got {type(plant).__name__}"
    )


def _per_axis(fbw_hz, n):
    fb = np.atleast_1d(np.asarray(fbw_hz, float))
    if fb.size == 1:
        fb = np.full(n, fb[0])
    if fb.size != n:
        raise InputError(f"need one bandwidth or {n} (one per axis), got {fb.size}")
    bad = np.flatnonzero(~np.isfinite(fb) | (fb <= 0))
    if bad.size:
        raise InputError(
            f"bandwidth of axis {bad[0]} must be positive and finite, got {fb[bad[0]]}"
        )
    return fb


def _plant_dims(plant):
    if isinstance(plant, FRF):
        return plant.ny, plant.nu
    if isinstance(plant, control.StateSpace | control.TransferFunction):
        return plant.noutputs, plant.ninputs
    raise InputError(
        "plant must be a python-control StateSpace/TransferFunction or an FRF, "
        f"got {type(plant).__name__}"
    )


def experimental_controller(fbw_hz, plant, *, return_gain: bool = False):
    """Experimental controller C_exp of Table 7.1 with k_c set from the plant.

    Parameters
    ----------
    fbw_hz : float or array_like, shape (n,)
        Desired bandwidth(s) in Hz; the controller crosses over at 0.85 fBW.
    plant : control.StateSpace, control.TransferFunction or FRF
        Plant Po (ny x nu, square for MIMO); used only for k_c (|Po_ii C_ii| = 1 at 0.85 fBW_i).
    return_gain : bool
        Also return the gains k_c (ndarray, shape (n,)).

    Returns
    -------
    C : control.StateSpace
        Continuous-time controller, nu x ny, diagonal for MIMO (3 states per axis).
    k_c : ndarray, optional

    Notes
    -----
    With f~ = 0.85 fBW and w(f) = 2 pi f::

        C_exp(s) = k_c (s + w(f~/10))/s * (s/w(f~/2) + 1)/(s/w(2 f~) + 1) * 1/(s/w(10 f~) + 1)

    an integrator with its zero at f~/10, a lead-lag with zero f~/2 and pole 2 f~, and a
    first-order low-pass at 10 f~. The gain k_c makes |Po(j w(f~)) C_exp(j w(f~))| = 1,
    evaluated on the plant model or on its FRF (log-interpolated). For a MIMO (square,
    decoupled) plant the controller is diagonal: axis i uses fBW_i and the diagonal element
    Po_ii.
    """
    ny, nu = _plant_dims(plant)
    if ny != nu:
        raise InputError(
            f"a diagonal experimental controller needs a square (decoupled) plant, got {ny}x{nu}"
        )
    fb = _per_axis(fbw_hz, ny)
    blocks = []
    kc = np.empty(ny)
    for i in range(ny):
        ft = 0.85 * fb[i]
        shape = cexp_shape(fb[i])
        p = plant_response_at(plant, [ft])[0, i, i]
        c = freqresp(shape, [ft])[0, 0, 0]
        mag = abs(p * c)
        if not np.isfinite(mag) or mag == 0:
            raise InputError(f"plant response of axis {i} at {ft:.6g} Hz is zero or not finite")
        kc[i] = 1.0 / mag
        blocks.append(control.ss(shape.A, shape.B, kc[i] * shape.C, kc[i] * shape.D))
    C = blocks[0] if ny == 1 else control.append(*blocks)
    C = control.ss(C.A, C.B, C.C, C.D, name="C_exp")
    return (C, kc) if return_gain else C


def pid_controller(kp, ki, kd, tau, n: int = 1) -> control.StateSpace:
    """Diagonal PID with a low-pass, per channel
    ``C(s) = (kp + ki/s + kd s / (tau s + 1)) / (tau s + 1)``, as a StateSpace.

    Parameters
    ----------
    kp, ki, kd, tau : float or sequence of float
        One value for all ``n`` channels or one per channel. ``tau`` > 0 (s) is the time
        constant of the derivative low-pass, which also filters the controller output.
    n : int
        Number of channels (the controller is n x n and diagonal).

    Returns
    -------
    control.StateSpace
        Continuous time, strictly proper; per channel one integrator state (if
        ``ki != 0``), one derivative-filter state (if ``kd != 0``) and one output low-pass
        state.

    Notes
    -----
    The output low-pass makes C strictly proper, as the method needs: the loop-shaping
    weight ``W2^-1`` grows like s, so the shaped controller ``W1^-1 C W2^-1`` is proper only
    for a strictly proper C. With ``tau`` well above the loop crossover (a tenth of the
    crossover period or less) it changes the loop little; it is the usual sensor-noise
    roll-off of a motion controller. The derivative is realized as ``kd/tau (e - x_d)``
    with ``tau x_d' = e - x_d``.
    """
    vals = []
    for name, v in (("kp", kp), ("ki", ki), ("kd", kd), ("tau", tau)):
        a = np.atleast_1d(np.asarray(v, float))
        if a.size == 1:
            a = np.full(n, a[0])
        if a.size != n or not np.all(np.isfinite(a)):
            raise InputError(f"controller.{name}: need one finite value or {n} (one per "
                             f"channel), got {a.size}")
        vals.append(a)
    kp_, ki_, kd_, tau_ = vals
    if np.any(tau_ <= 0):
        raise InputError(f"controller.tau = {tau_.tolist()}: expected time constants > 0 s "
                         "(the low-pass of the derivative and the output)")
    chans = []
    for i in range(n):
        A, B, Cm, D = [], [], [], kp_[i]
        if ki_[i] != 0:  # integrator
            A.append(0.0)
            B.append(1.0)
            Cm.append(ki_[i])
        if kd_[i] != 0:  # filtered derivative
            A.append(-1.0 / tau_[i])
            B.append(1.0 / tau_[i])
            Cm.append(-kd_[i] / tau_[i])
            D += kd_[i] / tau_[i]
        k = len(A)
        core = control.ss(np.diag(A) if k else np.zeros((0, 0)), np.reshape(B, (k, 1)),
                          np.reshape(Cm, (1, k)), [[D]])
        lp = control.ss([[-1.0 / tau_[i]]], [[1.0 / tau_[i]]], [[1.0]], [[0.0]])
        chans.append(control.series(core, lp))
    C = chans[0] if n == 1 else control.append(*chans)
    return control.ss(C.A, C.B, C.C, C.D)
