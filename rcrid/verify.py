"""Verification gates: the study's ``[verify]`` criteria evaluated against what a run produced.

Each criterion of :class:`rcrid.study.VerifySpec` belongs to one stage (``robust``,
``discretization``, ``cosim`` or ``hil``) and becomes a :class:`Check` with limit, measured
value, margin (positive when it passes) and pass/fail, which ``rcrid run``, ``rcrid cosim``
and ``rcrid hil`` store in ``results.json``, write as JUnit XML (:mod:`rcrid.junit`) and turn
into exit status :data:`EXIT_VERIFY_FAILED`. Every criterion, its unit and its measured
value, and the checks that are always on, are listed in ``docs/study-reference.md``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass
from typing import Any

from rcrid.errors import InputError

__all__ = [
    "EXIT_VERIFY_FAILED",
    "CRITERIA",
    "VERIFY_STAGES",
    "Check",
    "CriterionDef",
    "cosim_checks",
    "discretization_checks",
    "failed_stage_section",
    "failure_lines",
    "hil_checks",
    "modulus_margin",
    "not_run",
    "overshoot",
    "peak_error",
    "reference_deviation",
    "quantization_flips",
    "rms_after",
    "robust_checks",
    "safe_state_ticks",
    "sampled_loop_radius",
    "saturation_fraction",
    "saturation_recovery",
    "settling_time",
    "summarize",
    "unevaluated_fail",
    "verify_pipeline",
    "deadline_miss_fraction",
]

#: exit status of rcrid run/cosim/hil when a verification check failed (2: user error,
#: 1: operating-system error, 70: internal error)
EXIT_VERIFY_FAILED = 3

#: verification stages in report order, with the pipeline stage each one reads
VERIFY_STAGES = {"robust": "synthesis", "discretization": "discretization",
                 "cosim": "cosim", "hil": "hil"}


@dataclass(frozen=True)
class CriterionDef:
    """What a check compares: ``measured <= limit`` (``"max"``), ``measured >= limit``
    (``"min"``) or ``measured < limit`` (``"lt"``, the stability checks)."""

    stage: str
    kind: str
    unit: str
    what: str


#: every check: the [verify] keys and the always-on checks (keys without "max_"/"min_")
CRITERIA: dict[str, CriterionDef] = {
    "closed_loop_stable": CriterionDef(
        "robust", "lt", "1/s", "largest real part of the closed-loop poles of (Po, C_RP)"),
    "max_J_worst_case": CriterionDef("robust", "max", "1", "J_WC(P_RCR, C_RP)"),
    "min_bandwidth_hz": CriterionDef("robust", "min", "Hz", "bandwidth of (Po, C_RP)"),
    "min_modulus_margin": CriterionDef(
        "discretization", "min", "1", "1 / ||S||_inf of the deployed loop: the discrete "
        "controller, the ZOH plant model, deploy.delay_samples of delay"),
    "discrete_closed_loop_stable": CriterionDef(
        "discretization", "lt", "1", "largest |z| of the discrete closed loop with delay"),
    "max_freqresp_error": CriterionDef(
        "discretization", "max", "1", "relative frequency-response error of Cd"),
    "cosim_closed_loop_stable": CriterionDef(
        "cosim", "lt", "1", "largest |z| of the sampled loop: plant FMU model, the deployed "
        "controller realization, deploy.delay_samples of delay"),
    "cosim_controller_faults": CriterionDef(
        "cosim", "max", "steps", "faulty steps of the deployed controller (its fault "
        "policy acted) in a co-simulation, which injects no faults"),
    "max_tracking_error_m": CriterionDef("cosim", "max", "m", "peak |r - y|"),
    "max_rms_error_m": CriterionDef("cosim", "max", "m", "RMS of r - y after settling"),
    "max_settling_time_s": CriterionDef("cosim", "max", "s", "settling time of the move"),
    "max_overshoot": CriterionDef("cosim", "max", "1", "overshoot / move distance"),
    "max_saturation_fraction": CriterionDef("cosim", "max", "1", "saturated samples"),
    "max_recovery_time_s": CriterionDef(
        "cosim", "max", "s", "recovery from the last saturated sample to the settle band"),
    "max_reference_deviation": CriterionDef(
        "cosim", "max", "1", "deviation from the Python reference loop"),
    "link_errors": CriterionDef(
        "hil", "max", "frames", "CRC and stale-frame errors without injected faults"),
    "safe_state_ticks": CriterionDef(
        "hil", "max", "ticks", "ticks from an outage to the safe state under injected faults"),
    "safe_state_without_faults": CriterionDef(
        "hil", "max", "ticks", "ticks in the safe state plus watchdog trips of a rehearsal "
        "without injected faults"),
    "max_deadline_miss_fraction": CriterionDef("hil", "max", "1", "deadline-miss fraction"),
    "max_latency_p99_s": CriterionDef("hil", "max", "s", "p99 sensor-to-actuator latency"),
    "max_sensor_clamps": CriterionDef("hil", "max", "counts", "clamped sensor values"),
    # a pipeline stage that failed (only in the JUnit file of a failed run; its ``stage`` is
    # the failed pipeline stage)
    "stage_completed": CriterionDef("run", "max", "errors", "the stage ended without error"),
}
#: checks that run whenever their stage ran
ALWAYS_ON = ("closed_loop_stable", "discrete_closed_loop_stable", "cosim_closed_loop_stable",
             "link_errors", "safe_state_ticks", "safe_state_without_faults",
             "cosim_controller_faults")


@dataclass(frozen=True)
class Check:
    """One evaluated criterion (a row of ``results.json["verify"]["criteria"]``).

    Attributes
    ----------
    criterion, stage, unit : str
    limit, measured : float or None
        ``measured`` is None when it could not be obtained (then the check fails, or is
        skipped); infinity (e.g. never settled) is kept here and written as null.
    status : {"pass", "fail", "skipped"}
    detail : str
        Where the value comes from, or why the check was skipped or failed.
    """

    criterion: str
    stage: str
    limit: float | None
    unit: str
    measured: float | None
    status: str
    detail: str = ""

    @property
    def kind(self) -> str:
        return CRITERIA[self.criterion].kind

    @property
    def margin(self) -> float | None:
        if self.status == "skipped" or self.measured is None or self.limit is None:
            return None
        if self.kind == "min":
            return float(self.measured - self.limit)
        return float(self.limit - self.measured)

    @property
    def passed(self) -> bool | None:
        return None if self.status == "skipped" else self.status == "pass"

    @property
    def relation(self) -> str:
        return {"max": "<=", "min": ">=", "lt": "<"}[self.kind]

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d.update(margin=self.margin, passed=self.passed, relation=self.relation)
        for k in ("limit", "measured", "margin"):
            if isinstance(d[k], float) and not math.isfinite(d[k]):
                d[k] = None
        return d

    def line(self) -> str:
        """One line for stderr: ``[stage] criterion: measured ... , limit <= ...``."""
        u = "" if self.unit == "1" else f" {self.unit}"
        meas = "n/a" if self.measured is None else f"{self.measured:.4g}{u}"
        text = f"[{self.stage}] {self.criterion}: measured {meas}, limit {self.relation} " \
               f"{_g(self.limit)}{u}"
        if self.margin is not None and math.isfinite(self.margin):
            text += f" (margin {self.margin:.3g}{u})"
        if self.detail:
            text += f"; {self.detail}"
        return text


def _g(x) -> str:
    return "n/a" if x is None else f"{x:.4g}"


def _check(criterion: str, limit: float, measured: float | None, detail: str = "") -> Check:
    cd = CRITERIA[criterion]
    if measured is None or (isinstance(measured, float) and math.isnan(measured)):
        return Check(criterion, cd.stage, float(limit), cd.unit, None, "fail",
                     detail or "no measured value")
    m = float(measured)
    ok = {"max": m <= limit, "min": m >= limit, "lt": m < limit}[cd.kind]
    return Check(criterion, cd.stage, float(limit), cd.unit, m, "pass" if ok else "fail",
                 detail)


def _skip(criterion: str, limit: float | None, reason: str) -> Check:
    cd = CRITERIA[criterion]
    return Check(criterion, cd.stage, None if limit is None else float(limit), cd.unit,
                 None, "skipped", reason)


def _set(spec, stage: str) -> list[tuple[str, float]]:
    """The criteria of ``stage`` that ``spec`` sets, in declaration order."""
    return [(k, getattr(spec, k)) for k, cd in CRITERIA.items()
            if cd.stage == stage and k not in ALWAYS_ON and getattr(spec, k) is not None]


# --------------------------------------------------------------------------------------------
# metrics on signals (plain numpy; definitions in docs/study-reference.md)
# --------------------------------------------------------------------------------------------
def translational_errors(res):
    """Indices of the co-simulated coordinates whose declared unit is a length
    (``res.ref_units``, :func:`rcrid.units.coordinate_kind`; never by their name) and their
    tracking errors in m, shape (N, len(indices))."""
    import numpy as np

    from rcrid.units import coordinate_kind, parse_unit

    units = list(getattr(res, "ref_units", None) or [])
    if len(units) != len(res.ref_names):
        raise InputError(f"the co-simulation result has {len(res.ref_names)} coordinates but "
                         f"{len(units)} units: every coordinate needs its unit")
    idx = [i for i, u in enumerate(units) if coordinate_kind(u) == "translation"]
    scale = np.array([parse_unit(units[i]).scale for i in idx])
    return idx, res.e[:, idx] * scale[None, :]


def peak_error(e) -> float:
    """``max |e|`` over all samples and columns."""
    import numpy as np

    e = np.asarray(e, float)
    return float(np.max(np.abs(e))) if e.size else math.nan


def rms_after(t, e, t_from: float) -> float:
    """Largest column RMS of ``e`` over the samples with ``t >= t_from``."""
    import numpy as np

    t, e = np.asarray(t, float), np.asarray(e, float)
    e = e.reshape(len(t), -1)[t >= t_from - 1e-12 * max(1.0, abs(t_from))]
    if e.shape[0] == 0:
        return math.nan
    return float(np.max(np.sqrt(np.mean(e**2, axis=0))))


def settling_time(t, e, band: float, t_from: float, t_to: float | None = None) -> float:
    """Time from ``t_from`` until ``|e|`` stays within ``band`` (up to ``t_to``).

    Returns 0 when ``|e| <= band`` throughout the window, ``inf`` when the last sample of
    the window is still outside, else ``t_{j+1} - t_from`` with ``j`` the last sample
    outside.
    """
    import numpy as np

    t, e = np.asarray(t, float), np.abs(np.asarray(e, float).ravel())
    tol = 1e-12 * max(1.0, abs(t_from))
    m = t >= t_from - tol
    if t_to is not None:
        m &= t < t_to - tol
    idx = np.flatnonzero(m)
    if idx.size == 0:
        return math.nan
    out = idx[e[idx] > band]
    if out.size == 0:
        return 0.0
    j = int(out[-1])
    if j == idx[-1]:
        return math.inf
    return float(t[j + 1] - t_from)


def overshoot(t, y, final: float, distance: float, t_from: float,
              t_to: float | None = None) -> float:
    """``max(0, max sign(d) (y - final)) / |d|`` over ``t_from <= t < t_to``."""
    import numpy as np

    if distance == 0:
        return math.nan
    t, y = np.asarray(t, float), np.asarray(y, float).ravel()
    m = t >= t_from
    if t_to is not None:
        m &= t < t_to
    if not m.any():
        return math.nan
    over = np.sign(distance) * (y[m] - final)
    return float(max(0.0, float(np.max(over))) / abs(distance))


def saturation_fraction(sat) -> float:
    """Fraction of samples (rows) in which any channel is saturated."""
    import numpy as np

    s = np.asarray(sat, bool)
    s = s.reshape(s.shape[0], -1)
    return float(np.mean(np.any(s, axis=1))) if s.shape[0] else math.nan


def saturation_recovery(t, sat, e, band: float | None, names: Sequence[str] | None = None
                        ) -> dict[str, Any]:
    """Saturated samples per actuator and the recovery from the last saturated sample.

    Parameters
    ----------
    t : array (N,)
        Sample times in s.
    sat : array (N, p) of bool
        Actuator ``i`` at or beyond its limit in sample ``k``.
    e : array (N,) or (N, q)
        Tracking errors compared with ``band`` (the largest magnitude over the columns).
    band : float or None
        Half-width of the settling band (``verify.settle_band_m``); None: no recovery time.
    names : sequence of str, optional
        Actuator names (default ``u0``, ``u1``, ...).

    Returns
    -------
    dict
        ``count`` (name -> samples at the limit), ``total`` (samples with any actuator at
        its limit), ``first_s`` / ``last_s`` (time of the first / last such sample, None
        without one), ``band_m`` and ``recovery_time_s``: ``t_{j+1} - t_last`` with ``j``
        the last sample with ``max |e_j| > band``; 0 when the error is within the band from
        the last saturated sample on; ``inf`` when it is still outside at the last sample
        (not recovered; results.json writes it as null); None without a saturated sample or
        without a band. ``recovered``: whether the error is back within the band for good
        (None when the recovery time is None).
    """
    import numpy as np

    t = np.asarray(t, float).ravel()
    s = np.asarray(sat, bool).reshape(len(t), -1)
    err = np.abs(np.asarray(e, float)).reshape(len(t), -1)
    err = np.max(err, axis=1) if err.shape[1] else np.zeros(len(t))
    names = [f"u{i}" for i in range(s.shape[1])] if names is None else list(names)
    if len(names) != s.shape[1]:
        raise ValueError(f"{len(names)} names for {s.shape[1]} actuators")
    rows = np.flatnonzero(np.any(s, axis=1))
    out: dict[str, Any] = {"count": {n: int(c) for n, c in zip(names, s.sum(axis=0),
                                                                 strict=True)},
                           "total": int(rows.size), "first_s": None, "last_s": None,
                           "band_m": None if band is None else float(band),
                           "recovery_time_s": None, "recovered": None}
    if rows.size == 0:
        return out
    k = int(rows[-1])
    out["first_s"], out["last_s"] = float(t[rows[0]]), float(t[k])
    if band is None:
        return out
    outside = np.flatnonzero(err[k:] > band)
    if outside.size == 0:
        out["recovery_time_s"] = 0.0
    elif k + int(outside[-1]) == len(t) - 1:
        out["recovery_time_s"] = math.inf
    else:
        out["recovery_time_s"] = float(t[k + int(outside[-1]) + 1] - t[k])
    out["recovered"] = not math.isinf(out["recovery_time_s"])
    return out


def _flips(d, quant: float, Ty=None):
    """Which differences ``d`` (N, n) are one sensor sample rounded to the other side of a
    quantization threshold: at least half the smallest step a sensor makes in the
    coordinate (``q min_j |Ty_ij|`` over the entries above 1e-9 of the row's largest, ``q``
    without ``Ty``) and at
    most one step of every sensor (``q sum_j |Ty_ij|``)."""
    import numpy as np

    if not quant > 0:
        return np.zeros(d.shape, bool)
    n = d.shape[1]
    if Ty is None:
        lo = np.full(n, 0.5 * quant)
        hi = np.full(n, float(quant))
    else:
        T = np.abs(np.asarray(Ty, float))
        # entries below 1e-9 of a row's largest are rounding residue of the decoupling
        lo = np.array([0.5 * quant * (row[row > 1e-9 * row.max()].min() if row.max() > 0
                                      else np.inf) for row in T])
        hi = float(quant) * T.sum(axis=1)
    return (d >= lo[None, :] * (1 - 1e-9)) & (d <= hi[None, :] * (1 + 1e-9))


def reference_deviation(m, m_ref, quant: float = 0.0, Ty=None) -> float:
    """``max|m - m_ref| / max|m_ref|`` (the co-simulation against the Python loop).

    With sensor quantization ``quant`` (> 0), a sample that differs by one quantization
    step (in a coordinate ``Ty s`` mixed from the sensors: between half the smallest and
    the sum of the steps its sensors make) is not counted: the plant FMU's C and the Python
    plant sum in different orders, so a sample that lies on a rounding threshold can be
    rounded to either side (:func:`quantization_flips` counts them). Rounding-level and
    larger differences are.
    """
    import numpy as np

    m, m_ref = np.atleast_2d(np.asarray(m, float)), np.atleast_2d(np.asarray(m_ref, float))
    d = np.abs(m - m_ref)
    d = np.where(_flips(d, quant, Ty), 0.0, d)
    return float(np.max(d, initial=0.0) / max(float(np.max(np.abs(m_ref))), 1e-300))


def quantization_flips(m, m_ref, quant: float = 0.0, Ty=None) -> int:
    """Samples where the two loops differ by one quantization step (see
    :func:`reference_deviation`); 0 without quantization."""
    import numpy as np

    m, m_ref = np.atleast_2d(np.asarray(m, float)), np.atleast_2d(np.asarray(m_ref, float))
    return int(np.sum(np.any(_flips(np.abs(m - m_ref), quant, Ty), axis=1)))


def deadline_miss_fraction(missed: int, ticks: int) -> float:
    """Missed ticks over the ticks that could have had an on-time set (``ticks - 1``)."""
    return float(missed) / max(int(ticks) - 1, 1)


def safe_state_ticks(state, new, v, watchdog_ticks: int, run: int = 1,
                     safe: int = 2) -> tuple[float | None, int]:
    """Worst number of ticks from the start of an outage to the safe state.

    Parameters
    ----------
    state : array (n,)
        Target state per tick after the decision of that tick (``run``/``safe`` codes).
    new : array (n,) of bool
        True where a new actuator set was applied at that tick (in ``run``: an on-time set).
    v : array (n, n_u)
        DAC output per tick; the safe state counts only with every output at 0 V.
    watchdog_ticks : int

    Returns
    -------
    (worst, n_outages)
        ``worst`` is None when no outage occurred, ``inf`` when an outage never reached
        the safe state.
    """
    import numpy as np

    state = np.asarray(state).ravel()
    new = np.asarray(new, bool).ravel()
    v = np.asarray(v, float).reshape(len(state), -1)
    is_safe = (state == safe) & np.all(v == 0.0, axis=1)
    worst: float | None = None
    n_out = 0
    consec = 0
    k = 1
    n = len(state)
    while k < n:
        if state[k - 1] != run:
            consec = 0
            k += 1
            continue
        if new[k]:
            consec = 0
            k += 1
            continue
        consec += 1
        if consec == watchdog_ticks:
            start = k - watchdog_ticks + 1
            later = np.flatnonzero(is_safe[start:])
            d = math.inf if later.size == 0 else float(later[0] + 1)
            worst = d if worst is None else max(worst, d)
            n_out += 1
            if later.size == 0:
                break
            # continue after the safe state was reached
            k = start + int(later[0]) + 1
            consec = 0
            continue
        k += 1
    return worst, n_out


def modulus_margin(P, C) -> tuple[float, float]:
    """``1 / ||S||_inf`` of the loop (P, C) and its peak frequency (Hz):
    :func:`rcrid.closedloop.modulus_margin` (imported when called: the CLI's parser imports
    this module without the numerics)."""
    from rcrid.closedloop import modulus_margin as mm

    return mm(P, C)


# --------------------------------------------------------------------------------------------
# checks per stage
# --------------------------------------------------------------------------------------------
def robust_checks(spec, robust: dict, C_rp=None, Po=None) -> list[Check]:
    """Checks of the robust controller from ``results.json["robust"]`` (``C_rp`` and
    ``Po`` are accepted for the callers' sake; the modulus margin is a check of the deployed
    loop, :func:`discretization_checks`)."""
    import numpy as np

    out = [_check("closed_loop_stable", 0.0, robust.get("max_closed_loop_pole_real"),
                  "C_RP with the plant model" if robust.get("stable_with_Po", True)
                  else "C_RP does not stabilize the plant model")]
    for key, limit in _set(spec, "robust"):
        if key == "max_J_worst_case":
            out.append(_check(key, limit, robust.get("J_worst_case"),
                              "certified upper bound over frequency"))
        elif key == "min_bandwidth_hz":
            bw = robust.get("bandwidth_hz")
            vals = [np.nan if b is None else float(b) for b in np.atleast_1d(
                np.asarray(bw, dtype=object))] if bw is not None else []
            if not vals or any(math.isnan(b) for b in vals):
                out.append(_check(key, limit, None, "a loop gain does not cross 1"))
            else:
                i = int(np.argmin(vals))
                out.append(_check(key, limit, vals[i],
                                  f"loop {i + 1} of {len(vals)}" if len(vals) > 1 else ""))
    return out


def discretization_checks(spec, dctrl, report: dict) -> list[Check]:
    """Checks of the discrete controller (``report``: the discretization report)."""
    out = []
    if report.get("closed_loop_max_abs_pole") is not None:
        out.append(_check("discrete_closed_loop_stable", 1.0,
                          report.get("closed_loop_max_abs_pole"),
                          f"ZOH plant, {report.get('closed_loop_delay_samples')} sample(s) "
                          "of delay"))
    else:
        out.append(_skip("discrete_closed_loop_stable", 1.0, "no plant for the check"))
    for key, limit in _set(spec, "discretization"):
        if key == "min_modulus_margin":
            if report.get("modulus_margin") is None:
                out.append(_skip(key, limit, "no plant model for the deployed loop"))
                continue
            f = report.get("modulus_margin_f_hz")
            cont = report.get("modulus_margin_continuous")
            where = (f"sensitivity peak at {f:.4g} Hz" if f is not None and math.isfinite(f)
                     else "unstable deployed loop")
            out.append(_check(key, limit, report["modulus_margin"],
                              f"deployed loop ({report.get('method')} at "
                              f"{_g(report.get('fs_hz'))} Hz, ZOH plant model, "
                              f"{report.get('closed_loop_delay_samples')} sample(s) of delay), "
                              f"{where}" + (f"; continuous loop {cont:.4g}"
                                            if cont is not None else "")))
            continue
        f_max = spec.freqresp_error_up_to_hz
        if f_max is None or f_max == report.get("freqresp_f_max_hz"):
            err, f_at = report.get("freqresp_max_rel_err"), report.get("freqresp_f_at_max_hz")
            f_max = report.get("freqresp_f_max_hz")
        else:
            from rcrid.codegen.discretize import freqresp_error

            fe = freqresp_error(dctrl, f_max_hz=f_max)
            err, f_at = fe["max_rel_err"], fe["f_at_max_hz"]
        out.append(_check(key, limit, err, f"up to {_g(f_max)} Hz, largest at {_g(f_at)} Hz"))
    return out


def _move_window(res) -> dict | None:
    """Axis, distance, end and the end of the settling window of the scenario's move."""
    sm = (res.meta or {}).get("scenario_meta") or {}
    mv = sm.get("move")
    if not mv or not mv.get("distance"):
        return None
    axis = mv.get("axis", 0)
    axis = int(axis if isinstance(axis, int) else list(axis)[0])
    t0 = float(mv.get("t_start", 0.0))
    t_end = t0 + float(mv["duration"])
    steps = [float(s["t"]) for s in (sm.get("input_steps") or []) + (sm.get("output_steps")
                                                                       or [])]
    after = [s for s in steps if s > t_end]
    return {"axis": axis, "distance": float(mv["distance"]), "t_start": t0, "t_end": t_end,
            "t_to": min(after) if after else None}


