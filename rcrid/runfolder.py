"""Run folders: where every rcrid command that produces results writes them.

A :class:`RunFolder` checks its folder (refusing a non-empty one without ``force``) and takes
an exclusive lock on ``DIR/.rcrid.lock`` before it writes anything, then writes
``results.json``, ``manifest.json``, ``log.txt``, the study copies, ``figures/`` and
``artifacts/``; JSON files are written atomically. The layout, the lock and the JSON
schemas are documented in ``docs/results.md``.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import json
import logging
import os
import platform
import secrets
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from importlib import metadata
from pathlib import Path
from typing import Any

from rcrid import __version__
from rcrid.errors import RunFolderError
from rcrid.jsonable import to_jsonable

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX: run folders are not locked
    fcntl = None
from rcrid.logsetup import FILE_ONLY, attach_file, detach_file

__all__ = [
    "SCHEMA_VERSION",
    "MANIFEST_PACKAGES",
    "RunFolder",
    "check_output_dir",
    "package_versions",
    "write_json",
    "file_sha256",
]

log = logging.getLogger(__name__)

#: version of the results.json / manifest.json layout (docs/results.md)
SCHEMA_VERSION = 1
#: distributions whose versions go into manifest.json and results.json["versions"]
MANIFEST_PACKAGES = (
    "rcrid",
    "numpy",
    "scipy",
    "control",
    "slycot",
    "fmpy",
    "jinja2",
    "python-can",
    "cantools",
    "matplotlib",
    "tqdm",
)
#: the entries of a run folder that rcrid itself writes
LAYOUT_FILES = ("results.json", "manifest.json", "log.txt")
LAYOUT_DIRS = ("figures", "artifacts")
#: copies of the study's input files (FRF, plant, controller), so a run folder stands alone
INPUTS_DIR = "inputs"
#: the lock file of a run folder (held with fcntl.flock while a run writes into it)
LOCK_NAME = ".rcrid.lock"


def _now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def file_sha256(path: str | Path) -> str:
    """SHA-256 (hex) of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def package_versions(names: tuple[str, ...] = MANIFEST_PACKAGES) -> dict[str, str | None]:
    """Installed version of each distribution, ``None`` where it is not installed."""
    out: dict[str, str | None] = {}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def _platform_info() -> dict[str, Any]:
    return {
        "system": platform.system(),
        "release": platform.release(),
        "machine": platform.machine(),
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
    }


def _python_info() -> dict[str, Any]:
    return {
        "version": platform.python_version(),
        "implementation": platform.python_implementation(),
        "executable": sys.executable,
    }


