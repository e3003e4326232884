"""Stage cache files that hold data only: one ``.npz`` per stage, arrays plus a JSON document.

A cache file is read with ``numpy.load(..., allow_pickle=False)``; its member ``__doc__`` is
UTF-8 JSON that describes the payload, and every larger array is a member of its own.
Nothing in the file can name a function or run code, and every file carries an HMAC under a
per-user key (:func:`key_file`): a file that is not in this format, or not written under
this user's key, is refused and the stage recomputed, never executed. What the encoding
covers is in the Notes of :func:`write_cache`.
"""

from __future__ import annotations

import base64
import contextlib
import dataclasses
import enum
import hashlib
import hmac
import importlib
import json
import os
import re
import secrets
import zipfile
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np

__all__ = ["CacheEncodeError", "CacheRefused", "CacheKeyError", "write_cache", "read_cache",
           "key_file", "FORMAT", "VERSION"]

FORMAT = "rcrid-stage-cache"
VERSION = 1
#: arrays with at most this many elements are written inline in the JSON document
INLINE_MAX = 64
#: top-level packages whose classes a cache file may name (rcrid.codegen and rcrid.hil are
#: inside it; top-level ``codegen`` or ``hil`` packages are somebody else's)
TRUSTED_PACKAGES = ("rcrid",)

_MEMBER_RE = re.compile(r"^a[0-9]{1,9}$")
_MODULE_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*$")
_IDENT_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_ARRAY_KINDS = "biufcUS"
_CAN_FIELDS = ("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame",
               "is_error_frame", "channel", "dlc", "is_fd", "is_rx", "bitrate_switch",
               "error_state_indicator")


class CacheEncodeError(TypeError):
    """A payload holds something the cache format cannot store (the stage is not cached)."""


class CacheRefused(ValueError):
    """A cache file is not a valid rcrid cache file (it is ignored and recomputed)."""


class CacheKeyError(OSError):
    """The per-user cache key cannot be created or read (nothing is cached)."""


# --------------------------------------------------------------------------------------------
# the per-user key
# --------------------------------------------------------------------------------------------
def key_file() -> Path:
    """Where the per-user cache key lives (see the module notes).

    Notes
    -----
    Data only is not enough for a run folder received from someone else: a cached payload
    names files of the folder, such as the FMUs a later stage loads and runs. Every cache file
    therefore carries an HMAC-SHA256 over its document and arrays under a per-user key that
    lives outside any run folder (``$RCRID_CACHE_KEY_FILE``, default
    ``$XDG_CONFIG_HOME/rcrid/cache-key`` or ``~/.config/rcrid/cache-key``, created on first use
    with mode 0600). A file written under another key (another user, another machine) is
    refused like a corrupt one, so the stages are recomputed and their files written anew; a
    folder moved or copied by the same user keeps its cache. When the key cannot be created or
    read, nothing is cached (a warning says why).
    """
    env = os.environ.get("RCRID_CACHE_KEY_FILE", "").strip()
    if env:
        return Path(env).expanduser()
    base = os.environ.get("XDG_CONFIG_HOME", "").strip()
    root = Path(base).expanduser() if base else Path.home() / ".config"
    return root / "rcrid" / "cache-key"


def _user_key() -> bytes:
    path = key_file()
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        data = b""
    except OSError as exc:
        raise CacheKeyError(f"cannot read the cache key {path}: {exc.strerror or exc}") from None
    if not data:
        try:
            path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
            # written in full under a temporary name, then linked into place: a reader never
            # sees a partial key, and of two processes making it at once one key wins
            tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}")
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
            try:
                with os.fdopen(fd, "wb") as fh:
                    fh.write(secrets.token_hex(32).encode("ascii"))
                with contextlib.suppress(FileExistsError):  # another process made it first
                    os.link(tmp, path)
            finally:
                with contextlib.suppress(OSError):
                    os.unlink(tmp)
        except OSError as exc:
            raise CacheKeyError(f"cannot create the cache key {path}: "
                                f"{exc.strerror or exc}") from None
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise CacheKeyError(f"cannot read the cache key {path}: "
                                f"{exc.strerror or exc}") from None
    data = data.strip()
    if len(data) < 32:
        raise CacheKeyError(f"the cache key {path} is too short; delete it to make a new one")
    return data


