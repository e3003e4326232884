"""rcrid: robust-control-relevant identification and robust control for motion systems."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("rcrid")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
