"""Realization: delta-operator real Schur form, its error analysis, margins, anti-windup gain."""

import control
import numpy as np
import pytest
from rcrid.codegen.discretize import discretize
from rcrid.codegen.realization import (
    FAULT_INPUT,
    FAULT_RANGE,
    FAULT_STATE,
    pole_displacement_bound,
    pole_margins,
    realize,
)

from rcrid.controllers import experimental_controller
from rcrid.errors import CodegenError, InputError
from rcrid.plants import three_mass

FS = 1e4
TS = 1 / FS
F = np.logspace(-3, np.log10(0.45 * FS), 400)


def plant_volts():
    P = three_mass()
    return control.ss(P.A, 10.0 * P.B, P.C, P.D)


@pytest.fixture(scope="module")
def d045():
    P = plant_volts()
    return discretize(experimental_controller(0.45, P), FS, plant=P)


def _fr_shift(Phi, G, C, D):
    z = np.exp(2j * np.pi * F * TS)
    n = Phi.shape[0]
    return np.stack([C @ np.linalg.solve(zk * np.eye(n) - Phi, G) + D for zk in z])


def _rel(H, H0):
    return np.max(np.linalg.norm(H - H0, 2, (1, 2)) / np.linalg.norm(H0, 2, (1, 2)))


def test_realization_preserves_the_controller(d045):
    real = realize(d045)
    assert _rel(real.freqresp(F), d045.freqresp(F)) < 1e-13
    assert real.info["realization_max_rel_freqresp_err"] < 1e-13
    # upper quasi-triangular, row_start consistent, integrator stored as an exact zero
    n = real.nstates
    for i in range(n):
        assert np.all(real.A[i, : real.row_start[i]] == 0.0)
    assert np.count_nonzero(np.diag(real.A) == 0.0) == 1
    assert real.info["pole_margins"]["n_integrators"] == 1
    # power-of-two scaling only
    s = real.info["state_scaling"]
    np.testing.assert_array_equal(np.log2(s), np.round(np.log2(s)))


def test_error_analysis_justifies_delta_schur(d045):
    """0.45 Hz C_exp at 10 kHz: poles at z = 1, 1 - 4.8e-4, 1 - 2.4e-3.

    Coefficient rounding, measured as the frequency-response error of the stored
    coefficients (exact arithmetic otherwise) and as pole displacement relative to the
    distance to z = 1, for three realizations of the same controller:

    * delta-operator Schur (chosen): error ~ unit roundoff, integrator exact;
    * shift-form Schur (Phi = I + Ts A stored): loses log10(1/|1-z|) ~ 3-4 digits;
    * shift-form companion (from the transfer function): useless in float32, and even in
      double the integrator leaves z = 1.
    """
    H0 = d045.freqresp(F)
    mu_exact = np.sort(np.linalg.eigvals(d045.A).real)
    res = {}
    for prec, dt, u in (("float32", np.float32, 2.0**-24), ("double", np.float64, 2.0**-53)):
        q = lambda M, dt=dt: np.asarray(M, float).astype(dt).astype(float)  # noqa: E731
        real = realize(d045, precision=prec)
        res[prec, "delta"] = _rel(real.freqresp(F), H0)
        mu = np.sort(np.linalg.eigvals(real.A).real)
        nz = mu_exact != 0
        # bound of pole_margins holds: |d mu| <= rho |mu|, and is ~u relative
        rho = real.info["pole_margins"]["rho"]
        assert np.all(np.abs(mu[nz] - mu_exact[nz]) <= rho * np.abs(mu_exact[nz]) * (1 + 1e-9)
                      + 1e-15)
        assert np.any(mu == 0.0)  # integrator exactly at z = 1
        rd = realize(d045)
        Phi = q(np.eye(3) + TS * rd.A)
        res[prec, "shift"] = _rel(_fr_shift(Phi, q(TS * rd.B), q(rd.C), q(rd.D)), H0)
        mu_shift = np.sort((np.linalg.eigvals(Phi).real - 1) / TS)
        disp_shift = np.max(np.abs(mu_shift[nz] - mu_exact[nz]) / np.abs(mu_exact[nz]))
        disp_delta = np.max(np.abs(mu[nz] - mu_exact[nz]) / np.abs(mu_exact[nz]))
        if prec == "float32":
            assert disp_shift > 100 * max(disp_delta, u)
        cs = control.tf2ss(control.ss2tf(d045.to_statespace()))
        Pc = q(np.asarray(cs.A))
        res[prec, "companion"] = _rel(
            _fr_shift(Pc, q(np.asarray(cs.B)), q(np.asarray(cs.C)), q(np.asarray(cs.D))), H0)
        if prec == "double":
            # the integrator is no longer at z = 1 (it drifts by ~1e-10, either side)
            assert np.min(np.abs(np.linalg.eigvals(Pc) - 1)) > 1e-13
        # first-order bound for the companion form predicts the trouble: the displacement
        # bound reaches the exact poles' distance to z = 1 (the integrator's is 0), so the
        # rounded companion form cannot be trusted to keep its poles inside the circle
        w, b = pole_displacement_bound(np.asarray(cs.A), u)
        z_exact = 1 + TS * mu_exact
        dist = np.array([abs(z_exact[np.argmin(np.abs(z_exact - wi))] - 1) for wi in w])
        assert np.max(b / np.maximum(dist, np.finfo(float).tiny)) > 1
    assert res["double", "delta"] < 1e-13
    assert res["float32", "delta"] < 1e-6
    assert res["float32", "shift"] > 100 * res["float32", "delta"]
    assert res["double", "shift"] > 100 * res["double", "delta"]
    assert res["float32", "companion"] > 1
    assert res["double", "companion"] > 1e-5