def sampled_loop_radius(setup) -> float:
    """Spectral radius of the linear sampled loop of a :class:`rcrid.sim.setup.CosimSetup`: the
    model the plant FMU integrates (ZOH), the realized controller, the loop's
    ``delay_samples`` of delay."""
    import numpy as np

    from rcrid.sim.reference import closed_loop_poles

    ctrl = setup.realization.to_statespace()
    return float(np.max(np.abs(closed_loop_poles(setup.plant_ss, ctrl, setup.loop))))


def cosim_checks(spec, res, *, deviation: float | None = None,
                 reference: Callable[[], Any] | None = None, setup=None) -> list[Check]:
    """Checks of a co-simulation result (:class:`rcrid.sim.results.CosimResult`).

    ``deviation`` is the reference deviation when the caller computed it; otherwise
    ``reference()`` is called (only when ``max_reference_deviation`` is set) for the
    reference loop's result. ``setup`` (the :class:`rcrid.sim.setup.CosimSetup`) gives the
    always-on stability check of the sampled loop.
    """
    import numpy as np

    if setup is None:
        out = [_skip("cosim_closed_loop_stable", 1.0, "no co-simulation setup")]
    else:
        out = [_check("cosim_closed_loop_stable", 1.0, sampled_loop_radius(setup),
                      f"linear sampled loop with {setup.loop.delay_samples} sample(s) "
                      "of delay")]
    nf = (res.meta or {}).get("controller_faults")
    if nf is None:
        out.append(_skip("cosim_controller_faults", 0.0,
                         "the controller does not report its faulty steps"))
    else:
        out.append(_check("cosim_controller_faults", 0.0, float(nf),
                          f"{nf} faulty controller steps (plausibility limits deploy.max_error "
                          "and the state bound): the controller held or went to its safe "
                          "output in a scenario without faults" if nf
                          else f"{res.engine}: no faulty controller step"))
    trans, e_m = translational_errors(res)
    units = list(getattr(res, "ref_units", None) or [])
    mv = _move_window(res)
    for key, limit in _set(spec, "cosim"):
        if key in ("max_tracking_error_m", "max_rms_error_m"):
            if not trans:
                out.append(_skip(key, limit, "no translational coordinate (every coordinate "
                                 f"has an angle unit: {', '.join(units)})"))
                continue
            e = e_m
            if key == "max_tracking_error_m":
                j = int(np.argmax(np.max(np.abs(e), axis=0)))
                out.append(_check(key, limit, peak_error(e), f"coordinate "
                                  f"{res.ref_names[trans[j]]} [{units[trans[j]]}], whole "
                                  "scenario"))
            else:
                t_from = spec.settle_after_s
                if t_from is None:
                    t_from = mv["t_end"] if mv else 0.0
                out.append(_check(key, limit, rms_after(res.t, e, t_from),
                                  f"from t = {t_from:.4g} s"))
        elif key in ("max_settling_time_s", "max_overshoot"):
            if mv is None:
                out.append(_skip(key, limit, "the scenario has no move (cosim.move_m = 0)"))
                continue
            ax = mv["axis"]
            name = res.ref_names[ax]
            win = f"coordinate {name}, window {mv['t_end']:.4g}.." + (
                f"{mv['t_to']:.4g} s" if mv["t_to"] is not None else "end")
            if key == "max_settling_time_s":
                ts = settling_time(res.t, res.e[:, ax], spec.settle_band_m, mv["t_end"],
                                   mv["t_to"])
                if math.isinf(ts):
                    out.append(Check(key, "cosim", float(limit), "s", math.inf, "fail",
                                     f"not settled to +-{spec.settle_band_m:g} m in the "
                                     f"window ({win})"))
                else:
                    out.append(_check(key, limit, ts, f"band +-{spec.settle_band_m:g} m, {win}"))
            else:
                k_end = int(np.searchsorted(res.t, mv["t_end"] - 1e-12))
                final = float(res.r[min(k_end, len(res.t) - 1), ax])
                y = res.r[:, ax] - res.e[:, ax]
                out.append(_check(key, limit, overshoot(res.t, y, final, mv["distance"],
                                                        mv["t_start"], mv["t_to"]),
                                  f"coordinate {name}, move of {mv['distance']:g}"))
        elif key == "max_saturation_fraction":
            sf = saturation_fraction(res.sat)
            out.append(_check(key, limit, sf, f"{int(np.any(res.sat, axis=1).sum())} of "
                              f"{res.n_steps} samples"))
        elif key == "max_recovery_time_s":
            if not trans:
                out.append(_skip(key, limit, "no translational coordinate"))
                continue
            rec = saturation_recovery(res.t, res.sat, e_m, spec.settle_band_m,
                                      names=res.input_names)
            if rec["total"] == 0:
                out.append(_check(key, limit, 0.0, "no sample at an actuator limit"))
            elif math.isinf(rec["recovery_time_s"]):
                out.append(Check(key, "cosim", float(limit), "s", math.inf, "fail",
                                 f"not back within +-{spec.settle_band_m:g} m by the end "
                                 f"(last saturated sample at t = {rec['last_s']:.4g} s)"))
            else:
                out.append(_check(key, limit, rec["recovery_time_s"],
                                  f"from the last saturated sample at t = "
                                  f"{rec['last_s']:.4g} s ({rec['total']} samples at a limit) "
                                  f"to +-{spec.settle_band_m:g} m"))
        elif key == "max_reference_deviation":
            dev = deviation
            if dev is None:
                if res.engine == "reference":
                    out.append(_skip(key, limit, "the co-simulation is the reference loop"))
                    continue
                if reference is None:
                    out.append(_skip(key, limit, "no reference loop available"))
                    continue
                md = res.meta or {}
                dev = reference_deviation(res.m, reference().m,
                                          quant=float(md.get("quantization_m") or 0.0),
                                          Ty=md.get("Ty"))
            out.append(_check(key, limit, dev, "controller measurement m"))
    return out


