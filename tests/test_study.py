"""Study files: schema defaults, validation messages, hashing, shipped studies."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rcrid.errors import StudyError
from rcrid.study import (
    DesignSpec,
    Study,
    find_study,
    load_study,
    loads_study,
    schema_reference,
    shipped_studies,
    study_from_dict,
)

REPO = Path(__file__).resolve().parents[1]
MINIMAL = """
[plant]
kind = "three_mass"
[design]
fbw_hz = 3.5
"""


def _err(text: str) -> str:
    with pytest.raises(StudyError) as info:
        loads_study(text, source="bad.toml")
    return str(info.value)


# -- defaults -----------------------------------------------------------------------------
def test_minimal_study_gets_every_default():
    s = loads_study(MINIMAL, source="/x/minimal.toml")
    assert s.name == "minimal"  # from the file name
    assert s.frf.source == "model"
    assert (s.frf.f_min_hz, s.frf.f_max_hz, s.frf.n_points) == (0.01, 1000.0, 1000)
    assert s.design.orders == (2, 4, 6, 8)
    assert (s.design.alpha, s.design.nx0, s.design.nx1) == (0.05, 2, 4)
    assert s.design.rigid_body_modes == 1 and s.design.min_relative_degree == 2
    assert s.synthesis.dk_tol == 0.01 and s.synthesis.gamma_backoff == 1.01
    assert s.synthesis.reduce is True
    assert s.deploy.fs_hz == 10000.0 and s.deploy.method == "tustin"
    assert (s.deploy.u_min, s.deploy.u_max, s.deploy.actuator_gain_N_per_V) == (-10, 10, 10)
    assert s.cosim.move_m == 1e-3
    assert s.hil.rate_hz is None and s.hil.can_fd is False
    assert s.hil_rate_hz == s.deploy.fs_hz  # None: true real time
    assert s.deploy.prewarp_hz is None  # None: prewarp at the loop crossover
    assert s.hil_duration_s == s.cosim.duration_s
    assert isinstance(s.deploy.fs_hz, float)  # TOML integers are normalized for float keys


def test_study_is_frozen():
    s = loads_study(MINIMAL)
    with pytest.raises(AttributeError):
        s.design.fbw_hz = 1.0  # type: ignore[misc]


def test_two_mass_setting_defaults_to_general():
    s = loads_study('[plant]\nkind = "two_mass"\n[design]\nfbw_hz = 2\n')
    assert s.plant.setting == "general"


# -- bad input: every message names the dotted key ----------------------------------------
#: a plant known by its FRF file with the given units (the file itself is not read here)
_FRF_KIND = ('[plant]\nkind = "frf"\ninput_units = {ins}\noutput_units = {outs}\n'
             '[design]\nfbw_hz = 3.5\n')

BAD_CASES = [
    # (description, toml, key path that must be named, expected-value fragment)
    ("unknown key", MINIMAL + "fbw = 3\n", "design.fbw", "fbw_hz"),
    ("unknown table", MINIMAL + "[desing]\nx = 1\n", "desing", "[design]"),
    ("wrong type", MINIMAL.replace("3.5", '"fast"'), "design.fbw_hz", "a finite number > 0"),
    ("out of range", MINIMAL + "alpha = 1.5\n", "design.alpha", "> 0 and < 1"),
    ("odd order", MINIMAL + "orders = [2, 3, 4]\n", "design.orders", "even"),
    ("not increasing", MINIMAL + "orders = [4, 2]\n", "design.orders", "strictly increasing"),
    ("bad enum", MINIMAL.replace("three_mass", "three_masses"), "plant.kind", '"three_mass"'),
    ("missing required", '[plant]\nkind = "three_mass"\n[design]\n', "design.fbw_hz", "required"),
    ("missing table", "[design]\nfbw_hz = 1\n", "[plant]", "required"),
    ("nested unknown", MINIMAL + "[frf.experiment]\nperiod = 2\n", "frf.experiment.period",
     "period_s"),
    ("nested range", MINIMAL + "[frf.experiment]\nperiods = 0\n", "frf.experiment.periods",
     ">= 1"),
    ("bool for int", MINIMAL + "[hil]\nwatchdog_ticks = true\n", "hil.watchdog_ticks",
     "an integer"),
    ("int for bool", MINIMAL + "[deploy]\nprewarp = 1\n", "deploy.prewarp", "true or false"),
    ("limits order", MINIMAL + "[deploy]\nu_min = 5\nu_max = 1\n", "deploy.u_max", "> u_min"),
    ("grid order", MINIMAL + "[frf]\nf_min_hz = 10\nf_max_hz = 1\n", "frf.f_max_hz",
     "> f_min_hz"),
    ("file without source", MINIMAL + '[frf]\nfile = "x.npz"\n', "frf.file", 'source = "file"'),
    ("source without file", MINIMAL + '[frf]\nsource = "file"\n', "frf.file", "required"),
    ("nx0 not in orders", MINIMAL + "nx0 = 10\nnx1 = 12\n", "design.nx0", "one of orders"),
    ("nx1 <= nx0", MINIMAL + "nx0 = 4\nnx1 = 4\n", "design.nx1", "> nx0"),
    ("block on SISO", MINIMAL + 'block = ["z"]\n', "design.block", "reticle_stage"),
    ("bad DOF", '[plant]\nkind = "reticle_stage"\n[design]\nfbw_hz = 20\nblock = ["q"]\n',
     "design.block", '"Rx"'),
    ("setting on SISO", '[plant]\nkind = "three_mass"\nsetting = "general"\n[design]\nfbw_hz=1\n',
     "plant.setting", "two_mass"),
    ("bad two_mass setting",
     '[plant]\nkind = "two_mass"\nsetting = "diagonal"\n[design]\nfbw_hz=1\n',
     "plant.setting", '"proportional"'),
    ("nan", MINIMAL + "[cosim]\nnoise_std = nan\n", "cosim.noise_std", "finite"),
    ("negative noise", MINIMAL + "[cosim]\nnoise_std = -1e-9\n", "cosim.noise_std", ">= 0"),
    ("move too long", MINIMAL + "[cosim]\nduration_s = 1\nmove_time_s = 2\n",
     "cosim.move_time_s", "duration_s"),
    ("disturbance kind", MINIMAL + '[[cosim.disturbances]]\nkind = "step"\ntime_s = 0.1\n'
     "amplitude = 1\n", "cosim.disturbances[0].kind", '"input_step"'),
    ("disturbance missing", MINIMAL + '[[cosim.disturbances]]\nkind = "input_step"\n',
     "cosim.disturbances[0].time_s", "required"),
    ("bad C name", MINIMAL + '[deploy]\nname = "1ctrl"\n', "deploy.name", "C identifier"),
    ("bad study name", MINIMAL + '[study]\nname = "a b"\n', "study.name", "file names"),
    ("fbw over Nyquist", MINIMAL.replace("3.5", "6000"), "design.fbw_hz", "Nyquist"),
    ("table as value", 'plant = "three_mass"\n[design]\nfbw_hz = 1\n', "plant", "a table"),
    ("pcc indices sum", '[plant]\nkind = "two_mass"\n[design]\nfbw_hz = 2\n'
     "pcc_indices = [[4, 1]]\n", "design.pcc_indices[0]", "summing"),
    ("enum wrong type", MINIMAL + "[deploy]\nmethod = 3\n", "deploy.method", '"tustin"'),
    # f_BW against the FRF grid (0.85 f_BW and f_BW must lie inside it)
    ("fbw below grid", MINIMAL.replace("3.5", "0.001"), "design.fbw_hz", "0.85 f_BW"),
    ("fbw 0.85 below grid", MINIMAL.replace("3.5", "0.0115"), "design.fbw_hz",
     "0.0117647 <= f_BW"),
    ("fbw above grid", MINIMAL.replace("3.5", "1200"), "design.fbw_hz", "<= 1000 Hz"),
    ("fbw above a short grid", MINIMAL + "[frf]\nf_max_hz = 3\n", "design.fbw_hz", "grid"),
    ("fbw below the experiment lines", MINIMAL.replace("3.5", "0.5") + '[frf]\nsource = '
     '"experiment"\nf_min_hz = 0.01\n[frf.experiment]\nperiod_s = 1.0\n', "design.fbw_hz",
     "excited lines 1.."),
    ("experiment above Nyquist", MINIMAL + '[frf]\nsource = "experiment"\nf_max_hz = 6000\n',
     "frf.f_max_hz", "Nyquist"),
    # deploy.name
    ("C keyword name", MINIMAL + '[deploy]\nname = "int"\n', "deploy.name", "C keyword"),
    ("C23 keyword name", MINIMAL + '[deploy]\nname = "constexpr"\n', "deploy.name", "keyword"),
    ("fmi2 prefix", MINIMAL + '[deploy]\nname = "fmi2Step"\n', "deploy.name", "fmi"),
    ("fmi3 prefix", MINIMAL + '[deploy]\nname = "fmi3ctrl"\n', "deploy.name", "fmi"),
    ("reserved underscore", MINIMAL + '[deploy]\nname = "_Ctrl"\n', "deploy.name",
     "underscore"),
    ("windows device", MINIMAL + '[deploy]\nname = "con"\n', "deploy.name", "device"),
    ("name too long", MINIMAL + f'[deploy]\nname = "{"c" * 64}"\n', "deploy.name",
     "at most 44 characters"),
    ("name over 44", MINIMAL + f'[deploy]\nname = "{"c" * 45}"\n', "deploy.name", "63"),
    ("not an identifier", MINIMAL + '[deploy]\nname = "my-ctrl"\n', "deploy.name",
     "C identifier"),
    # channels
    ("move channel", MINIMAL + "[cosim]\nmove_channel = 1\n", "cosim.move_channel",
     "0..0"),
    ("move channel outside block", '[plant]\nkind = "reticle_stage"\n[design]\nfbw_hz = 20\n'
     'block = ["z", "Rx", "Ry"]\n[cosim]\nmove_channel = 3\n', "cosim.move_channel",
     "design.block"),
    ("move channel reticle", '[plant]\nkind = "reticle_stage"\n[design]\nfbw_hz = 20\n'
     "[cosim]\nmove_channel = 6\n", "cosim.move_channel", "0..5"),
    ("disturbance channel", MINIMAL + '[[cosim.disturbances]]\nkind = "input_step"\n'
     "time_s = 0.1\namplitude = 1\nchannel = 1\n", "cosim.disturbances[0].channel",
     "plant inputs"),
    ("output disturbance channel", '[plant]\nkind = "reticle_stage"\n[design]\nfbw_hz = 20\n'
     '[[cosim.disturbances]]\nkind = "output_step"\ntime_s = 0.1\namplitude = 1\n'
     "channel = 14\n", "cosim.disturbances[0].channel", "0..13"),
    # limits
    ("too many points", MINIMAL + "[frf]\nn_points = 100001\n", "frf.n_points", "<= 100000"),
    ("cosim too long", MINIMAL + "[cosim]\nduration_s = 1e9\n", "cosim.duration_s",
     "at most 1e+07 samples"),
    ("hil too long", MINIMAL + "[hil]\nduration_s = 1001\n", "hil.duration_s",
     "<= 1000 s"),
    ("wall-clock hil too long", MINIMAL + '[hil]\nmode = "wallclock"\nduration_s = 1001\n',
     "hil.duration_s", "<= 1000 s"),
    ("fast wall-clock hil too long", MINIMAL + '[hil]\nmode = "wallclock"\nrate_hz = 1e5\n'
     "duration_s = 101\n", "hil.duration_s", "<= 100 s"),
    ("experiment too long", MINIMAL + '[frf]\nsource = "experiment"\nf_min_hz = 1e-4\n',
     "frf.experiment.periods", "samples"),
    # files (relative to the study folder; "bad.toml" lives in the working directory)
    ("missing file", MINIMAL + '[frf]\nsource = "file"\nfile = "no/such/frf.npz"\n',
     "frf.file", "no such file"),
    ("plant file is a folder", MINIMAL.replace('kind = "three_mass"',
     'kind = "three_mass"\nfile = "."'), "plant.file", "is a folder"),
    ("plant file is a device", MINIMAL.replace('kind = "three_mass"',
     'kind = "three_mass"\nfile = "/dev/null"'), "plant.file", "not a regular file"),
    ("frf file is a device", MINIMAL + '[frf]\nsource = "file"\nfile = "/dev/zero"\n',
     "frf.file", "not a regular file"),
    # units: parsed, of the side's quantity, in SI (a 1000x mislabel is refused, not taken)
    ("output unit mm", _FRF_KIND.format(ins='["V"]', outs='["mm"]'), "plant.output_units",
     "scale the data to m"),
    ("input unit lowercase v", _FRF_KIND.format(ins='["v"]', outs='["m"]'),
     "plant.input_units", "did you mean 'V'"),
    ("output unit a force", _FRF_KIND.format(ins='["V"]', outs='["N"]'), "plant.output_units",
     "is a force"),
    ("unknown output unit", _FRF_KIND.format(ins='["V"]', outs='["inch"]'),
     "plant.output_units", "unknown unit 'inch'"),
    ("mixed input units", _FRF_KIND.format(ins='["V", "N"]', outs='["m", "m"]'),
     "plant.input_units", "every input alike"),
]


@pytest.mark.parametrize(
    ("toml", "key", "expected"), [c[1:] for c in BAD_CASES], ids=[c[0] for c in BAD_CASES]
)
def test_bad_input_names_the_key_and_expected_value(toml, key, expected):
    msg = _err(toml)
    assert msg.startswith("bad.toml: ")
    assert key in msg, msg
    assert expected in msg, msg
    assert "\n" not in msg  # one line for the CLI


def test_unknown_key_lists_valid_keys_and_suggests():
    msg = _err(MINIMAL + "fbw = 3\n")
    for valid in ("fbw_hz", "orders", "alpha", "nx0", "nx1", "block"):
        assert valid in msg
    assert 'did you mean "fbw_hz"' in msg


def test_all_problems_reported_together():
    with pytest.raises(StudyError) as info:
        loads_study(MINIMAL + "alpha = 2\nnx0 = 3\n[deploy]\nfs_hz = -1\n", source="bad.toml")
    problems = info.value.problems
    assert len(problems) == 3
    assert any("design.alpha" in p for p in problems)
    assert any("design.nx0" in p for p in problems)
    assert any("deploy.fs_hz" in p for p in problems)


def test_invalid_toml_and_missing_file(tmp_path):
    assert "not valid TOML" in _err("[plant\nkind=1")
    with pytest.raises(StudyError, match="not found"):
        load_study(tmp_path / "nope.toml")
    with pytest.raises(StudyError, match="not a file"):
        load_study(tmp_path)
    bad = tmp_path / "latin1.toml"
    bad.write_bytes(b"# caf\xe9\n")
    with pytest.raises(StudyError, match="UTF-8"):
        load_study(bad)


def test_list_item_error_names_the_item():
    msg = _err(MINIMAL + 'orders = [2, "4"]\n')
    assert "design.orders" in msg and "item 1" in msg


# -- hashing -------------------------------------------------------------------------------
def test_hash_ignores_formatting_and_key_order_but_not_values():
    a = loads_study(MINIMAL + "alpha = 0.05\n")
    b = loads_study('[design]\nalpha=5e-2\nfbw_hz=3.5\n\n[plant]\nkind="three_mass"\n')
    c = loads_study(MINIMAL.replace("3.5", "3.6"))
    assert a.hash() == b.hash()  # 0.05 is the default: explicit or not, same content
    assert a.hash() != c.hash()
    assert len(a.hash()) == 64
    # a section hash only moves with its sections
    assert a.section_hash("plant", "frf") == c.section_hash("plant", "frf")
    assert a.section_hash("design") != c.section_hash("design")
    with pytest.raises(StudyError, match="valid tables"):
        a.section_hash("nope")


def test_replace_revalidates():
    s = loads_study(MINIMAL)
    t = s.replace({"design.fbw_hz": 10.0})
    assert t.design.fbw_hz == 10.0 and s.design.fbw_hz == 3.5
    with pytest.raises(StudyError, match="design.fbw_hz"):
        s.replace({"design.fbw_hz": -1.0})
    with pytest.raises(StudyError, match="table.key"):
        s.replace({"fbw_hz": 1.0})


@settings(max_examples=40, deadline=None)
@given(
    # inside the default FRF grid 0.01..1000 Hz (0.85 f_BW >= 0.01 Hz, f_BW <= 1000 Hz)
    fbw=st.floats(min_value=0.012, max_value=1000, allow_nan=False),
    orders=st.lists(st.integers(1, 10), min_size=2, max_size=5, unique=True),
    alpha=st.floats(min_value=1e-6, max_value=0.999),
)
def test_to_dict_round_trips(fbw, orders, alpha):
    orders = sorted(2 * o for o in orders)
    data = {
        "plant": {"kind": "three_mass"},
        "design": {"fbw_hz": fbw, "orders": orders, "alpha": alpha,
                   "nx0": orders[0], "nx1": orders[1]},
    }
    s = study_from_dict(data)
    again = s.replace({})
    assert again == s and again.hash() == s.hash()
    assert s.design.orders == tuple(orders)


@settings(max_examples=60, deadline=None)
@given(value=st.one_of(st.text(max_size=5), st.booleans(), st.lists(st.integers(), max_size=2),
                       st.floats(allow_nan=True, allow_infinity=True), st.integers()))
def test_any_bad_alpha_is_a_study_error_naming_the_key(value):
    data = {"plant": {"kind": "three_mass"}, "design": {"fbw_hz": 1.0, "alpha": value}}
    ok = (isinstance(value, int | float) and not isinstance(value, bool)
          and 0 < value < 1)
    if ok:
        assert study_from_dict(data).design.alpha == float(value)
    else:
        with pytest.raises(StudyError, match=r"design\.alpha"):
            study_from_dict(data)


# -- shipped studies ----------------------------------------------------------------------
SHIPPED = sorted((REPO / "studies").glob("*.toml"))


def test_expected_studies_are_shipped():
    names = {p.stem for p in SHIPPED}
    assert {"three_mass_0p45hz", "three_mass_3p5hz", "three_mass_345hz", "two_mass",
            "reticle_stage"} <= names
    # the installed data package holds the same files
    assert set(shipped_studies()) == names


def _as_lists(x):
    return [_as_lists(v) for v in x] if isinstance(x, list | tuple) else x


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_every_shipped_study_loads(path):
    s = load_study(path)
    assert isinstance(s, Study)
    assert s.name == path.stem
    raw = tomllib.loads(path.read_text())
    # every explicit value in the file survives normalization
    for table, values in raw.items():
        for key, value in values.items():
            got = getattr(getattr(s, table), key)
            if isinstance(value, list) and not (value and isinstance(value[0], dict)):
                assert _as_lists(got) == value, f"{table}.{key}"  # nested: pcc_indices
            elif not isinstance(value, dict | list):
                assert got == value, f"{table}.{key}"


def test_benchmark_cases_match_the_benchmark_description():
    fbw = {"three_mass_0p45hz": 0.45, "three_mass_3p5hz": 3.5, "three_mass_345hz": 345.0}
    for name, f in fbw.items():
        s = load_study(REPO / "studies" / f"{name}.toml")
        assert s.plant.kind == "three_mass" and s.design.fbw_hz == f
        assert (s.frf.f_min_hz, s.frf.f_max_hz, s.frf.n_points) == (0.01, 1000.0, 1000)
        assert s.design.orders == (2, 4, 6, 8) and s.design.alpha == 0.05
        assert (s.design.nx0, s.design.nx1) == (2, 4)
        assert s.deploy.fs_hz == 10000.0 and s.deploy.actuator_gain_N_per_V == 10.0
        assert (s.deploy.u_min, s.deploy.u_max) == (-10.0, 10.0)
        assert s.cosim.move_m == 1e-3
    r = load_study(REPO / "studies" / "reticle_stage.toml")
    assert r.frf.source == "experiment"
    assert r.design.block == ("x", "y", "z", "Rx", "Ry", "Rz")  # all six DOFs


def test_find_study_by_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # not the repository: the installed copies are found
    assert find_study("three_mass_3p5hz").name == "three_mass_3p5hz.toml"
    assert find_study("studies/two_mass.toml").name == "two_mass.toml"
    with pytest.raises(StudyError, match="shipped studies: .*three_mass_3p5hz"):
        find_study("nonexistent_study")


def test_schema_reference_covers_every_key():
    text = schema_reference()
    for cls_key in DesignSpec.__dataclass_fields__:
        assert cls_key in text
    assert "[frf.experiment]" in text and "[[cosim.disturbances]]" in text


def test_docs_study_reference_is_current():
    text = (REPO / "docs" / "study-reference.md").read_text()
    assert "```\n" + schema_reference() + "```\n" in text, (
        "docs/study-reference.md is stale: regenerate it from `rcrid study --schema`"
    )


# -- input files, limits and the byte-order mark -------------------------------------------
def _frf_study(tmp_path, frf, fbw=3.5, kind="three_mass"):
    from rcrid.frf import save_frf

    save_frf(frf, tmp_path / "m.npz")
    p = tmp_path / "s.toml"
    p.write_text(f'[plant]\nkind = "{kind}"\n[design]\nfbw_hz = {fbw}\n'
                 '[frf]\nsource = "file"\nfile = "m.npz"\n')
    return p


def test_fbw_is_checked_against_the_grid_of_an_frf_file(tmp_path):
    import numpy as np

    from rcrid.frf import FRF

    f = np.logspace(-2, 1, 50)  # 0.01 .. 10 Hz
    ok = _frf_study(tmp_path, FRF(f, 1 / (2j * np.pi * f) ** 2), fbw=3.5)
    assert load_study(ok).design.fbw_hz == 3.5
    with pytest.raises(StudyError,
                       match=r"design\.fbw_hz = 12: .*grid of frf\.file 0\.01\.\.10 Hz"):
        load_study(_frf_study(tmp_path, FRF(f, 1 / (2j * np.pi * f) ** 2), fbw=12))
    # 0.85 f_BW below the file's first line
    g = np.logspace(0, 2, 50)
    with pytest.raises(StudyError, match=r"design\.fbw_hz = 1.1: .*1\.17647 <= f_BW"):
        load_study(_frf_study(tmp_path, FRF(g, 1 / (2j * np.pi * g) ** 2), fbw=1.1))


def test_an_frf_file_of_the_wrong_size_or_shape_is_refused_at_validation(tmp_path):
    import numpy as np

    from rcrid.frf import FRF

    f = np.logspace(-2, 3, 40)
    H = np.ones((40, 2, 2), complex)
    with pytest.raises(StudyError, match=r"frf\.file = \"m\.npz\": a 2x2 FRF; kind = "
                                         r"\"three_mass\" needs 1x1"):
        load_study(_frf_study(tmp_path, FRF(f, H)))
    bad = tmp_path / "m.npz"
    bad.write_bytes(b"PK\x03\x04 not really")
    with pytest.raises(StudyError, match=r"frf\.file"):
        load_study(tmp_path / "s.toml")


def test_frf_file_size_is_checked_before_reading(tmp_path, monkeypatch):
    import rcrid.frf
    import rcrid.study as study_mod

    p = _frf_study(tmp_path, rcrid.frf.FRF([1.0, 2.0], [1.0, 1.0]))
    with open(tmp_path / "m.npz", "r+b") as fh:  # a sparse file over the limit
        fh.truncate(study_mod.MAX_FRF_FILE_BYTES + 1)

    def no_read(*a, **k):
        raise AssertionError("the FRF file was read")

    monkeypatch.setattr(rcrid.frf, "load_frf", no_read)
    with pytest.raises(StudyError, match=r"frf\.file = \"m\.npz\": .*256 MiB"):
        load_study(p)


def test_plant_file_missing_and_valid(tmp_path):
    plant = tmp_path / "three_mass.toml"
    plant.write_bytes((REPO / "fmus" / "three_mass.toml").read_bytes())
    p = tmp_path / "s.toml"
    p.write_text('[plant]\nkind = "three_mass"\nfile = "three_mass.toml"\n'
                 "[design]\nfbw_hz = 3.5\n")
    assert load_study(p).input_files() == {"plant.file": plant}
    plant.unlink()
    with pytest.raises(StudyError, match=r"plant\.file = \"three_mass\.toml\": no such file"):
        load_study(p)


def test_a_byte_order_mark_is_ignored(tmp_path):
    p = tmp_path / "bom.toml"
    p.write_bytes(b"\xef\xbb\xbf" + MINIMAL.encode())
    assert load_study(p).design.fbw_hz == 3.5
    assert loads_study("\ufeff" + MINIMAL).design.fbw_hz == 3.5


def test_deploy_name_limit_leaves_room_for_every_generated_identifier():
    """The longest identifier the templates and the HIL build make from deploy.name stays
    within C's 63 significant characters at the longest allowed name."""
    import re

    from rcrid.study import C_SIGNIFICANT_CHARS, MAX_DEPLOY_NAME

    suffixes = []
    for f in list((REPO / "templates").rglob("*")) + list((REPO / "codegen").rglob("*.py")):
        if f.is_file() and "__pycache__" not in f.parts:
            suffixes += re.findall(r"\{\{\s*name\s*\}\}([A-Za-z0-9_]*)", f.read_text())
    assert suffixes
    longest = max(len(x) for x in suffixes) + len("_hil")  # hil builds "<name>_hil"
    assert MAX_DEPLOY_NAME + longest <= C_SIGNIFICANT_CHARS
    good = loads_study(MINIMAL + f'[deploy]\nname = "{"c" * MAX_DEPLOY_NAME}"\n')
    assert len(good.deploy.name) == MAX_DEPLOY_NAME


