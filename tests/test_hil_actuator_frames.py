"""Actuator frames sized for the scenario: the command's resolution, not a fixed int16."""

from __future__ import annotations

import cantools
import numpy as np
import pytest
from rcrid.hil.dbc import (
    ACTUATOR_STEPS,
    MIN_COMMAND_LSB,
    HILSignals,
    SignalSpec,
    build_dbc,
    choose_actuator_frames,
    load_dbc,
)
from rcrid.hil.layout import HILCodec

from rcrid.errors import InputError


@pytest.mark.parametrize("peak, bits", [(10.0, 16), (0.5, 16), (0.017, 24), (1e-4, 32),
                                        (1e-5, 32)])
def test_actuator_width_gives_the_command_its_resolution(peak, bits):
    lay = choose_actuator_frames(peak, 10.0)
    assert lay["actuator_bits"] == bits
    lsb = 10.0 / (2 ** (bits - 1) - 1)
    assert lay["actuator_lsb_v"] == pytest.approx(lsb)
    assert lay["actuator_range_v"] == pytest.approx(10.0)  # the DAC range, never less
    # the narrowest width that resolves the peak into ACTUATOR_STEPS steps
    assert lay["actuator_lsb_v"] <= peak / ACTUATOR_STEPS or bits == 32
    if bits > 16:
        assert 10.0 / (2 ** (bits - 9) - 1) > peak / ACTUATOR_STEPS
    assert lay["command_steps"] == pytest.approx(peak / lsb)


def test_no_command_keeps_int16_and_says_so():
    lay = choose_actuator_frames(0.0, 10.0)
    assert lay["actuator_bits"] == 16 and "no command" in lay["actuator_reason"]


def test_a_command_below_min_lsb_of_int32_is_refused():
    lsb32 = 10.0 / (2 ** 31 - 1)
    choose_actuator_frames(MIN_COMMAND_LSB * lsb32 * 1.01, 10.0)  # still verifiable
    with pytest.raises(InputError, match=r"LSB.*verifies nothing"):
        choose_actuator_frames(MIN_COMMAND_LSB * lsb32 * 0.5, 10.0)
    with pytest.raises(InputError):
        choose_actuator_frames(float("nan"), 10.0)


@pytest.mark.parametrize("variant, bits, per_frame", [("classic", 16, 3), ("classic", 24, 2),
                                                      ("classic", 32, 1), ("fd", 16, 31),
                                                      ("fd", 24, 20), ("fd", 32, 15)])
def test_dbc_packs_wide_actuators_and_cantools_agrees(variant, bits, per_frame):
    n = per_frame + 1  # two frames
    sig = HILSignals(sensors=[SignalSpec("y0", "m")],
                     actuators=[SignalSpec(f"u{i}", "V", limit=10.0, bits=bits)
                                for i in range(n)], variant=variant)
    db = load_dbc(build_dbc(sig))
    codec = HILCodec(db)
    assert [len(lay.names) for lay in codec.actuators] == [per_frame, 1]
    lay = codec.actuators[0]
    assert set(lay.bits) == {bits}
    top = 2 ** (bits - 1) - 1
    assert lay.raw_max[0] == top and lay.raw_min[0] == -top
    rng = np.random.default_rng(bits)
    vals = list(rng.uniform(-10, 10, per_frame))
    vals[0] = 1e-4 + 0.4 * lay.scales[0]
    data = lay.encode(3, vals)
    msg = db.get_message_by_frame_id(lay.frame_id)
    dec = msg.decode(bytes(data), decode_choices=False, scaling=True)
    for j, nm in enumerate(lay.names):
        assert dec[nm] == pytest.approx(lay.quantize(j, vals[j]), abs=1e-12)
        assert abs(lay.quantize(j, vals[j]) - vals[j]) <= lay.scales[j] / 2 + 1e-15
    assert isinstance(db, cantools.database.can.Database)


def test_mixed_actuator_widths_are_refused():
    sig = HILSignals(sensors=[SignalSpec("y0", "m")],
                     actuators=[SignalSpec("a", "V", bits=16), SignalSpec("b", "V", bits=32)])
    with pytest.raises(InputError, match="width"):
        build_dbc(sig)
