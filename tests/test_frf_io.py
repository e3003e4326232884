import numpy as np
import pytest
import scipy.io
from hypothesis import given, settings
from hypothesis import strategies as st

from rcrid.errors import FRFError
from rcrid.frf import FRF, load_frf, save_frf


def _frf(N=7, ny=2, nu=3, seed=0, noise=True):
    rng = np.random.default_rng(seed)
    f = np.sort(rng.uniform(0.1, 100, N)) + np.arange(N) * 1e-3
    H = rng.standard_normal((N, ny, nu)) + 1j * rng.standard_normal((N, ny, nu))
    nv = rng.uniform(0, 1, (N, ny, nu)) if noise else None
    return FRF(f, H, input_units=("V",) * nu, output_units=("m",) * ny, noise_var=nv,
               input_names=tuple(f"in{j}" for j in range(nu)),
               output_names=tuple(f"out{i}" for i in range(ny)))


def _same(a: FRF, b: FRF):
    assert np.array_equal(a.f_hz, b.f_hz)
    assert np.array_equal(a.H, b.H)
    assert a.input_units == b.input_units and a.output_units == b.output_units
    assert a.input_names == b.input_names and a.output_names == b.output_names
    if a.noise_var is None:
        assert b.noise_var is None
    else:
        assert np.array_equal(a.noise_var, b.noise_var)


@pytest.mark.parametrize("suffix", [".npz", ".csv", ".mat"])
@pytest.mark.parametrize("noise", [True, False])
def test_round_trip(tmp_path, suffix, noise):
    a = _frf(noise=noise)
    p = save_frf(a, tmp_path / f"x{suffix}")
    _same(a, load_frf(p))


@settings(max_examples=25, deadline=None)
@given(N=st.integers(1, 12), ny=st.integers(1, 3), nu=st.integers(1, 3),
       seed=st.integers(0, 2**31 - 1), suffix=st.sampled_from([".npz", ".csv", ".mat"]))
def test_round_trip_property(tmp_path_factory, N, ny, nu, seed, suffix):
    a = _frf(N, ny, nu, seed)
    p = tmp_path_factory.mktemp("rt") / f"x{suffix}"
    save_frf(a, p)
    _same(a, load_frf(p))


def test_csv_layout_is_documented(tmp_path):
    p = save_frf(_frf(N=3, ny=1, nu=2, noise=False), tmp_path / "x.csv")
    header = [ln for ln in p.read_text().splitlines() if not ln.startswith("#")][0]
    assert header == "f_hz,re_y1_u1,im_y1_u1,re_y1_u2,im_y1_u2"


def test_mat_reads_matlab_idfrd_in_rad_per_s(tmp_path):
    # as exported from MATLAB: Frequency in rad/s (default unit), ResponseData ny x nu x N
    f = np.array([1.0, 2.0, 5.0])
    R = (np.arange(6) + 1j).reshape(1, 2, 3)
    scipy.io.savemat(tmp_path / "m.mat", {"Frequency": 2 * np.pi * f[:, None], "ResponseData": R})
    g = load_frf(tmp_path / "m.mat")
    assert np.allclose(g.f_hz, f)
    assert g.H.shape == (3, 1, 2)
    assert g.H[2, 0, 1] == R[0, 1, 2]


# ------------------------------------------------------------------ malformed files
def test_empty_file(tmp_path):
    for suffix in (".npz", ".csv", ".mat"):
        p = tmp_path / f"e{suffix}"
        p.write_bytes(b"")
        with pytest.raises(FRFError, match="empty"):
            load_frf(p)


def test_csv_header_only(tmp_path):
    p = tmp_path / "h.csv"
    p.write_text("f_hz,re_y1_u1,im_y1_u1\n")
    with pytest.raises(FRFError, match="no data rows"):
        load_frf(p)


def test_npz_missing_field(tmp_path):
    np.savez(tmp_path / "m.npz", f_hz=np.array([1.0, 2.0]))
    with pytest.raises(FRFError, match="missing field 'H'"):
        load_frf(tmp_path / "m.npz")


def test_mat_missing_field(tmp_path):
    scipy.io.savemat(tmp_path / "m.mat", {"Frequency": np.array([[1.0], [2.0]])})
    with pytest.raises(FRFError, match="missing field 'ResponseData'"):
        load_frf(tmp_path / "m.mat")


def test_csv_missing_column(tmp_path):
    p = tmp_path / "c.csv"
    p.write_text("f_hz,re_y1_u1,im_y1_u1,re_y1_u2\n1,0,0,0\n")
    with pytest.raises(FRFError, match="missing column 'im_y1_u2'"):
        load_frf(p)