def test_pole_margin_definition_and_error():
    """A lightly damped resonator (zeta = 1e-6 at 100 Hz) is 6e-8 from the unit circle."""
    w, z = 2 * np.pi * 100, 1e-6
    R = control.ss(control.tf([w, 0], [1, 2 * z * w, w * w]))
    d = discretize(R, FS, prewarp_hz=100.0)
    ok = realize(d, precision="double", antiwindup="none")
    pm = ok.info["pole_margins"]
    assert ok.info["pole_margin"] > 1e5
    np.testing.assert_allclose(pm["margin"], pm["dist"] / pm["disp"])
    assert np.all(pm["dist"] < 1e-7)  # distance to the unit circle, not to z = 1
    with pytest.raises(CodegenError, match=r"pole-proximity margin .* < required 100.*float32"):
        realize(d, precision="float32", antiwindup="none")
    # the margin requirement is a parameter
    realize(d, precision="float32", antiwindup="none", min_margin=1.0)


def test_pole_margins_integrator_is_structural():
    A = np.array([[0.0, 3.0], [0.0, -10.0]])
    pm = pole_margins(A, TS, 2.0**-24)
    assert pm["n_integrators"] == 1
    assert np.isinf(pm["margin"][0])
    assert pm["margin"][1] == pytest.approx(1 / pm["rho"], rel=1e-3)


def test_antiwindup_gain_moves_only_slow_modes(d045):
    real = realize(d045, aw_hz=0.3825)
    alpha = 2 * np.pi * 0.3825
    mu0 = np.sort(np.linalg.eigvals(real.A).real)
    mu = np.sort(np.linalg.eigvals(real.A - real.L @ real.C).real)
    assert np.all(mu <= -alpha * (1 - 1e-6))
    # modes left of -alpha stay where they are (minimum-gain solution)
    fast = mu0 < -alpha
    for m0 in mu0[fast]:
        assert np.min(np.abs(mu - m0)) < 1e-6 * abs(m0)
    assert np.all(realize(d045, antiwindup="none").L == 0)


