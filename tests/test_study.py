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
    fbw=st.floats(min_value=1e-3, max_value=4000, allow_nan=False),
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
                assert list(got) == value
            elif not isinstance(value, dict | list):
                assert got == value, f"{table}.{key}"


def test_benchmark_cases_match_benchmarks_md():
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
    assert r.frf.source == "experiment" and r.design.block == ("z", "Rx", "Ry")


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
