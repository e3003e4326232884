"""The pure-Python reference loop (:func:`simulate_reference`: ZOH plant, discrete
controller stepper, ``loop.delay_samples`` samples of computational delay) and the linear
stability check of the sampled loop with that delay (:func:`closed_loop_poles`,
:func:`check_stable`); the reference every co-simulation engine is tested against."""

from __future__ import annotations

import time

import numpy as np

from rcrid.errors import InputError, StabilityError
from rcrid.lti import ss_matrices, zoh
from rcrid.quantizer import quantize
from rcrid.scenarios import Scenario
from rcrid.sim.loop import LoopConfig
from rcrid.sim.results import CosimResult

__all__ = ["StateSpaceStepper", "simulate_reference", "closed_loop_poles",
           "check_stable"]


class StateSpaceStepper:
    """Discrete state-space controller ``u = C x + D e``, ``x+ = A x + B e``, ``e = r - y``.

    A minimal reference stepper (no anti-windup; output optionally clamped) used
    when no controller-specific stepper is supplied. Objects with the same
    ``step(r, y) -> u`` / ``reset()`` interface (e.g. the code generator's
    reference stepper with its anti-windup semantics) can be used instead.

    Parameters
    ----------
    sys : python-control StateSpace (discrete) or tuple (A, B, C, D)
    u_min, u_max : float or array, optional
        Output clamp.
    """

    def __init__(self, sys, u_min=None, u_max=None):
        # a python-control system, an (A, B, C, D) tuple, or any object with those matrices
        # (the HIL controller process reads them without python-control)
        mats = sys if isinstance(sys, tuple) else (sys.A, sys.B, sys.C, sys.D)
        A, B, C, D = (np.atleast_2d(np.asarray(m, float)) for m in mats)
        self.A, self.B, self.C, self.D = A, B, C, D
        self.n_ref = B.shape[1]
        self.n_act = C.shape[0]
        def lim(x):
            return None if x is None else np.broadcast_to(np.asarray(x, float), (self.n_act,))

        self.u_min, self.u_max = lim(u_min), lim(u_max)
        self.x = np.zeros(A.shape[0])

    def reset(self) -> None:
        self.x = np.zeros(self.A.shape[0])

    def step(self, r, y) -> np.ndarray:
        e = np.asarray(r, float) - np.asarray(y, float)
        u = self.C @ self.x + self.D @ e
        self.x = self.A @ self.x + self.B @ e
        if self.u_min is not None:
            u = np.maximum(u, self.u_min)
        if self.u_max is not None:
            u = np.minimum(u, self.u_max)
        return u


def simulate_reference(
    plant,
    controller,
    scenario: Scenario,
    loop: LoopConfig,
    *,
    x0: np.ndarray | None = None,
    substeps: int = 1,
) -> CosimResult:
    """Pure-Python discrete closed loop (the reference of every co-simulation test).

    Parameters
    ----------
    plant : python-control StateSpace, continuous
        Plant from the plant inputs (after the DAC) to the sensors, ``n_out x n_in``.
        It is discretized exactly (ZOH) with internal step ``Ts / substeps``.
    controller : object with ``step(r, y) -> u`` and ``reset()``
        Discrete controller stepper at ``Ts`` (e.g. :class:`StateSpaceStepper`).
    scenario : Scenario
    loop : LoopConfig
    x0 : array (nx,), optional
        Initial plant state.
    substeps : int
        Internal ZOH steps per sample (the plant FMU's ``Ts / h``).

    Returns
    -------
    CosimResult
    """
    loop.check_scenario(scenario)
    A, B, C, D = ss_matrices(plant)
    if C.shape[0] != loop.n_out or B.shape[1] != loop.n_in:
        raise InputError(
            f"plant is {C.shape[0]}x{B.shape[1]}, loop expects {loop.n_out}x{loop.n_in}"
        )
    Ad, Bd = zoh(A, B, loop.Ts / substeps)
    x = np.zeros(A.shape[0]) if x0 is None else np.asarray(x0, float).copy()
    controller.reset()
    N = scenario.n_steps
    w = scenario.d_out + scenario.noise
    q = scenario.quant
    Tu = loop.Tu
    Ty = loop.Ty
    Y = np.empty((N, loop.n_out))
    M = np.empty((N, loop.n_ref))
    U = np.empty((N, loop.n_act))
    V = np.empty((N, loop.n_in))
    # the last d clamped commands, oldest first (d = 0: the command acts at once)
    d = loop.delay_samples
    pipe = [np.zeros(loop.n_in) for _ in range(d)]
    gain = loop.input_gain
    u_prev_in = np.zeros(loop.n_in)
    t0 = time.perf_counter()
    c0 = time.process_time()
    for k in range(N):
        y = C @ x + D @ u_prev_in
        s = y + w[k]
        if q > 0:
            s = quantize(s, q)
        m = s if Ty is None else Ty @ s
        out = controller.step(scenario.r[k], m)
        u = np.asarray(out[0] if isinstance(out, tuple) else out, float).reshape(-1)
        v = u if Tu is None else Tu @ u
        vs = np.minimum(np.maximum(v, loop.u_min), loop.u_max)
        u_in = gain * (pipe[0] if d else vs) + scenario.d_in[k]
        for _ in range(substeps):
            x = Ad @ x + Bd @ u_in
        u_prev_in = u_in
        if d:
            pipe.pop(0)
            pipe.append(vs)
        Y[k], M[k], U[k], V[k] = y, m, u, v
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    faults = getattr(controller, "fault_count", None)
    return CosimResult.from_raw(scenario, loop, Y, M, U, V, wall_time=wall, cpu_time=cpu,
                                engine="reference",
                                meta={"controller_faults": None if faults is None
                                      else int(faults)})


