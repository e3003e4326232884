"""Pure-Python discrete closed loop with the HIL's delay, quantization and hold semantics.

No frames, no bus: :func:`reference_loop` is the loop the lock-step rehearsal must reproduce
exactly, and with ``u_lsb = 0`` it is the signal flow of the co-simulation reference (the
tests check both equalities); the per-tick equations are in its Notes.
"""

from __future__ import annotations

import numpy as np

from rcrid.sim.reference import zoh

__all__ = ["reference_loop"]


def reference_loop(plant, controller, r, Ts: float, n_ticks: int, *, quant: float = 0.0,
                   u_lsb: float = 0.0, u_lim: float = 10.0, u_min=-10.0, u_max=10.0,
                   w=None, d_in=None, hold=()):
    """Run the reference loop; returns ``(y, s, v)`` arrays with ``n_ticks`` rows.

    Parameters
    ----------
    plant : python-control StateSpace, continuous (ZOH-discretized here) or discrete
    controller : ControllerStep
    r : array (N, n_r)
    Ts : float
    n_ticks : int
    quant : float
        ADC step (m), 0 = off.
    u_lsb, u_lim : float
        Actuator frame LSB (V) and full scale (V); ``u_lsb = 0``: no frame quantization.
    u_min, u_max : float or array
        DAC range.
    w, d_in : arrays, optional
        Sensor disturbance + noise, input disturbance.
    hold : iterable of int
        Ticks whose controller reply is lost.

    Notes
    -----
    Per tick ``k``::

        y   = C x + D u_prev                        (plant output at t_k)
        s   = q * floor((y + w_k) / q + 1/2)        (ADC quantization, q = 0: off)
        u   = ctrl.step(r_k, s)
        uq  = lsb * rint(clip(u, -lim, lim) / lsb)  (actuator frame quantization; lsb = 0: off)
        u_in = v + d_in_k,  x = Ad x + Bd u_in      (v: DAC output held from the previous tick)
        v  <- clip(uq, u_min, u_max) unless k is in ``hold`` (reply k lost: previous output held)
    """
    A, B, C, D = (np.atleast_2d(np.asarray(m, float)) for m in (plant.A, plant.B, plant.C, plant.D))
    if getattr(plant, "dt", 0):
        Ad, Bd = A, B
    else:
        Ad, Bd = zoh(A, B, Ts)
    nu, ny = B.shape[1], C.shape[0]
    r = np.atleast_2d(np.asarray(r, float))
    hold = set(hold)
    x = np.zeros(A.shape[0])
    u_prev = np.zeros(nu)
    v = np.zeros(nu)
    Y, S, V = np.zeros((n_ticks, ny)), np.zeros((n_ticks, ny)), np.zeros((n_ticks, nu))
    controller.reset()
    for k in range(n_ticks):
        y = C @ x + D @ u_prev
        s = y if w is None else y + w[k]
        if quant > 0:
            s = quant * np.floor(s / quant + 0.5)
        u = np.asarray(controller.step(r[min(k, r.shape[0] - 1)], s), float).reshape(-1)
        if u_lsb > 0:
            u = np.clip(np.rint(np.clip(u, -u_lim, u_lim) / u_lsb), -round(u_lim / u_lsb),
                        round(u_lim / u_lsb)) * u_lsb
        u_in = np.asarray(v) if d_in is None else np.asarray(v) + d_in[k]
        x = Ad @ x + Bd @ u_in
        u_prev = u_in
        Y[k], S[k], V[k] = y, s, v
        if k not in hold:
            v = np.minimum(np.maximum(u, u_min), u_max)
    return Y, S, V