@pytest.mark.parametrize("cmd", ["cosim", "hil"])
def test_cli_duration_is_bounded(cmd, tmp_path, capsys):
    from rcrid import cli

    out = tmp_path / "out"
    code = cli.main([cmd, "three_mass_3p5hz", "--out", str(out), "--duration", "1e9",
                     *(["--controller", "exp"] if cmd == "cosim" else [])])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2, err
    assert len(err) == 1 and "--duration = 1e+09" in err[0] and "samples" in err[0], err
    assert not out.exists()  # nothing written


def test_an_frf_file_with_too_many_lines_is_refused_without_parsing(tmp_path, monkeypatch):
    import numpy as np

    import rcrid.frf
    from rcrid.study import MAX_FRF_POINTS

    def no_read(*a, **k):
        raise AssertionError("the FRF file was parsed")

    n = MAX_FRF_POINTS + 1
    f = np.linspace(1.0, 2.0, n)
    np.savez(tmp_path / "big.npz", f_hz=f, H=np.ones((n, 1, 1), complex))
    csv = tmp_path / "big.csv"
    csv.write_text("f_hz,re_y1_u1,im_y1_u1\n" + "1,1,0\n" * n)
    monkeypatch.setattr(rcrid.frf, "load_frf", no_read)
    for name in ("big.npz", "big.csv"):
        p = tmp_path / f"{name}.toml"
        p.write_text('[plant]\nkind = "three_mass"\n[design]\nfbw_hz = 1.5\n'
                     f'[frf]\nsource = "file"\nfile = "{name}"\n')
        with pytest.raises(StudyError, match=rf'frf\.file = "{name}": more than 100000 lines'):
            load_study(p)


def test_an_frf_file_in_mm_is_refused_not_read_as_m(tmp_path):
    """The units an FRF file declares are held to the same rule as plant.output_units."""
    import numpy as np

    from rcrid.frf import FRF, save_frf

    f = np.linspace(1.0, 100.0, 50)
    save_frf(FRF(f, 1.0 / (1j * 2 * np.pi * f) ** 2, input_units=("V",), output_units=("mm",)),
             tmp_path / "m.npz")
    p = tmp_path / "s.toml"
    p.write_text('[plant]\nkind = "frf"\n[design]\nfbw_hz = 3.5\n'
                 '[frf]\nsource = "file"\nfile = "m.npz"\n')
    with pytest.raises(StudyError, match="output 0 of the FRF has unit 'mm' is 0.001 m"):
        load_study(p)
    p.write_text(p.read_text().replace('kind = "frf"\n', 'kind = "frf"\noutput_units = ["m"]\n'))
    with pytest.raises(StudyError, match="convert the FRF"):   # data and study must agree
        load_study(p)
