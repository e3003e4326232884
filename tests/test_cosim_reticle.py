"""Reticle stage: 6x6 diagonal experimental controller with Tu/Ty in the loop against the
14x14 plant FMU -- equivalence with the pure-Python loop, per-DOF tracking error and
per-actuator saturation counts, compiled-runner identity."""

from __future__ import annotations

import numpy as np
import pytest

from rcrid.cases.reticle_stage import reticle_setup
from rcrid.plots import cosim_figures
from rcrid.scenarios import make_scenario
from rcrid.sim.results import CosimResult

TS = 1e-4


@pytest.fixture(scope="module")
def setup(tmp_path_factory, plant_fmus):
    return reticle_setup(tmp_path_factory.mktemp("reticle"), versions=(3,),
                         plant_fmus={3: plant_fmus[("reticle_stage", 3)]})


@pytest.fixture(scope="module")
def scenario():
    # 0.1 mm z move; at 20 ms a 10 mm step on x encoder 1 (a glitch) drives two x actuators
    # into the DAC limit
    return make_scenario(Ts=TS, duration=0.05, n_ref=6, n_in=14, n_out=14,
                         move={"distance": 1e-4, "duration": 0.02, "axis": 2, "t_start": 0.005},
                         output_steps=[{"t": 0.02, "amplitude": 1e-2, "channel": 0}],
                         input_steps=[{"t": 0.03, "amplitude": 0.2, "channel": 9}],
                         noise_sigma=1e-9, seed=3, quant=1e-9)


@pytest.fixture(scope="module")
def runs(setup, scenario):
    return setup.reference(scenario), setup.master(3).run(scenario)


def test_reticle_master_matches_reference(runs):
    ref, res = runs
    for name in ("y", "u", "v", "y_dof", "u_plant"):
        a, b = getattr(res, name), getattr(ref, name)
        assert np.max(np.abs(a - b)) <= 1e-9 * np.max(np.abs(b)), name
    assert np.array_equal(res.sat, ref.sat)


def test_reticle_per_dof_error_and_per_actuator_saturation(runs, setup, tmp_path):
    _, res = runs
    summ = res.summary()
    assert list(summ["rms_error"]) == ["q_x", "q_y", "q_z", "q_Rx", "q_Ry", "q_Rz"]
    assert list(summ["saturation_count"]) == [f"u{i}" for i in range(1, 15)]
    sat = np.array(list(summ["saturation_count"].values()))
    # only the actuators the x-encoder glitch drives hardest hit the limit
    assert 0 < sat.sum() and np.count_nonzero(sat) < 14
    assert np.all(np.abs(res.v_dac) <= 10.0) and np.max(np.abs(res.v)) > 10.0
    # the move is in z: its error dominates before the glitch
    pre = res.t < 0.02
    e_pre = np.max(np.abs(res.e[pre]), axis=0)
    assert np.argmax(e_pre) == 2
    # the tracking error per DOF is r - Ty y (true positions, no noise)
    assert np.allclose(res.e, res.r - res.y @ setup.loop.Ty.T, rtol=0, atol=1e-15)
    paths = cosim_figures(res, tmp_path)
    assert paths["plot_saturation"].stat().st_size > 0


def test_reticle_compiled_runner_bit_identical(runs, setup, scenario, tmp_path):
    _, res = runs
    c = setup.runner(3, build_dir=tmp_path).run(scenario)
    for name in CosimResult.ARRAYS:
        assert np.array_equal(getattr(c, name), getattr(res, name)), name


