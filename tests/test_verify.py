"""Verification gates: each metric against an independent computation, the checks, the
[verify] table, exit status 3, --no-verify and the shipped studies' criteria."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import control
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rcrid import verify
from rcrid.errors import StudyError
from rcrid.study import loads_study

REPO = Path(__file__).resolve().parents[1]

BASE = """
[plant]
kind = "three_mass"
[design]
fbw_hz = 3.5
"""


# -- metrics on hand-made signals ----------------------------------------------------------
def test_settling_time_of_an_exponential_matches_the_closed_form():
    # e = A exp(-(t - t0)/tau) after t0: |e| <= b from t0 + tau ln(A/b) on
    Ts, t0, A, tau, b = 1e-4, 0.2, 1e-3, 0.05, 1e-6
    t = np.arange(0, 1.0, Ts)
    e = np.where(t >= t0, A * np.exp(-(t - t0) / tau), A)
    ts = verify.settling_time(t, e, b, t0)
    exact = tau * math.log(A / b)
    assert exact <= ts <= exact + Ts + 1e-12
    # inside the band from the start: 0; a window that ends before it settles: not settled
    assert verify.settling_time(t, 1e-7 * np.ones_like(t), b, t0) == 0.0
    assert math.isinf(verify.settling_time(t, e, b, t0, t_to=t0 + 0.5 * exact))
    # a disturbance after the window does not count
    e2 = e.copy()
    e2[t >= 0.9] = 1.0
    assert verify.settling_time(t, e2, b, t0, t_to=0.9) == ts
    assert math.isinf(verify.settling_time(t, e2, b, t0))


@pytest.mark.parametrize("zeta", [0.1, 0.3, 0.6])
@pytest.mark.parametrize("distance", [1e-3, -2e-4])
def test_overshoot_of_a_second_order_step_matches_the_closed_form(zeta, distance):
    wn, Ts = 2 * np.pi * 5, 1e-5
    t = np.arange(0, 3.0, Ts)
    wd = wn * math.sqrt(1 - zeta**2)
    y = distance * (1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(
        1 - zeta**2) * np.sin(wd * t)))
    exact = math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2))
    assert verify.overshoot(t, y, distance, distance, 0.0) == pytest.approx(exact, rel=1e-6)
    # a monotone response has no overshoot
    assert verify.overshoot(t, distance * (1 - np.exp(-t)), distance, distance, 0.0) == 0.0


def test_rms_after_and_peak_error_on_sines():
    Ts = 1e-4
    t = np.arange(0, 2.0, Ts)
    e = np.column_stack([1e-6 * np.sin(2 * np.pi * 10 * t), 3e-6 * np.sin(2 * np.pi * 7 * t)])
    e[t < 1.0] *= 50.0  # large before the window
    # RMS of A sin over whole periods: A / sqrt(2); the larger column counts
    assert verify.rms_after(t, e, 1.0) == pytest.approx(3e-6 / math.sqrt(2), rel=1e-9)
    assert verify.peak_error(e) == pytest.approx(150e-6, rel=1e-6)


def test_saturation_fraction_counts_samples_with_any_channel_saturated():
    sat = np.zeros((10, 3), bool)
    sat[1, 0] = sat[1, 2] = True  # one sample, two channels
    sat[4, 1] = True
    sat[9, 2] = True
    assert verify.saturation_fraction(sat) == pytest.approx(0.3)
    assert verify.saturation_fraction(np.zeros((5, 1), bool)) == 0.0


def test_saturation_recovery_on_a_synthetic_exponential():
    # actuator 0 at its limit on samples 100..149, actuator 1 on 120..130; from sample 150
    # on the error decays as e0 exp(-(t - t_150) / tau): it enters the band at
    # tau ln(e0 / band) after t_150, i.e. within one sample of t_150 - t_149 + that
    Ts, tau, e0, band = 1e-3, 0.05, 2e-3, 1e-6
    t = np.arange(2000) * Ts
    sat = np.zeros((2000, 2), bool)
    sat[100:150, 0] = True
    sat[120:131, 1] = True
    e = np.where(t < t[150], e0, e0 * np.exp(-(t - t[150]) / tau))
    e = np.column_stack([e, -0.5 * e])  # the largest magnitude over the coordinates counts
    r = verify.saturation_recovery(t, sat, e, band, names=["a", "b"])
    assert r["count"] == {"a": 50, "b": 11} and r["total"] == 50
    assert r["first_s"] == pytest.approx(t[100]) and r["last_s"] == pytest.approx(t[149])
    exact = (t[150] - t[149]) + tau * math.log(e0 / band)
    assert abs(r["recovery_time_s"] - exact) <= Ts
    # a brute-force scan: from the first sample after the last one outside the band
    j = max(k for k in range(149, 2000) if np.max(np.abs(e[k])) > band)
    assert r["recovery_time_s"] == pytest.approx(t[j + 1] - t[149])
    # within the band from the last saturated sample on: 0; still outside at the end: inf
    assert verify.saturation_recovery(t, sat, np.zeros(2000), band)["recovery_time_s"] == 0.0
    assert r["recovered"] is True
    nr = verify.saturation_recovery(t, sat, e[:, 0], 1e-25)
    assert nr["recovery_time_s"] == math.inf and nr["recovered"] is False
    # no band: counts only; no saturated sample: no recovery time
    assert verify.saturation_recovery(t, sat, e, None)["recovery_time_s"] is None
    none = verify.saturation_recovery(t, np.zeros((2000, 1), bool), e, band)
    assert none["total"] == 0 and none["recovery_time_s"] is None and none["count"] == {"u0": 0}
    with pytest.raises(ValueError, match="names"):
        verify.saturation_recovery(t, sat, e, band, names=["a"])


def test_reference_deviation_and_deadline_miss_fraction():
    m_ref = np.array([[0.0], [1.0], [-2.0]])
    m = m_ref + np.array([[0.0], [1e-3], [0.0]])
    assert verify.reference_deviation(m, m_ref) == pytest.approx(5e-4)
    assert verify.deadline_miss_fraction(0, 1000) == 0.0
    assert verify.deadline_miss_fraction(999, 1000) == 1.0


def _sens_min_grid(P, C):
    """Independent: min over a dense grid of |1 + L(jw)|, refined by a scalar minimizer."""
    from scipy.optimize import minimize_scalar

    def g(lw):
        s = 1j * 10**lw
        L = (np.polyval(P[0], s) / np.polyval(P[1], s)) * (np.polyval(C[0], s)
                                                            / np.polyval(C[1], s))
        return abs(1 + L)

    lw = np.linspace(-3, 4, 200001)
    vals = np.array([g(x) for x in lw[::50]])
    k = int(np.argmin(vals)) * 50
    r = minimize_scalar(g, bounds=(lw[max(k - 100, 0)], lw[min(k + 100, len(lw) - 1)]),
                        method="bounded", options={"xatol": 1e-12})
    return float(r.fun), 10**r.x / (2 * np.pi)


@pytest.mark.parametrize("k", [0.5, 2.0, 8.0])
def test_modulus_margin_matches_the_distance_of_the_nyquist_curve_to_minus_one(k):
    # P = 1 / (s (s + 1)), lead controller C = k (s + 0.5) / (s + 5)
    P = ([1.0], [1.0, 1.0, 0.0])
    C = ([k, 0.5 * k], [1.0, 5.0])
    mm, f = verify.modulus_margin(control.ss(control.tf(*P)), control.ss(control.tf(*C)))
    ref, fref = _sens_min_grid(P, C)
    assert mm == pytest.approx(ref, rel=1e-7)
    assert f == pytest.approx(fref, rel=1e-3)


def test_modulus_margin_mimo_takes_the_worst_loop_and_unstable_is_zero():
    P1, P2 = control.tf([1.0], [1.0, 1.0, 0.0]), control.tf([2.0], [1.0, 3.0, 0.0])
    C1, C2 = control.tf([2.0, 1.0], [1.0, 5.0]), control.tf([8.0, 4.0], [1.0, 5.0])
    P = control.ss(control.append(control.ss(P1), control.ss(P2)))
    C = control.ss(control.append(control.ss(C1), control.ss(C2)))
    m1, _ = verify.modulus_margin(control.ss(P1), control.ss(C1))
    m2, _ = verify.modulus_margin(control.ss(P2), control.ss(C2))
    mm, _ = verify.modulus_margin(P, C)
    assert mm == pytest.approx(min(m1, m2), rel=1e-7)
    # positive feedback around an integrator: unstable
    unstable, _ = verify.modulus_margin(control.ss(control.tf([1.0], [1.0, 0.0])),
                                        control.ss(control.tf([-1.0], [1.0])))
    assert unstable == 0.0


def _hil_log(n, outage_at=None, wd=10, late=0, nonzero_safe=False, never=False):
    """Hand-made target log: RUN, an outage from ``outage_at``, SAFE ``late`` ticks after the
    watchdog limit (or never)."""
    state = np.ones(n, int)
    new = np.ones(n, bool)
    new[0] = False
    v = np.full((n, 2), 0.5)
    if outage_at is not None:
        new[outage_at:] = False
        if not never:
            k_safe = outage_at + wd - 1 + late
            state[k_safe:] = 2
            v[k_safe:] = 0.7 if nonzero_safe else 0.0
    return state, new, v


@given(start=st.integers(1, 200), wd=st.integers(1, 30), late=st.integers(0, 5))
@settings(max_examples=60, deadline=None)
def test_safe_state_ticks_counts_from_the_first_missing_tick(start, wd, late):
    state, new, v = _hil_log(300, start, wd, late)
    worst, n = verify.safe_state_ticks(state, new, v, wd)
    assert n == 1 and worst == wd + late


def test_safe_state_ticks_no_outage_never_safe_and_nonzero_output():
    assert verify.safe_state_ticks(*_hil_log(100), 10) == (None, 0)
    # misses shorter than the watchdog limit are no outage
    state, new, v = _hil_log(100)
    new[20:29] = False
    assert verify.safe_state_ticks(state, new, v, 10) == (None, 0)
    worst, _ = verify.safe_state_ticks(*_hil_log(100, 20, never=True), 10)
    assert math.isinf(worst)
    # "safe" with a non-zero output is not the safe state
    worst, _ = verify.safe_state_ticks(*_hil_log(100, 20, nonzero_safe=True), 10)
    assert math.isinf(worst)


# -- checks ----------------------------------------------------------------------------------
def test_check_margin_sign_and_status():
    up = verify._check("max_tracking_error_m", 1e-4, 2e-4)
    assert up.status == "fail" and up.margin == pytest.approx(-1e-4) and up.passed is False
    lo = verify._check("min_bandwidth_hz", 3.0, 3.4)
    assert lo.status == "pass" and lo.margin == pytest.approx(0.4)
    # the stability checks are strict
    assert verify._check("discrete_closed_loop_stable", 1.0, 1.0).status == "fail"
    none = verify._check("min_bandwidth_hz", 3.0, None)
    assert none.status == "fail" and none.to_dict()["measured"] is None
    line = up.line()
    assert "[cosim] max_tracking_error_m" in line and "<= 0.0001 m" in line


def test_summary_lists_failures_first_and_counts():
    rows = [verify._check("min_bandwidth_hz", 3.0, 3.4),
            verify._skip("max_latency_p99_s", 1e-3, "lock-step"),
            verify._check("max_overshoot", 0.1, 0.2),
            verify._check("closed_loop_stable", 0.0, 1.0)]
    sec = verify.summarize(rows, "run")
    assert [c["status"] for c in sec["criteria"]] == ["fail", "fail", "pass", "skipped"]
    assert [c["stage"] for c in sec["criteria"][:2]] == ["robust", "cosim"]
    assert (sec["status"], sec["failed"], sec["passed"], sec["skipped"]) == ("fail", 2, 1, 1)
    json.dumps(sec, allow_nan=False)
    assert len(verify.failure_lines(sec)) == 2


#: a study whose [cosim] scenario is the hand-made result's (a 1 mm move in 0.2 s)
COSIM_BASE = BASE + "[cosim]\nduration_s = 1.0\nmove_time_s = 0.2\n"


def _cosim_result(n=1000, Ts=1e-3, sat_rows=()):
    t = np.arange(n) * Ts
    r = np.where(t < 0.2, t / 0.2, 1.0)[:, None] * 1e-3
    y = r.copy()
    y[(t >= 0.2) & (t < 0.3), 0] = 1.1e-3  # 10 % overshoot, settled at 0.3 s
    sat = np.zeros((n, 1), bool)
    sat[list(sat_rows), 0] = True
    meta = {"scenario_meta": {"move": {"distance": 1e-3, "duration": 0.2, "t_start": 0.0,
                                       "axis": 0},
                              "input_steps": [], "output_steps": []}}
    return SimpleNamespace(t=t, r=r, e=r - y, m=y, sat=sat, ref_names=["x1"], meta=meta,
                           n_steps=n, engine="c", input_names=["u1"], ref_units=["m"])


@pytest.mark.parametrize("name, unit, scale", [
    ("Rail_encoder", "m", 1.0), ("R_carriage", "um", 1e-6), ("x1", "rad", None),
    ("q_Rz", "mrad", None)])
def test_a_coordinate_is_translational_by_its_unit_not_its_name(name, unit, scale):
    s = loads_study(COSIM_BASE + """
