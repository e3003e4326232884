"""Unit strings: parsed by SI symbol and prefix, case-sensitive; unknown ones refused."""

import pytest
from hypothesis import given
from hypothesis import strategies as st

from rcrid.errors import InputError
from rcrid.units import coordinate_kind, parse_unit


@pytest.mark.parametrize("text, quantity, scale", [
    ("m", "length", 1.0), ("mm", "length", 1e-3), ("um", "length", 1e-6),
    ("µm", "length", 1e-6), ("nm", "length", 1e-9), ("rad", "angle", 1.0),
    ("mrad", "angle", 1e-3), ("urad", "angle", 1e-6), ("N", "force", 1.0),
    ("N*m", "torque", 1.0), ("N·m", "torque", 1.0), ("m*N", "torque", 1.0),
    ("V", "voltage", 1.0), ("mV", "voltage", 1e-3), ("kN", "force", 1e3),
])
def test_known_units(text, quantity, scale):
    u = parse_unit(text)
    assert (u.quantity, u.scale) == (quantity, pytest.approx(scale))
    assert u.is_si == (scale == 1.0)


@pytest.mark.parametrize("text", ["v", "M", "meter", "", " ", "N*", "V*V", "degree", "Mm",
                                  "rad/s", 3])
def test_unknown_units_are_refused(text):
    with pytest.raises(InputError, match="unit"):
        parse_unit(text)


def test_a_wrong_case_gets_the_right_spelling():
    with pytest.raises(InputError, match="did you mean 'V'"):
        parse_unit("v")


@pytest.mark.parametrize("unit, kind", [("m", "translation"), ("um", "translation"),
                                        ("rad", "rotation"), ("mrad", "rotation")])
def test_coordinate_kind_is_the_unit_not_the_name(unit, kind):
    assert coordinate_kind(unit) == kind


def test_coordinate_kind_refuses_a_force():
    with pytest.raises(InputError, match="length .* or an angle"):
        coordinate_kind("N")


@given(st.text(max_size=12))
def test_any_string_parses_or_is_refused_cleanly(text):
    try:
        u = parse_unit(text)
    except InputError as exc:
        assert "unit" in str(exc)
    else:
        assert u.scale > 0 and u.quantity in {"length", "angle", "force", "torque",
                                              "voltage", "time", "current"}


@given(st.sampled_from(["", "k", "m", "u", "µ", "n", "p"]),
       st.sampled_from(["m", "rad", "N", "V"]))
def test_prefix_and_symbol_round_trip(prefix, sym):
    u = parse_unit(prefix + sym)
    base = parse_unit(sym)
    assert u.quantity == base.quantity
    assert u.scale == pytest.approx({"": 1, "k": 1e3, "m": 1e-3, "u": 1e-6, "µ": 1e-6,
                                     "n": 1e-9, "p": 1e-12}[prefix])
