"""The one-command pipeline: every stage, results.json keys, caching, failures, bad output."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from _small_study import SMALL

from rcrid import pipeline
from rcrid.errors import RunFolderError
from rcrid.study import loads_study

# the tests of small_run (a session fixture, shared with test_api) run on one worker
pytestmark = pytest.mark.xdist_group("small_run")


RESULT_KEYS = ("fbw_hz", "fs_hz", "orders", "phi", "selected_order", "experimental", "robust",
               "discrete", "cosim", "hil", "artifacts", "versions", "schema_version")
ORDER_KEYS = ("nx", "gamma", "J_nominal", "J_worst_case", "J_wc_bound", "cost_W")
CTRL_KEYS = ("bandwidth_hz", "J_true", "J_nominal", "J_worst_case", "order")


def test_every_stage_runs_and_results_have_the_documented_keys(small_run):
    _, out, res = small_run
    for k in RESULT_KEYS:
        assert k in res, k
    assert all(res["stages"][s.name]["status"] == "ok" for s in pipeline.STAGES)
    for o in res["orders"]:
        for k in ORDER_KEYS:
            assert k in o
    for who in ("experimental", "robust"):
        for k in CTRL_KEYS:
            assert res[who][k] is not None, (who, k)
    for k in ("order_full", "order_reduced", "dk_iterations"):
        assert res["robust"][k] is not None
    assert res["discrete"]["closed_loop_stable"] is True
    on_disk = json.loads((out / "results.json").read_text())
    assert on_disk["selected_order"] == res["selected_order"]
    for key, rel in res["artifacts"].items():
        assert (out / rel).is_file(), key
    for key in ("controller", "frf", "dbc", "report", "controller_fmu_fmi2",
                "controller_fmu_fmi3", "plant_fmu_fmi2", "plant_fmu_fmi3"):
        assert key in res["artifacts"], key


def test_results_are_consistent_with_the_theory(small_run):
    _, _, res = small_run
    # Theorem 1/2 bounds hold for C_exp at every order, and gamma does not increase with nx
    for o in res["orders"]:
        assert o["bounds_hold"] is True
        # each bound on its own frequency set: (3.21) at every frequency, (3.23) on the
        # lines where gamma is measured; the certified bound is above the attained peak
        assert o["J_worst_case_peak"] <= o["J_nominal_bound"] * (1 + 1e-9)
        assert o["J_worst_case_lines"] <= o["J_wc_bound"] * (1 + 1e-9)
        assert o["J_worst_case_lower"] <= o["J_worst_case_peak"] <= o["J_worst_case"]
        assert o["J_nominal"] <= o["J_worst_case"]
        assert o["cost_W"] == pytest.approx(o["gamma"] + res["phi"] * o["nx"])
    gam = [o["gamma"] for o in res["orders"]]
    assert gam == sorted(gam, reverse=True)
    costs = {o["nx"]: o["cost_W"] for o in res["orders"]}
    assert res["selected_order"] == min(costs, key=costs.get)
    # the robust controller improves the worst case and is stable with the true plant
    assert res["robust"]["J_worst_case"] < res["experimental"]["J_worst_case"]
    assert res["robust"]["stable_with_Po"] is True
    for who in ("experimental", "robust"):  # Po and P^ are members of the set
        assert res[who]["J_true"] <= res[who]["J_worst_case"]
        assert res[who]["J_nominal"] <= res[who]["J_worst_case"]
    assert res["frequency_sets"]["f_min_hz"] == res["frf"]["f_min_hz"]
    assert res["theorem_checks"]["holds_321"] and res["theorem_checks"]["holds_323"]
    # co-simulation through the FMUs agrees with the pure-Python loop
    assert res["cosim"]["max_rel_deviation_from_reference"] < 1e-9


def test_rerun_recomputes_only_what_a_change_affects(small_run, tmp_path):
    """Rerun on a copy of the run folder (the shared run stays as it was): a moved run
    folder keeps its cache."""
    study, shared, first = small_run
    out = tmp_path / "run"
    shutil.copytree(shared, out, symlinks=True)
    before = dict(first["artifacts"])
    changed = study.replace({"cosim.noise_std": 2e-9})
    res = pipeline.run_pipeline(changed, out, force=True, echo=None)
    # cached stages still list their files
    assert res["artifacts"] == before
    st = {k: v["status"] for k, v in res["stages"].items()}
    for name in ("frf", "experimental", "identification", "synthesis", "discretization"):
        assert st[name] == "cached", (name, st)
    # the deployed DBC is sized for the [cosim] scenario, so artifacts follows it
    for name in ("artifacts", "cosim", "hil", "report"):
        assert st[name] == "ok", (name, st)
    assert res["selected_order"] is not None and res["robust"]["J_worst_case"] is not None


def test_stage_keys_follow_their_inputs():
    s = loads_study(SMALL)
    k0 = pipeline.stage_keys(s)
    k1 = pipeline.stage_keys(s.replace({"synthesis.dk_max_iter": 3}))
    same = [n for n in k0 if k0[n] == k1[n]]
    assert same == ["frf", "experimental", "identification"]  # report: always rebuilt
    k2 = pipeline.stage_keys(s.replace({"design.fbw_hz": 3.0}))
    assert k2["frf"] == k0["frf"] and k2["experimental"] != k0["experimental"]


def test_failed_stage_is_named_and_finished_stages_are_kept(tmp_path, monkeypatch):
    def boom(ctx, p):
        raise RuntimeError("synthetic failure")

    stages = [s if s.name != "identification" else
              pipeline.StageDef(s.name, s.what, s.sections, s.needs, boom)
              for s in pipeline.STAGES]
    monkeypatch.setattr(pipeline, "STAGES", stages)
    out = tmp_path / "run"
    with pytest.raises(pipeline.PipelineError, match="identification"):
        pipeline.run_pipeline(loads_study(SMALL), out, echo=None)
    res = json.loads((out / "results.json").read_text())
    assert res["failed_stage"] == "identification"
    assert res["stages"]["frf"]["status"] == "ok"
    assert res["stages"]["identification"]["status"] == "failed"
    assert (out / res["artifacts"]["frf"]).is_file()
    assert (out / "cache" / "frf.npz").is_file()


def test_non_deployable_plant_skips_deployment_honestly(tmp_path):
    """A case without a plant FMU: the deployment stages say so instead of failing."""
    from rcrid import cases
    from rcrid.cases.three_mass import ThreeMassCase

    class NoFMU(ThreeMassCase):
        @property
        def deployable(self):
            return False

    cases.register_case("three_mass_nofmu", NoFMU)
    try:
        study = loads_study(SMALL.replace('kind = "three_mass"', 'kind = "three_mass_nofmu"'))
        keys = pipeline.stage_keys(study)
        assert set(keys) == {s.name for s in pipeline.STAGES}
        with pytest.raises(pipeline.NotApplicable):
            pipeline._require_deployable(study)
        pipeline._require_deployable(loads_study(SMALL))  # the benchmark case deploys
    finally:
        cases.unregister_case("three_mass_nofmu")


def test_unwritable_output_is_reported_before_any_work(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(RunFolderError):
        pipeline.run_pipeline(loads_study(SMALL), blocker / "run", echo=None)
    assert not (blocker.parent / "run").exists()


def test_cli_run_refuses_existing_folder_and_names_errors(tmp_path, small_run):
    _, out, _ = small_run
    env = dict(os.environ, RCRID_PROGRESS="0")
    study = tmp_path / "s.toml"
    study.write_text(SMALL)
    p = subprocess.run([sys.executable, "-m", "rcrid.cli", "run", str(study), "--out",
                        str(out)], capture_output=True, text=True, env=env, timeout=60)
    assert p.returncode != 0 and "not empty" in p.stderr and "Traceback" not in p.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text(SMALL.replace("orders = [2, 4]", "orders = [2, 3]"))
    p = subprocess.run([sys.executable, "-m", "rcrid.cli", "run", str(bad), "--out",
                        str(tmp_path / "o")], capture_output=True, text=True, env=env,
                       timeout=60)
    assert p.returncode != 0 and "design.orders" in p.stderr
    assert not Path(tmp_path / "o").exists()


@pytest.mark.parametrize("name", ["three_mass_0p45hz", "three_mass_3p5hz", "three_mass_345hz",
                                  "two_mass", "reticle_stage"])
def test_shipped_studies_start_from_a_stabilizing_c_exp(name, tmp_path, monkeypatch):
    """Each shipped study is consistent: C_exp stabilizes its plant at its f_BW, and the loops
    that have a rigid body cross over at 0.85 f_BW (Table 7.1)."""
    from rcrid.study import load_study

    study = load_study(name)
    if study.frf.source == "experiment":  # the experiment itself runs in the reticle study
        study = study.replace({"frf.source": "model"})
    monkeypatch.setattr(pipeline, "STAGES", pipeline.STAGES[:2])
    res = pipeline.run_pipeline(study, tmp_path / name, echo=None)
    assert all(e["status"] == "ok" for e in res["stages"].values())
    bw = res["experimental"]["bandwidth_hz"]
    bws = bw if isinstance(bw, list) else [bw]
    if name != "two_mass":  # the suspension axis of the two-mass plant crosses earlier
        assert all(abs(b / (0.85 * res["fbw_hz"]) - 1) < 1e-3 for b in bws), bws


def test_pcc_indices_from_the_study_reach_the_true_order():
    """Section 4.3: with proportional damping the generic indices {3, 3} cannot represent the
    two-mass plant at its true order 6, the specific indices {4, 2} (``design.pcc_indices``)
    reproduce it."""
    from rcrid.study import load_study

    base = load_study("two_mass").replace({"plant.setting": "proportional",
                                           "frf.n_points": 400})
    generic = pipeline.identification_table(base)
    specific = pipeline.identification_table(base.replace({"design.pcc_indices": [[4, 2]]}))
    g_gen = {o["nx"]: o["gamma"] for o in generic.orders}
    g_spec = {o["nx"]: o["gamma"] for o in specific.orders}
    assert g_spec[6] < 1e-8
    assert g_gen[6] > 1e-2  # structurally inadmissible: no exact fit at the true order
    assert specific.selected_order == 6


def test_deployed_dbc_is_the_one_the_rehearsal_uses(tmp_path):
    """A scenario whose sensor peak needs CAN FD (a 15 N input step) and whose small commands
    need wide actuator values: deploy/can.dbc and artifacts/hil/hil.dbc are one file."""
    text = SMALL.replace("[hil]", """[[cosim.disturbances]]