[verify]
max_tracking_error_m = 1e-9
""")
    res = _cosim_result()
    res.ref_names, res.ref_units = [name], [unit]
    c = {c.criterion: c for c in verify.cosim_checks(s.verify, res)}["max_tracking_error_m"]
    if scale is not None:   # the error in m: the coordinate's values times its unit
        assert c.measured == pytest.approx(1e-4 * scale)
        assert c.status == ("fail" if 1e-4 * scale > 1e-9 else "pass")
        assert f"{name} [{unit}]" in c.detail
    else:
        assert c.status != "pass" and "no translational coordinate" in c.detail


def test_cosim_checks_from_a_hand_made_result():
    s = loads_study(COSIM_BASE + """
[verify]
max_tracking_error_m = 2e-4
max_settling_time_s = 0.05
settle_band_m = 1e-6
max_overshoot = 0.05
max_saturation_fraction = 0.01
max_rms_error_m = 1e-3
max_reference_deviation = 1e-9
max_recovery_time_s = 0.25
""")
    res = _cosim_result(sat_rows=range(20))
    checks = {c.criterion: c for c in verify.cosim_checks(s.verify, res, reference=lambda:
                                                          SimpleNamespace(m=res.m))}
    assert checks["max_tracking_error_m"].measured == pytest.approx(1e-4)
    assert checks["max_tracking_error_m"].status == "pass"
    assert checks["max_settling_time_s"].measured == pytest.approx(0.1)
    assert checks["max_settling_time_s"].status == "fail"
    assert checks["max_overshoot"].measured == pytest.approx(0.1)
    assert checks["max_saturation_fraction"].measured == pytest.approx(0.02)
    assert checks["max_reference_deviation"].measured == 0.0
    assert checks["max_rms_error_m"].measured == pytest.approx(math.sqrt(0.1 / 0.8) * 1e-4)
    # saturated up to t = 0.019 s, outside the band until the overshoot ends at 0.3 s
    assert checks["max_recovery_time_s"].measured == pytest.approx(0.3 - 0.019)
    assert checks["max_recovery_time_s"].status == "fail"
    calm = {c.criterion: c for c in verify.cosim_checks(s.verify, _cosim_result(),
                                                        deviation=0.0)}
    assert calm["max_recovery_time_s"].measured == 0.0
    assert calm["max_recovery_time_s"].status == "pass"


# -- the [verify] table ----------------------------------------------------------------------
@pytest.mark.parametrize("table, message", [
    ("max_settling_time_s = 0.5", "verify.settle_band_m"),
    ("max_recovery_time_s = 0.5", "verify.settle_band_m"),
    ("settle_after_s = 5.0", "verify.settle_after_s"),
    ("max_freqresp_error = 0.01\nfreqresp_error_up_to_hz = 6000.0", "Nyquist"),
    ("max_overshot = 0.1", 'did you mean "max_overshoot"'),
    ("max_saturation_fraction = 1.5", "verify.max_saturation_fraction"),
    ("max_sensor_clamps = 0.5", "verify.max_sensor_clamps"),
])
def test_verify_table_is_validated(table, message):
    with pytest.raises(StudyError, match=message):
        loads_study(BASE + "[verify]\n" + table + "\n")


def test_schema_documents_every_criterion_with_its_unit():
    from rcrid.study import schema_reference

    text = schema_reference()
    assert "[verify]" in text
    for key, cd in verify.CRITERIA.items():
        if key not in verify.ALWAYS_ON and cd.stage in verify.VERIFY_STAGES:
            assert f"  {key} " in text, key
            if cd.unit in ("m", "s", "Hz"):
                line = next(ln for ln in text.splitlines() if ln.startswith(f"  {key} "))
                assert f"(in {cd.unit})" in line, key
    doc = (REPO / "docs" / "study-reference.md").read_text()
    for key in verify.CRITERIA:
        assert f"`{key}`" in doc, key


def test_exit_status_is_documented_beside_the_others():
    from rcrid import cli

    assert cli.EXIT_VERIFY_FAILED == verify.EXIT_VERIFY_FAILED == 3
    assert len({cli.EXIT_OS_ERROR, cli.EXIT_USAGE, cli.EXIT_VERIFY_FAILED,
                cli.EXIT_INTERNAL}) == 4
    readme = (REPO / "README.md").read_text()
    assert "status **3**" in readme and "2 for a user error" in readme
    assert "3 a ``[verify]`` criterion failed" in cli.main.__doc__  # with the other statuses


# -- end to end: a broken criterion gives exit 3, a JUnit failure, and results + report ------
SMALL = """
[study]
name = "verify_small"
[plant]
kind = "three_mass"
[frf]
n_points = 400
[design]
fbw_hz = 3.5
orders = [2, 4]
[synthesis]
dk_max_iter = 2
d_order = 2
[deploy]
u_min = -0.02
u_max = 0.02
[cosim]
duration_s = 0.3
move_time_s = 0.1
[hil]
duration_s = 0.05
[verify]
max_saturation_fraction = 0.01
min_modulus_margin = 0.3
max_J_worst_case = 10.0
max_deadline_miss_fraction = 0.001
"""


def _rcrid(*args, cwd):
    return subprocess.run([sys.executable, "-m", "rcrid", "--quiet", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def failing_run(tmp_path_factory):
    """``rcrid run`` of a small study with a +-20 mV actuator range: the move saturates."""
    d = tmp_path_factory.mktemp("verify")
    (d / "small.toml").write_text(SMALL)
    p = _rcrid("run", "small.toml", "--out", "run", "--junit", "ci/junit.xml", cwd=d)
    return d, p


def test_failed_criterion_exits_3_with_one_line_per_failure(failing_run):
    d, p = failing_run
    assert p.returncode == 3, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.startswith("rcrid: verify failed:")]
    assert len(lines) == 1
    assert "verify: fail (1 failed, " in p.stdout
    assert "[cosim] max_saturation_fraction" in lines[0] and "<= 0.01" in lines[0]
    res = json.loads((d / "run" / "results.json").read_text())
    assert res["status"] == "ok"  # the run itself finished
    ver = res["verify"]
    assert ver["status"] == "fail" and ver["failed"] == 1
    first = ver["criteria"][0]
    assert (first["criterion"], first["stage"], first["status"]) == (
        "max_saturation_fraction", "cosim", "fail")
    assert first["margin"] == pytest.approx(first["limit"] - first["measured"])
    # measured independently from the saved co-simulation signals
    npz = np.load(d / "run" / res["artifacts"]["cosim_npz"])
    assert first["measured"] == pytest.approx(float(np.mean(np.any(npz["sat"], axis=1))))
    passed = {c["criterion"] for c in ver["criteria"] if c["status"] == "pass"}
    assert {"closed_loop_stable", "discrete_closed_loop_stable", "cosim_closed_loop_stable",
            "min_modulus_margin",
            "max_J_worst_case", "link_errors", "max_deadline_miss_fraction"} <= passed
    html = (d / "run" / "report.html").read_text()
    assert "Verification FAILED" in html and html.count('<tr class="fail">') == 1


def test_failed_criterion_is_a_junit_failure(failing_run):
    from tests._junit_schema import validate_junit

    d, _ = failing_run
    root = validate_junit(d / "ci" / "junit.xml")
    cases = root.findall("./testsuite/testcase")
    res = json.loads((d / "run" / "results.json").read_text())
    assert len(cases) == len(res["verify"]["criteria"])
    failed = [c for c in cases if c.find("failure") is not None]
    assert [(c.get("classname"), c.get("name")) for c in failed] == [
        ("rcrid.verify_small.cosim", "max_saturation_fraction")]
    assert "max_saturation_fraction" in failed[0].find("failure").get("message")


def test_no_verify_reports_without_failing(failing_run, tmp_path):
    from tests._junit_schema import validate_junit

    d, _ = failing_run
    p = _rcrid("cosim", str(d / "small.toml"), "--out", str(tmp_path / "c"), "--no-verify",
               "--junit", str(tmp_path / "j.xml"), cwd=d)
    assert p.returncode == 0, p.stderr
    ver = json.loads((tmp_path / "c" / "results.json").read_text())["verify"]
    assert ver["status"] == "fail"
    assert "verify (not enforced): [cosim] max_saturation_fraction" in p.stderr
    root = validate_junit(tmp_path / "j.xml")
    assert root.find("./testsuite").get("failures") == "1"


def test_cosim_and_hil_commands_verify_their_stage(tmp_path):
    from tests._junit_schema import validate_junit

    (tmp_path / "s.toml").write_text(BASE + """