def test_mat_wrong_shape(tmp_path):
    scipy.io.savemat(tmp_path / "m.mat", {"Frequency": np.array([[1.0], [2.0], [3.0]]),
                                          "FrequencyUnit": "Hz",
                                          "ResponseData": np.ones((1, 1, 4), complex)})
    with pytest.raises(FRFError, match="has 4 lines .* but 'Frequency' has 3"):
        load_frf(tmp_path / "m.mat")


def test_npz_wrong_shape(tmp_path):
    np.savez(tmp_path / "m.npz", f_hz=np.array([1.0, 2.0]), H=np.ones((2, 2)))
    with pytest.raises(FRFError, match=r"shape \(N, ny, nu\)"):
        load_frf(tmp_path / "m.npz")


def test_complex_stored_as_strings(tmp_path):
    p = tmp_path / "s.csv"
    p.write_text("f_hz,re_y1_u1,im_y1_u1\n1.0,1+2j,0\n")
    with pytest.raises(FRFError, match="not a real number"):
        load_frf(p)
    np.savez(tmp_path / "s.npz", f_hz=np.array([1.0]), H=np.array([["1+2j"]]).reshape(1, 1, 1))
    with pytest.raises(FRFError, match="holds text"):
        load_frf(tmp_path / "s.npz")
    scipy.io.savemat(tmp_path / "s.mat", {"Frequency": np.array([[1.0]]),
                                          "ResponseData": np.array(["1+2j"])})
    with pytest.raises(FRFError, match="holds text"):
        load_frf(tmp_path / "s.mat")


def test_bad_grid_in_file_names_file(tmp_path):
    np.savez(tmp_path / "g.npz", f_hz=np.array([2.0, 1.0]), H=np.ones((2, 1, 1)))
    with pytest.raises(FRFError, match=r"g.npz: f_hz must be strictly increasing"):
        load_frf(tmp_path / "g.npz")


def test_unknown_suffix_and_missing_file(tmp_path):
    with pytest.raises(FRFError, match="unknown FRF file type"):
        save_frf(_frf(), tmp_path / "x.txt")
    with pytest.raises(FRFError, match="does not exist"):
        load_frf(tmp_path / "nope.npz")
    (tmp_path / "x.txt").write_text("1")
    with pytest.raises(FRFError, match="unknown FRF file type"):
        load_frf(tmp_path / "x.txt")


def test_not_a_zip(tmp_path):
    (tmp_path / "bad.npz").write_text("garbage")
    with pytest.raises(FRFError, match="not a readable .npz"):
        load_frf(tmp_path / "bad.npz")


# ------------------------------------------------------- units, hostile files, degenerate data
def test_csv_with_empty_units_reads_back(tmp_path):
    a = FRF([1.0, 2.0], np.array([1 + 1j, 2 + 0j]))  # units default to ""
    assert a.input_units == ("",) and a.output_units == ("",)
    _same(a, load_frf(save_frf(a, tmp_path / "e.csv")))


def test_csv_written_by_older_versions_with_empty_units_reads(tmp_path):
    p = tmp_path / "old.csv"
    p.write_text("# input_units: \n# output_units: m\n# input_names: u1\n# output_names: y1\n"
                 "f_hz,re_y1_u1,im_y1_u1\n1.0,1.0,0.0\n2.0,0.5,0.5\n")
    g = load_frf(p)
    assert g.input_units == ("",) and g.output_units == ("m",)


_UNIT = st.one_of(st.sampled_from(["", "V", "m", "µm", "N·m", "m,s", "rad/s", " a, b ", '"q"',
                                   "Ω"]),
                  st.text(st.characters(blacklist_categories=("Cs", "Cc")), max_size=6))


@settings(max_examples=60, deadline=None)
@given(data=st.data(), N=st.integers(1, 20), ny=st.integers(1, 3), nu=st.integers(1, 3),
       noise=st.booleans(), suffix=st.sampled_from([".npz", ".csv", ".mat"]),
       seed=st.integers(0, 2**31 - 1))
