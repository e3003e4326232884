"""Plant case ``kind = "reticle_stage"``: the representative 14x14 reticle stage.

14 actuator voltages (V) -> 14 sensor positions (m), decoupled by ``Tu`` (14x6) and ``Ty``
(6x14) into the six rigid-body DOFs ``x, y, z, Rx, Ry, Rz``. The design plant is the block
``design.block`` of ``Ty P Tu`` (all six DOFs when empty) with the other DOFs closed by the
diagonal experimental controller; the deployed controller is that block controller embedded
in the six DOFs (C_exp on the others), mapped to the actuators with Tu and fed from the
sensors through Ty.
"""

from __future__ import annotations

import time

import numpy as np
import scipy.linalg

from rcrid.cases.base import PlantCase
from rcrid.errors import InputError
from rcrid.plants import DOF_NAMES, DOF_UNITS

__all__ = ["ReticleStageCase", "reticle_block_plant", "embed_block_controller", "reticle_setup"]


class ReticleStageCase(PlantCase):
    """The reticle-stage benchmark plant (14x14 with a 6-DOF decoupling)."""

    kind = "reticle_stage"
    summary = "reticle stage, 14 actuators (V) -> 14 sensors (m), decoupled into 6 DOFs"
    plant_keys = ("file",)
    has_block = True

    def definition(self):
        from rcrid import plants

        def load():
            path = self.resolve(self.study.plant.file) if self.study.plant.file else \
                plants.plant_file("reticle_stage")
            return plants.load_plant_file(path)

        return self.cached("definition", load)

    def block(self) -> tuple[str, ...]:
        return tuple(self.study.design.block) or DOF_NAMES

    def block_index(self) -> list[int]:
        return [DOF_NAMES.index(d) for d in self.block()]

    def design_plant(self):
        import control

        Po = reticle_block_plant(self.definition().decoupled(), self.block_index(),
                                 self.study.design.fbw_hz)
        return control.ss(Po.A, Po.B, Po.C, Po.D)

    def units(self):
        idx = self.block_index()
        return ("V",) * len(idx), tuple(DOF_UNITS[i] for i in idx)

    def frf_dims(self):
        n = len(self.block_index())
        return n, n

    def controller_shapes(self):
        n = len(self.block_index())
        return {(6, 6), (n, n)}

    def controller_size_text(self) -> str:
        ok = sorted({k for k, _ in self.controller_shapes()})
        return (f"the reticle-stage study {self.study.name!r} expects "
                f"{' or '.join(f'{k}x{k}' for k in ok)} (decoupled DOFs)")

    def loop_dims(self):
        P = self.definition().P
        return len(self.block_index()), int(P.ninputs), int(P.noutputs)

    def decoupling(self):
        st = self.definition()
        return np.asarray(st.Tu, float), np.asarray(st.Ty, float)

    def plant_model(self):
        from rcrid.codegen.plantfmu import plant_model_from_definition

        return plant_model_from_definition(self.definition(), name="reticle_stage")

    def embed_controller(self, C):
        if len(self.block_index()) == len(DOF_NAMES) or C.ninputs != len(self.block_index()):
            return C
        return embed_block_controller(C, self.block(), self.study.design.fbw_hz,
                                      self.definition().decoupled())

    def default_deploy_controller(self):
        """The diagonal C_exp on all six DOFs of ``Ty P Tu``, checked to stabilize the
        sampled loop (``deploy.delay_samples`` of delay) against the full 14x14 plant."""
        from rcrid.controllers import experimental_controller

        st = self.definition()
        if self.controller_source() != "table71":
            C = super().default_deploy_controller()
        else:
            C = experimental_controller(self.study.design.fbw_hz, st.decoupled())
        _check_sampled_loop(st, C, 1.0 / self.study.deploy.fs_hz,
                            self.study.deploy.delay_samples)
        return C

    def setup(self, workdir, controller=None, *, versions=(2, 3), controller_file=None,
              **overrides):
        setup = super().setup(workdir, controller, versions=versions,
                              controller_file=controller_file, **overrides)
        setup.channel_index = self.block_index()
        return setup

    def frf_experiment(self, workdir, *, plant_fmus: dict | None = None, engine: str = "c",
                       **overrides):
        from rcrid.clexperiment import ExperimentConfig, reticle_frf_experiment

        cfg = ExperimentConfig.from_study(self.study, **overrides)
        t0 = time.perf_counter()
        setup = reticle_setup(workdir, fbw_hz=cfg.fbw_hz, versions=(2,), plant_fmus=plant_fmus)
        build_s = time.perf_counter() - t0
        frf, info = reticle_frf_experiment(cfg, setup, self.block(), engine=engine)
        return frf, _four_block_to_file({"build_s": build_s, **info}, workdir)