def hil_checks(spec, res, watchdog_ticks: int) -> list[Check]:
    """Checks of a HIL rehearsal (:class:`rcrid.hil.runner.HILResult`)."""
    summ = res.summary()
    tg = res.target
    injected = sum(int(c) for side in (res.faults or {}).values()
                   for c in (side.get("injected") or {}).values())
    out = []
    if injected == 0:
        n = int(tg.get("crc_errors", 0)) + int(tg.get("stale", 0))
        out.append(_check("link_errors", 0.0, float(n),
                          f"{tg.get('crc_errors', 0)} CRC, {tg.get('stale', 0)} stale"))
        out.append(_skip("safe_state_ticks", watchdog_ticks, "no faults injected"))
        safe, trips = int(tg.get("safe_ticks", 0)), int(tg.get("wd_trips", 0))
        out.append(_check("safe_state_without_faults", 0.0, float(safe + trips),
                          f"{safe} ticks in the safe state, {trips} watchdog trip(s), "
                          f"{summ.get('missed', 0)} deadline(s) missed with no fault injected"
                          if safe or trips else "the loop ran every tick"))
    else:
        out.append(_skip("link_errors", 0.0, f"{injected} faults injected"))
        worst, n_out = safe_state_ticks(res.state, res.new, res.v, watchdog_ticks)
        if worst is None:
            out.append(_skip("safe_state_ticks", watchdog_ticks,
                             f"{injected} faults injected, but no outage of {watchdog_ticks} "
                             "ticks occurred: the watchdog was not exercised"))
        elif math.isinf(worst):
            out.append(Check("safe_state_ticks", "hil", float(watchdog_ticks), "ticks",
                             math.inf, "fail", "an outage never reached the safe state"))
        else:
            out.append(_check("safe_state_ticks", watchdog_ticks, worst,
                              f"worst of {n_out} outage(s)"))
    for key, limit in _set(spec, "hil"):
        if key == "max_deadline_miss_fraction":
            out.append(_check(key, limit, deadline_miss_fraction(summ["missed"], summ["ticks"]),
                              f"{summ['missed']} of {summ['ticks'] - 1} ticks"))
        elif key == "max_latency_p99_s":
            p99 = summ.get("latency_p99_us")
            if p99 is None:
                out.append(_skip(key, limit, f"latency is measured in wall-clock mode only "
                                             f"(this rehearsal: {summ['mode']})"))
            else:
                out.append(_check(key, limit, float(p99) * 1e-6,
                                  f"p50 {_g(summ.get('latency_p50_us'))} us, max "
                                  f"{_g(summ.get('latency_max_us'))} us"))
        elif key == "max_sensor_clamps":
            n = summ.get("sensor_clamps_total", tg.get("sensor_clamps"))
            per = summ.get("sensor_clamps")
            out.append(_check(key, limit, None if n is None else float(n),
                              f"per sensor {per}" if isinstance(per, list) and n else ""))
    return out