def test_reticle_closed_loop_frf_experiment(setup):
    """MIMO closed-loop experiment (z, Rx, Ry excited one at a time through Tu) recovers
    the sampled decoupled block Ty P Tu."""
    import control

    from rcrid.clexperiment import ExperimentConfig, reticle_frf_experiment
    from rcrid.frf import freqresp
    from rcrid.plants import reticle_stage

    cfg = ExperimentConfig(fbw_hz=20.0, f_min_hz=2.0, f_max_hz=1000.0, n_lines=60, periods=2,
                           transient_periods=1, amplitude=0.5, noise_std=1e-9, seed=7,
                           k_act=1.0, channels="r2r1", amplitude_r2=1e-6)
    frf, info = reticle_frf_experiment(cfg, setup, ("z", "Rx", "Ry"), fmi_version=3)
    assert frf.H.shape == (frf.f_hz.size, 3, 3)
    assert [e["steps"] for e in info["experiments"]] == [15000] * 6
    assert [e["excited"] for e in info["experiments"]] == [
        "r2[2]", "r2[3]", "r2[4]", "r1[2]", "r1[3]", "r1[4]"]
    T = info["T"].H  # four-block [y; u] / [r2, r1]: its (u, r1) block is Si = (I + C P)^-1
    assert T.shape == (frf.f_hz.size, 6, 6)
    Si = T[:, 3:, 3:]
    assert np.allclose(T[:, :3, 3:], frf.H @ Si, rtol=1e-8, atol=1e-20)
    Pb = reticle_stage().decoupled()[[2, 3, 4], [2, 3, 4]]
    Hz = freqresp(control.sample_system(Pb, TS, "zoh"), frf.f_hz)
    scale = np.max(np.abs(Hz), axis=(1, 2), keepdims=True)
    rel = np.abs(frf.H - Hz) / scale
    assert np.median(rel) < 1e-5 and np.quantile(rel, 0.9) < 1e-3
    assert np.all(frf.noise_var >= 0) and np.any(frf.noise_var > 0)
    assert frf.output_units == ("m", "rad", "rad")


def test_embed_block_controller_equals_full_diagonal():
    """A block controller on z/Rx/Ry embedded next to C_exp on x/y/Rz: with C_exp as the
    block controller the result is the full diagonal C_exp (same frequency response)."""
    from rcrid.cases.reticle_stage import embed_block_controller
    from rcrid.controllers import experimental_controller
    from rcrid.frf import freqresp
    from rcrid.plants import reticle_stage

    Pd = reticle_stage().decoupled()
    full = experimental_controller(20.0, Pd)
    blk = [2, 3, 4]
    C_block = experimental_controller(20.0, Pd[blk, blk])
    C = embed_block_controller(C_block, ("z", "Rx", "Ry"), 20.0)
    f = np.array([0.5, 5.0, 20.0, 200.0])
    assert np.allclose(freqresp(C, f), freqresp(full, f), rtol=1e-10, atol=0)


def test_block_plant_and_embedding_close_the_same_other_loops():
    """The plant a block controller is designed on is the decoupled stage with the other
    DOFs closed by exactly the C_exp the deployed controller embeds it in: closing the
    embedding of a zero block controller gives the block plant."""
    import control

    from rcrid.cases.reticle_stage import embed_block_controller, reticle_block_plant
    from rcrid.frf import freqresp
    from rcrid.plants import reticle_stage

    # the decoupling is near perfect on the shipped stage: couple the DOFs so that the
    # other loops shape the block plant
    mix = np.eye(6) + 0.2 * np.ones((6, 6))
    Pd = reticle_stage().decoupled() * control.ss([], [], [], mix)
    blk = [2, 3, 4]
    zero = control.ss(-np.eye(1), np.zeros((1, 3)), np.zeros((3, 1)), np.zeros((3, 3)))
    C6 = embed_block_controller(zero, ("z", "Rx", "Ry"), 20.0, Pd)
    closed = control.feedback(Pd, C6)[blk, blk]
    f = np.array([0.5, 5.0, 20.0, 200.0])
    want = freqresp(reticle_block_plant(Pd, blk, 20.0), f)
    assert np.allclose(freqresp(closed, f), want, rtol=1e-8, atol=0)
    # a different C_exp on the other DOFs changes the block plant: the test can fail
    other = freqresp(reticle_block_plant(Pd, blk, 40.0), f)
    assert not np.allclose(other, want, rtol=1e-3, atol=0)


def test_embed_discrete_block_controller():
    """A delta-form discrete block controller is embedded in delta form; the result equals
    the discretized full diagonal C_exp."""
    from rcrid.codegen.discretize import discretize

    from rcrid.cases.reticle_stage import embed_block_controller
    from rcrid.controllers import experimental_controller
    from rcrid.plants import reticle_stage

    Pd = reticle_stage().decoupled()
    blk = [2, 3, 4]
    D_block = discretize(experimental_controller(20.0, Pd[blk, blk]), 1e4, "tustin",
                         prewarp_hz=17.0)
    C = embed_block_controller(D_block, ("z", "Rx", "Ry"), 20.0)
    full = discretize(experimental_controller(20.0, Pd), 1e4, "tustin", prewarp_hz=17.0)
    f = np.array([0.5, 5.0, 20.0, 200.0, 2000.0])
    assert C.ts == 1e-4 and C.nstates == 18
    assert np.allclose(C.freqresp(f), full.freqresp(f), rtol=1e-9, atol=0)