def test_round_trip_units_and_noise_property(tmp_path_factory, data, N, ny, nu, noise, suffix,
                                             seed):
    """save_frf then load_frf is the identity for every format: sizes, any units and names
    (empty, unicode, commas, quotes), noise variance present or not."""
    rng = np.random.default_rng(seed)
    f = np.cumsum(rng.uniform(1e-3, 10.0, N))
    H = rng.standard_normal((N, ny, nu)) + 1j * rng.standard_normal((N, ny, nu))
    H[0, 0, 0] = 1.0  # never all zero
    a = FRF(f, H, input_units=tuple(data.draw(_UNIT) for _ in range(nu)),
            output_units=tuple(data.draw(_UNIT) for _ in range(ny)),
            input_names=tuple(data.draw(_UNIT) for _ in range(nu)),
            output_names=tuple(data.draw(_UNIT) for _ in range(ny)),
            noise_var=rng.uniform(0, 1, (N, ny, nu)) if noise else None)
    p = save_frf(a, tmp_path_factory.mktemp("rt") / f"x{suffix}")
    _same(a, load_frf(p))


def test_oversized_file_is_refused_before_reading(tmp_path):
    import resource

    p = tmp_path / "huge.csv"
    with open(p, "wb") as fh:  # sparse: no disk, 300 MiB apparent size
        fh.truncate(300 * 2**20)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with pytest.raises(FRFError, match=r"huge.csv.*300.0 MiB.*256 MiB") as ei:
        load_frf(p)
    assert "\n" not in str(ei.value)
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before < 50 * 1024  # KiB


def test_binary_file_given_as_csv(tmp_path):
    p = tmp_path / "b.csv"
    p.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(FRFError, match=r"b.csv.*binary"):
        load_frf(p)
    p.write_bytes(b"f_hz,re_y1_u1,im_y1_u1\n1.0,\xff\xfe,0\n")
    with pytest.raises(FRFError, match=r"b.csv.*UTF-8"):
        load_frf(p)


def test_csv_with_byte_order_mark(tmp_path):
    p = save_frf(_frf(N=3, ny=1, nu=1, noise=False), tmp_path / "x.csv")
    q = tmp_path / "bom.csv"
    q.write_bytes(b"\xef\xbb\xbf" + p.read_bytes())
    _same(load_frf(p), load_frf(q))


@pytest.mark.parametrize("case", ["object", "truncated", "npy", "pickle"])
def test_hostile_npz(tmp_path, case):
    import pickle

    p = tmp_path / "h.npz"
    if case == "object":
        np.savez(p, f_hz=np.array([1.0, 2.0]), H=np.array([None, 1], dtype=object))
    elif case == "truncated":
        good = save_frf(_frf(N=50), tmp_path / "g.npz")
        p.write_bytes(good.read_bytes()[:-200])
    elif case == "npy":
        with open(p, "wb") as fh:
            np.save(fh, np.ones(3))
    else:
        p.write_bytes(pickle.dumps([1, 2]))
    with pytest.raises(FRFError, match="h.npz") as ei:
        load_frf(p)
    assert "\n" not in str(ei.value)


def test_folder_given_as_frf_file(tmp_path):
    d = tmp_path / "d.csv"
    d.mkdir()
    with pytest.raises(FRFError, match="is a folder"):
        load_frf(d)


def test_memory_error_is_reported_with_a_message(tmp_path, monkeypatch):
    from rcrid import frf as frfmod

    p = save_frf(_frf(), tmp_path / "x.csv")

    def boom(*a, **k):
        raise MemoryError

    monkeypatch.setattr(frfmod, "_load_csv", boom)
    with pytest.raises(FRFError, match=r"x.csv: not enough memory"):
        load_frf(p)


@pytest.mark.parametrize("suffix", [".npz", ".csv", ".mat"])
def test_all_zero_frf_is_refused_at_load(tmp_path, suffix):
    a = FRF([1.0, 2.0, 3.0], np.zeros((3, 1, 1)))
    p = save_frf(a, tmp_path / f"z{suffix}")
    with pytest.raises(FRFError, match=rf"z{suffix}: the FRF is zero at every"):
        load_frf(p)


def test_zero_input_column_is_refused_at_load(tmp_path):
    H = np.ones((4, 2, 2), complex)
    H[:, :, 1] = 0.0
    p = save_frf(FRF(np.arange(1.0, 5.0), H), tmp_path / "c.npz")
    with pytest.raises(FRFError, match=r"input 2 .*u2.* zero at every"):
        load_frf(p)


def test_shape_check_names_the_key_and_both_sizes(tmp_path):
    from rcrid.frf import load_frf_for

    p = save_frf(_frf(N=5, ny=2, nu=2), tmp_path / "two.npz")
    with pytest.raises(FRFError, match=r"frf.file.*two.npz.*FRF is 2x2.*plant.*is 1x1"):
        load_frf_for(p, ny=1, nu=1, key="frf.file", plant="the three_mass plant")
    assert load_frf_for(p, ny=2, nu=2).ny == 2
