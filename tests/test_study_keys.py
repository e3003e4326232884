"""Every study key does something.

For every key of the study schema (``rcrid study --schema``), changed from its default to
another valid value, the cache key of at least one pipeline stage changes
(:func:`rcrid.pipeline.stage_keys`, computed without running a stage): a stage hashes the
tables it reads, so a key that reaches no stage key is read by nothing that is cached. The
``[verify]`` table is read by no stage (the criteria are evaluated after the stages, on
their results): each of its keys must change the checks that :mod:`rcrid.verify`
computes. A stage key is a proxy -- a stage may hash a table and still ignore one of its
keys -- so the keys whose effect at run time is known to be missing are asserted through
that effect and marked as expected failures.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from rcrid import pipeline, verify
from rcrid import study as study_mod
from rcrid.errors import StudyError
from rcrid.study import load_study, study_from_dict
from tests._studydata import drop_none

sys.path.insert(0, str(Path(__file__).parent))

REPO = Path(__file__).resolve().parents[1]
EXAMPLES = REPO / "examples"


def _leaf_keys(cls, prefix: str) -> list[tuple[str, dataclasses.Field]]:
    """(dotted key, field) of every key of a table class; nested tables recursively and
    the items of an array of tables as ``table.0.key``."""
    out = []
    for f in dataclasses.fields(cls):
        check = f.metadata.get("check")
        if check is None:
            continue
        key = f"{prefix}.{f.name}"
        if isinstance(check, study_mod._Table):
            out += _leaf_keys(check.cls, key)
        elif isinstance(check, study_mod._TableArray):
            out.append((key, f))  # the array itself: none -> one entry
            out += _leaf_keys(check.cls, key + ".0")
        else:
            out.append((key, f))
    return out


ALL_KEYS = [k for name, cls in study_mod._SECTIONS.items() for k, _ in _leaf_keys(cls, name)]
FIELDS = {k: f for name, cls in study_mod._SECTIONS.items() for k, f in _leaf_keys(cls, name)}


def _get(data: dict, dotted: str):
    node = data
    for part in dotted.split("."):
        node = node[int(part)] if isinstance(node, list) else node.get(part)
        if node is None:
            return None
    return node


def _set(data: dict, dotted: str, value) -> None:
    *path, last = dotted.split(".")
    node = data
    for part in path:
        node = node[int(part)] if isinstance(node, list) else node.setdefault(part, {})
    if isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value


@dataclasses.dataclass(frozen=True)
class With:
    """Another value of a key together with the keys it cannot be valid without."""

    value: object
    companions: dict


def _candidates(check, default, key: str) -> list:
    """Values to try instead of ``default`` (the study validation picks the first valid)."""
    if isinstance(check, study_mod._Bool):
        return [not default]
    if isinstance(check, study_mod._Enum):
        choices = check.choices() if callable(check.choices) else check.choices
        return [c for c in choices if c != default]
    if isinstance(check, study_mod._Int):
        d = 0 if default is None else int(default)
        return [v for v in (d + 2, d + 1, d - 1, 2, 3, 1) if v != default]
    if isinstance(check, study_mod._Float):
        if default is None:
            return [1.0, 0.5, 0.1, 2.0, 100.0, 1e-3, 5.0]
        d = float(default)
        return [v for v in (d * 1.5, d * 0.5, d + 1.0, d - 1.0, 0.5, 1.0) if v != d]
    if isinstance(check, study_mod._OneOrMany):
        return [1.0, 2.0, 0.01]
    if isinstance(check, study_mod._Str):
        return ["keys_check", "another study"]
    raise AssertionError(f"{key}: no candidate values for {type(check).__name__}; add it to "
                         "SPECIAL in this module")


#: keys that need a hand-picked other value
SPECIAL = {
    "design.orders": [[2, 4, 6], [2, 4]],
    "design.pcc_indices": [[[4, 2]], [[2, 2]]],
    "design.block": [["z", "Rx", "Ry"], ["z"]],
    "plant.inputs": [["F_other"]],
    "plant.outputs": [["x_other"]],
    "plant.input_units": [["V"]],
    "plant.output_units": [["rad"]],
    "plant.setting": ["proportional", "general"],
    "cosim.disturbances": [[{"kind": "input_step", "time_s": 0.5, "amplitude": 0.1}]],
    "cosim.disturbances.0.kind": ["output_step"],
    "deploy.name": ["ctrl2"],
    # a PID C_exp needs its gains and a derivative low-pass
    "controller.kind": [With("pid", {"controller.kp": 1000.0, "controller.tau": 1e-3})],
    # nx0 = 4 needs nx1 > 4 among the orders
    "design.nx0": [With(4, {"design.nx1": 6, "design.orders": [2, 4, 6, 8]})],
    "study.name": ["keys_check"],
    "plant.file": [str(REPO / "fmus" / "three_mass.toml")],
    "verify.settle_after_s": [0.25],
    "verify.settle_band_m": [2e-4],
}


def _bases(fmu: Path) -> list[dict]:
    """Study contents to change keys in: the first one where a key takes another valid
    value is used (a key of one plant kind needs a study of that kind)."""
    def load(p):
        s = load_study(p)
        return {"data": drop_none(s.to_dict()), "source": s.source}

    shipped = study_mod.shipped_studies()
    fmu_study = {"data": {
        "plant": {"kind": "fmu", "fmu": str(fmu), "inputs": ["motor_cmd"],
                  "outputs": ["encoder"], "input_units": ["V"], "output_units": ["m"]},
        "frf": {"source": "experiment", "f_min_hz": 2.0, "f_max_hz": 2000.0, "n_points": 120},
        "design": {"fbw_hz": 20.0, "orders": [2, 4]},
        "controller": {"kind": "pid", "kp": 2100.0, "kd": 15.0, "tau": 5e-4}},
        "source": str(fmu.parent / "vendor.toml")}
    return [load(shipped["three_mass_3p5hz"]), load(EXAMPLES / "your_stage.toml"),
            load(EXAMPLES / "state_space_study.toml"), load(shipped["two_mass"]),
            load(shipped["reticle_stage"]), fmu_study]


def _build(data: dict, source):
    try:
        return study_from_dict(drop_none(data), source=source)
    except StudyError:
        return None


def _changed(base: dict, key: str, special: dict):
    """(reference study, study with another valid value of ``key``, the value), or None.

    The reference has the key at its default; where the default is not valid in the base
    (a required value, tau of a PID), the base's own value is the reference.
    """
    f = FIELDS[key]
    check = f.metadata["check"]
    data = drop_none(_deepcopy(base["data"]))
    if ".0." in key:  # an item of an array of tables: the base needs one entry
        arr = key.split(".0.")[0]
        if not _get(data, arr):
            _set(data, arr, [{"kind": "input_step", "time_s": 0.5, "amplitude": 0.1}])
    if isinstance(check, study_mod._TableArray):
        default = []
    elif f.default is not dataclasses.MISSING:
        default = study_mod._plain(f.default)
    else:
        default = None
    d0 = _deepcopy(data)
    if default is None or default == "":
        _unset(d0, key)
    else:
        _set(d0, key, default)
    s0 = _build(d0, base["source"])
    if s0 is None:  # the default is not valid here: compare with the base's value
        d0, default = data, _get(data, key)
        s0 = _build(d0, base["source"])
        if s0 is None:
            return None
    for cand in special.get(key) or _candidates(check, default, key):
        value, companions = (cand.value, cand.companions) if isinstance(cand, With) \
            else (cand, {})
        if study_mod._plain(value) == default:
            continue
        d1 = _deepcopy(d0)
        _set(d1, key, value)
        for k, v in companions.items():
            _set(d1, k, v)
        s1 = _build(d1, base["source"])
        if s1 is not None and (s1.to_dict() != s0.to_dict()
                               or s1.input_files() != s0.input_files()):
            return s0, s1, value
    return None


def _unset(data: dict, dotted: str) -> None:
    *path, last = dotted.split(".")
    node = data
    for part in path:
        node = node[int(part)] if isinstance(node, list) else node.get(part, {})
    if isinstance(node, dict):
        node.pop(last, None)


def _deepcopy(obj):
    if isinstance(obj, dict):
        return {k: _deepcopy(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_deepcopy(v) for v in obj]
    return obj


@pytest.fixture(scope="module")
def bases(tmp_path_factory):
    """(base studies, special values with files) -- a plant FMU, a second one, a second
    FRF file and a controller file, made once."""
    import shutil

    from test_cases import _foreign_fmu

    tmp = tmp_path_factory.mktemp("keys")
    fmu = _foreign_fmu(tmp)
    fmu2 = shutil.copy(fmu, tmp / "vendor_stage_copy.fmu")
    frf2 = tmp / "your_stage_frf_2.csv"
    lines = (EXAMPLES / "your_stage_frf.csv").read_text().splitlines()
    frf2.write_text("\n".join(lines[:-1]) + "\n")  # one line fewer
    ctrl = tmp / "cexp_3hz.npz"
    # C_exp of Table 7.1 at 3 Hz for the three-mass plant (N/m), as a file
    from rcrid.controllers import experimental_controller
    from rcrid.plants import three_mass

    K = experimental_controller(3.0, three_mass())
    np.savez(ctrl, A=K.A, B=K.B, C=K.C, D=K.D)
    special = dict(SPECIAL)
    special.update({"plant.fmu": [str(fmu2)], "frf.file": [str(frf2)],
                    "controller.file": [str(ctrl)]})
    return _bases(fmu), special


STAGE_KEYS = [k for k in ALL_KEYS if not k.startswith("verify.")]
VERIFY_KEYS = [k for k in ALL_KEYS if k.startswith("verify.")]


def test_the_schema_walk_sees_every_key_of_the_schema_reference():
    # independent of the dataclass walk: the keys `rcrid study --schema` lists per table
    import re

    listed, table = set(), None
    for line in study_mod.schema_reference().splitlines():
        m = re.match(r"^\[\[?([\w.]+)\]\]?\s", line + " ")
        if m:
            table = m.group(1)
            continue
        m = re.match(r"^  (\w+)\s+(default|required|optional)", line)
        if m and table:
            listed.add(f"{table}.{m.group(1)}")
    walked = {k.replace(".0.", ".") for k in ALL_KEYS}
    walked -= {"frf.experiment", "cosim.disturbances"}  # tables, listed as [headings]
    assert listed == walked


@pytest.mark.parametrize("key", STAGE_KEYS)
def test_every_key_reaches_a_stage_key(bases, key):
    bases, special = bases
    for base in bases:
        pair = _changed(base, key, special)
        if pair is None:
            continue
        s0, s1, value = pair
        k0, k1 = pipeline.stage_keys(s0), pipeline.stage_keys(s1)
        changed = [st for st in k0 if k0[st] != k1[st]]
        assert changed, f"{key} = {value!r} changes no stage key: nothing cached reads it"
        return
    pytest.fail(f"{key}: no base study takes another valid value; extend SPECIAL or _bases")


def test_a_stage_key_changes_only_with_what_the_stage_reads(bases):
    bases, _ = bases
    # the proxy is not trivially true: a key of [cosim] leaves the design stages alone
    s0 = study_from_dict(bases[0]["data"], source=bases[0]["source"])
    s1 = s0.replace({"cosim.noise_std": 2e-9})
    k0, k1 = pipeline.stage_keys(s0), pipeline.stage_keys(s1)
    assert {st for st in k0 if k0[st] != k1[st]} == {"artifacts", "cosim", "hil", "report"}


# -- [verify]: read by no stage; each key must change the checks ---------------------------
def _cosim_result():
    """A hand-made co-simulation: 1 mm move in 0.2 s, 10 % overshoot until 0.3 s, the
    actuator at its limit on the first 20 samples."""
    n, Ts = 1000, 1e-3
    t = np.arange(n) * Ts
    r = np.where(t < 0.2, t / 0.2, 1.0)[:, None] * 1e-3
    y = r.copy()
    y[(t >= 0.2) & (t < 0.3), 0] = 1.1e-3
    sat = np.zeros((n, 1), bool)
    sat[:20, 0] = True
    meta = {"scenario_meta": {"move": {"distance": 1e-3, "duration": 0.2, "t_start": 0.0,
                                       "axis": 0}, "input_steps": [], "output_steps": []}}
    return SimpleNamespace(t=t, r=r, e=r - y, m=y, sat=sat, ref_names=["x1"], meta=meta,
                           n_steps=n, engine="c", input_names=["u1"], ref_units=["m"])


def _all_checks(spec) -> dict:
    """Every check rcrid.verify computes for ``spec`` on fixed stand-in results of the
    robust, discretization and cosim stages."""
    import control
    from rcrid.codegen.discretize import discretize

    dctrl = discretize(control.ss([[-50.0]], [[50.0]], [[1.0]], [[0.0]]), 1e4)
    report = {"freqresp_max_rel_err": 1e-4, "freqresp_f_at_max_hz": 2500.0,
              "freqresp_f_max_hz": 2500.0, "closed_loop_max_abs_pole": 0.99,
              "closed_loop_delay_samples": 1}
    robust = {"J_worst_case": 3.6, "bandwidth_hz": 3.4, "max_closed_loop_pole_real": -1.0}
    Po = control.ss([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], [[1.0, 0.0]], [[0.0]])
    C = control.ss([[-200.0]], [[200.0]], [[-3000.0]], [[400.0]])  # a lead, stabilizing
    return {c.criterion: (c.limit, c.measured, c.status)
            for c in (verify.discretization_checks(spec, dctrl, report)
                      + verify.cosim_checks(spec, _cosim_result(), deviation=1e-12)
                      + verify.robust_checks(spec, robust, C_rp=C, Po=Po))}


@pytest.mark.parametrize("key", VERIFY_KEYS)
def test_every_verify_key_changes_the_checks(bases, key):
    bases, special = bases
    name = key.split(".", 1)[1]
    if name == "allow_skip":
        # turns the failure of a set criterion that could not be evaluated into a skip
        s0 = study_from_dict(drop_none({**bases[0]["data"],
                                        "verify": {"max_latency_p99_s": 1e-3}}),
                             source=bases[0]["source"])
        s1 = s0.replace({key: ["max_latency_p99_s"]})
        row = [verify._skip("max_latency_p99_s", 1e-3, "lock-step rehearsal")]
        assert [c.status for c in verify.unevaluated_fail(row, s0.verify)] == ["fail"]
        assert [c.status for c in verify.unevaluated_fail(row, s1.verify)] == ["skipped"]
        return
    if name in verify.CRITERIA and verify.CRITERIA[name].stage == "hil":
        # evaluated on a rehearsal result: setting it adds its criterion to the hil stage
        s0 = study_from_dict(drop_none({**bases[0]["data"], "verify": {}}),
                             source=bases[0]["source"])
        s1 = s0.replace({key: 0.5 if name != "max_sensor_clamps" else 1})
        assert (name, getattr(s1.verify, name)) in verify._set(s1.verify, "hil")
        assert name not in dict(verify._set(s0.verify, "hil"))
        return
    # every criterion set, so that the keys qualifying one (band, windows) have an effect
    full = {"settle_band_m": 1e-6, "max_settling_time_s": 0.05, "max_rms_error_m": 1e-3,
            "max_freqresp_error": 1e-3, "max_recovery_time_s": 1.0, "max_overshoot": 0.05}
    base = {"data": {**bases[0]["data"], "verify": full}, "source": bases[0]["source"]}
    pair = _changed(base, key, special)
    assert pair is not None, f"{key}: no other valid value"
    s0, s1, value = pair
    c0, c1 = _all_checks(s0.verify), _all_checks(s1.verify)
    assert c0 != c1, f"{key} = {value!r} changes no check"


# -- run-time effects the stage key cannot show --------------------------------------------
def test_delay_samples_reaches_the_cosimulation(tmp_path):
    from rcrid.cases import scenario_from_study, setup_for_study

    s = load_study("three_mass_3p5hz").replace({"deploy.delay_samples": 2,
                                                "cosim.duration_s": 0.05,
                                                "cosim.move_time_s": 0.02,
                                                "cosim.disturbances": []})
    setup = setup_for_study(s, tmp_path / "fmus", versions=(2,))
    res = setup.run(scenario_from_study(s, setup), engine="reference", fmi_version=2)
    assert res.meta["delay_samples"] == 2
    assert math.isfinite(verify.sampled_loop_radius(setup))