def test_reference_stepper_semantics(d045):
    real = realize(d045, u_min=-1e-3, u_max=2e-3)
    st = real.stepper()
    u, sat, f = st.step([0.0], [0.0])
    assert f == 0 and u[0] == 0.0 and not sat[0]
    for _ in range(50):
        u, sat, f = st.step([1.0], [0.0])  # large error: saturates at u_max
    assert f == 0 and sat[0] and u[0] == 2e-3
    x = st.x.copy()
    u, sat, f = st.step([np.nan], [0.0])
    assert f == FAULT_INPUT and u[0] == 2e-3 and not sat[0]
    np.testing.assert_array_equal(st.x, x)
    u, sat, f = st.step([1e308], [-1e308])  # finite inputs, but e overflows
    assert f == FAULT_INPUT
    u, sat, f = st.step([1e300], [-1e300])  # finite but implausible error
    assert f == FAULT_RANGE and u[0] == 2e-3
    st.x = np.full(real.nstates, 1e300)  # a corrupted (finite) state beyond the guard
    x = st.x.copy()
    u, sat, f = st.step([0.0], [0.0])
    assert f == FAULT_STATE and np.all(np.isfinite(u)) and u[0] == 2e-3
    np.testing.assert_array_equal(st.x, x)
    assert st.fault_count == 4 and st.fault_latch == FAULT_INPUT | FAULT_RANGE | FAULT_STATE
    st.reset()
    assert st.fault_count == 0 and np.all(st.x == 0)


def test_realize_bad_inputs(d045):
    with pytest.raises(InputError, match="precision"):
        realize(d045, precision="half")
    with pytest.raises(InputError, match="limits"):
        realize(d045, u_min=1.0, u_max=-1.0)
    with pytest.raises(InputError, match="antiwindup"):
        realize(d045, antiwindup="clamp")
    with pytest.raises(InputError, match="aw_hz"):
        realize(d045, aw_hz=5000.0)
    with pytest.raises(InputError, match="input_names"):
        realize(d045, input_names=["a", "b"])
    with pytest.raises(InputError):
        realize(np.eye(2))


def test_realization_report_is_json_and_shows_shift_form_loss(d045):
    import json

    from rcrid.codegen.realization import realization_report

    for prec in ("double", "float32"):
        rep = realization_report(realize(d045, precision=prec))
        json.dumps(rep)
        assert rep["n_integrators"] == 1 and rep["nstates"] == 3
        # the delta form keeps ~1/u, the shift form of the same coordinates loses ~|1 - z|
        assert rep["pole_margin"] > 1e3 * rep["pole_margin_shift_form"]
        assert rep["aw_slowest_pole_per_s"] < 0


def test_antiwindup_corner_lowered_when_slow_modes_unobservable(caplog):
    """40 states, 6 outputs, poles 1 Hz..1 kHz: 27 modes below 100 Hz cannot all be mirrored
    well-conditioned through 6 outputs; the corner is lowered (and logged), not refused."""
    rng = np.random.default_rng(7)
    n = 40
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    A = Q @ np.diag(-2 * np.pi * np.logspace(0, 3, n)) @ Q.T
    K = control.ss(A, 10 * rng.standard_normal((n, 6)), 0.1 * rng.standard_normal((6, n)),
                   0.01 * rng.standard_normal((6, 6)))
    d = discretize(K, FS, prewarp_hz=100.0)
    with caplog.at_level("WARNING", logger="rcrid.codegen.realization"):
        real = realize(d, aw_hz=100.0)
    assert "anti-windup corner lowered" in caplog.text
    assert real.info["aw_hz"] < 100.0 and real.info["aw_hz_requested"] == 100.0
    alpha = 2 * np.pi * real.info["aw_hz"]
    mu = np.linalg.eigvals(real.A - real.L @ real.C)
    assert np.all(mu.real <= -alpha * (1 - 1e-6))
    assert _rel(real.freqresp(F), d.freqresp(F)) < 1e-10
