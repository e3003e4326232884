"""Study documents for tests: ``Study.to_dict()`` without its unset (None) keys, which a
study file leaves out and :func:`rcrid.study.study_from_dict` then fills with defaults."""

from __future__ import annotations


def drop_none(obj):
    """``obj`` with every None value of a mapping left out, at any depth."""
    if isinstance(obj, dict):
        return {k: drop_none(v) for k, v in obj.items() if v is not None}
    if isinstance(obj, list):
        return [drop_none(v) for v in obj]
    return obj
