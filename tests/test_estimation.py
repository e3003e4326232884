import control
import numpy as np
import pytest
import scipy.signal as sg

from rcrid.closedloop import four_block_ss
from rcrid.controllers import experimental_controller
from rcrid.errors import FRFError, InputError
from rcrid.estimation import estimate_four_block
from rcrid.frf import freqresp
from rcrid.multisine import crest_factor, design_multisine, log_lines
from rcrid.plants import three_mass

FS, NPER = 500.0, 1000


# ------------------------------------------------------------------ multisine
def test_lines_log_spaced_unique_in_band():
    k = log_lines(FS, NPER, 0.5, 100.0, 60)
    f = k * FS / NPER
    assert np.all(np.diff(k) > 0)
    assert f[0] >= 0.5 - 1e-12 and f[-1] <= 100 + 1e-12
    # roughly constant number of lines per decade above the dense-bin region
    ratios = f[1:] / f[:-1]
    assert np.max(ratios[-20:]) < 1.2


@pytest.mark.parametrize("phases", ["schroeder", "random"])
def test_multisine_spectrum_and_crest(phases):
    m = design_multisine(FS, NPER, 0.5, 100.0, n_lines=60, phases=phases, rms=2.0)
    x = m.signals[0, :, 0]
    assert np.sqrt(np.mean(x**2)) == pytest.approx(2.0)
    X = np.fft.rfft(x)
    other = np.setdiff1d(np.arange(X.size), m.bins)
    assert np.max(np.abs(X[other])) < 1e-9 * np.max(np.abs(X))  # energy only on the lines
    assert np.allclose(np.abs(X[m.bins]), np.abs(X[m.bins[0]]), rtol=1e-9)  # flat
    assert m.crest[0, 0] == pytest.approx(crest_factor(x))
    assert np.array_equal(m.periods(3)[0, NPER:2 * NPER], m.signals[0])


def test_schroeder_low_crest_on_consecutive_lines_and_clipping_helps():
    # consecutive flat lines: Schroeder phases give a crest factor near 1.7, random ~3
    m = design_multisine(1000.0, 2000, 0.5, 50.0, n_lines=1000, phases="schroeder")
    assert np.all(np.diff(m.bins) == 1)
    assert m.crest[0, 0] < 2.0
    r = design_multisine(1000.0, 2000, 0.5, 200.0, n_lines=80, phases="random", seed=3)
    rc = design_multisine(1000.0, 2000, 0.5, 200.0, n_lines=80, phases="random", seed=3,
                          crest_iterations=60)
    assert rc.crest[0, 0] < r.crest[0, 0]
    assert np.array_equal(rc.bins, r.bins)


def test_mimo_designs():
    per = design_multisine(FS, NPER, 1.0, 50.0, n_lines=20, n_channels=3, mode="per_input")
    assert per.signals.shape == (3, NPER, 3)
    for e in range(3):
        for i in range(3):
            assert (np.max(np.abs(per.signals[e, :, i])) > 0) == (i == e)
    orth = design_multisine(FS, NPER, 1.0, 50.0, n_lines=20, n_channels=3, mode="orthogonal")
    S = orth.spectrum()  # (E, ch, K)
    for k in range(S.shape[2]):
        assert np.linalg.cond(S[:, :, k].T) == pytest.approx(1.0, abs=1e-9)


def test_multisine_bad_input():
    with pytest.raises(InputError, match="Nyquist"):
        design_multisine(FS, NPER, 1.0, 300.0)
    with pytest.raises(InputError, match="no DFT bin"):
        design_multisine(FS, 10, 1.0, 10.0)
    with pytest.raises(InputError, match="phases"):
        design_multisine(FS, NPER, 1.0, 10.0, phases="zero")