kind = "input_step"
time_s = 0.0
amplitude = 15.0
channel = 0

[hil]""").replace("duration_s = 0.05", "duration_s = 0.1")
    out = tmp_path / "run"
    res = pipeline.run_pipeline(loads_study(text), out, echo=None)
    assert all(v["status"] == "ok" for v in res["stages"].values()), res["stages"]
    lay = res["hil"]["frame_layout"]
    assert lay["variant"] == "fd" and "classic" in lay["reason"]
    deployed = (out / "artifacts" / "deploy" / "can.dbc").read_text()
    used = (out / "artifacts" / "hil" / "hil.dbc").read_text()
    assert deployed == used
    assert "BO_ 272 ACT_0: 64 CONTROLLER" in deployed
    assert f"|{lay['actuator_bits']}@1-" in deployed


# --------------------------------------------------------------------------------------------
# typed stage results through the cache
# --------------------------------------------------------------------------------------------
def _same(a, b, path="result", seen=None):
    """Deep equality of two stage results (arrays, StateSpace, dataclasses, rcrid objects);
    returns the first path where they differ, or None."""
    import dataclasses

    import control
    import numpy as np

    seen = set() if seen is None else seen
    if type(a) is not type(b):
        return f"{path}: {type(a).__name__} != {type(b).__name__}"
    if isinstance(a, np.ndarray):
        ok = a.dtype == b.dtype and a.shape == b.shape and np.array_equal(
            a, b, equal_nan=a.dtype.kind in "fc")
        return None if ok else f"{path}: arrays differ"
    if isinstance(a, control.StateSpace):
        for m in "ABCD":
            bad = _same(np.asarray(getattr(a, m)), np.asarray(getattr(b, m)), f"{path}.{m}")
            if bad:
                return bad
        return None if a.dt == b.dt else f"{path}.dt"
    if isinstance(a, float) and np.isnan(a):
        return None if np.isnan(b) else f"{path}: nan != {b}"
    if isinstance(a, dict):
        if list(a) != list(b):
            return f"{path}: keys {list(a)} != {list(b)}"
        for k in a:
            bad = _same(a[k], b[k], f"{path}[{k!r}]", seen)
            if bad:
                return bad
        return None
    if isinstance(a, list | tuple):
        if len(a) != len(b):
            return f"{path}: length"
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            bad = _same(x, y, f"{path}[{i}]", seen)
            if bad:
                return bad
        return None
    if type(a).__module__.split(".")[0] == "can":  # can.Message compares by identity
        return None if a.equals(b) else f"{path}: {a} != {b}"
    if dataclasses.is_dataclass(a) or type(a).__module__.split(".")[0] == "rcrid":
        if id(a) in seen:
            return None
        seen.add(id(a))
        return _same(dict(vars(a)), dict(vars(b)), path, seen)
    return None if a == b else f"{path}: {a!r} != {b!r}"


class _Record:
    """What :func:`pipeline._record` writes, without a run folder."""

    def __init__(self, study):
        self.study = study
        self.results: dict = {}
        self.artifacts: dict = {}

    def add_artifact(self, key, path):
        self.artifacts[key] = path


def test_every_stage_result_round_trips_through_the_cache(small_run):
    """Each stage's cache file holds its typed result; written again and read back it is
    the same, field by field, and it gives back the results.json sections of the run."""
    from rcrid.stages import RESULT_TYPES, ReportResult

    study, out, _ = small_run
    # the folder as it is now (another test reruns into it with a changed [cosim])
    res = json.loads((out / "results.json").read_text())
    keys = {name: st["key"] for name, st in res["stages"].items()}
    rec = _Record(study)
    for st in pipeline.STAGES:
        if not st.cached:
            continue
        first = pipeline._load_cache(out / "cache" / f"{st.name}.npz", keys[st.name], out,
                                     stage=st.name)
        assert type(first) is RESULT_TYPES[st.name], st.name
        again = out / "cache-roundtrip" / f"{st.name}.npz"
        pipeline._store_cache(again, keys[st.name], first, out)
        second = pipeline._load_cache(again, keys[st.name], out, stage=st.name)
        assert _same(first, second) is None, _same(first, second)
        pipeline._record(rec, st.name, second)
    for section, value in rec.results.items():
        assert json.loads(json.dumps(value)) == json.loads(json.dumps(res[section])), section
    assert {k: Path(p).relative_to(out).as_posix() for k, p in rec.artifacts.items()} == {
        k: v for k, v in res["artifacts"].items() if k != "report"}
    rep = ReportResult(path=str(out / "report.html"), files={"report": out / "report.html"})
    assert ReportResult.from_cache_payload(rep.to_cache_payload()) == rep


def test_a_cached_result_that_is_not_the_class_is_refused():
    from rcrid.cachefile import CacheRefused
    from rcrid.stages import FRFResult, ReportResult

    good = ReportResult(path="report.html").to_cache_payload()
    assert ReportResult.from_cache_payload(good) == ReportResult(path="report.html")
    bad = [
        {**good, "result": "FRFResult"},                              # another stage
        {"result": "ReportResult", "fields": {"path": "r.html"}},     # a field missing
        {**good, "fields": {**good["fields"], "extra": 1}},           # a field too many
        {**good, "fields": {**good["fields"], "path": 3}},            # wrong type
        {**good, "fields": {**good["fields"], "files": ["report"]}},  # wrong container
        ["ReportResult", good["fields"]],                             # not a mapping
    ]
    for payload in bad:
        with pytest.raises(CacheRefused):
            ReportResult.from_cache_payload(payload)
    fields = {"frf": None, "Po": None, "info": {}, "files": {}}
    with pytest.raises(CacheRefused, match="FRFResult.frf"):  # None where an FRF belongs
        FRFResult.from_cache_payload({"result": "FRFResult", "fields": fields})


def test_a_cache_file_with_other_fields_is_recomputed(small_run, tmp_path):
    """A cache file that is valid as data (right key, this user's) but whose result lacks a
    field of its class is refused: the stage is recomputed, the others stay cached."""
    import shutil

    from rcrid.cachefile import read_cache, write_cache

    study, out, _ = small_run
    copy = tmp_path / "run"
    shutil.copytree(out, copy)
    res = json.loads((copy / "results.json").read_text())
    key = pipeline.stage_keys(study)["discretization"]
    assert key == res["stages"]["discretization"]["key"]
    path = copy / "cache" / "discretization.npz"
    payload = read_cache(path, key, copy)
    del payload["fields"]["verification"]
    write_cache(path, key, payload, copy)
    again = pipeline.run_pipeline(study, copy, force=True, echo=None)
    status = {n: s["status"] for n, s in again["stages"].items()}
    assert status["discretization"] == "ok"
    assert status["frf"] == status["identification"] == status["synthesis"] == "cached"
    assert again["discrete"] == res["discrete"]


def test_stage_results_hold_each_stage_by_its_type_and_hand_out_only_the_needed_ones():
    import dataclasses

    from rcrid.stages import RESULT_TYPES, ReportResult, StageResults

    assert set(RESULT_TYPES) == {s.name for s in pipeline.STAGES}
    assert [f.name for f in dataclasses.fields(StageResults)] == [s.name for s in
                                                                  pipeline.STAGES]
    done = StageResults()
    rep = ReportResult(path="report.html")
    with pytest.raises(TypeError):
        done.set("frf", rep)  # a result of another stage
    with pytest.raises(TypeError):
        StageResults(report={"path": "report.html"})  # a dict is not a result
    with pytest.raises(KeyError):
        done.get("nonsense")
    done.set("report", rep)
    assert done.report is rep and "report" in done and "frf" not in done
    assert done.names() == ["report"]
    view = done.only(("frf", "experimental"))
    assert view.report is None and view.names() == []
    with pytest.raises(dataclasses.FrozenInstanceError):
        rep.path = "other.html"
