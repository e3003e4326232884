import re
import shutil

import control
import numpy as np
import pytest

from rcrid.errors import InputError
from rcrid.frf import freqresp
from rcrid.plants import (
    load_plant_file,
    mechanical_ss,
    plant_file,
    reticle_stage,
    three_mass,
    three_mass_custom,
    two_mass,
)


def test_three_mass_modes():
    P = three_mass()
    assert (P.ninputs, P.noutputs, P.nstates) == (1, 1, 6)
    fp = np.sort(np.abs(P.poles())) / (2 * np.pi)
    fz = np.sort(np.abs(P.zeros())) / (2 * np.pi)
    assert fp[:2] == pytest.approx([0, 0], abs=1e-5)  # rigid-body mode
    assert fp[2::2] == pytest.approx([12.0, 28.4], abs=0.05)
    assert fz[::2] == pytest.approx([8.5, 26.0], abs=0.05)
    p = P.poles()
    p = p[np.abs(p) > 1]
    zeta = np.sort(-p.real / np.abs(p))[::2]
    assert zeta == pytest.approx([0.022, 0.040], abs=0.003)


def test_three_mass_file_matches_benchmarks():
    d = load_plant_file(plant_file("three_mass"))
    assert d.params == dict(m1=1.0, m2=0.48682, m3=0.891195, k1=7986.88, k2=4134.93,
                            d1=2.856, d2=2.856)
    assert d.k_act == 10.0 and d.u_max == 10.0
    assert d.input_units == ("N",) and d.output_units == ("m",)


def test_three_mass_peaks_on_fine_grid():
    # nearly undamped copy: the FRF peaks/notches sit at the stated undamped frequencies
    P = three_mass_custom((1.0, 0.48682, 0.891195), (7986.88, 4134.93), (0.01, 0.01))
    f = np.linspace(5, 35, 30001)
    mag = np.abs(freqresp(P, f)[:, 0, 0] * (2 * np.pi * f) ** 2)
    inner = (mag[1:-1] > mag[:-2]) & (mag[1:-1] > mag[2:])
    lows = (mag[1:-1] < mag[:-2]) & (mag[1:-1] < mag[2:])
    assert f[1:-1][inner] == pytest.approx([12.0, 28.4], abs=0.1)
    assert f[1:-1][lows] == pytest.approx([8.5, 26.0], abs=0.1)


def test_three_mass_rigid_body_gain():
    f = np.array([1e-3])
    H = freqresp(three_mass(), f)[0, 0, 0]
    assert -H * (2 * np.pi * f[0]) ** 2 == pytest.approx(1 / (1.0 + 0.48682 + 0.891195), rel=1e-6)


def test_two_mass_settings():
    Pp = two_mass("proportional")
    Pg = two_mass("general")
    assert (Pp.noutputs, Pp.ninputs, Pp.nstates) == (2, 2, 6)
    f = np.logspace(-1, 2, 50)
    Hp, Hg = freqresp(Pp, f), freqresp(Pg, f)
    # proportional: the damper is off, horizontal and vertical decouple
    assert np.max(np.abs(Hp[:, 0, 1])) < 1e-14 and np.max(np.abs(Hp[:, 1, 0])) < 1e-14
    assert np.max(np.abs(Hg[:, 0, 1])) > 1e-4 * np.max(np.abs(Hg[:, 1, 1]))
    # row McMillan degrees: proportional splits 4 + 2 (p.c.c. indices {4, 2})
    rows = [control.minreal(Pp[i, :], verbose=False).nstates for i in range(2)]
    assert rows == [4, 2]
    # vertical mode sqrt(k2/(m1+m2)), horizontal sqrt(k1 (1/m1 + 1/m2))
    w = np.sort(np.abs(Pp.poles()))
    assert w[2] == pytest.approx(np.sqrt(2000 / 1.5), rel=1e-3)
    assert w[4] == pytest.approx(np.sqrt(4000 * (1 / 1.0 + 1 / 0.5)), rel=1e-3)
    # general damping: damping matrix not simultaneously diagonalizable with M, K
    A = np.asarray(Pg.A)
    Minv_K, Minv_D = -A[3:, :3], -A[3:, 3:]
    assert np.linalg.norm(Minv_K @ Minv_D - Minv_D @ Minv_K) > 1e-3
    with pytest.raises(InputError, match="setting"):
        two_mass("other")


