"""The experimental controller C_exp (Table 7.1) of one case, its weights (7.5)-(7.6), its
bandwidth per loop (Definition 20) and J(Po, C_exp) on the benchmark grid and exactly: the
numbers of ``rcrid cexp``."""

from __future__ import annotations

from rcrid.errors import InputError

__all__ = ["DEFAULT_CASES", "cexp_case", "design_plant", "study_for"]

#: the three-mass bandwidths of the benchmark's C_exp table, Hz
DEFAULT_CASES = (0.45, 3.5, 345.0)


def study_for(plant_kind: str, fbw_hz: float, setting: str | None = None, plant_file=None):
    """A minimal study of ``plant_kind`` (the shipped plant data unless ``plant_file``)."""
    from rcrid.study import study_from_dict

    plant = {"kind": plant_kind}
    if setting is not None:
        plant["setting"] = setting
    if plant_file is not None:
        plant["file"] = str(plant_file)
    return study_from_dict({"plant": plant,
                            "design": {"fbw_hz": float(fbw_hz), "orders": [2, 4], "nx0": 2,
                                       "nx1": 4},
                            "deploy": {"fs_hz": max(10000.0, 4.0 * float(fbw_hz))}})


def design_plant(study):
    from rcrid.cases import case_for

    P = case_for(study).design_plant()
    if P is None:
        raise InputError(f"plant.kind = {study.plant.kind!r} has no plant model to design "
                         "C_exp on; use a study of a plant with a model")
    return P


def cexp_case(fbw_hz: float, plant_kind: str = "three_mass", setting: str | None = None,
              plant_file=None, study=None) -> dict:
    """Design C_exp and weights for one case and evaluate it.

    Returns
    -------
    dict with keys plant, controller (the C_exp evaluated: Table 7.1, or the study's
    ``[controller]``), fbw_hz, k_c (list; None for a study's own controller), bandwidth_hz
    (list, per loop), J_grid, J_exact, f_peak_grid_hz, f_peak_hz, closed_loop_poles_max_real.
    """
    import numpy as np

    from rcrid.cases import case_for
    from rcrid.closedloop import bandwidth, check_closed_loop_stable, criterion_J
    from rcrid.controllers import experimental_controller
    from rcrid.frf import benchmark_grid
    from rcrid.weights import loop_shaping_weights

    if study is None:
        study = study_for(plant_kind, fbw_hz, setting, plant_file)
    P = design_plant(study)
    case = case_for(study)
    if case.controller_source() == "table71":
        C, kc = experimental_controller(fbw_hz, P, return_gain=True)
        kc = [float(k) for k in kc]
    else:  # the study's own C_exp ([controller]): no k_c of Table 7.1
        C, kc = case.experimental_controller(P), None
    poles = check_closed_loop_stable(P, C)
    w = loop_shaping_weights(fbw_hz, P)
    f = benchmark_grid()
    J = criterion_J(P, C, w, f)
    bw = bandwidth(P, C, f)
    return {
        "plant": plant_kind,
        "controller": case.controller_name(),
        "fbw_hz": float(fbw_hz),
        "k_c": kc,
        "bandwidth_hz": [float(b) for b in bw],
        "J_grid": J.grid,
        "J_exact": J.exact,
        "f_peak_grid_hz": J.f_peak_grid_hz,
        "f_peak_hz": J.f_peak_hz,
        "closed_loop_poles_max_real": float(np.max(poles.real)),
    }
