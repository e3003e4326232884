"""Loop-shaping weights W1, W2 (thesis (7.5)-(7.6)) and the shaped plant and controller (6.4)-(6.6).

:func:`loop_shaping_weights` builds the weights from the bandwidth and the plant;
:class:`LoopWeights` forms ``Ps = W2 P W1`` and ``Cs = W1^-1 C W2^-1`` (see their Notes).
"""

from __future__ import annotations

from dataclasses import dataclass

import control
import numpy as np

from rcrid.controllers import _per_axis, _plant_dims, plant_response_at
from rcrid.errors import InputError
from rcrid.frf import FRF, freqresp
from rcrid.lti import ss_matrices

__all__ = ["LoopWeights", "loop_shaping_weights"]


def _w(f):
    return 2 * np.pi * f


def _as_ss(sys, what):
    if isinstance(sys, control.TransferFunction):
        return control.ss(sys)
    if isinstance(sys, control.StateSpace):
        return sys
    raise InputError(f"{what} must be a python-control StateSpace or TransferFunction")


@dataclass
class LoopWeights:
    """Diagonal loop-shaping weights.

    Attributes
    ----------
    W1 : control.StateSpace   (nu x nu) input weight, integrator per axis
    W2 : control.StateSpace   (ny x ny) output weight, first-order roll-off per axis
    K : ndarray (n,)          gain per axis (same in W1 and W2)
    fbw_hz, fI_hz, fR_hz : ndarray (n,)   bandwidth, integrator corner, roll-off corner

    Notes
    -----
    Shaped plant and controller (6.4), (6.6): Ps = W2 P W1 and Cs = W1^-1 C W2^-1, i.e.
    C = W1 Cs W2 (the thesis' (6.6) "C = W2 Cs W1" is the SISO-commutative form; for MIMO the
    dimensions force C = W1 Cs W2 since C is nu x ny, W1 nu x nu, W2 ny x ny). Then
    J = ||W T(P,C) V||inf = ||T(Ps, Cs)||inf with W = diag(W2, W1^-1), V = diag(W2^-1, W1).
    """

    W1: control.StateSpace
    W2: control.StateSpace
    K: np.ndarray
    fbw_hz: np.ndarray
    fI_hz: np.ndarray
    fR_hz: np.ndarray

    @property
    def n(self) -> int:
        return self.K.size

    # ---------------------------------------------------------------- FRF values
    def w1(self, f_hz) -> np.ndarray:
        """Diagonal of W1(j w), shape (N, n)."""
        s = 2j * np.pi * np.asarray(f_hz, float)[:, None]
        return self.K[None, :] * (s + _w(self.fI_hz)[None, :]) / s

    def w2(self, f_hz) -> np.ndarray:
        """Diagonal of W2(j w), shape (N, n)."""
        s = 2j * np.pi * np.asarray(f_hz, float)[:, None]
        return self.K[None, :] / (s / _w(self.fR_hz)[None, :] + 1)

    def W_frf(self, f_hz) -> np.ndarray:
        """W = diag(W2, W1^-1) on the grid, shape (N, ny+nu, ny+nu)."""
        d = np.hstack([self.w2(f_hz), 1 / self.w1(f_hz)])
        return d[:, :, None] * np.eye(d.shape[1])[None]

    def V_frf(self, f_hz) -> np.ndarray:
        """V = diag(W2^-1, W1) on the grid, shape (N, ny+nu, ny+nu)."""
        d = np.hstack([1 / self.w2(f_hz), self.w1(f_hz)])
        return d[:, :, None] * np.eye(d.shape[1])[None]

    def W_tf(self) -> control.TransferFunction:
        """W = diag(W2, W1^-1) as a (proper, stable) TransferFunction."""
        return _diag_tf([_w2_tf(self, i) for i in range(self.n)]
                        + [1 / _w1_tf(self, i) for i in range(self.n)])

    def V_tf(self) -> control.TransferFunction:
        """V = diag(W2^-1, W1) as a TransferFunction (W2^-1 is improper: use on grids only)."""
        return _diag_tf([1 / _w2_tf(self, i) for i in range(self.n)]
                        + [_w1_tf(self, i) for i in range(self.n)])

    # ------------------------------------------------------------ shaped systems
    def shaped_plant(self, P, f_hz=None):
        """Ps = W2 P W1.

        ``P`` StateSpace/TransferFunction -> StateSpace; ``P`` FRF -> FRF; ``P`` ndarray
        (N, ny, nu) with ``f_hz`` -> ndarray.
        """
        if isinstance(P, FRF):
            return FRF(P.f_hz, self.shaped_plant(P.H, P.f_hz), output_names=P.output_names,
                       input_names=P.input_names)
        if isinstance(P, np.ndarray):
            if f_hz is None:
                raise InputError("shaped_plant on an array needs f_hz")
            self._check_dims(P.shape[1], P.shape[2])
            return self.w2(f_hz)[:, :, None] * P * self.w1(f_hz)[:, None, :]
        P = _as_ss(P, "P")
        self._check_dims(P.noutputs, P.ninputs)
        Ps = control.series(self.W1, P, self.W2)
        return control.ss(Ps.A, Ps.B, Ps.C, Ps.D, name="Ps")

    def shaped_controller(self, C, f_hz=None):
        """Cs = W1^-1 C W2^-1 (nu x ny).

        For a StateSpace ``C`` the result is a minimal StateSpace: the improper factor W2^-1
        is absorbed exactly (``C`` must be strictly proper), and the integrator of ``C`` is
        cancelled against the zero at s = 0 of W1^-1 by removing the structurally
        unobservable mode. For an ndarray (N, nu, ny) with ``f_hz``: pointwise.
        """
        if isinstance(C, FRF):
            return FRF(C.f_hz, self.shaped_controller(C.H, C.f_hz))
        if isinstance(C, np.ndarray):
            if f_hz is None:
                raise InputError("shaped_controller on an array needs f_hz")
            self._check_dims(C.shape[2], C.shape[1])
            return (1 / self.w1(f_hz))[:, :, None] * C * (1 / self.w2(f_hz))[:, None, :]
        C = _as_ss(C, "C")
        self._check_dims(C.ninputs, C.noutputs)
        return shaped_controller_ss(C, self)

    def unshape_controller(self, Cs) -> control.StateSpace:
        """C = W1 Cs W2 from a shaped controller Cs (StateSpace)."""
        Cs = _as_ss(Cs, "Cs")
        self._check_dims(Cs.ninputs, Cs.noutputs)
        C = control.series(self.W2, Cs, self.W1)
        return control.ss(C.A, C.B, C.C, C.D, name="C")

    def _check_dims(self, ny, nu):
        if ny != self.n or nu != self.n:
            raise InputError(
                f"weights are {self.n}x{self.n} per side but the system is {ny}x{nu} "
                "(outputs x inputs)"
            )