@pytest.fixture(scope="module")
def R():
    return reticle_stage()


def test_reticle_dimensions_and_modes(R):
    assert (R.P.noutputs, R.P.ninputs) == (14, 14)
    assert R.Tu.shape == (14, 6) and R.Ty.shape == (6, 14)
    assert R.input_units == ("V",) * 14 and R.output_units == ("m",) * 14
    assert 3 <= R.rigid_mass[0] <= 6
    fm = R.mode_freqs_hz
    assert np.sum((fm >= 80) & (fm <= 600)) >= 4
    assert np.all((R.mode_damping >= 0.005) & (R.mode_damping <= 0.02))
    axes = [n[1] for n in R.input_names]
    assert (axes.count("x"), axes.count("y"), axes.count("z")) == (4, 2, 8)
    assert R.representative
    # non-proportional damping: M^-1 D and M^-1 K do not commute
    A = np.asarray(R.P.A)
    n = A.shape[0] // 2
    Kt, Dt = -A[n:, :n], -A[n:, n:]
    assert np.linalg.norm(Kt @ Dt - Dt @ Kt) > 1e-3 * np.linalg.norm(Kt) * np.linalg.norm(Dt)
    # sensors not collocated with any actuator
    d = load_plant_file(plant_file("reticle_stage"))
    assert d.Tu.shape == (14, 6)


def test_reticle_decoupled_low_frequency(R):
    Pd = R.decoupled()
    f = np.array([0.1])
    H = freqresp(Pd, f)[0] * -(2 * np.pi * f[0]) ** 2
    expect = 1 / R.rigid_mass
    assert np.diag(H).real == pytest.approx(expect, rel=1e-4)
    off = np.abs(H - np.diag(np.diag(H)))
    assert np.max(off) < 1e-6 * np.min(expect)


def _peaks_and_notches(h, f):
    g = np.abs(h * (2 * np.pi * f) ** 2)
    inner = g[1:-1]
    pk = f[1:-1][(inner > g[:-2]) & (inner > g[2:])]
    nt = f[1:-1][(inner < g[:-2]) & (inner < g[2:])]
    return pk, nt


def test_reticle_resonance_before_antiresonance(R):
    f = np.logspace(1.5, 3.3, 6000)
    H = freqresp(R.decoupled(), f)
    for i in (2, 3, 4):  # z, Rx, Ry
        pk, nt = _peaks_and_notches(H[:, i, i], f)
        assert pk.size >= 1 and nt.size >= 1, R.dof_names[i]
        assert pk[0] < nt[0], (R.dof_names[i], pk[:3], nt[:3])
        assert 80 <= pk[0] <= 600


def test_reticle_rigid_body_gain_full_plant(R):
    # a static force distribution Tu e_z moves all z sensors by 1/(m w^2)
    f = np.array([0.05])
    H = freqresp(R.P, f)[0] @ R.Tu[:, 2] * -(2 * np.pi * f[0]) ** 2
    z_rows = [i for i, n in enumerate(R.output_names) if n.startswith("sz")]
    assert H[z_rows].real == pytest.approx(np.full(8, 1 / R.rigid_mass[0]), rel=1e-3)


# ------------------------------------------------------------------ bad plant files
def _copy(tmp_path, name):
    dst = tmp_path / f"{name}.toml"
    shutil.copy(plant_file(name), dst)
    return dst


def _edit(path, old, new):
    txt = path.read_text()
    assert old in txt
    path.write_text(txt.replace(old, new, 1))


