"""Pure-Python discrete closed loop with the HIL's delay, quantization and hold semantics.

No frames, no bus: :func:`reference_loop` is the loop the lock-step rehearsal must reproduce
exactly, and with ``u_lsb = 0`` it is the signal flow of the co-simulation reference (the
tests check both equalities); the per-tick equations are in its Notes.
"""

from __future__ import annotations

import numpy as np

from rcrid.lti import ss_matrices, zoh
from rcrid.quantizer import quantize

__all__ = ["reference_loop"]


def reference_loop(plant, controller, r, Ts: float, n_ticks: int, *, quant: float = 0.0,
                   u_lsb: float = 0.0, u_lim: float = 10.0, u_min=-10.0, u_max=10.0,
                   w=None, d_in=None, hold=(), delay_samples: int = 1):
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
    delay_samples : int
        I/O delay ``d >= 1`` in ticks.

    Notes
    -----
    Per tick ``k``::

        y   = C x + D u_prev                        (plant output at t_k)
        s   = q * floor((y + w_k) / q + 1/2)        (ADC quantization, q = 0: off)
        u   = ctrl.step(r_k, s)
        uq  = lsb * rint(clip(u, -lim, lim) / lsb)  (actuator frame quantization; lsb = 0: off)
        v   = c_{k-d+1}                             (DAC output: the target's FIFO of d - 1
                                                     decided commands; v = c_k for d = 1)
        u_in = v + d_in_k,  x = Ad x + Bd u_in
        c  <- clip(uq, u_min, u_max) unless k is in ``hold`` (reply k lost: previous command
              held); c is the command decided at tick k + 1

    ``d = delay_samples >= 1`` is the target's I/O delay
    (:class:`rcrid.hil.target.TargetEmulator`): the answer to the measurement at tick ``k``
    reaches the DAC at tick ``k + d``.
    """
    from rcrid.hil.target import _check_delay

    _check_delay(delay_samples)
    A, B, C, D = ss_matrices(plant)
    if getattr(plant, "dt", 0):
        Ad, Bd = A, B
    else:
        Ad, Bd = zoh(A, B, Ts)
    nu, ny = B.shape[1], C.shape[0]
    r = np.atleast_2d(np.asarray(r, float))
    hold = set(hold)
    x = np.zeros(A.shape[0])
    u_prev = np.zeros(nu)
    c = np.zeros(nu)
    fifo = [np.zeros(nu) for _ in range(int(delay_samples) - 1)]
    j = 0
    Y, S, V = np.zeros((n_ticks, ny)), np.zeros((n_ticks, ny)), np.zeros((n_ticks, nu))
    controller.reset()
    for k in range(n_ticks):
        if fifo:
            v, fifo[j] = fifo[j], c
            j = j + 1 if j + 1 < len(fifo) else 0
        else:
            v = c
        y = C @ x + D @ u_prev
        s = y if w is None else y + w[k]
        if quant > 0:
            s = quantize(s, quant)
        u = np.asarray(controller.step(r[min(k, r.shape[0] - 1)], s), float).reshape(-1)
        if u_lsb > 0:
            u = np.clip(np.rint(np.clip(u, -u_lim, u_lim) / u_lsb), -round(u_lim / u_lsb),
                        round(u_lim / u_lsb)) * u_lsb
        u_in = np.asarray(v) if d_in is None else np.asarray(v) + d_in[k]
        x = Ad @ x + Bd @ u_in
        u_prev = u_in
        Y[k], S[k], V[k] = y, s, v
        if k not in hold:
            c = np.minimum(np.maximum(u, u_min), u_max)
    return Y, S, V
