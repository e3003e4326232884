"""A python-can bus over a TCP connection on 127.0.0.1 (two OS processes).

:class:`SocketBus` is a :class:`can.BusABC`, so the target emulator and the controller node
use it like the ``virtual`` or ``socketcan`` buses; one side is the ``server`` (one peer,
ephemeral port by default), the other the ``client``. Only ``127.0.0.1`` is accepted. TCP
delivers in order without loss, so faults come only from the peer or from a wrapping
:class:`rcrid.hil.faults.FaultyBus`; the wire format and the end of a connection are in the
Notes of :class:`SocketBus`.
"""

from __future__ import annotations

import select
import socket
import struct
import threading
import time
from collections import deque

import can

from rcrid.errors import HILError

__all__ = ["LOOPBACK", "SocketBus"]

LOOPBACK = "127.0.0.1"
_REC = struct.Struct("<IBBd")
_LEN = struct.Struct("<H")


def _parse(channel: str) -> tuple[str, int]:
    host, sep, port = str(channel).rpartition(":")
    if not sep:
        host, port = channel, "0"
    if host != LOOPBACK:
        raise HILError(f"socket transport is loopback only: use {LOOPBACK}:PORT, got {channel!r}")
    try:
        p = int(port)
    except ValueError as exc:
        raise HILError(f"bad port in socket channel {channel!r}") from exc
    if not 0 <= p <= 65535:
        raise HILError(f"port out of range in socket channel {channel!r}")
    return host, p


class SocketBus(can.BusABC):
    """python-can bus over TCP on 127.0.0.1 (wire format in the Notes).

    Parameters
    ----------
    channel : str
        ``"127.0.0.1:PORT"``; for the server, port 0 picks a free port (see :attr:`port`).
    role : {"server", "client"}
    connect_timeout : float
        Client: how long to retry connecting (s).

    Notes
    -----
    Wire format, one record per CAN frame (little-endian)::

        u16 n          number of bytes that follow (14 + len(data))
        u32 arbitration_id
        u8  flags      bit0 extended id, bit1 FD, bit2 bit-rate switch, bit3 remote,
                       bit4 error frame, bit5 error state indicator
        u8  len(data)  0..64
        f64 timestamp  sender's timestamp (s)
        data

    When the peer closes the connection (or dies), the next ``recv`` raises
    :class:`can.CanOperationError` once (a Notifier passes it to its listeners' ``on_error``),
    and :attr:`peer_closed` becomes true; later ``recv`` calls return ``None`` after their
    timeout and ``send`` raises.
    """

    def __init__(self, channel: str = f"{LOOPBACK}:0", role: str = "client",
                 connect_timeout: float = 10.0, **kwargs) -> None:
        host, port = _parse(channel)
        if role not in ("server", "client"):
            raise HILError(f"role must be 'server' or 'client', got {role!r}")
        self.role = role
        self._sock: socket.socket | None = None
        self._ls: socket.socket | None = None
        self._buf = bytearray()
        self._frames: deque[can.Message] = deque()
        self._send_lock = threading.Lock()
        self.peer_closed = False
        self._reported = False
        self.frames_sent = self.frames_received = 0
        if role == "server":
            ls = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            ls.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            ls.bind((host, port))
            ls.listen(1)
            self._ls = ls
            self.port = ls.getsockname()[1]
        else:
            deadline = time.monotonic() + connect_timeout
            while True:
                s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                try:
                    s.connect((host, port))
                    break
                except OSError as exc:
                    s.close()
                    if time.monotonic() > deadline:
                        raise HILError(f"cannot connect to {host}:{port}: {exc}") from exc
                    time.sleep(0.05)
            self._setup(s)
            self.port = port
        super().__init__(channel=channel, **kwargs)
        self.channel_info = f"tcp {host}:{self.port} ({role})"

    def _setup(self, s: socket.socket) -> None:
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._sock = s

    def accept(self, timeout: float = 30.0, check=None, poll_s: float = 0.05) -> None:
        """Server: wait for the one peer (s); raises HILError on timeout.

        ``check``, if given, is called every ``poll_s`` while waiting (e.g. to see whether
        the peer's process is still alive); whatever it raises ends the wait at once.
        """
        if self._ls is None:
            raise HILError("accept() is for the server side")
        end = time.monotonic() + timeout
        while True:
            if check is not None:
                check()
            rem = end - time.monotonic()
            if rem <= 0:
                raise HILError(f"no controller connected within {timeout:g} s")
            self._ls.settimeout(min(rem, poll_s) if check is not None else rem)
            try:
                conn, addr = self._ls.accept()
                break
            except TimeoutError:
                continue
        if addr[0] != LOOPBACK:  # pragma: no cover - bound to loopback
            conn.close()
            raise HILError(f"refused non-loopback peer {addr}")
        conn.settimeout(None)
        self._setup(conn)

    # BusABC ------------------------------------------------------------------
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._sock is None or self.peer_closed:
            raise can.CanOperationError("socket bus is not connected (peer closed?)")
        data = bytes(msg.data)
        flags = (msg.is_extended_id | msg.is_fd << 1 | msg.bitrate_switch << 2
                 | msg.is_remote_frame << 3 | msg.is_error_frame << 4
                 | msg.error_state_indicator << 5)
        rec = _REC.pack(msg.arbitration_id, flags, len(data), msg.timestamp) + data
        try:
            with self._send_lock:
                self._sock.sendall(_LEN.pack(len(rec)) + rec)
        except OSError as exc:
            self.peer_closed = True
            raise can.CanOperationError(f"socket send failed: {exc}") from exc
        self.frames_sent += 1

    def _parse_buffer(self) -> None:
        buf = self._buf
        pos = 0
        while len(buf) - pos >= 2:
            (n,) = _LEN.unpack_from(buf, pos)
            if len(buf) - pos - 2 < n:
                break
            fid, flags, dlen, ts = _REC.unpack_from(buf, pos + 2)
            start = pos + 2 + _REC.size
            self._frames.append(can.Message(
                timestamp=ts, arbitration_id=fid, is_extended_id=bool(flags & 1),
                is_fd=bool(flags & 2), bitrate_switch=bool(flags & 4),
                is_remote_frame=bool(flags & 8), is_error_frame=bool(flags & 16),
                error_state_indicator=bool(flags & 32), data=bytearray(buf[start:start + dlen]),
                is_rx=True, channel=self.channel_info, check=False))
            pos += 2 + n
        if pos:
            del buf[:pos]

    def _recv_internal(self, timeout: float | None):
        if self._frames:
            self.frames_received += 1
            return self._frames.popleft(), False
        if self.peer_closed or self._sock is None:
            if self.peer_closed and not self._reported:
                self._reported = True
                raise can.CanOperationError("socket bus: peer closed the connection")
            time.sleep(0.1 if timeout is None else timeout)
            return None, False
        try:
            ready, _, _ = select.select([self._sock], [], [], timeout)
        except (OSError, ValueError):
            ready = None
            self.peer_closed = True
        if ready:
            try:
                chunk = self._sock.recv(65536)
            except OSError:
                chunk = b""
            if not chunk:
                self.peer_closed = True
            else:
                self._buf += chunk
                self._parse_buffer()
        if self._frames:
            self.frames_received += 1
            return self._frames.popleft(), False
        if self.peer_closed and not self._reported:
            self._reported = True
            raise can.CanOperationError("socket bus: peer closed the connection")
        return None, False

    def shutdown(self) -> None:
        super().shutdown()
        for s in (self._sock, self._ls):
            if s is not None:
                try:
                    s.close()
                except OSError:  # pragma: no cover
                    pass
        self._sock = self._ls = None