def closed_loop_poles(plant, ctrl_d, loop: LoopConfig) -> np.ndarray:
    """Poles of the linear (unsaturated) sampled loop including ``loop.delay_samples``.

    State ``[x_plant (ZOH), x_ctrl, q_1, ..., q_d]`` with ``q_j[k] = Tu u[k - j]`` (the
    delay line; the plant input is ``g q_d``, or ``g Tu u[k]`` for ``d = 0``); the plant
    feedthrough must be zero. Raises :class:`StabilityError` never; returns the
    eigenvalues (z-plane).
    """
    A, B, C, D = ss_matrices(plant)
    if np.any(D != 0):
        raise InputError("closed_loop_poles assumes a strictly proper plant (D = 0)")
    Ad, Bd = zoh(A, B, loop.Ts)
    Ac, Bc, Cc, Dc = ss_matrices(ctrl_d)
    Tu = np.eye(loop.n_in) if loop.Tu is None else loop.Tu
    Ty = np.eye(loop.n_out) if loop.Ty is None else loop.Ty
    n, nc, ni = Ad.shape[0], Ac.shape[0], loop.n_in
    d = loop.delay_samples
    N = n + nc + d * ni
    # e = -Ty C x ; u = Cc xc + Dc e ; q_1+ = Tu u ; q_j+ = q_{j-1} ; plant input g q_d
    F = np.zeros((N, N))
    F[:n, :n] = Ad
    F[n:n + nc, :n] = -Bc @ Ty @ C
    F[n:n + nc, n:n + nc] = Ac
    if d == 0:
        Bg = Bd * loop.input_gain
        F[:n, :n] += Bg @ (-Tu @ Dc @ Ty @ C)
        F[:n, n:n + nc] = Bg @ Tu @ Cc
    else:
        F[:n, N - ni:] = Bd * loop.input_gain
        F[n + nc:n + nc + ni, :n] = -Tu @ Dc @ Ty @ C
        F[n + nc:n + nc + ni, n:n + nc] = Tu @ Cc
        for j in range(1, d):
            q = n + nc + j * ni
            F[q:q + ni, q - ni:q] = np.eye(ni)
    return np.linalg.eigvals(F)


def check_stable(plant, ctrl_d, loop: LoopConfig, margin: float = 0.0) -> float:
    """Spectral radius of the sampled loop; raise :class:`StabilityError` if >= 1 - margin."""
    rho = float(np.max(np.abs(closed_loop_poles(plant, ctrl_d, loop))))
    if rho >= 1.0 - margin:
        raise StabilityError(
            f"sampled closed loop (with {loop.delay_samples} sample(s) of delay) is unstable: "
            f"spectral radius {rho:.6f}; lower the controller bandwidth or check the "
            "plant/controller units"
        )
    return rho