def _diag_tf(entries):
    n = len(entries)
    num = [[[0.0] for _ in range(n)] for _ in range(n)]
    den = [[[1.0] for _ in range(n)] for _ in range(n)]
    for i, e in enumerate(entries):
        num[i][i] = list(np.atleast_1d(e.num[0][0]))
        den[i][i] = list(np.atleast_1d(e.den[0][0]))
    return control.tf(num, den)


def _w1_tf(weights: LoopWeights, i):
    return control.tf([weights.K[i], weights.K[i] * _w(weights.fI_hz[i])], [1.0, 0.0])


def _w2_tf(weights: LoopWeights, i):
    return control.tf([weights.K[i]], [1.0 / _w(weights.fR_hz[i]), 1.0])


def balance_abc(A, B, C):
    """Diagonal similarity balancing of (A, B, C) (SLICOT TB01ID); same transfer function."""
    import slycot

    n = A.shape[0]
    if n == 0 or B.shape[1] == 0 or C.shape[0] == 0:
        return A, B, C
    _, Ab, Bb, Cb, _ = slycot.tb01id(n, B.shape[1], C.shape[0], 10.0, A.copy(), B.copy(),
                                     C.copy(), job="A")
    return Ab, Bb, Cb


def observable_part(A, B, C, D, tol=1e-10):
    """Remove the unobservable modes of (A, C) by an orthogonal staircase reduction.

    The observability staircase is the controllability staircase of (A^T, C^T): repeated
    SVD rank decisions (relative tolerance ``tol`` on the scaled problem) build an orthogonal
    Q with Q^T A Q = [[A11, 0], [A21, A22]] and C Q = [C1, 0]; (A11, Q1^T B, C1, D) is
    returned. Orthogonal transformations only, so the kept part is exact to rounding.
    """
    A = np.asarray(A, float)
    B = np.asarray(B, float)
    C = np.asarray(C, float)
    n = A.shape[0]
    if n == 0:
        return control.ss(A, B, C, D)
    A, B, C = balance_abc(A, B, C)
    At = A.T.copy()
    Q = np.eye(n)
    Bt = C.T.copy()
    scale = max(np.linalg.norm(A, 2), 1e-300)
    cscale = max(np.linalg.norm(C, 2), 1e-300)
    nc = 0
    blk = Bt / cscale
    thr = tol
    while nc < n:
        if blk.size == 0:
            break
        U, sv, _ = np.linalg.svd(blk, full_matrices=True)
        r = int(np.sum(sv > thr * max(1.0, sv[0] if nc == 0 else 1.0)))
        if r == 0:
            break
        # rotate the coordinates nc: with U
        At[nc:, :] = U.T @ At[nc:, :]
        At[:, nc:] = At[:, nc:] @ U
        Q[:, nc:] = Q[:, nc:] @ U
        nxt = nc + r
        blk = At[nxt:, nc:nxt] / scale
        thr = tol
        nc = nxt
    Q1 = Q[:, :nc]
    return control.ss(Q1.T @ A @ Q1, Q1.T @ B, C @ Q1, D)


