"""rcrid: robust-control-relevant identification and robust control for motion systems.

The main verbs (:mod:`rcrid.api`) are imported on first use, so ``import rcrid`` stays light.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("rcrid")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0+unknown"

#: public name -> module that defines it (loaded lazily by :func:`__getattr__`)
_API = {name: "rcrid.api" for name in (
    "FRF", "load_frf", "save_frf", "frf_from_system", "Identification", "identify",
    "Synthesis", "synthesize", "Discretization", "discretize", "generate_c", "build_fmus",
    "cosimulate", "rehearse", "load_study", "run_study",
)}

__all__ = ["__version__", *_API]


def __getattr__(name):
    if name in _API:
        import importlib

        value = getattr(importlib.import_module(_API[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'rcrid' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_API))