[cosim]
duration_s = 0.3
move_time_s = 0.1
[hil]
duration_s = 0.05
[verify]
max_tracking_error_m = 1e-12
max_reference_deviation = 1e-9
max_deadline_miss_fraction = 0.01
""")
    p = _rcrid("cosim", "s.toml", "--out", "c", "--junit", "c.xml", cwd=tmp_path)
    assert p.returncode == 3, p.stderr
    assert p.stderr.count("verify failed") == 1 and "max_tracking_error_m" in p.stderr
    ver = json.loads((tmp_path / "c" / "results.json").read_text())["verify"]
    by = {c["criterion"]: c for c in ver["criteria"]}
    assert by["cosim_closed_loop_stable"]["status"] == "pass"
    assert by["max_reference_deviation"]["status"] == "pass"
    assert by["max_reference_deviation"]["measured"] < 1e-9
    assert by["max_deadline_miss_fraction"]["status"] == "skipped"
    assert "not run by rcrid cosim" in by["max_deadline_miss_fraction"]["detail"]
    validate_junit(tmp_path / "c.xml")
    # every actuator frame dropped: every tick a miss, and the safe state after watchdog_ticks
    p = _rcrid("hil", "s.toml", "--out", "h", "--fault", "drop=1", "--junit", "h.xml",
               cwd=tmp_path)
    assert p.returncode == 3, p.stderr
    assert p.stderr.count("verify failed") == 1 and "max_deadline_miss_fraction" in p.stderr
    ver = json.loads((tmp_path / "h" / "results.json").read_text())["verify"]
    by = {c["criterion"]: c for c in ver["criteria"]}
    assert by["max_deadline_miss_fraction"]["measured"] == 1.0
    assert by["safe_state_ticks"]["status"] == "pass"
    assert by["safe_state_ticks"]["measured"] == by["safe_state_ticks"]["limit"] == 10
    assert by["link_errors"]["status"] == "skipped"
    root = validate_junit(tmp_path / "h.xml")
    assert root.find("./testsuite").get("failures") == "1"


# -- shipped studies ---------------------------------------------------------------------------
def test_shipped_studies_carry_criteria():
    from rcrid.study import load_study, shipped_studies

    for name in shipped_studies():
        v = load_study(name).verify
        assert v.max_J_worst_case is not None and v.min_modulus_margin is not None, name
        text = (REPO / "studies" / f"{name}.toml").read_text()
        section = text.split("[verify]", 1)[1]
        # every limit says where it comes from: "# <measured figure> -> <limit>"
        keys = [ln for ln in section.splitlines() if ln.startswith(("max_", "min_"))]
        assert keys, name
        for line in keys:
            assert "->" in line.partition("#")[2], (name, line)


def test_a_shipped_study_meets_its_criteria_in_a_full_run(tmp_path):
    """three_mass_345hz, the fastest full run (about 10 s): every criterion passes."""
    p = _rcrid("run", "three_mass_345hz", "--out", "run", "--junit", "j.xml", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    ver = json.loads((tmp_path / "run" / "results.json").read_text())["verify"]
    assert ver["failed"] == 0 and ver["passed"] >= 14
    assert all(c["margin"] >= 0 for c in ver["criteria"] if c["status"] == "pass")


def test_report_table_lists_failures_first_and_marks_them(tmp_path):
    from rcrid.report import render_report, verification_section

    sec = verify.summarize([verify._check("min_bandwidth_hz", 3.0, 3.4),
                            verify._skip("max_latency_p99_s", 1e-3, "lock-step"),
                            verify._check("max_overshoot", 0.1, 0.2)], "run")
    s = verification_section(sec)
    rows = s.tables[0].rows
    assert [r[0] for r in rows] == ["FAIL", "PASS", "SKIPPED"]
    assert list(s.tables[0].row_classes) == ["fail", "pass", "skipped"]
    assert rows[0][2] == "max_overshoot" and rows[0][5] == pytest.approx(-0.1)
    html = render_report(tmp_path / "r.html", "t", [s]).read_text()
    assert html.index('<tr class="fail">') < html.index('<tr class="pass">')
    assert "Verification FAILED: 1 failed, 1 passed, 1 skipped" in html


@given(e=st.lists(st.floats(-2.0, 2.0), min_size=2, max_size=60), k0=st.integers(0, 10))
@settings(max_examples=200, deadline=None)
def test_settling_time_property_against_a_brute_force_scan(e, k0):
    """Independent definition: the smallest s >= 0 on the sample grid such that every sample
    from t_from + s on is within the band (inf if none within the signal)."""
    Ts, band = 0.5, 1.0
    t = np.arange(len(e)) * Ts
    if k0 >= len(e):
        return
    t_from = t[k0]
    got = verify.settling_time(t, np.array(e), band, t_from)
    brute = math.inf
    for j in range(k0, len(e)):
        if all(abs(x) <= band for x in e[j:]):
            brute = t[j] - t_from
            break
    assert got == brute


def test_changing_only_the_criteria_reevaluates_from_the_cache(tmp_path):
    from rcrid.pipeline import run_pipeline

    run = tmp_path / "run"
    first = run_pipeline(loads_study(SMALL), run, echo=None)
    assert first["verify"]["status"] == "fail"
    (tmp_path / "small.toml").write_text(SMALL.replace("max_saturation_fraction = 0.01",
                                                       "max_saturation_fraction = 0.9"))
    p = _rcrid("run", "small.toml", "--out", "run", "--force", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    res = json.loads((run / "results.json").read_text())
    status = {s: res["stages"][s]["status"] for s in
              ("frf", "identification", "synthesis", "cosim", "hil")}
    assert set(status.values()) == {"cached"}, (status, p.stderr[-2000:])
    assert res["verify"]["status"] == "pass"
    assert "Verification passed" in (run / "report.html").read_text()


def test_hil_checks_latency_and_link_errors_from_a_hand_made_result():
    s = loads_study(BASE + "[verify]\nmax_latency_p99_s = 1e-3\nmax_sensor_clamps = 0\n")
    n = 50
    summ = {"mode": "wallclock", "ticks": n, "missed": 0, "latency_p99_us": 1500.0,
            "sensor_clamps": [0, 0], "sensor_clamps_total": 0,
            "latency_p50_us": 100.0, "latency_max_us": 2000.0}
    res = SimpleNamespace(summary=lambda: summ, faults={},
                          target={"crc_errors": 1, "stale": 2, "sensor_clamps": 0},
                          state=np.ones(n, int), new=np.ones(n, bool), v=np.zeros((n, 1)))
    by = {c.criterion: c for c in verify.hil_checks(s.verify, res, 10)}
    assert by["max_latency_p99_s"].measured == pytest.approx(1.5e-3)
    assert by["max_latency_p99_s"].status == "fail"
    assert by["link_errors"].measured == 3 and by["link_errors"].status == "fail"
    assert by["max_sensor_clamps"].status == "pass"
    summ["mode"] = "lockstep"
    del summ["latency_p99_us"]
    summ.update(sensor_clamps=[0, 3], sensor_clamps_total=3)
    by = {c.criterion: c for c in verify.hil_checks(s.verify, res, 10)}
    assert by["max_latency_p99_s"].status == "skipped"
    assert by["max_sensor_clamps"].measured == 3 and by["max_sensor_clamps"].status == "fail"


def test_discretization_check_up_to_a_stated_frequency_matches_a_direct_evaluation():
    from rcrid.codegen.discretize import discretization_report, discretize

    C = control.ss(control.tf([50.0, 500.0], [1.0, 400.0]))  # lead, zero 10 rad/s
    fs = 2000.0
    dctrl = discretize(C, fs, "tustin")
    rep = discretization_report(dctrl)
    s = loads_study(BASE + "[deploy]\nfs_hz = 2000.0\n[verify]\nmax_freqresp_error = 0.01\n"
                    "freqresp_error_up_to_hz = 100.0\n")
    (chk,) = [c for c in verify.discretization_checks(s.verify, dctrl, rep)
              if c.criterion == "max_freqresp_error"]
    # independent: plain Tustin of the transfer function, evaluated by python-control
    Cd = control.sample_system(control.tf([50.0, 500.0], [1.0, 400.0]), 1 / fs, "tustin")
    f = np.logspace(np.log10(min(1e-3, 100.0 * 1e-6)), 2, 400)
    w = 2 * np.pi * f
    Hc = control.frequency_response(control.tf([50.0, 500.0], [1.0, 400.0]), w).complex
    Hd = control.frequency_response(Cd, w).complex
    ref = float(np.max(np.abs(Hd - Hc) / np.abs(Hc)))
    assert chk.measured == pytest.approx(ref, rel=1e-6)
    assert chk.status == ("pass" if ref <= 0.01 else "fail")
    assert "up to 100 Hz" in chk.detail
    # the always-on stability check needs a plant; without one it is skipped, not invented
    stab = next(c for c in verify.discretization_checks(s.verify, dctrl, rep)
                if c.criterion == "discrete_closed_loop_stable")
    assert stab.status == "skipped"


def test_robust_checks_from_results():
    s = loads_study(BASE + "[verify]\nmax_J_worst_case = 4.0\nmin_bandwidth_hz = 3.0\n")
    rob = {"J_worst_case": 3.6, "bandwidth_hz": [3.4, 2.9], "max_closed_loop_pole_real": -0.5,
           "stable_with_Po": True}
    by = {c.criterion: c for c in verify.robust_checks(s.verify, rob)}
    assert by["max_J_worst_case"].status == "pass"
    assert by["min_bandwidth_hz"].measured == 2.9 and by["min_bandwidth_hz"].status == "fail"
    assert "loop 2 of 2" in by["min_bandwidth_hz"].detail
    assert by["closed_loop_stable"].status == "pass"
    rob.update(max_closed_loop_pole_real=0.1, bandwidth_hz=None)
    by = {c.criterion: c for c in verify.robust_checks(s.verify, rob)}
    assert by["closed_loop_stable"].status == "fail" and by["min_bandwidth_hz"].status == "fail"


def test_a_failed_stage_still_gives_a_junit_file(tmp_path, monkeypatch, capsys):
    from rcrid import cli, pipeline
    from tests._junit_schema import validate_junit

    def boom(ctx, p):
        raise RuntimeError("synthetic failure")

    stages = [s if s.name != "identification" else
              pipeline.StageDef(s.name, s.what, s.sections, s.needs, boom)
              for s in pipeline.STAGES]
    monkeypatch.setattr(pipeline, "STAGES", stages)
    (tmp_path / "s.toml").write_text(SMALL)
    rc = cli.main(["--quiet", "run", str(tmp_path / "s.toml"), "--out", str(tmp_path / "r"),
                   "--junit", str(tmp_path / "j.xml")])
    assert rc == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("rcrid:")]
    assert len(err) == 1 and "identification" in err[0]  # still one line for the error
    root = validate_junit(tmp_path / "j.xml")
    fails = [c for c in root.iter("testcase") if c.find("failure") is not None]
    assert [(c.get("classname"), c.get("name")) for c in fails] == [
        ("rcrid.verify_small.identification", "stage_completed")]
    assert "synthetic failure" in fails[0].find("failure").get("message")
    skipped = [c for c in root.iter("testcase") if c.find("skipped") is not None]
    assert {c.get("name") for c in skipped} >= {"max_saturation_fraction", "closed_loop_stable"}
    assert all("identification failed" in c.find("skipped").get("message") for c in skipped)


@pytest.mark.parametrize("KTs, rho", [(0.81, 0.9), (1.21, 1.1), (0.09, 0.9)])
def test_sampled_loop_radius_matches_the_closed_form(KTs, rho):
    """Integrator plant, static gain K, one sample of delay: z^2 - z + K Ts = 0, so the
    spectral radius is sqrt(K Ts) for K Ts > 1/4 and (1 + sqrt(1 - 4 K Ts)) / 2 below."""
    from rcrid.sim.loop import LoopConfig

    Ts = 1e-3
    K = KTs / Ts
    exact = math.sqrt(KTs) if KTs > 0.25 else (1 + math.sqrt(1 - 4 * KTs)) / 2
    assert exact == pytest.approx(rho)
    ctrl = control.ss(np.zeros((1, 1)), np.zeros((1, 1)), np.zeros((1, 1)), [[K]], Ts)
    setup = SimpleNamespace(plant_ss=control.ss(0.0, 1.0, 1.0, 0.0),
                            realization=SimpleNamespace(to_statespace=lambda: ctrl),
                            loop=LoopConfig(Ts=Ts, n_in=1, n_out=1))
    assert verify.sampled_loop_radius(setup) == pytest.approx(exact, rel=1e-12)
    (chk,) = [c for c in verify.cosim_checks(loads_study(BASE).verify, _cosim_result(),
                                             setup=setup)
              if c.criterion == "cosim_closed_loop_stable"]
    assert chk.status == ("pass" if exact < 1 else "fail")


def test_reference_deviation_discounts_a_quantization_step_only():
    """Two loops that agree to rounding can round one sensor sample on a quantization
    threshold differently: one step q is not a deviation, anything beyond it is."""
    q = 1e-9
    m_ref = np.round(np.linspace(-1e-3, 1e-3, 50) / q)[:, None] * q
    m = m_ref.copy()
    m[17, 0] += q                                    # one sample rounded the other way
    assert verify.reference_deviation(m, m_ref) == pytest.approx(q / 1e-3)
    assert verify.reference_deviation(m, m_ref, quant=q) == 0.0
    assert verify.quantization_flips(m, m_ref, quant=q) == 1
    m[30, 0] += 3 * q                                # a real difference
    assert verify.reference_deviation(m, m_ref, quant=q) == pytest.approx(3 * q / 1e-3)
    assert verify.quantization_flips(m, m_ref, quant=q) == 1
    m[40, 0] += 1e-18                                # rounding level: counted, not a flip
    assert verify.quantization_flips(m, m_ref, quant=q) == 1
    # measured coordinates mixed from quantized sensors: the allowance is q |Ty| per row
    Ty = np.array([[0.5, 0.5], [1.0, -1.0]])
    s_ref = np.round(np.random.default_rng(0).normal(0, 1e-4, (40, 2)) / q) * q
    s = s_ref.copy()
    s[5, 1] += q
    assert verify.reference_deviation(s @ Ty.T, s_ref @ Ty.T, quant=q, Ty=Ty) == 0.0
    assert verify.quantization_flips(s @ Ty.T, s_ref @ Ty.T, quant=q, Ty=Ty) == 1


def test_a_criterion_that_cannot_be_evaluated_fails_unless_allowed():
    s = loads_study(BASE + """