def _four_block_to_file(info: dict, workdir) -> dict:
    """Replace the four-block estimate ``info["T"]`` (an FRF) by a file in ``workdir``.

    The info goes into results.json, which is rewritten after every stage: for the six DOFs
    the estimate (lines x 12 x 12, with its noise variance) is 1.9 MB of JSON, and encoding
    it some twenty times cost a quarter of a minute. It is kept, unchanged, as
    ``four_block.npz`` in ``workdir`` (``artifacts/experiment`` of a run folder;
    ``rcrid.frf.load_frf`` reads it), and results.json names the file and its shape.
    """
    T = info.get("T")
    if T is None or workdir is None:
        return info
    from pathlib import Path

    from rcrid.frf import save_frf

    folder = Path(workdir)
    folder.mkdir(parents=True, exist_ok=True)
    save_frf(T, folder / "four_block.npz")
    out = dict(info)
    out["T"] = {"file": f"{folder.name}/four_block.npz", "shape": [int(x) for x in T.H.shape],
                "meaning": "four-block estimate [y; u] / [r2, r1] of the excited channels"}
    return out


def _other_dofs_c_exp(P6, idx: list[int], fbw_hz: float):
    """``(rest, C_rest)``: the DOFs of the decoupled plant ``P6`` outside the block ``idx``
    and the diagonal experimental controller (Table 7.1 at ``fbw_hz``) that closes them,
    designed on ``P6[rest, rest]``: the plant the block is designed on and the controller
    it is embedded in close the same loops."""
    from rcrid.controllers import experimental_controller

    rest = [i for i in range(P6.ninputs) if i not in idx]
    return rest, experimental_controller(fbw_hz, P6[rest, rest])


def _check_sampled_loop(st, C, ts: float, delay_samples: int = 1) -> None:
    """Raise :class:`rcrid.errors.StabilityError` unless the decoupled controller ``C``
    (Tustin at ``ts``, mapped by Tu, fed through Ty) stabilizes the full 14x14 plant of the
    stage definition ``st`` in the sampled loop with ``delay_samples`` of delay."""
    import control

    from rcrid.sim.loop import LoopConfig
    from rcrid.sim.reference import check_stable

    loop = LoopConfig(Ts=ts, n_in=st.P.ninputs, n_out=st.P.noutputs, Tu=st.Tu, Ty=st.Ty,
                      delay_samples=delay_samples)
    check_stable(st.P, control.sample_system(C, ts, "tustin"), loop)


def reticle_block_plant(P6, idx: list[int], fbw_hz: float):
    """The plant seen by a controller on the DOFs ``idx`` of the decoupled reticle stage.

    The other DOFs are closed by the diagonal experimental controller (Table 7.1 at
    ``fbw_hz``), as they are in the closed-loop experiment and on the deployed stage; the
    result is the map from the block's inputs to its outputs with those loops closed. (A
    plain slice ``P6[idx, idx]`` would keep the other DOFs' rigid-body modes as
    uncontrollable poles at s = 0, which no block controller can stabilize.)
    """
    import control

    n = P6.ninputs
    if len(idx) == n:
        return P6
    rest, Co = _other_dofs_c_exp(P6, idx, fbw_hz)
    # K acts on the other DOFs only: u_rest = -Co y_rest
    S = np.zeros((n, len(rest)))
    S[rest, range(len(rest))] = 1.0
    K = control.ss(Co.A, Co.B @ S.T, S @ Co.C, S @ Co.D @ S.T)
    cl = control.feedback(P6, K)
    return cl[idx, idx]


