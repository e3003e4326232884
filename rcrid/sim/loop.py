"""The closed loop around the plant: its description (:class:`LoopConfig`) and the Tu/Ty maps.

Three implementations run this signal flow: :func:`rcrid.sim.reference.simulate_reference`
(numpy, the reference of the others), :class:`rcrid.sim.master.CosimMaster` (FMUs through
fmpy's low-level ctypes pointers) and :class:`rcrid.sim.runner.CompiledRunner` (a generated
C program, bit-for-bit identical to the Python master). The signal flow and the
computational delay (``delay_samples``) are in the Notes of :class:`LoopConfig` and in
``docs/cosim.md``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rcrid.errors import InputError
from rcrid.scenarios import Scenario

__all__ = ["SparseMap", "LoopConfig"]


class SparseMap:
    """Matrix-vector product ``M x`` as a fixed list of multiply-adds.

    Row ``i`` is ``((j0, c0), (j1, c1), ...)`` over the nonzeros of ``M[i]`` in
    increasing ``j``; the product is ``s = c0*x[j0]; s = s + c1*x[j1]; ...``
    (an all-zero row gives ``0.0``). The C runner emits exactly this sequence.
    """

    def __init__(self, M: np.ndarray):
        M = np.asarray(M, dtype=float)
        if M.ndim != 2 or not np.all(np.isfinite(M)):
            raise InputError(f"map matrix must be a finite 2-D array, got shape {M.shape}")
        self.M = M
        self.rows: list[tuple[tuple[int, float], ...]] = [
            tuple((int(j), float(M[i, j])) for j in np.flatnonzero(M[i])) for i in range(M.shape[0])
        ]

    @property
    def shape(self) -> tuple[int, int]:
        return self.M.shape

    def apply(self, x) -> list[float]:
        out = []
        for row in self.rows:
            if not row:
                out.append(0.0)
                continue
            j, c = row[0]
            s = c * x[j]
            for j, c in row[1:]:
                s = s + c * x[j]
            out.append(s)
        return out

    def apply_array(self, X: np.ndarray) -> np.ndarray:
        """Apply to each row of ``X`` (N, n) with the same operation order, vectorized over N."""
        X = np.asarray(X, dtype=float)
        out = np.zeros((X.shape[0], len(self.rows)))
        for i, row in enumerate(self.rows):
            if not row:
                continue
            j, c = row[0]
            s = c * X[:, j]
            for j, c in row[1:]:
                s = s + c * X[:, j]
            out[:, i] = s
        return out


@dataclass
class LoopConfig:
    """Static description of the closed loop around the plant.

    Parameters
    ----------
    Ts : float
        Sample time in s.
    u_min, u_max : array (n_in,)
        DAC range of each plant input (V). Values outside are clamped and counted.
    Tu : array (n_in, n_act) or None
        Input transformation from controller outputs to plant inputs (None = identity).
    Ty : array (n_ref, n_out) or None
        Output transformation from sensors to controlled coordinates (None = identity).
    input_gain : float or array (n_in,)
        Gain from the DAC output to the plant input (1 = the plant input is the voltage).
    n_in, n_out : int
        Number of plant inputs and sensors.
    delay_samples : int
        Computational delay ``d >= 0`` in samples (see the Notes).
    input_names, output_names, ref_names : list of str, optional
        Signal names for results and plots.
    ref_units : list of str, optional
        Unit of each controlled coordinate (:mod:`rcrid.units`, a length or an angle);
        what verification counts as translational. Default ``"m"`` for every coordinate.

    Notes
    -----
    Signal flow at sample ``k`` (time ``t_k = k * Ts``, computed from the integer
    ``k``, never accumulated)::

        y_k    = plant output at t_k                      (n_out sensors)
        s_k    = y_k + w_k,  w_k = d_out_k + noise_k       (sensor disturbance + noise)
        s_k    = q * floor(s_k / q + 1/2)                  (optional quantization q)
        m_k    = Ty s_k                                    (controlled coordinates)
        u_k    = controller(r_k, m_k)                      (controller output)
        v_k    = Tu u_k                                    (actuator commands, before DAC)
        vs_k   = clamp(v_k, u_min, u_max)                  (DAC range, counted)
        plant input over [t_k, t_{k+1}) = g * vs_{k-d} + d_in_k,   vs_j = 0 for j < 0

    ``g`` is a per-input gain after the DAC (e.g. an actuator constant in N/V when
    the plant model's input is a force; 1 when the plant input is already in V).

    **Computational delay** ``d`` (``delay_samples``, the study's
    ``deploy.delay_samples``). The controller output computed at step ``k`` from the
    measurement at ``t_k`` is applied to the plant at step ``k+d``. ``d = 1`` (the
    default) is one full sample, as on a real-time target that writes the DAC at the
    start of the next interrupt; ``d > 1`` models a deeper pipeline (the clamped commands
    wait in a ring of ``d`` entries); ``d = 0`` is a direct feed-through loop (the command
    acts over the very sample it was computed in). The plant output at ``t_k`` is taken
    before the new input is applied (``y_k = C x_k + D u_{k-1}`` with the input of the
    previous interval), so ``d = 0`` is no algebraic loop even for a plant with
    feedthrough. With ``Tu``/``Ty`` absent they are identities.
    Matrix products with ``Tu``/``Ty`` inside the loop are evaluated as a fixed
    sequence of multiply-adds over the nonzero entries (:class:`SparseMap`), in the
    same order in Python and in C, so the two masters agree bit for bit.
    """

    Ts: float
    n_in: int
    n_out: int
    u_min: np.ndarray | float = -10.0
    u_max: np.ndarray | float = 10.0
    Tu: np.ndarray | None = None
    Ty: np.ndarray | None = None
    input_gain: np.ndarray | float = 1.0
    input_names: list[str] = field(default_factory=list)
    output_names: list[str] = field(default_factory=list)
    ref_names: list[str] = field(default_factory=list)
    delay_samples: int = 1
    ref_units: list[str] = field(default_factory=list)

    def __post_init__(self):
        if not (np.isfinite(self.Ts) and self.Ts > 0):
            raise InputError(f"Ts must be > 0, got {self.Ts}")
        d = self.delay_samples
        if isinstance(d, bool) or not isinstance(d, int | np.integer) or d < 0:
            raise InputError(f"delay_samples must be an integer >= 0 (samples), got {d!r}")
        self.delay_samples = int(d)
        self.u_min = np.broadcast_to(np.asarray(self.u_min, float), (self.n_in,)).copy()
        self.u_max = np.broadcast_to(np.asarray(self.u_max, float), (self.n_in,)).copy()
        self.input_gain = np.broadcast_to(np.asarray(self.input_gain, float), (self.n_in,)).copy()
        if not np.all(np.isfinite(self.input_gain)):
            raise InputError("input_gain must be finite")
        if np.any(self.u_min >= self.u_max):
            raise InputError("every u_min must be < u_max")
        if self.Tu is not None:
            self.Tu = np.asarray(self.Tu, float)
            if self.Tu.shape[0] != self.n_in:
                raise InputError(f"Tu has {self.Tu.shape[0]} rows, plant has {self.n_in} inputs")
        if self.Ty is not None:
            self.Ty = np.asarray(self.Ty, float)
            if self.Ty.shape[1] != self.n_out:
                raise InputError(
                    f"Ty has {self.Ty.shape[1]} columns, plant has {self.n_out} outputs"
                )
        if not self.input_names:
            self.input_names = [f"u{i + 1}" for i in range(self.n_in)]
        if not self.output_names:
            self.output_names = [f"y{i + 1}" for i in range(self.n_out)]
        if not self.ref_names:
            self.ref_names = [f"r{i + 1}" for i in range(self.n_ref)]
        if not self.ref_units:
            self.ref_units = ["m"] * self.n_ref
        self.ref_units = [str(u) for u in self.ref_units]
        if len(self.ref_units) != self.n_ref:
            raise InputError(f"ref_units has {len(self.ref_units)} entries for {self.n_ref} "
                             "controlled coordinates")
        from rcrid.units import coordinate_kind

        for u in self.ref_units:
            coordinate_kind(u)  # a length or an angle, else InputError

    @property
    def n_act(self) -> int:
        """Number of controller outputs."""
        return self.n_in if self.Tu is None else self.Tu.shape[1]

    @property
    def n_ref(self) -> int:
        """Number of controlled coordinates (references = controller measurements)."""
        return self.n_out if self.Ty is None else self.Ty.shape[0]

    def tu_map(self) -> SparseMap | None:
        return None if self.Tu is None else SparseMap(self.Tu)

    def ty_map(self) -> SparseMap | None:
        return None if self.Ty is None else SparseMap(self.Ty)

    def check_scenario(self, sc: Scenario) -> None:
        if abs(sc.Ts - self.Ts) > 1e-15 * self.Ts:
            raise InputError(f"scenario Ts {sc.Ts} differs from loop Ts {self.Ts}")
        exp = {"r": self.n_ref, "d_in": self.n_in, "d_out": self.n_out}
        got = {"r": sc.n_ref, "d_in": sc.n_in, "d_out": sc.n_out}
        if exp != got:
            raise InputError(f"scenario channel counts {got} do not match the loop {exp}")