# ------------------------------------------------------------------ closed-loop estimation
def _simulate(channels="r2r1", n_periods=23, noise=1e-9, seed=42):
    P = three_mass()
    C = experimental_controller(3.5, P)
    Pd = control.c2d(P, 1 / FS, "zoh")
    Cd = control.c2d(C, 1 / FS, "tustin")
    T = four_block_ss(Pd, Cd)
    n_ch = 2 if channels == "r2r1" else 1
    ms = design_multisine(FS, NPER, 0.5, 100.0, n_lines=60, n_channels=n_ch,
                          phases="random", seed=1)
    scale = np.array([1e-6, 0.1]) if channels == "r2r1" else np.array([0.1])  # m, N
    r = ms.periods(n_periods) * scale
    rng = np.random.default_rng(seed)
    A, B, Cm, D = (np.asarray(x) for x in (T.A, T.B, T.C, T.D))
    zs = []
    for e in range(n_ch):
        v = noise * rng.standard_normal(r.shape[1])
        rin = np.zeros((r.shape[1], 2))
        if channels == "r2r1":
            rin[:] = r[e]
        else:
            rin[:, 1] = r[e, :, 0]
        rin[:, 0] -= v  # the controller sees y + v
        _, z, _ = sg.dlsim((A, B, Cm, D, 1 / FS), rin)
        z = z.copy()
        z[:, 0] += v
        zs.append(z)
    return ms, r, np.array(zs), T, Pd


@pytest.fixture(scope="module")
def sim():
    return _simulate(n_periods=28)


def test_four_block_and_plant_within_predicted_std(sim):
    ms, r, z, T, Pd = sim
    est = estimate_four_block(r, z, FS, NPER, ms.bins, 1, 1, n_transient=8,
                              input_units=("N",), output_units=("m",))
    assert est.n_periods == 20
    assert est.transient_fraction < 0.05
    f = est.T.f_hz
    Tt = freqresp(T, f)
    err = np.abs(est.T.H - Tt)
    sd = np.sqrt(est.T.noise_var)
    # complex Gaussian error: P(|e| <= k sigma) = 1 - exp(-k^2); 3 sigma -> 0.9999 per entry
    assert np.mean(err <= 3 * sd) >= 0.95
    # and the predicted sigma is not inflated: about 63 % within 1 sigma
    assert 0.45 <= np.mean(err <= sd) <= 0.85
    Pt = freqresp(Pd, f)
    errP = np.abs(est.Po.H - Pt)
    sdP = np.sqrt(est.Po.noise_var)
    assert np.mean(errP <= 3 * sdP) >= 0.95
    assert 0.45 <= np.mean(errP <= sdP) <= 0.85
    assert est.Po.input_units == ("N",) and est.Po.output_units == ("m",)


def test_plant_from_r1_only():
    ms, r, z, T, Pd = _simulate(channels="r1", n_periods=12)
    est = estimate_four_block(r, z, FS, NPER, ms.bins, 1, 1, n_transient=2, channels="r1")
    Pt = freqresp(Pd, est.Po.f_hz)
    sd = np.sqrt(est.Po.noise_var)
    assert np.mean(np.abs(est.Po.H - Pt) <= 3 * sd) >= 0.95
    assert est.T.H.shape == (ms.bins.size, 2, 1)


def test_estimation_bad_input(sim):
    ms, r, z, T, Pd = sim
    with pytest.raises(InputError, match="at least 2 periods"):
        estimate_four_block(r[:, : 3 * NPER], z[:, : 3 * NPER], FS, NPER, ms.bins, 1, 1,
                            n_transient=2)
    with pytest.raises(InputError, match=r"z must have ny \+ nu = 2"):
        estimate_four_block(r, z[:, :, :1], FS, NPER, ms.bins, 1, 1)
    with pytest.raises(InputError, match="cannot separate"):
        estimate_four_block(r[:1], z[:1], FS, NPER, ms.bins, 1, 1)
    dep = np.concatenate([r[:1], r[:1]])  # the same experiment twice: not independent
    with pytest.raises(FRFError, match="not independent"):
        estimate_four_block(dep, np.concatenate([z[:1], z[:1]]), FS, NPER, ms.bins, 1, 1)
    bad = z.copy()
    bad[0, 5, 0] = np.nan
    with pytest.raises(InputError, match="non-finite"):
        estimate_four_block(r, bad, FS, NPER, ms.bins, 1, 1)


