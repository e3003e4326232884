"""python-can ``virtual`` bus with a cheaper per-frame copy.

:class:`CopyVirtualBus` is python-can's ``virtual`` bus (same channel registry, so it talks
to plain ``virtual`` buses) whose ``send`` builds each receiver's copy directly instead of by
``copy.deepcopy``, and whose ``recv(0)`` takes a non-blocking fast path; the measurements and
the reasons are in its Notes.
"""

from __future__ import annotations

import queue
import time

import can
from can.interfaces.virtual import VirtualBus

__all__ = ["CopyVirtualBus"]


class CopyVirtualBus(VirtualBus):
    """VirtualBus whose ``send`` copies frames without ``deepcopy``.

    Notes
    -----
    :class:`can.interfaces.virtual.VirtualBus` ``send`` hands every receiver a
    ``copy.deepcopy`` of the message, which costs about 5 us per frame (the generic deepcopy
    machinery, memo dictionary and channel copy), about a third of a lock-step tick. Here
    ``send`` builds each receiver's copy directly (new :class:`can.Message`, new ``bytearray``
    payload): the receiver still gets an independent object, only faster. ``recv(0)`` pops the
    unbounded receive queue's deque without taking its lock; blocking receives go through
    ``queue.Queue.get`` as usual.
    """

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._check_if_open()
        timestamp = msg.timestamp if self.preserve_timestamps else time.time()
        all_sent = True
        for bus_queue in self.channel:
            if bus_queue is self.queue and not self.receive_own_messages:
                continue
            cp = can.Message(
                timestamp=timestamp, arbitration_id=msg.arbitration_id,
                is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                is_error_frame=msg.is_error_frame, channel=self.channel_id, dlc=msg.dlc,
                data=bytearray(msg.data), is_fd=msg.is_fd, is_rx=bus_queue is not self.queue,
                bitrate_switch=msg.bitrate_switch,
                error_state_indicator=msg.error_state_indicator)
            try:
                bus_queue.put(cp, block=True, timeout=timeout)
            except queue.Full:
                all_sent = False
        if not all_sent:
            raise can.CanOperationError("Could not send message to one or more recipients")

    def _recv_internal(self, timeout: float | None):
        if timeout == 0:
            # non-blocking: pop from the queue's deque directly (atomic in CPython; the
            # queue is unbounded, so no producer waits on "not full" and nothing needs a
            # notification)
            self._check_if_open()
            try:
                return self.queue.queue.popleft(), False
            except IndexError:
                return None, False
        return super()._recv_internal(timeout)
