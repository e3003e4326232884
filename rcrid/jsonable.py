"""The one JSON encoder of the project: results, summaries and metadata converted to strict
JSON data (numbers, strings, lists, objects) before they are written."""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path
from typing import Any

__all__ = ["to_jsonable"]


def to_jsonable(obj: Any, *, nonfinite: str = "null") -> Any:
    """Convert ``obj`` to strict JSON data.

    numpy scalars and arrays become numbers and lists, paths strings (POSIX form),
    dataclasses dicts, dict keys strings, tuples and sets lists, and complex numbers
    ``{"re": .., "im": ..}``.

    Parameters
    ----------
    obj : object
    nonfinite : {"null", "string"}
        How NaN and infinities are written: ``null`` (results: strict JSON has no NaN), or
        as the strings ``"nan"``, ``"inf"``, ``"-inf"`` (metadata that is read back by people).

    Raises
    ------
    TypeError
        An object with no JSON form (named in the message).
    """
    if nonfinite not in ("null", "string"):
        raise ValueError(f"nonfinite must be 'null' or 'string', got {nonfinite!r}")
    return _convert(obj, nonfinite == "string")


def _convert(obj: Any, as_string: bool) -> Any:
    if obj is None or isinstance(obj, bool | str):
        return obj
    if isinstance(obj, int):
        return int(obj)
    if isinstance(obj, float):
        if math.isfinite(obj):
            return float(obj)
        return repr(float(obj)) if as_string else None
    if isinstance(obj, complex):
        return {"re": _convert(obj.real, as_string), "im": _convert(obj.imag, as_string)}
    if isinstance(obj, os.PathLike):
        return Path(obj).as_posix()
    if isinstance(obj, dict):
        return {str(k): _convert(v, as_string) for k, v in obj.items()}
    if isinstance(obj, list | tuple | set | frozenset):
        return [_convert(v, as_string) for v in obj]
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return _convert(dataclasses.asdict(obj), as_string)
    tolist = getattr(obj, "tolist", None)  # numpy arrays and scalars
    if callable(tolist):
        return _convert(tolist(), as_string)
    raise TypeError(f"cannot write {type(obj).__name__} to JSON: {obj!r:.80}")
