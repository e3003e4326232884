"""Reading user-supplied files safely: size limits, no unpickling, one clear error per problem.

Every input file rcrid reads (FRF data, controller files) goes through
:func:`check_input_file`, then :func:`read_npz` or :func:`read_text`. Each failure is one
:class:`rcrid.errors.InputError` (or the caller's subclass) naming the file and the problem
(listed in the Notes of :func:`check_input_file`); a ``MemoryError`` is reported with the
file and its size.
"""

from __future__ import annotations

from pathlib import Path

from rcrid.errors import InputError

__all__ = ["check_input_file", "read_npz", "read_text"]


def _mib(n: int) -> str:
    return f"{n / 2**20:.1f} MiB"


def check_input_file(path, what: str, *, max_bytes: int, reason: str = "",
                     error=InputError) -> int:
    """Refuse a path that is not a readable, non-empty regular file of at most ``max_bytes``.

    Returns the file size in bytes.

    Notes
    -----
    The problems reported, each as a one-line message naming the file: missing, a folder or
    device, empty, larger than the limit (checked before reading, with the reason for the
    limit), unreadable; and, by :func:`read_npz` and :func:`read_text`: not an ``.npz``
    archive, truncated, holding object arrays (never unpickled), binary data where text is
    expected, or text that is not UTF-8.
    """
    p = Path(path)
    if p.is_dir():
        raise error(f"{what} {p} is a folder, not a file")
    if not p.exists():
        raise error(f"{what} {p} does not exist")
    if not p.is_file():
        raise error(f"{what} {p} is not a regular file (a device or a pipe)")
    size = p.stat().st_size
    if size == 0:
        raise error(f"{what} {p} is empty")
    if size > max_bytes:
        why = f" ({reason})" if reason else ""
        raise error(f"{what} {p} has {_mib(size)}, more than the limit of "
                    f"{max_bytes / 2**20:.0f} MiB{why}; refused before reading")
    try:
        with open(p, "rb"):
            pass
    except OSError as exc:
        raise error(f"{what} {p} cannot be read ({exc.strerror or exc})") from None
    return size


def read_npz(path, what: str, *, max_bytes: int, reason: str = "", error=InputError) -> dict:
    """All arrays of an ``.npz`` file as a dict, read with ``allow_pickle=False``."""
    import numpy as np

    p = Path(path)
    size = check_input_file(p, what, max_bytes=max_bytes, reason=reason, error=error)

    def bad(exc):
        detail = str(exc) or "truncated"
        return error(f"{p}: not a readable .npz file ({type(exc).__name__}: {detail})")

    try:
        z = np.load(p, allow_pickle=False)
    except MemoryError:
        raise error(f"{p}: not enough memory to read the file ({_mib(size)})") from None
    except ValueError as exc:
        if "pickle" in str(exc):
            with open(p, "rb") as fh:
                pickled = fh.read(1) == b"\x80"
            raise error(f"{p}: not a readable .npz file ("
                        + ("a pickled Python object, not an archive of arrays; rcrid never "
                           "unpickles input files)" if pickled else "no zip signature)")) from None
        raise bad(exc) from None
    except Exception as exc:  # zipfile.BadZipFile, EOFError, OSError, ...
        raise bad(exc) from None
    if isinstance(z, np.ndarray):
        raise error(f"{p}: a single .npy array, not an .npz archive with named arrays")
    out = {}
    try:
        with z:
            for k in z.files:
                try:
                    out[k] = np.asarray(z[k])
                except ValueError as exc:
                    if "allow_pickle" in str(exc) or "Object arrays" in str(exc):
                        raise error(f"{p}: array '{k}' is an object array (pickled Python "
                                    "objects), which rcrid does not load; store numbers and "
                                    "strings only") from None
                    raise
    except InputError:
        raise
    except MemoryError:
        raise error(f"{p}: not enough memory to read the file ({_mib(size)})") from None
    except Exception as exc:  # a truncated or corrupted member
        raise bad(exc) from None
    return out


def read_text(path, what: str, *, max_bytes: int, reason: str = "", error=InputError) -> str:
    """The text of a UTF-8 file (a leading byte-order mark is dropped).

    Binary data (NUL bytes, or mostly non-text bytes in the first 8 KiB) and invalid UTF-8
    are refused with the offset of the first bad byte.
    """
    p = Path(path)
    size = check_input_file(p, what, max_bytes=max_bytes, reason=reason, error=error)
    try:
        raw = p.read_bytes()
    except MemoryError:
        raise error(f"{p}: not enough memory to read the file ({_mib(size)})") from None
    head = raw[:8192]
    ctrl = sum(1 for b in head if b < 9 or 13 < b < 32)
    if b"\x00" in head or ctrl > len(head) // 10:
        raise error(f"{p}: binary data, not a text {what} (control bytes in the first "
                    f"{len(head)} bytes)")
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise error(f"{p}: not UTF-8 text (invalid byte 0x{raw[exc.start]:02x} at offset "
                    f"{exc.start}); save the {what} as UTF-8") from None