def _mac(key: bytes, members: dict[str, np.ndarray]) -> str:
    h = hmac.new(key, digestmod=hashlib.sha256)
    for name in sorted(members):
        a = _contiguous(members[name])
        head = f"{name}|{a.dtype.str}|{list(a.shape)}|{a.nbytes}|".encode()
        h.update(hashlib.sha256(head).digest())
        h.update(a.tobytes())
    return h.hexdigest()


# --------------------------------------------------------------------------------------------
# encoding
# --------------------------------------------------------------------------------------------
class _Encoder:
    def __init__(self, root: Path):
        self.root = root.resolve()
        self.prefix = str(self.root) + os.sep
        self.arrays: dict[str, np.ndarray] = {}
        self._active: set[int] = set()

    def _rel(self, text: str) -> str | None:
        if text == str(self.root):
            return "."
        if text.startswith(self.prefix):
            return PurePosixPath(*Path(text[len(self.prefix):]).parts).as_posix()
        return None

    def enc(self, o: Any) -> Any:
        if o is None or isinstance(o, bool):
            return o
        if isinstance(o, enum.Enum):
            return {"__t": "enum", "cls": self._cls_name(type(o)), "v": self.enc(o.value)}
        if isinstance(o, np.generic):
            return self._scalar(o)
        if isinstance(o, int):
            return int(o)
        if isinstance(o, float):
            return float(o)
        if isinstance(o, str):
            rel = self._rel(o) if os.path.isabs(o) else None
            return {"__t": "rstr", "v": rel} if rel is not None else str(o)
        if isinstance(o, complex):
            return {"__t": "complex", "v": [o.real, o.imag]}
        if isinstance(o, bytes | bytearray):
            return {"__t": type(o).__name__, "v": base64.b64encode(bytes(o)).decode("ascii")}
        if isinstance(o, Path):
            p = o if o.is_absolute() else None
            rel = self._rel(str(p)) if p is not None else None
            if rel is not None:
                return {"__t": "path", "rel": rel}
            return {"__t": "path", "abs": str(o)}
        if isinstance(o, np.ndarray):
            return self._array(o)
        key = id(o)
        if key in self._active:
            raise CacheEncodeError(f"a {type(o).__name__} refers to itself")
        self._active.add(key)
        try:
            return self._container(o)
        finally:
            self._active.discard(key)

    def _container(self, o: Any) -> Any:
        if isinstance(o, list):
            return [self.enc(v) for v in o]
        if isinstance(o, tuple) and type(o) is tuple:
            return {"__t": "tuple", "v": [self.enc(v) for v in o]}
        if isinstance(o, set | frozenset):
            return {"__t": type(o).__name__, "v": [self.enc(v) for v in o]}
        if isinstance(o, dict) and type(o) is dict:
            if all(isinstance(k, str) for k in o) and "__t" not in o:
                return {k: self.enc(v) for k, v in o.items()}
            return {"__t": "dict", "v": [[self.enc(k), self.enc(v)] for k, v in o.items()]}
        import control

        if isinstance(o, control.StateSpace):
            return {"__t": "ss", "A": self._array(np.asarray(o.A)),
                    "B": self._array(np.asarray(o.B)), "C": self._array(np.asarray(o.C)),
                    "D": self._array(np.asarray(o.D)), "dt": self.enc(o.dt),
                    "inputs": list(o.input_labels), "outputs": list(o.output_labels),
                    "name": o.name}
        if type(o).__module__.split(".")[0] == "can" and type(o).__name__ == "Message":
            doc = {f: self.enc(getattr(o, f)) for f in _CAN_FIELDS}
            doc["data"] = base64.b64encode(bytes(o.data)).decode("ascii")
            return {"__t": "can", "v": doc}
        cls = type(o)
        if cls.__module__.split(".")[0] in TRUSTED_PACKAGES and not _has_finalizer(cls):
            if not dataclasses.is_dataclass(cls) and not hasattr(o, "__dict__"):
                raise CacheEncodeError(f"cannot cache a {cls.__qualname__} (no attributes)")
            return {"__t": "obj", "cls": self._cls_name(cls), "v": self._state(o)}
        raise CacheEncodeError(f"cannot cache a {cls.__module__}.{cls.__qualname__}")

    def _state(self, o: Any) -> dict:
        state: dict[str, Any] = {}
        if hasattr(o, "__dict__"):
            state.update(vars(o))
        for klass in type(o).__mro__:
            for name in getattr(klass, "__slots__", ()):
                if name not in ("__dict__", "__weakref__") and hasattr(o, name):
                    state[name] = getattr(o, name)
        return {k: self.enc(v) for k, v in state.items()}

    @staticmethod
    def _cls_name(cls: type) -> str:
        if "<" in cls.__qualname__:
            raise CacheEncodeError(f"cannot cache an instance of the local class "
                                   f"{cls.__qualname__}")
        return f"{cls.__module__}:{cls.__qualname__}"

    def _scalar(self, o: np.generic) -> dict:
        dt = o.dtype
        if dt.kind not in _ARRAY_KINDS:
            raise CacheEncodeError(f"cannot cache a numpy {dt} scalar")
        v = o.item()
        if isinstance(v, complex):
            v = [v.real, v.imag]
        elif isinstance(v, bytes):
            v = base64.b64encode(v).decode("ascii")
        return {"__t": "npscalar", "dtype": dt.str, "v": v}

    def _array(self, a: np.ndarray) -> dict:
        if a.dtype.kind not in _ARRAY_KINDS or a.dtype.fields is not None:
            raise CacheEncodeError(f"cannot cache an array of dtype {a.dtype}")
        if a.size <= INLINE_MAX and a.dtype.kind in "biufc":
            flat = a.ravel().tolist()
            if a.dtype.kind == "c":
                flat = [[z.real, z.imag] for z in flat]
            return {"__t": "nd", "dtype": a.dtype.str, "shape": list(a.shape), "v": flat}
        name = f"a{len(self.arrays)}"
        self.arrays[name] = _contiguous(a)
        return {"__t": "nd", "dtype": a.dtype.str, "shape": list(a.shape), "ref": name}