def test_plant_file_missing_field(tmp_path):
    p = _copy(tmp_path, "three_mass")
    _edit(p, 'k2 = { value = 4134.93, unit = "N/m", why = "benchmark" }\n', "")
    with pytest.raises(InputError, match=r"field 'parameters.k2': missing"):
        load_plant_file(p)


def test_plant_file_wrong_unit(tmp_path):
    p = _copy(tmp_path, "reticle_stage")
    _edit(p, 'mass = { value = 4.0, unit = "kg"', 'mass = { value = 4.0, unit = "g"')
    with pytest.raises(InputError, match=r"plate.mass': unit must be 'kg'"):
        load_plant_file(p)


def test_plant_file_actuator_outside_plate(tmp_path):
    p = _copy(tmp_path, "reticle_stage")
    _edit(p, '{ name = "ax1", axis = "x", position = [-0.15,',
          '{ name = "ax1", axis = "x", position = [-0.25,')
    with pytest.raises(InputError, match=r"actuators.list\[0\].position.*outside"):
        load_plant_file(p)


def test_plant_file_inconsistent_inertia(tmp_path):
    p = _copy(tmp_path, "reticle_stage")
    _edit(p, "Jz = { value = 0.043333333", "Jz = { value = 0.09")
    with pytest.raises(InputError, match="triangle inequality"):
        load_plant_file(p)


def test_plant_file_rank_deficient_sensors(tmp_path):
    p = _copy(tmp_path, "reticle_stage")
    for i in (1, 2):
        _edit(p, f'{{ name = "sy{i}", axis = "y"', f'{{ name = "sy{i}", axis = "x"')
    with pytest.raises(InputError, match="cannot observe all 6"):
        load_plant_file(p)


def test_plant_file_bad_damping_coupling(tmp_path):
    p = _copy(tmp_path, "reticle_stage")
    _edit(p, 'modes = ["umbrella", "bending_x"]', 'modes = ["umbrella", "nonexistent"]')
    with pytest.raises(InputError, match=r"damping_coupling\[0\].modes.*unknown mode"):
        load_plant_file(p)


def test_plant_file_missing_why_and_bad_toml(tmp_path):
    p = _copy(tmp_path, "two_mass")
    _edit(p, 'm2 = { value = 0.5, unit = "kg", why = "benchmark" }',
          'm2 = { value = 0.5, unit = "kg" }')
    with pytest.raises(InputError, match=r"parameters.m2': missing 'why'"):
        load_plant_file(p)
    p.write_text("[model\nkind=")
    with pytest.raises(InputError, match="not valid TOML"):
        load_plant_file(p)
    with pytest.raises(InputError, match="does not exist"):
        load_plant_file(tmp_path / "nope.toml")


def test_plant_file_unknown_kind(tmp_path):
    p = _copy(tmp_path, "three_mass")
    _edit(p, 'kind = "three_mass_chain"', 'kind = "four_mass"')
    with pytest.raises(InputError, match="model.kind"):
        load_plant_file(p)


def test_mechanical_ss_rejects_bad_mass():
    with pytest.raises(InputError, match="positive definite"):
        mechanical_ss(np.diag([1.0, -1.0]), np.zeros((2, 2)), np.eye(2), [1, 0], [[1, 0]])
    with pytest.raises(InputError, match="symmetric"):
        mechanical_ss([[1.0, 0.1], [0.0, 1.0]], np.zeros((2, 2)), np.eye(2), [1, 0], [[1, 0]])


def test_three_mass_rejects_bad_parameters():
    with pytest.raises(InputError, match="positive"):
        three_mass_custom((1.0, 0.0, 1.0), (1.0, 1.0), (0.0, 0.0))