[verify]
max_latency_p99_s = 1e-3
min_modulus_margin = 0.4
""")
    rows = [verify._skip("max_latency_p99_s", 1e-3, "latency is measured in wall-clock mode"),
            verify._skip("min_modulus_margin", 0.4, "no plant model"),
            verify._skip("safe_state_ticks", 3, "no faults injected")]
    by = {c.criterion: c for c in verify.unevaluated_fail(rows, s.verify)}
    assert by["max_latency_p99_s"].status == "fail"
    assert "allow_skip" in by["max_latency_p99_s"].detail
    assert by["min_modulus_margin"].status == "fail"
    assert by["safe_state_ticks"].status == "skipped"      # always-on: says why it did not apply
    allowed = loads_study(BASE + """
[verify]
max_latency_p99_s = 1e-3
min_modulus_margin = 0.4
allow_skip = ["max_latency_p99_s"]
""")
    by = {c.criterion: c for c in verify.unevaluated_fail(rows, allowed.verify)}
    assert by["max_latency_p99_s"].status == "skipped" and by["min_modulus_margin"].status == "fail"


@pytest.mark.parametrize("entry, expected", [
    ('["max_latency_p99"]', 'did you mean "max_latency_p99_s"'),
    ('["max_overshoot"]', "max_overshoot is not set")])
def test_allow_skip_names_set_criteria(entry, expected):
    from rcrid.errors import StudyError

    with pytest.raises(StudyError, match=expected):
        loads_study(BASE + f"""
