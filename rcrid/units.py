"""Physical units of signals: parsing unit strings and telling what a coordinate measures.

A unit string is a product of SI symbols with an optional SI prefix, separated by ``*``,
``·`` or ``.``: ``"m"``, ``"mm"``, ``"um"`` / ``"µm"``, ``"rad"``, ``"mrad"``, ``"N"``,
``"N*m"`` / ``"N·m"``, ``"V"``, ``"mV"``. Symbols are case-sensitive as in SI (``"v"`` is no
unit, ``"M"`` is no prefix of a metre): an unknown string is refused with the closest
known one, never guessed.
"""

from __future__ import annotations

import difflib
import re
from dataclasses import dataclass

from rcrid.errors import InputError

__all__ = ["Unit", "parse_unit", "coordinate_kind", "signal_unit_problem", "KNOWN_UNITS"]

#: symbol -> quantity of the base units rcrid's signals have
_BASE = {"m": "length", "rad": "angle", "N": "force", "V": "voltage", "s": "time",
         "A": "current"}
#: products that name a quantity of their own
_PRODUCTS = {("N", "m"): "torque"}
#: SI prefixes (µ and u both for micro)
_PREFIX = {"": 1.0, "k": 1e3, "m": 1e-3, "u": 1e-6, "µ": 1e-6, "μ": 1e-6, "n": 1e-9,
           "p": 1e-12}
#: for messages: the spellings users write most
KNOWN_UNITS = ("m", "mm", "um", "µm", "nm", "rad", "mrad", "urad", "N", "N*m", "N·m", "V",
               "mV")


@dataclass(frozen=True)
class Unit:
    """A parsed unit.

    Attributes
    ----------
    text : str
        As given.
    quantity : str
        ``"length"``, ``"angle"``, ``"force"``, ``"torque"``, ``"voltage"``, ``"time"``,
        ``"current"``.
    scale : float
        Size of the unit in SI base units (``mm`` -> 1e-3).
    si : str
        The SI unit of the quantity (``"m"``, ``"rad"``, ``"N"``, ``"N*m"``, ``"V"``, ...).
    """

    text: str
    quantity: str
    scale: float
    si: str

    @property
    def is_si(self) -> bool:
        return self.scale == 1.0


def _factor(tok: str, text: str) -> tuple[str, float]:
    for sym in sorted(_BASE, key=len, reverse=True):
        if tok == sym:
            return sym, 1.0
        if tok.endswith(sym) and tok[:-len(sym)] in _PREFIX:
            return sym, _PREFIX[tok[:-len(sym)]]
    same = [k for k in KNOWN_UNITS if k.lower() == text.lower()]
    close = same or difflib.get_close_matches(text, KNOWN_UNITS, n=1, cutoff=0.3)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    raise InputError(f"unknown unit {text!r}{hint}; known: {', '.join(KNOWN_UNITS)} (SI "
                     "symbols, case-sensitive, with an SI prefix)")


def parse_unit(text: str) -> Unit:
    """Parse a unit string (see the module docstring).

    Raises
    ------
    InputError
        Not a string, empty, or not a known unit.
    """
    if not isinstance(text, str) or not text.strip():
        raise InputError(f"a unit must be a non-empty string, got {text!r}")
    toks = [t for t in re.split(r"\s*[*·.]\s*", text.strip())]
    if any(not t for t in toks):
        raise InputError(f"unknown unit {text!r}: an empty factor")
    syms, scale = [], 1.0
    for t in toks:
        sym, s = _factor(t, text)
        syms.append(sym)
        scale *= s
    if len(syms) == 1:
        q = _BASE[syms[0]]
    else:
        q = _PRODUCTS.get(tuple(sorted(syms, key=lambda x: (x != "N", x))))
        if q is None:
            raise InputError(f"unknown unit {text!r}: rcrid's signals are in m, rad, N, N*m "
                             "or V")
    si = {"torque": "N*m"}.get(q, syms[0] if len(syms) == 1 else "*".join(syms))
    return Unit(text=text, quantity=q, scale=scale, si=si)


def coordinate_kind(unit: str) -> str:
    """``"translation"`` for a length unit, ``"rotation"`` for an angle unit.

    Raises
    ------
    InputError
        The unit is unknown or measures neither a length nor an angle.
    """
    u = parse_unit(unit)
    if u.quantity == "length":
        return "translation"
    if u.quantity == "angle":
        return "rotation"
    raise InputError(f"a measured coordinate is a length (m) or an angle (rad), got unit "
                     f"{unit!r} ({u.quantity})")


#: quantities a plant input / output may carry, and how to say so
SIDES = {"input": ({"voltage", "force", "torque"},
                   '"V" (a voltage command) or "N" / "N*m" (a force or torque)'),
         "output": ({"length", "angle"}, '"m" or "rad"')}


def signal_unit_problem(unit: str, side: str) -> str | None:
    """What is wrong with ``unit`` for a plant ``side`` (``"input"`` or ``"output"``), or
    None: unknown, of another quantity, or not the SI unit (rcrid computes and reports in
    m, rad, N, N*m and V, so ``"mm"`` data would be reported 1000x off)."""
    allowed, _ = SIDES[side]
    try:
        u = parse_unit(unit)
    except InputError as exc:
        return str(exc)
    if u.quantity not in allowed:
        return f"{unit!r} is a {u.quantity}"
    if not u.is_si:
        return (f"{unit!r} is {u.scale:g} {u.si}; rcrid computes and reports in SI units: "
                f"scale the data to {u.si} and write {u.si!r}")
    return None
