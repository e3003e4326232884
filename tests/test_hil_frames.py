"""HIL frames: E2E CRC, DBC generation, struct codec against cantools."""

from __future__ import annotations

import math

import cantools
import pytest
from cantools.autosar.end_to_end import compute_profile2_crc
from hypothesis import given, settings
from hypothesis import strategies as st
from rcrid.hil.dbc import HILSignals, SignalSpec, build_dbc, load_dbc, write_dbc
from rcrid.hil.e2e import AliveChecker, check_crc, crc8h2f, protect
from rcrid.hil.layout import FrameLayout, HILCodec

from rcrid.errors import HILError, InputError


def _bitwise_crc8h2f(data: bytes, data_id: int) -> int:
    crc = 0xFF
    for b in bytes(data) + bytes([data_id]):
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x2F) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def test_crc_check_value():
    # CRC-8H2F check value from the AUTOSAR CRC specification: "123456789" -> 0xDF.
    # Our function appends a data-ID byte, so compute the check value via the table
    # on the first 8 bytes with the 9th as data ID.
    assert crc8h2f(b"12345678", ord("9")) == 0xDF


@given(st.binary(min_size=2, max_size=64), st.integers(0, 255))
def test_crc_matches_cantools_profile2_and_bitwise(frame, data_id):
    ours = crc8h2f(frame[1:], data_id)
    assert ours == compute_profile2_crc(frame, data_id)
    assert ours == _bitwise_crc8h2f(frame[1:], data_id)
    buf = protect(bytearray(frame), data_id)
    assert check_crc(buf, data_id)


@given(st.binary(min_size=2, max_size=64), st.integers(0, 255), st.data())
def test_crc_detects_single_bit_flip(frame, data_id, data):
    buf = protect(bytearray(frame), data_id)
    bit = data.draw(st.integers(0, 8 * len(buf) - 1))
    buf[bit // 8] ^= 1 << (bit % 8)
    assert not check_crc(buf, data_id)


def test_alive_checker_rules():
    a = AliveChecker()
    assert a.accept(1, 250)
    assert not a.accept(1, 250)          # duplicate
    assert a.accept(1, 251)
    assert not a.accept(1, 249)          # older
    assert a.accept(1, 3)                # wraps, gap of 7
    assert a.gaps == 7
    assert a.stale == 2
    assert a.accept(2, 0)                # independent per identifier
    a.resync()
    assert a.accept(1, 100)


@pytest.mark.parametrize("variant", ["classic", "fd"])
@pytest.mark.parametrize("n_sen,n_act", [(1, 1), (14, 14), (3, 7)])
def test_dbc_roundtrip_and_layout(tmp_path, variant, n_sen, n_act):
    sig = HILSignals.default(n_sen, n_act, variant=variant)
    path = write_dbc(sig, tmp_path / "hil.dbc")
    db = load_dbc(path)
    codec = HILCodec(db)
    assert codec.n_sen == n_sen and codec.n_act == n_act
    nbytes = 64 if variant == "fd" else 8
    for lay in codec.actuators + codec.sensors:
        assert lay.length == nbytes and lay.struct.size == nbytes
        assert lay.is_fd == (variant == "fd")
    # ±10 V maps to the int16 full scale
    a = codec.actuators[0]
    assert a.raw_max[0] == 32767 and a.raw_min[0] == -32767
    assert math.isclose(a.scales[0] * 32767, 10.0)
    s = codec.sensors[0]
    assert s.scales[0] == (1e-9 if variant == "classic" else 1e-10)
    # status frame is multiplexed and has one SAT_ signal per actuator
    st_msg = db.get_message_by_name("TGT_STATUS")
    assert st_msg.is_multiplexed()
    assert sum(sg.name.startswith("SAT_") for sg in st_msg.signals) == n_act


def test_dbc_rejects_bad_input():
    with pytest.raises(InputError, match="variant"):
        build_dbc(HILSignals.default(1, 1, variant="lin"))
    with pytest.raises(InputError, match="unique"):
        build_dbc(HILSignals([SignalSpec("a"), SignalSpec("a")], [SignalSpec("b")]))
    with pytest.raises(InputError, match="limit"):
        build_dbc(HILSignals([SignalSpec("a")], [SignalSpec("b", limit=0.0)]))
    with pytest.raises(HILError, match="E2E header"):
        load_dbc('VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: A\n\nBO_ 272 X: 8 A\n'
                 ' SG_ v : 0|16@1- (1,0) [0|0] "" A\n')


def test_layout_rejects_non_byte_aligned():
    db = cantools.database.load_string(
        'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: A\n\nBO_ 272 X: 8 A\n'
        ' SG_ X_CRC : 0|8@1+ (1,0) [0|255] "" A\n'
        ' SG_ X_ALIVE : 8|8@1+ (1,0) [0|255] "" A\n'
        ' SG_ v : 19|12@1- (1,0) [0|0] "" A\n')
    with pytest.raises(HILError, match="byte-aligned"):
        FrameLayout(db.messages[0])


_CODECS = {v: HILCodec(load_dbc(build_dbc(HILSignals.default(5, 7, variant=v))))
           for v in ("classic", "fd")}
_phys = st.one_of(st.floats(-30.0, 30.0), st.floats(-0.05, 0.05),
                  st.sampled_from([math.nan, math.inf, -math.inf, 10.0, -10.0, 0.0]))


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(["classic", "fd"]), st.booleans(), st.integers(0, 1000), st.data())
def test_fast_codec_matches_cantools(variant, sensor, alive, data):
    codec = _CODECS[variant]
    lays = codec.sensors if sensor else codec.actuators
    lay = lays[data.draw(st.integers(0, len(lays) - 1))]
    msg = codec.db.get_message_by_frame_id(lay.frame_id)
    values = data.draw(st.lists(_phys, min_size=len(lay.names), max_size=len(lay.names)))
    cc = [0] * len(lay.names)
    buf = lay.encode(alive, values, cc)
    # explicit clamping: expected physical value and count computed independently
    expected, n_clamped = {}, 0
    for j, (name, v) in enumerate(zip(lay.names, values, strict=True)):
        sig = msg.get_signal_by_name(name)
        if math.isnan(v):
            r, clamped = 0, True
        elif math.isinf(v):
            r, clamped = (lay.raw_max[j] if v > 0 else lay.raw_min[j]), True
        else:
            r = round(v / sig.scale)
            clamped = not (lay.raw_min[j] <= r <= lay.raw_max[j])
            r = min(max(r, lay.raw_min[j]), lay.raw_max[j])
        expected[name] = r * sig.scale
        n_clamped += clamped
        assert cc[j] == int(clamped)
    assert sum(cc) == n_clamped
    # cantools decodes our bytes to the same values, alive and CRC
    dec = msg.decode(bytes(buf), decode_choices=False)
    assert dec[f"{lay.name}_ALIVE"] == alive % 256
    assert dec[f"{lay.name}_CRC"] == crc8h2f(bytes(buf[1:]), lay.data_id)
    for name, v in expected.items():
        assert dec[name] == pytest.approx(v, rel=1e-12, abs=1e-15)
    # cantools-encoded frame (strict, with our CRC) is byte-identical to ours
    ref = bytearray(msg.encode({**expected, f"{lay.name}_CRC": 0,
                                f"{lay.name}_ALIVE": alive % 256}, strict=True))
    protect(ref, lay.data_id)
    assert bytes(ref) == bytes(buf)
    # our decoder inverts our encoder
    a, vals = lay.decode(buf)
    assert a == alive % 256
    assert vals == pytest.approx([expected[n] for n in lay.names], rel=1e-12, abs=1e-15)