def minimal_part(A, B, C, D, tol=1e-10):
    """Observable, then controllable part (orthogonal staircases on balanced data)."""
    o = observable_part(A, B, C, D, tol=tol)
    d = observable_part(np.asarray(o.A).T, np.asarray(o.C).T, np.asarray(o.B).T,
                        np.asarray(o.D).T, tol=tol)
    return control.ss(np.asarray(d.A).T, np.asarray(d.C).T, np.asarray(d.B).T,
                      np.asarray(d.D).T)


#: relative distance of a controller pole from 0 or -w(fR) within which it is the weight's
#: own pole and cancels exactly (rounding puts such poles about 1e-14 rad/s off)
POLE_SNAP_RTOL = 1e-10
#: a cluster of poles within POLE_WIDE |p| of such a point whose mean is within
#: POLE_SNAP_RTOL of it is one repeated pole split by rounding (by about sqrt(eps) for a
#: double pole)
POLE_WIDE = 1e-6
#: relative size below which a residue of the shaped controller is structurally zero
RESIDUE_RTOL = 1e-8


def shaped_controller_ss(C: control.StateSpace, weights: LoopWeights) -> control.StateSpace:
    """Minimal realization of Cs = W1^-1 C W2^-1 (see :meth:`LoopWeights.shaped_controller`).

    Parameters
    ----------
    C : control.StateSpace
        Strictly proper controller, nu x ny.
    weights : LoopWeights

    Returns
    -------
    control.StateSpace
        ``Cs``; its order is a function of the transfer function of ``C`` alone (the same for
        every realization of ``C``, num/den or A, B, C, D, and for any BLAS).

    Notes
    -----
    With ``a = w(fI)``, ``b = w(fR)``, ``Dk = diag(1/K)`` and ``Db = diag(1/b)``::

        W1^-1 = Dk diag(s/(s + a)),   W2^-1 = (I + s Db) Dk

    The cancellations are done by structure, not by a rank decision on rounding:

    1. ``C`` is split into its spectral components (:func:`rcrid.lti.spectral_split`) at
       ``s = 0`` (its integrators), at each ``s = -b`` (the poles of W2 that a controller
       ``W1 Cs W2`` carries) and the rest. A cluster within ``POLE_SNAP_RTOL`` of such a
       point is set to it exactly (``A0 = 0``, ``A_b = -b I``).
    2. ``M = C W2^-1`` per component: ``Cp (sI-Ap)^-1 (Bp + Ap Bp Db) + Cp Bp Db``; on the
       component at ``-b`` the input columns of the channels with ``b_k = b`` are exactly 0.
    3. ``diag(s/(s+a)) M``, row j, by the exact division identity::

           s/(s + a) M_j(s) = c_j A (A + aI)^-1 (sI - A)^-1 B' + D_j - a M_j(-a)/(s + a)

       The integrator component has ``A0 = 0``, so its states drop out exactly; one new
       state per channel at ``-a_j`` has the input ``-a_j M_j(-a_j)``, a value of the
       transfer function (zero when ``C`` has the zeros of W1, as ``W1 Cs W2`` has).
    4. The components at ``-b`` and the new states at ``-a`` have scalar dynamics, so their
       minimal order is the rank of their residue matrix, an invariant of the transfer
       function, decided with ``RESIDUE_RTOL`` against the size of the terms summed. A
       channel group whose residue has full rank keeps its states in series form,
       ``z' = -a z + (G + Dm) e``, ``y = G + Dm - a z`` (plus the integrators' residue on
       ``z``), whose low-frequency subtraction errs relative to ``|M|`` rather than to the
       size of the realization's matrices; only a rank-deficient group uses the form of 3.

    A controller pole at ``-a_j`` (or a weight with ``a_j = b_k``) has no such form; there
    ``Cs`` is the exact series realization of order ``n + nu`` (no state removed). Repeated
    integrators (a Jordan chain at ``s = 0``, e.g. a double integrator) are the one case
    left to a numerical minimal realization (orthogonal staircases, :func:`minimal_part`),
    whose rank decisions a rounding difference can change. The result
    is checked against the pointwise product on a grid from ``fI/100`` to ``100 fR``.
    """
    A, B, Cc, D = ss_matrices(C)
    if np.any(D != 0):
        raise InputError(
            "the controller must be strictly proper (D = 0): W2^-1 grows like s, so "
            "Cs = W1^-1 C W2^-1 would be improper"
        )
    a = _w(weights.fI_hz)
    b = _w(weights.fR_hz)
    Dk = np.diag(1 / weights.K)
    fchk = np.geomspace(np.min(weights.fI_hz) / 100, np.max(weights.fR_hz) * 100, 25)
    ref = ((1 / weights.w1(fchk))[:, :, None] * freqresp(C, fchk)
           * (1 / weights.w2(fchk))[:, None, :])
    scale = np.maximum(np.abs(ref).max(axis=(1, 2)), np.finfo(float).tiny)[:, None, None]
    Cs = _shaped_structural(A, B, Cc, a, b)
    if isinstance(Cs, str):  # repeated integrators: the staircase reduction (rank decisions)
        Cs = _shaped_minimal_numerical(A, B, Cc, weights, fchk, ref, scale)
    elif Cs is None:
        Cs = _shaped_series(A, B, Cc, weights)
    else:
        Ad, Bd, Cd, Dd = Cs
        Cs = control.ss(Ad, Bd @ Dk, Dk @ Cd, Dk @ Dd @ Dk)
    err = float(np.max(np.abs(freqresp(Cs, fchk) - ref) / scale))
    if err > 1e-7:
        raise InputError(  # pragma: no cover - a defect of the construction
            f"cannot form the shaped controller Cs = W1^-1 C W2^-1 accurately (relative "
            f"error {err:.3g} on the check grid)")
    return control.ss(Cs.A, Cs.B, Cs.C, Cs.D, name="Cs")