[verify]
max_latency_p99_s = 1e-3
allow_skip = {entry}
""")


@pytest.mark.parametrize("safe, trips, status", [(0, 0, "pass"), (2990, 1, "fail"),
                                                 (0, 1, "fail"), (5, 0, "fail")])
def test_no_safe_state_without_injected_faults_is_always_checked(safe, trips, status):
    """With no [verify] at all: a rehearsal without injected faults that spends ticks in the
    safe state or trips the watchdog (deadlines missed, a slow node) fails."""
    s = loads_study(BASE)
    n = 3000
    summ = {"mode": "wallclock", "ticks": n, "missed": 2988 if trips else 0,
            "sensor_clamps": [0], "sensor_clamps_total": 0}
    res = SimpleNamespace(summary=lambda: summ, faults={},
                          target={"crc_errors": 0, "stale": 0, "sensor_clamps": 0,
                                  "safe_ticks": safe, "wd_trips": trips},
                          state=np.ones(n, int), new=np.ones(n, bool), v=np.zeros((n, 1)))
    by = {c.criterion: c for c in verify.hil_checks(s.verify, res, 10)}
    c = by["safe_state_without_faults"]
    assert c.status == status and c.measured == safe + trips
    if status == "fail":
        assert f"{safe} ticks in the safe state, {trips} watchdog trip" in c.detail


@pytest.mark.parametrize("faults, status", [(0, "pass"), (65, "fail"), (None, "skipped")])
def test_controller_faults_in_a_cosimulation_are_always_checked(faults, status):
    """A co-simulation injects no sensor faults: a controller whose fault policy acted
    (e.g. deploy.max_error below the move's own error, so it sits in its safe state) fails
    with no [verify] at all."""
    s = loads_study(BASE)
    res = _cosim_result()
    res.meta["controller_faults"] = faults
    c = {c.criterion: c for c in verify.cosim_checks(s.verify, res)}["cosim_controller_faults"]
    assert c.status == status
    if faults:
        assert c.measured == faults and "deploy.max_error" in c.detail


def test_a_controller_in_its_safe_state_fails_the_cosimulation_without_verify(tmp_path):
    """deploy.max_error far below the move's own error: the controller's plausibility test
    takes every sample of the move for a sensor fault, holds and goes to its safe output, so
    the move never happens. No [verify] is needed for the run to fail, and results.json
    counts the faulty steps of the deployed controller."""
    from rcrid.pipeline import run_pipeline

    text = SMALL[:SMALL.index("[verify]")].replace("[deploy]\n", "[deploy]\nmax_error = 1e-6\n")
    text = text.replace("u_min = -0.02\nu_max = 0.02\n", "")
    res = run_pipeline(loads_study(text), tmp_path / "run", echo=None)
    assert res["status"] == "ok"
    assert res["cosim"]["controller_faults"] > 0
    by = {c["criterion"]: c for c in res["verify"]["criteria"]}
    assert by["cosim_controller_faults"]["status"] == "fail"
    assert res["verify"]["status"] == "fail"