def _git_info() -> dict[str, Any] | None:
    """Commit of the rcrid source tree when running from a git checkout, else None."""
    src = Path(__file__).resolve().parent.parent
    if not (src / ".git").exists():
        return None
    try:
        commit = subprocess.run(
            ["git", "-C", str(src), "rev-parse", "HEAD"],
            capture_output=True, text=True, timeout=5, check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(src), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True, text=True, timeout=5, check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return {"commit": commit, "dirty": bool(dirty)}


def write_json(path: str | Path, data: Any) -> None:
    """Write ``data`` as indented strict JSON, atomically (temporary file + rename).

    The file gets the permissions of a normally created file (``0666`` less the umask).
    """
    path = Path(path)
    text = json.dumps(to_jsonable(data), indent=2, sort_keys=False, allow_nan=False) + "\n"
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def _non_empty(p: Path) -> bool:
    """Whether the folder holds anything but the lock file."""
    try:
        return any(e.name != LOCK_NAME for e in p.iterdir())
    except OSError as exc:
        raise RunFolderError(f"cannot read output folder {str(p)!r}: {exc.strerror}") from exc


def _refuse_early(path: str | Path, force: bool) -> Path:
    """The checks that need no write: a file in the way, a folder in use or not empty."""
    p = Path(path).expanduser()
    if p.exists() and not p.is_dir():
        raise RunFolderError(f"output path {str(p)!r} exists and is not a folder")
    if p.is_dir():
        holder = _lock_holder(p)
        if holder is not None:
            raise _in_use(p, holder)
        if _non_empty(p) and not force:
            raise RunFolderError(
                f"output folder {str(p)!r} exists and is not empty; choose a new folder or "
                f"pass --force to write into it"
            )
    return p


def _probe(p: Path) -> None:
    try:
        fd, probe = tempfile.mkstemp(dir=p, prefix=".rcrid-write-probe-")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise RunFolderError(f"cannot write to output folder {str(p)!r}: {reason}") from exc


def _mkdir(p: Path) -> None:
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise RunFolderError(f"cannot write to output folder {str(p)!r}: {reason}") from exc


def check_output_dir(path: str | Path, force: bool = False) -> Path:
    """Make sure ``path`` can be used as a run folder, before any work starts.

    Creates the folder (and its parents) if needed and probes it for writing.

    Parameters
    ----------
    path : str or Path
        The output folder.
    force : bool
        Allow an existing non-empty folder (its files may be overwritten).

    Returns
    -------
    Path
        The folder.

    Raises
    ------
    RunFolderError
        The path is a file, the folder is not empty and ``force`` is false, another rcrid
        run holds its lock, or the folder cannot be created or written to.
    """
    p = _refuse_early(path, force)
    _mkdir(p)
    _probe(p)
    return p


# --------------------------------------------------------------------------------------------
# the run-folder lock
# --------------------------------------------------------------------------------------------
def _in_use(p: Path, holder: str) -> RunFolderError:
    who = f" (pid {holder})" if holder else ""
    return RunFolderError(
        f"output folder {str(p)!r} is in use by another rcrid run{who}; wait for it to end "
        f"or choose another folder"
    )


def _lock_holder(p: Path) -> str | None:
    """The pid text of the process holding the folder's lock, or None when it is free.

    Opens an existing lock file read-only and writes nothing.
    """
    lock = p / LOCK_NAME
    if fcntl is None:  # pragma: no cover
        return None
    try:
        fd = os.open(lock, os.O_RDONLY)
    except OSError:
        return None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return _read_pid(fd)
        except OSError:
            return None
        return None
    finally:
        os.close(fd)  # releases the probe's shared lock, if taken


def _read_pid(fd: int) -> str:
    try:
        text = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
    except OSError:
        return ""
    return text if text.isdigit() else ""


def _acquire_lock(p: Path) -> int:
    """Take the exclusive lock of run folder ``p``; return the lock file's descriptor."""
    try:
        fd = os.open(p / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise RunFolderError(f"cannot write to output folder {str(p)!r}: {reason}") from exc
    if fcntl is None:  # pragma: no cover
        log.warning("run folder %s is not locked (no fcntl on this platform)", p)
        return fd
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = _read_pid(fd)
        os.close(fd)
        raise _in_use(p, holder) from None
    except OSError as exc:  # a file system without locks: go on unlocked, say so
        log.warning("cannot lock run folder %s: %s", p, exc.strerror or exc)
    return fd


def _write_pid(fd: int) -> None:
    with contextlib.suppress(OSError):
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode("ascii"), 0)


@contextlib.contextmanager
def folder_lock(path: str | Path) -> Iterator[Path]:
    """Hold the run-folder lock of ``path`` (created if needed) for the ``with`` block.

    For commands that write into a folder without a :class:`RunFolder` (``rcrid sweep``):
    a concurrent run or sweep into the same folder then fails at once, naming this process.

    Raises
    ------
    RunFolderError
        Another rcrid process holds the lock, or the folder cannot be written to.
    """
    p = Path(path).expanduser()
    _mkdir(p)
    fd = _acquire_lock(p)
    try:
        _write_pid(fd)
        yield p
    finally:
        os.close(fd)


class RunFolder:
    """A run folder, used as a context manager around the work of one command.

    Parameters
    ----------
    path : str or Path
        Folder to write. Checked (and created) immediately, see :func:`check_output_dir`.
    force : bool
        Write into an existing non-empty folder.
    command : str
        Name of the producing command (``"demo"``, ``"run"``, ...), recorded in both JSON
        files.
    study : rcrid.study.Study, optional
        The study of the run: its hashes go into the manifest, and ``study.toml`` /
        ``study.json`` are written.
    argv : list of str, optional
        Command line, recorded in the manifest (default ``sys.argv``).

    Attributes
    ----------
    results : dict
        Written to results.json by :meth:`write_results` and on close. Stages add keys.
    manifest : dict
        Written to manifest.json on open and on close.

    Notes
    -----
    A run never writes into an existing non-empty folder unless ``force=True`` (``--force`` on
    the command line); with ``force`` it writes its files over the old ones and deletes
    nothing. The folder is checked (created and probed for writing) at construction, i.e.
    before any work starts.

    The exclusive lock on ``DIR/.rcrid.lock`` (``fcntl.flock``) is taken at construction,
    before anything is written into the folder, and held until :meth:`RunFolder.close`: a
    second run into the same folder fails at once with "in use by another rcrid run" and
    changes nothing. The operating system releases the lock when the process ends, also on
    SIGKILL; the lock file stays, and a folder holding only it counts as empty. JSON files are
    written atomically (temporary file and rename) with the permissions of any normal file
    (``0666`` less the umask).

    Examples
    --------
    >>> with RunFolder("runs/x", command="demo", study=study) as run:   # doctest: +SKIP
    ...     with run.stage("frf"):
    ...         save_frf(frf, run.artifact("frf_model.npz"))
    ...         run.add_artifact("frf_model", run.artifact("frf_model.npz"))
    ...     run.results["fbw_hz"] = study.design.fbw_hz
    """

    def __init__(
        self,
        path: str | Path,
        *,
        force: bool = False,
        command: str = "",
        study: Any = None,
        argv: list[str] | None = None,
    ):
        p = _refuse_early(path, force)
        _mkdir(p)
        # the lock comes before any write into the folder; the emptiness check is repeated
        # under it (another run may have filled the folder in the meantime)
        self._lock_fd: int | None = _acquire_lock(p)
        try:
            if not force and _non_empty(p):
                raise RunFolderError(
                    f"output folder {str(p)!r} exists and is not empty; choose a new folder "
                    f"or pass --force to write into it"
                )
            _probe(p)
        except BaseException:
            self._release()
            raise
        _write_pid(self._lock_fd)
        self.path = p
        self.command = command
        self.study = study
        self._t0: float | None = None
        self._log_handler: logging.Handler | None = None
        versions = package_versions()
        self.results: dict[str, Any] = {
            "schema_version": SCHEMA_VERSION,
            "command": command,
            "status": "running",
            "study": getattr(study, "name", None),
            "study_hash": study.hash() if study is not None else None,
            "stages": {},
            "artifacts": {},
            "versions": versions,
        }
        self.manifest: dict[str, Any] = {
            "schema_version": SCHEMA_VERSION,
            "rcrid_version": __version__,
            "command": command,
            "argv": list(sys.argv if argv is None else argv),
            "status": "running",
            "error": None,
            "start_time": None,
            "end_time": None,
            "duration_s": None,
            "study": self._study_info(study),
            "packages": versions,
            "python": _python_info(),
            "platform": _platform_info(),
            "git": _git_info(),
        }

    # -- paths -----------------------------------------------------------------------------
    @property
    def figures_dir(self) -> Path:
        return self.path / "figures"

    @property
    def artifacts_dir(self) -> Path:
        return self.path / "artifacts"

    def figure(self, name: str) -> Path:
        """Path of a figure file ``figures/name`` (parent folders created)."""
        return self._sub(self.figures_dir, name)

    def artifact(self, name: str) -> Path:
        """Path of an artifact ``artifacts/name`` (parent folders created)."""
        return self._sub(self.artifacts_dir, name)

    def _sub(self, root: Path, name: str) -> Path:
        p = (root / name).resolve()
        if root.resolve() not in p.parents:
            raise RunFolderError(f"{name!r} is not a path inside {str(root)!r}")
        p.parent.mkdir(parents=True, exist_ok=True)
        return p

    def relpath(self, path: str | Path) -> str:
        """``path`` relative to the run folder, with forward slashes."""
        return Path(os.path.relpath(Path(path).resolve(), self.path.resolve())).as_posix()

    def add_artifact(self, key: str, path: str | Path) -> str:
        """Record a produced file in ``results["artifacts"][key]`` (relative path)."""
        rel = self.relpath(path)
        if rel.startswith(".."):
            raise RunFolderError(f"artifact {str(path)!r} is outside the run folder")
        self.results["artifacts"][key] = rel
        return rel

    # -- life cycle ------------------------------------------------------------------------
    def __enter__(self) -> RunFolder:
        self.open()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(error=exc)

    def open(self) -> None:
        """Create the layout, attach the log file, write the initial JSON files."""
        for d in LAYOUT_DIRS:
            (self.path / d).mkdir(exist_ok=True)
        self._t0 = time.perf_counter()
        self.manifest["start_time"] = _now()
        self._log_handler = attach_file(self.path / "log.txt")
        log.info("run folder %s (command %s, rcrid %s)", self.path, self.command, __version__)
        if self.study is not None:
            self._write_study()
        write_json(self.path / "manifest.json", self.manifest)
        self.write_results()

    def close(self, error: BaseException | None = None) -> None:
        """Record the end time and status, write both JSON files, detach the log file.

        The status is ``"ok"``, or ``"failed"`` when ``error`` is given or a stage recorded
        by :meth:`stage` failed (even if the caller went on), or ``"interrupted"``.
        """
        failed_stages = [n for n, e in self.results["stages"].items()
                         if isinstance(e, dict) and e.get("status") == "failed"]
        if error is None:
            status = "failed" if failed_stages else "ok"
        else:
            status = "interrupted" if isinstance(error, KeyboardInterrupt) else "failed"
        self.results["status"] = status
        self.manifest["status"] = status
        if error is not None:
            message = ("interrupted" if status == "interrupted"
                       else f"{type(error).__name__}: {error}")
            self.manifest["error"] = message
            self.results["error"] = message
            log.error("run %s: %s", status, message, extra=FILE_ONLY)
        elif failed_stages:
            message = "stage(s) failed: " + ", ".join(failed_stages)
            self.manifest["error"] = message
            self.results["error"] = message
        self.manifest["end_time"] = _now()
        if self._t0 is not None:
            self.manifest["duration_s"] = round(time.perf_counter() - self._t0, 3)
        try:
            write_json(self.path / "manifest.json", self.manifest)
            self.write_results()
        finally:
            if self._log_handler is not None:
                detach_file(self._log_handler)
                self._log_handler = None
            self._release()

    def _release(self) -> None:
        """Release the run-folder lock (closing the descriptor releases the flock)."""
        fd, self._lock_fd = getattr(self, "_lock_fd", None), None
        if fd is not None:
            with contextlib.suppress(OSError):
                os.close(fd)

    def __del__(self):
        self._release()

    def write_results(self) -> None:
        """Write ``results`` to results.json now (atomically)."""
        write_json(self.path / "results.json", self.results)

    @contextlib.contextmanager
    def stage(self, name: str) -> Iterator[dict[str, Any]]:
        """Time and record one stage in ``results["stages"][name]``.

        The stage's entry gets ``status`` ("ok", "failed" or, on KeyboardInterrupt,
        "interrupted"), ``seconds`` and, on failure, ``error``; the exception propagates.
        results.json is rewritten after each stage, so finished stages stay recorded when a
        later one fails.
        """
        entry: dict[str, Any] = {"status": "running", "seconds": None}
        self.results["stages"][name] = entry
        t0 = time.perf_counter()
        log.info("stage %s: start", name)
        try:
            yield entry
        except KeyboardInterrupt:
            entry["status"] = "interrupted"
            log.warning("stage %s interrupted", name, extra=FILE_ONLY)
            raise
        except BaseException as exc:
            entry["status"] = "failed"
            entry["error"] = f"{type(exc).__name__}: {exc}"
            # the command prints the error once; the log file keeps the record
            log.error("stage %s failed: %s", name, entry["error"], extra=FILE_ONLY)
            raise
        else:
            entry["status"] = "ok"
        finally:
            entry["seconds"] = round(time.perf_counter() - t0, 3)
            log.info("stage %s: %s in %.3f s", name, entry["status"], entry["seconds"])
            self.write_results()

    # -- study -----------------------------------------------------------------------------
    @staticmethod
    def _study_info(study: Any) -> dict[str, Any] | None:
        if study is None:
            return None
        source = getattr(study, "source", None)
        info: dict[str, Any] = {
            "name": study.name,
            "path": str(Path(source).resolve()) if source else None,
            "file_sha256": None,
            "content_hash": study.hash(),
            "base_dir": str(study.base_dir) if hasattr(study, "base_dir") else None,
            "input_files": {},
        }
        if source and Path(source).is_file():
            info["file_sha256"] = file_sha256(source)
        files = study.input_files() if hasattr(study, "input_files") else {}
        for key, p in files.items():
            try:
                info["input_files"][key] = file_sha256(p) if p.is_file() else None
            except OSError:
                info["input_files"][key] = None
        return info

    def _write_study(self) -> None:
        source = getattr(self.study, "source", None)
        if source and Path(source).is_file():
            (self.path / "study.toml").write_bytes(Path(source).read_bytes())
        write_json(self.path / "study.json", self.study.to_dict())
        self._keep_inputs()

    def _keep_inputs(self) -> None:
        """Copy every input file of the study to ``DIR/inputs/<key>/<name>`` and record it
        in the manifest (``study.input_copies``): the study copy ``DIR/study.toml`` then
        resolves to them (:meth:`rcrid.study.Study.resolve`), so ``rcrid cosim DIR`` and
        reruns work on a folder received without the original files."""
        info = self.manifest.get("study")
        files = self.study.input_files() if hasattr(self.study, "input_files") else {}
        if not isinstance(info, dict) or not files:
            return
        originals = self.study.original_input_files()
        kept: dict[str, dict[str, str]] = {}
        for key, src in files.items():
            if not src.is_file():
                continue
            dst = self.path / INPUTS_DIR / key / src.name
            if src.resolve() != dst.resolve():  # a rerun of the folder reads its own copy
                dst.parent.mkdir(parents=True, exist_ok=True)
                tmp = dst.with_name(f".{dst.name}.{os.getpid()}.tmp")
                try:
                    shutil.copyfile(src, tmp)
                    os.replace(tmp, dst)
                except OSError as exc:
                    with contextlib.suppress(OSError):
                        os.unlink(tmp)
                    raise RunFolderError(f"cannot copy input file {key} = {str(src)!r} into "
                                         f"{str(dst.parent)!r}: {exc.strerror or exc}") from exc
            kept[key] = {"original": str(originals[key]), "copy": self.relpath(dst)}
        info["input_copies"] = kept