def test_reticle_amplifier_option(tmp_path):
    p = _copy(tmp_path, "reticle_stage")
    _edit(p, "enabled = false", "enabled = true")
    d = load_plant_file(p)
    assert d.P.nstates == reticle_stage().P.nstates + 14
    f = np.array([1.0, 5000.0])
    ratio = freqresp(d.P, f)[:, 6, 6] / freqresp(reticle_stage().P, f)[:, 6, 6]
    assert ratio[0] == pytest.approx(1.0, abs=1e-3)
    assert abs(ratio[1]) == pytest.approx(1 / np.sqrt(2), rel=1e-6)
    _edit(p, "value = 5000.0", "value = 500.0")
    with pytest.raises(InputError, match="amplifier.bandwidth"):
        load_plant_file(p)


# ------------------------------------------------------------------ unknown keys, bad names
_UNKNOWN = [
    ("three_mass", "[parameters]\n", '[parameters]\nm4 = { value = 2.0, unit = "kg", why = "x" }\n',
     "parameters.m4"),
    ("three_mass", "[deployment]\n", "[deployment]\nsampel_rate = 1\n", "deployment.sampel_rate"),
    ("three_mass", "[model]\n", '[model]\ncolour = "red"\n', "model.colour"),
    ("three_mass", 'm1 = { value = 1.0, unit = "kg",',
     'm1 = { value = 1.0, unti = "s", unit = "kg",', "parameters.m1.unti"),
    ("three_mass", "[deployment]\n", "[extra]\nx = 1\n\n[deployment]\n", "extra"),
    ("two_mass", "[settings.general]\n", "[settings.general]\nd4 = 1\n", "settings.general.d4"),
    ("two_mass", "[deployment]\n", "[deployment]\ndefault_seting = 1\n",
     "deployment.default_seting"),
    ("reticle_stage", "[plate]\n", "[plate]\nmas = 4\n", "plate.mas"),
    ("reticle_stage", "[amplifier]\n", "[amplifier]\nenable = true\n", "amplifier.enable"),
    ("reticle_stage", "[realtime]\n", "[realtime]\nrate = 1\n", "realtime.rate"),
    ("reticle_stage", '{ name = "ax1", axis = "x",', '{ name = "ax1", axes = "x", axis = "x",',
     "actuators.list[0].axes"),
]


@pytest.mark.parametrize("name, old, new, key", _UNKNOWN)
def test_plant_file_unknown_key_is_an_error_naming_it(tmp_path, name, old, new, key):
    from rcrid.plants import load_plant_file, plant_file

    text = plant_file(name).read_text()
    assert old in text
    p = tmp_path / f"{name}.toml"
    p.write_text(text.replace(old, new, 1))
    with pytest.raises(InputError, match=rf"'{re.escape(key)}'.*unknown"):
        load_plant_file(p)


@pytest.mark.parametrize("bad", ["../evil", "a b", "3mass", "x" * 64, "int", ""])
def test_plant_name_must_be_a_safe_identifier(tmp_path, bad):
    from rcrid.plants import load_plant_file, plant_file

    p = tmp_path / "p.toml"
    p.write_text(plant_file("three_mass").read_text().replace('name = "three_mass"',
                                                              f'name = "{bad}"'))
    with pytest.raises(InputError, match=r"model.name"):
        load_plant_file(p)


@pytest.mark.parametrize("content, match", [(b"", "empty"), (b"\x00\x01\x02" * 100, "binary"),
                                            (b"[model]\nname = \"\xff\"\n", "UTF-8")])
def test_plant_file_not_text(tmp_path, content, match):
    from rcrid.plants import load_plant_file

    p = tmp_path / "p.toml"
    p.write_bytes(content)
    with pytest.raises(InputError, match=match):
        load_plant_file(p)
    with pytest.raises(InputError, match="folder"):
        load_plant_file(tmp_path)


def test_plant_file_with_byte_order_mark(tmp_path):
    from rcrid.plants import load_plant_file, plant_file

    p = tmp_path / "bom.toml"
    p.write_bytes(b"\xef\xbb\xbf" + plant_file("three_mass").read_bytes())
    assert load_plant_file(p).name == "three_mass"