def test_mimo_orthogonal_estimation_two_mass():
    """2x2 plant, 4 excitation channels [r2 (2), r1 (2)], orthogonal multisines."""
    from rcrid.plants import two_mass

    fs, N = 400.0, 800
    P = two_mass("general")
    C = experimental_controller([50.0, 60.0], P)
    Pd = control.c2d(P, 1 / fs, "zoh")
    Cd = control.c2d(C, 1 / fs, "tustin")
    T = four_block_ss(Pd, Cd)
    ms = design_multisine(fs, N, 1.0, 120.0, n_lines=30, n_channels=4, mode="orthogonal",
                          phases="random", seed=5)
    r = ms.periods(12) * np.array([1e-6, 1e-6, 0.1, 0.1])
    rng = np.random.default_rng(11)
    A, B, Cm, D = (np.asarray(x) for x in (T.A, T.B, T.C, T.D))
    zs = []
    for e in range(4):
        v = 2e-9 * rng.standard_normal((r.shape[1], 2))
        rin = r[e].copy()
        rin[:, :2] -= v
        _, z, _ = sg.dlsim((A, B, Cm, D, 1 / fs), rin)
        z = z.copy()
        z[:, :2] += v
        zs.append(z)
    est = estimate_four_block(r, np.array(zs), fs, N, ms.bins, 2, 2, n_transient=2)
    f = est.T.f_hz
    err = np.abs(est.T.H - freqresp(T, f))
    sd = np.sqrt(est.T.noise_var)
    assert np.mean(err <= 3 * sd) >= 0.95
    assert 0.4 <= np.mean(err <= sd) <= 0.85
    errP = np.abs(est.Po.H - freqresp(Pd, f))
    assert np.mean(errP <= 3 * np.sqrt(est.Po.noise_var)) >= 0.95


def test_transient_check(sim):
    ms, r, z, T, Pd = sim
    # the closed loop's slowest mode (about -1.8 rad/s) is still visible at this SNR after
    # 3 periods (6 s), gone after 8
    assert estimate_four_block(r, z, FS, NPER, ms.bins, 1, 1,
                               n_transient=3).transient_fraction > 0.05
    good = estimate_four_block(r, z, FS, NPER, ms.bins, 1, 1, n_transient=8)
    assert good.transient_fraction < 0.05
    # a slowly decaying initial-condition response (time constant 2 periods) on y and u
    t = np.arange(z.shape[1]) / FS
    zt = z + np.exp(-t / (2 * NPER / FS))[None, :, None] * np.array([1e-6, 1e-3])
    bad = estimate_four_block(r, zt, FS, NPER, ms.bins, 1, 1, n_transient=0)
    assert bad.transient_fraction > 0.2
    # discarding enough periods removes it again
    ok = estimate_four_block(r, zt, FS, NPER, ms.bins, 1, 1, n_transient=18)
    assert ok.transient_fraction < 0.05


def test_transient_check_has_no_false_alarm_with_few_periods(sim):
    """Four steady-state periods (the transient long gone): the first-half/second-half
    comparison uses a variance estimated from two periods only, so its per-line threshold
    must come from the F distribution, not a fixed 4 sigma (which flags about 6 % of pure
    noise lines and so warned on steady-state data)."""
    ms, r, z, T, Pd = sim
    for nt in (24, 23, 22):  # 4, 5 and 6 periods kept
        est = estimate_four_block(r, z, FS, NPER, ms.bins, 1, 1, n_transient=nt)
        assert est.transient_fraction < 0.05, (nt, est.transient_fraction)
    # pure complex noise around a constant FRF: about 0.1 % of the lines at any period count
    rng = np.random.default_rng(5)
    from rcrid.estimation import _transient_fraction

    for P in (4, 5, 8, 20):
        Tp = 1.0 + (rng.standard_normal((P, 4000, 1, 1))
                    + 1j * rng.standard_normal((P, 4000, 1, 1))) * 1e-3
        assert _transient_fraction(Tp) < 0.004, P