# --------------------------------------------------------------------------------------------
# decoding
# --------------------------------------------------------------------------------------------
class _Decoder:
    def __init__(self, root: Path, members):
        self.root = root.resolve()
        self.members = members
        self.referenced: list[Path] = []

    def dec(self, o: Any) -> Any:
        if o is None or isinstance(o, bool | int | float | str):
            return o
        if isinstance(o, list):
            return [self.dec(v) for v in o]
        if not isinstance(o, dict):
            raise CacheRefused(f"unexpected JSON value {type(o).__name__}")
        t = o.get("__t")
        if t is None:
            return {k: self.dec(v) for k, v in o.items()}
        handler = getattr(self, f"_t_{t}", None) if isinstance(t, str) else None
        if handler is None:
            raise CacheRefused(f"unknown tag {t!r}")
        return handler(o)

    # containers and scalars
    def _t_tuple(self, o):
        return tuple(self.dec(v) for v in self._list(o))

    def _t_set(self, o):
        return {self.dec(v) for v in self._list(o)}

    def _t_frozenset(self, o):
        return frozenset(self.dec(v) for v in self._list(o))

    def _t_dict(self, o):
        out = {}
        for pair in self._list(o):
            if not isinstance(pair, list) or len(pair) != 2:
                raise CacheRefused("malformed dict entry")
            out[self.dec(pair[0])] = self.dec(pair[1])
        return out

    def _t_complex(self, o):
        re_, im = self._pair(o["v"])
        return complex(re_, im)

    def _t_bytes(self, o):
        return base64.b64decode(self._str(o["v"]), validate=True)

    def _t_bytearray(self, o):
        return bytearray(self._t_bytes(o))

    def _t_npscalar(self, o):
        dt = self._dtype(o["dtype"])
        v = o["v"]
        if dt.kind == "c":
            v = complex(*self._pair(v))
        elif dt.kind == "S":
            v = base64.b64decode(self._str(v), validate=True)
        return np.array(v, dtype=dt)[()]

    def _t_nd(self, o):
        dt = self._dtype(o["dtype"])
        shape = o["shape"]
        if not isinstance(shape, list) or not all(isinstance(n, int) and n >= 0 for n in shape):
            raise CacheRefused("malformed array shape")
        if "ref" in o:
            name = self._str(o["ref"])
            if not _MEMBER_RE.match(name) or name not in self.members:
                raise CacheRefused(f"missing array member {name!r}")
            a = self.members[name]
            if a.dtype != dt or list(a.shape) != shape:
                raise CacheRefused(f"array member {name!r} does not match its description")
            return a
        flat = self._list(o)
        if dt.kind == "c":
            flat = [complex(*self._pair(z)) for z in flat]
        a = np.array(flat, dtype=dt)
        if a.size != int(np.prod(shape, dtype=np.int64)):
            raise CacheRefused("inline array does not match its shape")
        return a.reshape(shape)

    # paths
    def _t_path(self, o):
        if "rel" in o:
            p = self._inside(self._str(o["rel"]))
            self.referenced.append(p)  # a file a later stage may use: it must still exist
            return p
        return Path(self._str(o["abs"]))

    def _t_rstr(self, o):
        return str(self._inside(self._str(o["v"])))

    def _inside(self, rel: str) -> Path:
        parts = PurePosixPath(rel).parts
        if rel.startswith("/") or ".." in parts or "\\" in rel:
            raise CacheRefused(f"path {rel!r} leaves the run folder")
        return self.root.joinpath(*parts) if rel != "." else self.root

    # objects
    def _t_ss(self, o):
        import control

        arrays = [self._t_nd(self._dict(o[k])) for k in "ABCD"]
        for a in arrays:
            if a.dtype.kind not in "fc" or a.ndim != 2:
                raise CacheRefused("malformed state-space matrices")
        dt = self.dec(o["dt"])
        if not (dt is None or isinstance(dt, bool | int | float)):
            raise CacheRefused("malformed sample time")
        return control.ss(*arrays, dt, inputs=self._strs(o["inputs"]),
                          outputs=self._strs(o["outputs"]), name=self._str(o["name"]))

    def _t_can(self, o):
        import can

        v = self._dict(o["v"])
        kw = {f: self.dec(v[f]) for f in _CAN_FIELDS}
        for f, val in kw.items():
            if not (val is None or isinstance(val, bool | int | float | str)):
                raise CacheRefused(f"malformed CAN message field {f}")
        return can.Message(data=base64.b64decode(self._str(v["data"]), validate=True), **kw)

    def _t_enum(self, o):
        cls = self._class(o["cls"])
        if not issubclass(cls, enum.Enum):
            raise CacheRefused(f"{o['cls']} is not an enumeration")
        return cls(self.dec(o["v"]))

    def _t_obj(self, o):
        cls = self._class(o["cls"])
        if issubclass(cls, BaseException | enum.Enum):
            raise CacheRefused(f"{o['cls']} cannot be rebuilt from a cache file")
        state = self._dict(o["v"])
        try:
            obj = object.__new__(cls)
        except TypeError as exc:
            raise CacheRefused(f"{o['cls']} cannot be rebuilt: {exc}") from None
        has_dict = hasattr(obj, "__dict__")
        for k, v in state.items():
            if not _IDENT_RE.match(k) or (k.startswith("__") and k.endswith("__")):
                raise CacheRefused(f"attribute name {k!r} refused")
            val = self.dec(v)
            if has_dict and not _is_slot(cls, k):
                obj.__dict__[k] = val
            else:
                object.__setattr__(obj, k, val)
        return obj

    def _class(self, name: Any) -> type:
        name = self._str(name)
        module, _, qual = name.partition(":")
        if (not _MODULE_RE.match(module) or module.split(".")[0] not in TRUSTED_PACKAGES
                or "__main__" in module.split(".") or not qual):
            raise CacheRefused(f"class {name!r} is not one of rcrid's")
        try:
            obj: Any = importlib.import_module(module)
        except ImportError as exc:
            raise CacheRefused(f"class {name!r}: {exc}") from None
        for part in qual.split("."):
            if not _IDENT_RE.match(part) or part.startswith("__"):
                raise CacheRefused(f"class {name!r} is not one of rcrid's")
            obj = getattr(obj, part, None)
        if not isinstance(obj, type) or obj.__module__.split(".")[0] not in TRUSTED_PACKAGES:
            raise CacheRefused(f"{name!r} is not a class of rcrid's")
        if _has_finalizer(obj):
            raise CacheRefused(f"{name!r} has a finalizer and is never rebuilt from a file")
        return obj

    # plain checks
    @staticmethod
    def _list(o) -> list:
        v = o.get("v")
        if not isinstance(v, list):
            raise CacheRefused("expected a list")
        return v

    @staticmethod
    def _dict(v) -> dict:
        if not isinstance(v, dict):
            raise CacheRefused("expected an object")
        return v

    @staticmethod
    def _str(v) -> str:
        if not isinstance(v, str):
            raise CacheRefused("expected a string")
        return v

    def _strs(self, v) -> list[str]:
        if not isinstance(v, list):
            raise CacheRefused("expected a list of strings")
        return [self._str(s) for s in v]

    @staticmethod
    def _pair(v) -> tuple[float, float]:
        if (not isinstance(v, list) or len(v) != 2
                or not all(isinstance(x, int | float) and not isinstance(x, bool) for x in v)):
            raise CacheRefused("malformed complex number")
        return float(v[0]), float(v[1])

    @staticmethod
    def _dtype(s) -> np.dtype:
        if not isinstance(s, str) or len(s) > 8:
            raise CacheRefused("malformed dtype")
        try:
            dt = np.dtype(s)
        except TypeError:
            raise CacheRefused(f"unknown dtype {s!r}") from None
        if dt.kind not in _ARRAY_KINDS or dt.hasobject or dt.fields is not None:
            raise CacheRefused(f"dtype {s!r} refused")
        return dt