def not_run(spec, stage: str, reason: str) -> list[Check]:
    """Skipped checks for a stage that did not run (the always-on ones included)."""
    out = []
    for key, cd in CRITERIA.items():
        if cd.stage != stage:
            continue
        if key in ALWAYS_ON:
            limit = {"closed_loop_stable": 0.0, "discrete_closed_loop_stable": 1.0,
                     "cosim_closed_loop_stable": 1.0, "link_errors": 0.0,
                     "safe_state_ticks": None, "safe_state_without_faults": 0.0,
                     "cosim_controller_faults": 0.0}[key]
            out.append(_skip(key, limit, reason))
        elif getattr(spec, key) is not None:
            out.append(_skip(key, getattr(spec, key), reason))
    return out


# --------------------------------------------------------------------------------------------
# collecting, reporting, exit status
# --------------------------------------------------------------------------------------------
def unevaluated_fail(checks: Iterable[Check], spec) -> list[Check]:
    """A criterion the study sets that could not be evaluated fails, never passes: every
    skipped check of a ``[verify]`` criterion becomes a failed one, unless
    ``[verify] allow_skip`` names it. Always-on checks keep their skips (they say why they
    did not apply, e.g. no faults injected)."""
    allowed = set(getattr(spec, "allow_skip", ()) or ())
    out = []
    for c in checks:
        if c.status == "skipped" and c.criterion not in ALWAYS_ON \
                and c.criterion in CRITERIA and c.criterion not in allowed:
            c = Check(c.criterion, c.stage, c.limit, c.unit, None, "fail",
                      f"not evaluated: {c.detail} (a criterion that cannot be evaluated does "
                      f'not pass; [verify] allow_skip = ["{c.criterion}"] accepts that)')
        out.append(c)
    return out


