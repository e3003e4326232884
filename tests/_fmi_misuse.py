"""Wrong-order and invalid FMI calls against one FMU; run in a subprocess by the tests.

``python _fmi_misuse.py FMU`` prints one JSON object ``{case: status}`` where status is the
FMI status returned (3 = error) or ``"null"`` for an instantiate that returned NULL, and
finally checks that the instance still works after reset. A crash shows up as a non-zero
exit code without output.
"""

from __future__ import annotations

import ctypes
import json
import math
import sys
from ctypes import byref, c_double, c_int, c_size_t, c_uint32, create_string_buffer
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _fmu_driver import FMICallException, Slave  # noqa: E402


def status_of(fn, *args):
    try:
        fn(*args)
        return 0
    except FMICallException as e:
        return e.status


def main(path: str) -> dict:
    s = Slave(path, "misuse")
    v2 = s.version == 2
    f = s.fmu
    c = s.c
    md = s.md
    inputs = [v.name for v in md.modelVariables if v.causality == "input"]
    outputs = [v.name for v in md.modelVariables if v.causality == "output"
               and v.type in ("Real", "Float64")]
    params = [v.name for v in md.modelVariables if v.causality == "parameter"
              and v.type in ("Real", "Float64")]
    h = float(md.defaultExperiment.stepSize)
    res = {}

    def rec(name, fn, *args):
        res[name] = status_of(fn, *args)

    def set_real(names, vals):
        return s.set(names, vals)

    def do_step(t, dt):
        return s.step(t, dt)

    # --- in Instantiated ----------------------------------------------------------
    rec("doStep_before_init", do_step, 0.0, h)
    rec("get_output_before_init", s.get, [outputs[0]])
    rec("exit_init_without_enter", f.exitInitializationMode)
    rec("terminate_before_init", f.terminate)
    rec("set_output", set_real, [outputs[0]], [1.0])
    rec("unknown_value_reference", lambda: (f.setReal if v2 else f.setFloat64)([999999], [0.0]))
    rec("set_input_nan", set_real, [inputs[0]], [math.nan])
    rec("set_input_inf", set_real, [inputs[0]], [math.inf])
    # --- into initialization mode ---------------------------------------------------
    if v2:
        f.setupExperiment(startTime=0.0)
        f.enterInitializationMode()
        rec("setup_experiment_in_init", f.setupExperiment, None, 0.0)
        rec("enter_init_twice", f.enterInitializationMode)
    else:
        f.enterInitializationMode(startTime=0.0)
        rec("enter_init_twice", f.enterInitializationMode, None, 0.0)
    rec("doStep_in_init", do_step, 0.0, h)
    f.exitInitializationMode()
    # --- in step mode ---------------------------------------------------------------
    rec("exit_init_twice", f.exitInitializationMode)
    if v2:
        rec("setup_experiment_in_step", f.setupExperiment, None, 0.0)
    else:
        rec("enter_init_in_step", f.enterInitializationMode, None, 0.0)
    if params:
        rec("set_fixed_parameter_in_step", set_real, [params[0]], [1.0])
    rec("wrong_type", lambda: (f.getInteger if v2 else f.getInt32)([s.vr[outputs[0]]]))
    rec("doStep_wrong_time", do_step, 5.0 * h, h)
    rec("doStep_negative", do_step, 0.0, -h)
    rec("doStep_zero", do_step, 0.0, 0.0)
    rec("doStep_non_multiple", do_step, 0.0, 1.5 * h)
    rec("doStep_nan", do_step, 0.0, math.nan)
    rec("set_input_nan_in_step", set_real, [inputs[0]], [math.nan])
    # invalid FMU-state bytes
    state = s.get_state()
    good = s.serialize(state)
    rec("deserialize_truncated", s.deserialize, good[:-8])
    rec("deserialize_foreign", s.deserialize, b"\x01" * len(good))
    # raw calls with bad pointers / sizes
    if v2:
        rec("null_value_array", lambda: f.fmi2GetReal(c, None, 3, None))
        rec("real_status_wrong_kind", lambda: f.fmi2GetRealStatus(c, 0, byref(c_double())))
        rec("input_derivatives", lambda: f.fmi2SetRealInputDerivatives(
            c, (c_uint32 * 1)(s.vr[inputs[0]]), 1, (c_int * 1)(1), (c_double * 1)(0.0)))
        rec("directional_derivative", lambda: f.fmi2GetDirectionalDerivative(
            c, (c_uint32 * 1)(s.vr[outputs[0]]), 1, (c_uint32 * 1)(s.vr[inputs[0]]), 1,
            (c_double * 1)(1.0), (c_double * 1)()))
        rec("cancel_step", lambda: f.fmi2CancelStep(c))
        rec("serialize_small_buffer", lambda: f.fmi2SerializeFMUstate(
            c, state, create_string_buffer(4), 4))
    else:
        rec("null_value_array", lambda: f.fmi3GetFloat64(c, None, 3, None, 3))
        rec("nvalues_mismatch", lambda: f.fmi3GetFloat64(
            c, (c_uint32 * 1)(s.vr[outputs[0]]), 1, (c_double * 2)(), 2))
        rec("enter_event_mode", lambda: f.fmi3EnterEventMode(c))
        rec("enter_step_mode", lambda: f.fmi3EnterStepMode(c))
        rec("enter_configuration_mode", lambda: f.fmi3EnterConfigurationMode(c))
        rec("update_discrete_states", lambda: f.fmi3UpdateDiscreteStates(
            c, *[byref(ctypes.c_bool()) for _ in range(5)], byref(c_double())))
        rec("serialize_small_buffer", lambda: f.fmi3SerializeFMUState(
            c, state, ctypes.cast(create_string_buffer(4), ctypes.POINTER(ctypes.c_uint8)), 4))
        rec("get_number_of_continuous_states", lambda: f.fmi3GetNumberOfContinuousStates(
            c, byref(c_size_t())))
    s.free_state(state)
    # --- terminated -------------------------------------------------------------------
    f.terminate()
    rec("terminate_twice", f.terminate)
    rec("doStep_after_terminate", do_step, 0.0, h)
    rec("set_input_after_terminate", set_real, [inputs[0]], [0.0])
    # --- instance still healthy after reset ------------------------------------------
    f.reset()
    rec("doStep_after_reset_without_init", do_step, 0.0, h)
    s.init()
    for k in range(3):
        s.step(k * h, h)
    healthy = all(math.isfinite(x) for x in s.get(outputs))
    # --- instantiate with a wrong token ----------------------------------------------
    if v2:
        from fmpy.fmi2 import fmi2CoSimulation

        comp = f.fmi2Instantiate(b"bad", fmi2CoSimulation, b"{not-the-guid}", b"",
                                 byref(s._cb), 0, 0)
        res["instantiate_wrong_guid"] = "null" if not comp else "instance"
        comp = f.fmi2Instantiate(b"bad", 0, md.guid.encode(), b"", byref(s._cb), 0, 0)
        res["instantiate_model_exchange"] = "null" if not comp else "instance"
    else:
        comp = f.fmi3InstantiateCoSimulation(b"bad", b"{not-the-token}", b"", False, False,
                                             False, False, None, 0, None, f.logMessage,
                                             f.intermediateUpdate)
        res["instantiate_wrong_token"] = "null" if not comp else "instance"
        comp = f.fmi3InstantiateModelExchange(b"bad", md.guid.encode(), b"", False, False,
                                              None, f.logMessage)
        res["instantiate_model_exchange"] = "null" if not comp else "instance"
    errors_logged = len(s.errors())
    s.close()
    return {"cases": res, "healthy_after_reset": healthy, "errors_logged": errors_logged}


if __name__ == "__main__":
    print(json.dumps(main(sys.argv[1])))