def _contiguous(a: np.ndarray) -> np.ndarray:
    """``a`` in C order with its shape kept (``np.ascontiguousarray`` makes 0-d arrays 1-d)."""
    return a if a.flags.c_contiguous else a.copy(order="C")


def _has_finalizer(cls: type) -> bool:
    return any("__del__" in vars(k) for k in cls.__mro__ if k is not object)


def _is_slot(cls: type, name: str) -> bool:
    return any(name in getattr(k, "__slots__", ()) for k in cls.__mro__)


# --------------------------------------------------------------------------------------------
# files
# --------------------------------------------------------------------------------------------
def write_cache(path: str | Path, key: str, payload: Any, root: str | Path) -> None:
    """Write ``payload`` under ``key`` to the cache file ``path`` (atomically).

    Parameters
    ----------
    path : str or Path
        The ``.npz`` file to write; its folder is created.
    key : str
        The stage's cache key; :func:`read_cache` returns the payload only for this key.
    payload : object
        The stage payload.
    root : str or Path
        The run folder: paths inside it are stored relative to it.

    Raises
    ------
    CacheEncodeError
        The payload holds something the format cannot store; nothing is written.
    CacheKeyError
        The per-user key cannot be created or read; nothing is written.

    Notes
    -----
    What the encoding covers, and how:

    * JSON values (None, bool, int, float including NaN/inf, str, lists, str-keyed dicts) as
      they are; tuples, sets, dicts with other keys, complex numbers, bytes and numpy scalars
      as tagged JSON objects (``{"__t": "tuple", "v": [...]}``);
    * numpy arrays of booleans, numbers or strings: up to ``INLINE_MAX`` elements inline in
      the JSON, larger ones as members of the ``.npz`` (``allow_pickle=False`` refuses object
      arrays on both sides);
    * python-control ``StateSpace`` objects as their matrices, sample time, signal names and
      name; ``can.Message`` as its fields;
    * instances of classes defined in rcrid's packages (``rcrid``, ``rcrid.codegen``,
      ``rcrid.hil``) as the class name and their attributes; on reading, the class is looked up
      in those packages only and the instance is rebuilt by setting its attributes (no
      constructor, no ``__setstate__``); only dataclasses, and classes without ``__del__``, are
      rebuilt, so no finalizer ever runs on data read from a file;
    * paths and strings that point into the run folder as paths relative to it, so that a run
      folder can be moved or copied and its cache stays valid; a relative path that would
      leave the folder is refused.

    Anything else (a function, an open file, a third-party object) raises
    :class:`CacheEncodeError`: the stage is then simply not cached.
    """
    path = Path(path)
    enc = _Encoder(Path(root))
    doc = {"format": FORMAT, "version": VERSION, "key": key, "payload": enc.enc(payload)}
    text = json.dumps(doc, separators=(",", ":"), allow_nan=True).encode("utf-8")
    members = dict(enc.arrays)
    members["__doc__"] = np.frombuffer(text, dtype=np.uint8)
    members["__mac__"] = np.frombuffer(_mac(_user_key(), members).encode("ascii"),
                                       dtype=np.uint8)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    # os.open with 0o666: the file gets the permissions of any normal file (umask applies)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **members)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def read_cache(path: str | Path, key: str, root: str | Path) -> Any:
    """The payload stored in ``path`` under ``key``, or None when the key differs.

    Paths stored relative to the run folder are resolved against ``root`` (the folder as it
    is now, wherever it was when the file was written).

    Raises
    ------
    CacheRefused
        The file is not a valid cache file of this format (including a pickle, an object
        array, a class outside rcrid's packages, a path leaving the run folder), was not
        written under this user's key, or refers to a file of the run folder that no longer
        exists.
    """
    path = Path(path)
    try:
        with path.open("rb") as fh:
            magic = fh.read(4)
        if magic != b"PK\x03\x04":
            raise CacheRefused("not an npz archive")
        with zipfile.ZipFile(path) as zf:
            # rcrid writes members uncompressed: a compressed member (a possible zip bomb)
            # is refused before anything is read into memory
            if any(i.compress_type != zipfile.ZIP_STORED for i in zf.infolist()):
                raise CacheRefused("compressed members (rcrid writes none)")
        with np.load(path, allow_pickle=False) as z:
            if (not isinstance(z, np.lib.npyio.NpzFile) or "__doc__" not in z.files
                    or "__mac__" not in z.files):
                raise CacheRefused("no cache document in the archive")
            members = _Members(z)
            arrays = {n: members[n] for n in z.files if n != "__mac__"}
            raw, mac = arrays["__doc__"], members["__mac__"]
            if raw.dtype != np.uint8 or raw.ndim != 1 or mac.dtype != np.uint8:
                raise CacheRefused("malformed cache document")
            try:
                key_bytes = _user_key()
            except CacheKeyError as exc:
                raise CacheRefused(str(exc)) from None
            if not hmac.compare_digest(mac.tobytes(), _mac(key_bytes, arrays).encode("ascii")):
                raise CacheRefused("not written under this user's cache key (written by "
                                   "someone else, or altered)")
            doc = json.loads(raw.tobytes().decode("utf-8"))
            if (not isinstance(doc, dict) or doc.get("format") != FORMAT
                    or doc.get("version") != VERSION):
                raise CacheRefused("not an rcrid stage cache of this version")
            if doc.get("key") != key:
                return None
            dec = _Decoder(Path(root), arrays)
            payload = dec.dec(doc.get("payload"))
    except CacheRefused:
        raise
    except Exception as exc:  # whatever else a malformed file provokes: refused, not raised
        raise CacheRefused(f"{type(exc).__name__}: {exc}") from None
    missing = [p for p in dec.referenced if not p.exists()]
    if missing:
        raise CacheRefused(f"refers to {missing[0]}, which no longer exists")
    return payload


class _Members:
    """Lazy, checked access to the arrays of an open npz (pickles refused by numpy)."""

    def __init__(self, z):
        self.z = z
        self.names = set(z.files)

    def __contains__(self, name: str) -> bool:
        return name in self.names

    def __getitem__(self, name: str) -> np.ndarray:
        a = self.z[name]
        if not isinstance(a, np.ndarray) or a.dtype.hasobject:
            raise CacheRefused(f"array member {name!r} refused")
        return a