@given(st.binary(min_size=8, max_size=8))
def test_decoder_rejects_random_bytes_with_bad_crc(payload):
    lay = _CODECS["classic"].actuators[0]
    ok = check_crc(payload, lay.data_id)
    assert (lay.decode(payload) is not None) == ok
    assert lay.decode(payload[:7]) is None


@settings(max_examples=200, deadline=None)
@given(st.floats(0, 10.0), st.sampled_from([1e-10, 1e-9, 5e-9, 1e-8, 1e-6]),
       st.booleans(), st.floats(1.0, 4.0))
def test_sensor_frames_carry_the_scenario_at_its_resolution(peak, res, fd, margin):
    """The chosen layout, once written to the DBC and loaded by cantools, has the needed
    LSB and a range of at least margin x peak; classic unless it cannot carry that (or FD
    was asked for); an error only when not even 32 bits can."""
    from rcrid.hil.dbc import choose_sensor_frames

    classic_top, fd_top = (2 ** 23 - 1) * res, (2 ** 31 - 1) * res
    need = margin * peak
    if need > (fd_top if fd or need > classic_top else classic_top):
        with pytest.raises(InputError, match="does not fit"):
            choose_sensor_frames(peak, res, fd=fd, margin=margin)
        return
    ch = choose_sensor_frames(peak, res, fd=fd, margin=margin)
    assert ch["variant"] == ("fd" if fd or need > classic_top else "classic")
    assert ch["sensor_lsb_m"] == res and ch["needed_range_m"] == pytest.approx(need)
    assert "\n" not in ch["description"] and ch["reason"]
    sig = HILSignals([SignalSpec("x", "m", resolution=ch["sensor_lsb_m"])],
                     [SignalSpec("F", "V", limit=10.0)], variant=ch["variant"])
    db = load_dbc(build_dbc(sig))
    s = next(x for m in db.messages if m.name == "SEN_0" for x in m.signals
             if x.name == "y_x")
    assert s.length == ch["sensor_bits"] and s.scale == res
    assert s.maximum == pytest.approx(ch["sensor_range_m"], rel=1e-12)
    assert s.minimum == pytest.approx(-ch["sensor_range_m"], rel=1e-12)
    assert s.maximum >= need * (1 - 1e-12)


def test_sensor_frames_reject_a_diverging_scenario():
    from rcrid.hil.dbc import choose_sensor_frames

    with pytest.raises(InputError, match="diverges"):
        choose_sensor_frames(float("inf"), 1e-9)