def _shaped_minimal_numerical(A, B, Cc, weights, fchk, ref, scale):
    """The series realization reduced by orthogonal staircases (rank decisions at 1e-10,
    then 1e-13), the first that matches the pointwise product; else the series itself."""
    S = _shaped_series(A, B, Cc, weights)
    for tol in (1e-10, 1e-13):
        Cs = minimal_part(S.A, S.B, S.C, S.D, tol=tol)
        if np.max(np.abs(freqresp(Cs, fchk) - ref) / scale) < 1e-7:
            return Cs
    return S


def _shaped_series(A, B, Cc, weights):
    """Cs = W1^-1 C W2^-1 as the exact realization of order n + nu (no state removed)."""
    Dk = np.diag(1 / weights.K)
    Dr = np.diag(1 / (weights.K * _w(weights.fR_hz)))
    # X = C W2^-1 = C Dk + s C Dr;  s Cc (sI-A)^-1 B = Cc (sI-A)^-1 A B + Cc B
    Bx = B @ Dk + A @ B @ Dr
    Dx = Cc @ B @ Dr
    #   x' = A x + Bx e,  z' = -WI z + (Cc A x + Cc Bx e - WI Dx e),  y = Dk z + Dk Dx e
    WI = np.diag(_w(weights.fI_hz))
    n, m = A.shape[0], weights.n
    Ay = np.block([[A, np.zeros((n, m))], [Cc @ A, -WI]])
    By = np.vstack([Bx, Cc @ Bx - WI @ Dx])
    Cy = np.hstack([np.zeros((m, n)), Dk])
    return control.ss(Ay, By, Cy, Dk @ Dx)