def summarize(checks: Iterable[Check], command: str) -> dict:
    """The ``verify`` section of results.json: counts and the checks, failures first."""
    rows = list(checks)
    order = {"fail": 0, "pass": 1, "skipped": 2}
    stage_pos = {s: i for i, s in enumerate(VERIFY_STAGES)}
    rows.sort(key=lambda c: (order[c.status], stage_pos.get(c.stage, 9)))
    n = {s: sum(c.status == s for c in rows) for s in order}
    return {"status": "fail" if n["fail"] else "pass", "command": command,
            "failed": n["fail"], "passed": n["pass"], "skipped": n["skipped"],
            "criteria": [c.to_dict() for c in rows]}


def _checks_from(section: dict) -> list[Check]:
    out = []
    for d in section.get("criteria", []):
        out.append(Check(d["criterion"], d["stage"], d.get("limit"), d["unit"], d.get("measured"),
                         d["status"], d.get("detail", "")))
    return out


def failure_lines(section: dict) -> list[str]:
    """One line per failed check."""
    return [c.line() for c in _checks_from(section) if c.status == "fail"]


def verify_pipeline(study, stages_done, results: dict) -> dict:
    """Evaluate every criterion of ``study`` on the pipeline's stage results
    (``stages_done``: :class:`rcrid.stages.StageResults`; the ``verify`` section); stages
    without a result give skipped checks with the stage's reason."""
    spec = study.verify
    checks: list[Check] = []
    stages = results.get("stages", {})
    for vstage, pstage in VERIFY_STAGES.items():
        p = stages_done.get(pstage)
        if p is None:
            st = stages.get(pstage) or {}
            reason = f"stage {pstage} {st.get('status', 'did not run')}"
            if st.get("reason"):
                reason += f" ({st['reason']})"
            checks += not_run(spec, vstage, reason)
        elif vstage == "robust":
            fr = stages_done.frf
            checks += robust_checks(spec, results.get("robust", {}), p.C_rp,
                                    fr.Po if fr is not None else None)
        elif vstage == "discretization":
            checks += discretization_checks(spec, p.dctrl, p.report)
        elif vstage == "cosim":
            dev = (results.get("cosim") or {}).get("max_rel_deviation_from_reference")
            art = stages_done.artifacts
            checks += cosim_checks(spec, p.result, deviation=dev,
                                   setup=art.setup if art is not None else None)
        else:
            checks += hil_checks(spec, p.result, study.hil.watchdog_ticks)
    return summarize(unevaluated_fail(checks, spec), results.get("command", "run"))


def for_command(study, command: str, stage: str, checks: Sequence[Check]) -> dict:
    """The ``verify`` section of ``rcrid cosim`` / ``rcrid hil``: the checks of the stage
    that ran, and the other stages' criteria as skipped."""
    rows = unevaluated_fail(checks, study.verify)
    for vstage in VERIFY_STAGES:
        if vstage != stage:
            rows += not_run(study.verify, vstage, f"not run by rcrid {command}")
    return summarize(rows, command)


def failed_stage_section(study, stage: str, message: str, command: str = "run") -> dict:
    """The ``verify`` section of a run that stopped at a failed pipeline stage: that stage as
    a failed check (``stage_completed``), every criterion skipped."""
    rows = [Check("stage_completed", stage, 0.0, "errors", 1.0, "fail", message)]
    for vstage in VERIFY_STAGES:
        rows += not_run(study.verify, vstage, f"stage {stage} failed")
    return summarize(rows, command)