def embed_block_controller(C_block, block, fbw_hz: float, decoupled=None):
    """6x6 decoupled controller: ``C_block`` on the DOFs ``block``, C_exp on the others.

    ``C_block`` (n x n, continuous StateSpace or a codegen delta-form DiscreteController)
    acts on the decoupled DOFs named in ``block`` (e.g. z, Rx, Ry), in that order; the
    remaining DOFs get the diagonal experimental controller at ``fbw_hz`` designed on the
    decoupled plant ``decoupled`` (default: the shipped stage's ``Ty P Tu``), discretized
    like ``C_block`` when that is discrete.
    """
    import control

    from rcrid.codegen.discretize import DiscreteController as CGDiscrete

    for d in block:
        if d not in DOF_NAMES:
            raise InputError(f"unknown DOF {d!r} in the block; expected one of {DOF_NAMES}")
    idx = [DOF_NAMES.index(d) for d in block]
    if set(idx) >= set(range(6)):
        return C_block
    if decoupled is None:
        from rcrid.plants import reticle_stage

        decoupled = reticle_stage().decoupled()
    rest, C_rest = _other_dofs_c_exp(decoupled, idx, fbw_hz)
    order = idx + rest  # position in C of each DOF
    perm = np.zeros((6, 6))
    for pos, dof in enumerate(order):
        perm[dof, pos] = 1.0
    # u_dof = perm u_C,  e_C = perm^T e_dof
    if isinstance(C_block, CGDiscrete):
        # discrete (delta-operator) block controller: discretize C_exp the same way and
        # assemble in delta form (no shift-form round trip)
        from rcrid.codegen.discretize import discretize

        Dr = discretize(C_rest, C_block.fs, "tustin", prewarp_hz=C_block.prewarp_hz)
        A = scipy.linalg.block_diag(C_block.A, Dr.A)
        B = scipy.linalg.block_diag(C_block.B, Dr.B)
        Cm = scipy.linalg.block_diag(C_block.C, Dr.C)
        D = scipy.linalg.block_diag(C_block.D, Dr.D)
        return CGDiscrete(A, B @ perm.T, perm @ Cm, perm @ D @ perm.T, C_block.ts,
                          method=C_block.method, prewarp_hz=C_block.prewarp_hz,
                          info={"embedded_block": list(block), "rest": "C_exp"})
    if isinstance(C_block, control.StateSpace) and C_block.isdtime():
        raise InputError("embed a discrete block controller as a codegen DiscreteController "
                         "(delta form), or pass the continuous one")
    C = control.append(control.ss(C_block), control.ss(C_rest))
    return control.ss(C.A, C.B @ perm.T, perm @ C.C, perm @ C.D @ perm.T)


def reticle_setup(workdir, *, fbw_hz: float | list[float] = 20.0, versions=(2, 3),
                  name: str = "cexp6", **kw):
    """Reticle stage with a diagonal experimental controller on the decoupled plant.

    ``C_exp`` (Table 7.1) per DOF on ``Ty P Tu`` (6x6, V -> m/rad) at ``fbw_hz`` (default
    20 Hz, a factor 4 below the first flexible mode), mapped to the 14 actuators with Tu
    and fed from the 14 sensors through Ty. The closed sampled loop (with
    ``delay_samples`` of delay, default 1) is checked to be stable against the full 14x14
    plant before anything is built.
    Returns the :class:`rcrid.sim.setup.CosimSetup`.
    """
    from rcrid.codegen.plantfmu import plant_model_from_definition
    from rcrid.controllers import experimental_controller
    from rcrid.plants import reticle_stage
    from rcrid.sim.setup import make_setup

    st = reticle_stage()
    C = experimental_controller(fbw_hz, st.decoupled())
    _check_sampled_loop(st, C, 1e-4, kw.get("delay_samples", 1))
    model = plant_model_from_definition(st, name="reticle_stage")
    return make_setup(model, C, workdir, name=name, versions=versions, Tu=st.Tu, **kw)