def _scalar_block(lam, R, tol):
    """Minimal realization ``(lam I_r, S_r V_r^T, U_r)`` of ``R / (s - lam)`` (rank by SVD)."""
    if R.size == 0:
        return None
    U, sv, Vt = np.linalg.svd(R, full_matrices=False)
    r = int(np.sum(sv > tol))
    if r == 0:
        return None
    return lam * np.eye(r), sv[:r, None] * Vt[:r], U[:, :r]


def _shaped_structural(A, B, Cc, a, b):
    """``diag(s/(s+a)) C (I + s diag(1/b))`` by structure (the Notes of shaped_controller_ss),
    as ``(A, B, C, D)``; None where a pole of C sits at some ``-a_j`` or a repeated pole at
    ``-b`` is defective, ``"defective"`` for repeated integrators."""
    from rcrid.lti import spectral_split

    n, m = A.shape[0], a.size
    p, q = Cc.shape[0], B.shape[1]
    lam = np.linalg.eigvals(A) if n else np.zeros(0, complex)
    tau0 = POLE_SNAP_RTOL * float(np.min(a))
    bvals = np.unique(b)
    for bj in bvals:
        if np.any(np.abs(a - bj) <= 1e-6 * bj):
            return None  # W1^-1 pole on a W2^-1 zero: no division identity
    if np.any(np.abs(lam[:, None] + a[None, :]) <= 1e-6 * a[None, :]):
        return None
    comps = []  # (kind, value, A, B, C)
    rest = (A, B, Cc)
    try:
        points = [("int", 0.0, tau0)] + [("b", float(bj), POLE_SNAP_RTOL * bj) for bj in bvals]
        for kind, val, tau in points:
            near = np.abs(lam + val) <= POLE_WIDE * tau / POLE_SNAP_RTOL
            if not near.any():
                continue
            if abs(np.mean(lam[near]) + val) > tau:
                continue  # real poles near the point, not the weight's own: no cancellation
            part, rest, _ = spectral_split(
                *rest, lambda x, val=val, tau=tau: abs(x + val) <= POLE_WIDE * tau / POLE_SNAP_RTOL)
            k = part[0].shape[0]
            if np.max(np.abs(part[0] + val * np.eye(k))) > tau * k:
                # a repeated pole with a Jordan chain (a double integrator): not scalar
                return "defective" if kind == "int" else None
            comps.append((kind, val, *part))
    except (InputError, np.linalg.LinAlgError, ValueError):
        return None
    comps.append(("rest", None, *rest))
    # per component: dynamics, input of M = C W2^-1, rows of C (before the row factors)
    xs = []                          # (A, B', C) of the components that keep states
    Dm = np.zeros((p, q))
    z_in = np.zeros((m, q))          # M_j(-a_j), row j
    z_mag = np.zeros(m)              # size of the terms summed into it
    R0 = np.zeros((p, q))            # residue of the integrators of C (times W2^-1)
    for kind, val, Ap, Bp, Cp in comps:
        k = Ap.shape[0]
        if kind == "int":
            Ap = np.zeros((k, k))    # simple integrators, exactly at s = 0
            Bq = Bp
        elif kind == "b":
            Ap = -val * np.eye(k)
            Bq = Bp * (1.0 - val / b)[None, :]   # exactly 0 in the channels with b_k = b
        else:
            Bq = Bp + Ap @ Bp / b[None, :]
        Dm += Cp @ Bp / b[None, :]
        if kind == "int":
            R0 += Cp @ Bq
        for j in range(m):
            term = -Cp[j] @ np.linalg.solve(Ap + a[j] * np.eye(k), Bq)  # c (-aI - A)^-1 B'
            z_in[j] += term
            z_mag[j] += np.linalg.norm(term)
        if kind == "int" or not k:
            continue  # c_j A0 = 0: the integrators cancel exactly
        if kind == "b":  # scalar dynamics: minimal order = rank of the residue
            R = Cp @ Bq
            blk = _scalar_block(-val, R, RESIDUE_RTOL * max(np.linalg.norm(Cp @ Bp, 2),
                                                             np.finfo(float).tiny))
            if blk is not None:
                xs.append(blk)
        else:
            xs.append((Ap, Bq, Cp))
    z_in += Dm
    z_mag += np.linalg.norm(Dm, axis=1)
    # the new states at -a_j: a channel group of one a whose residue has full rank is
    # realized in series, s/(s+a) M = R0/(s+a) + G + Dm - a (G + Dm)/(s+a) with G the
    # components that keep states (at low frequency the subtraction errs relative to |M|,
    # not to the size of the realization's matrices); a group with a rank-deficient residue
    # in the decoupled form of the Notes
    coupled = np.zeros(m, bool)
    z_blocks = []
    for aj in np.unique(a):
        rows = np.flatnonzero(a == aj)
        R = -aj * z_in[rows]
        tol = RESIDUE_RTOL * aj * max(float(np.max(z_mag[rows])), np.finfo(float).tiny)
        blk = _scalar_block(-aj, R, tol)
        r = 0 if blk is None else blk[0].shape[0]
        if r == rows.size:
            coupled[rows] = True
        elif r:
            Cz = np.zeros((p, r))
            Cz[rows] = blk[2]
            z_blocks.append((blk[0], blk[1], Cz))
    nx = sum(x[0].shape[0] for x in xs)
    nc = int(coupled.sum())
    nz = sum(zb[0].shape[0] for zb in z_blocks)
    N = nx + nc + nz
    Ad, Bd, Cd = np.zeros((N, N)), np.zeros((N, q)), np.zeros((p, N))
    cidx = nx + np.cumsum(coupled) - 1            # state of coupled row j
    o = 0
    for Ap, Bq, Cp in xs:
        k = Ap.shape[0]
        sl = slice(o, o + k)
        Ad[sl, sl] = Ap
        Bd[sl] = Bq
        CA = Cp @ Ap
        for j in range(p):
            if coupled[j]:
                Ad[cidx[j], sl] = Cp[j]          # z_j' gets c_j x
                Cd[j, sl] = Cp[j]
            else:                                # c_j A (A + a_j I)^-1
                Cd[j, sl] = np.linalg.solve((Ap + a[j] * np.eye(k)).T, CA[j])
        o += k
    for j in np.flatnonzero(coupled):
        Ad[cidx[j], cidx[j]] = -a[j]
        Bd[cidx[j]] = Dm[j] - R0[j] / a[j]
        Cd[j, cidx[j]] = -a[j]
    o = nx + nc
    for Az, Bz, Cz in z_blocks:
        k = Az.shape[0]
        Ad[o:o + k, o:o + k] = Az
        Bd[o:o + k] = Bz
        Cd[:, o:o + k] = Cz
        o += k
    return Ad, Bd, Cd, Dm


def loop_shaping_weights(fbw_hz, plant) -> LoopWeights:
    """Loop-shaping weights (7.5)-(7.6) with K such that |W2 Po W1| = 1 at fBW.

    Parameters
    ----------
    fbw_hz : float or array_like, shape (n,)
        Desired bandwidth(s) in Hz.
    plant : control.StateSpace, control.TransferFunction or FRF
        Plant Po (square for MIMO); its (diagonal) response at fBW sets K.

    Returns
    -------
    LoopWeights

    Notes
    -----
    ::

        W1(s) = K (s + w(fI))/s,      fI = fBW/5      (integral action)
        W2(s) = K / (s/w(fR) + 1),    fR = 4 fBW      (roll-off)

    The same gain K in both ("equally distributed"), chosen so that |W2 Po W1| = 1 at fBW on
    the plant FRF (the thesis: "the bandwidth of W2 Po W1 is fBW"). MIMO: diagonal, one
    (fBW_i, K_i) per axis using Po_ii.
    """
    ny, nu = _plant_dims(plant)
    if ny != nu:
        raise InputError(f"diagonal loop-shaping weights need a square plant, got {ny}x{nu}")
    fb = _per_axis(fbw_hz, ny)
    fI = fb / 5
    fR = 4 * fb
    K = np.empty(ny)
    for i in range(ny):
        p = plant_response_at(plant, [fb[i]])[0, i, i]
        s = 2j * np.pi * fb[i]
        shape = (s + _w(fI[i])) / s / (s / _w(fR[i]) + 1)
        mag = abs(p * shape)
        if not np.isfinite(mag) or mag == 0:
            raise InputError(f"plant response of axis {i} at {fb[i]:.6g} Hz is zero or not finite")
        K[i] = mag ** -0.5
    w1 = [control.ss([[0.0]], [[1.0]], [[K[i] * _w(fI[i])]], [[K[i]]]) for i in range(ny)]
    w2 = [control.ss([[-_w(fR[i])]], [[_w(fR[i])]], [[K[i]]], [[0.0]]) for i in range(ny)]
    W1 = w1[0] if ny == 1 else control.append(*w1)
    W2 = w2[0] if ny == 1 else control.append(*w2)
    return LoopWeights(
        W1=control.ss(W1.A, W1.B, W1.C, W1.D, name="W1"),
        W2=control.ss(W2.A, W2.B, W2.C, W2.D, name="W2"),
        K=K, fbw_hz=fb, fI_hz=fI, fR_hz=fR,
    )


def weights_frf_check(weights: LoopWeights, f_hz) -> float:
    """Max relative difference between the StateSpace weights and the analytic diagonals."""
    a = freqresp(weights.W1, f_hz)
    b = freqresp(weights.W2, f_hz)
    e1 = np.abs(np.diagonal(a, axis1=1, axis2=2) - weights.w1(f_hz)) / np.abs(weights.w1(f_hz))
    e2 = np.abs(np.diagonal(b, axis1=1, axis2=2) - weights.w2(f_hz)) / np.abs(weights.w2(f_hz))
    return float(max(e1.max(), e2.max()))
