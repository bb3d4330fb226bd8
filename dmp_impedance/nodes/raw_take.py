"""Taking queued messages of a subscription as CDR bytes, without a trip through the executor,
and with the publisher's GID.

rclpy has no public call for this: :func:`take_serialized` is the package's one use of the
private ``Subscription.handle.take_message(type, raw=True)`` (with the handle held, so it cannot
be destroyed under the call). fake_baxter's physics thread polls its joint commands with it,
and bag_recorder drains its queues (in a callback, and once more at close).

The message info rclpy 7.1.6 returns (from a take or to a callback that takes ``MessageInfo``)
holds ``source_timestamp``, ``received_timestamp``, ``publication_sequence_number`` and
``reception_sequence_number``, but **not** the publisher's GID, although rcl's
``rmw_message_info_t`` carries it (``publisher_gid``, the same 16 bytes as the graph's
``endpoint_gid``). :class:`GidTake` calls ``rcl_take_serialized_message`` through ctypes on the
subscription's rcl handle to get it: the same take, one more key in ``info``. Command ownership
(:mod:`dmp_impedance.ownership`) compares it with the owner's GID per message.
:class:`GidExecutor` is a SingleThreadedExecutor whose subscriptions marked with
:func:`use_gid_take` are taken that way, so their callbacks' ``info`` has ``publisher_gid`` too.
"""
from __future__ import annotations

import ctypes
import sys
from pathlib import Path
from typing import Any, Iterator

from rclpy.executors import SingleThreadedExecutor, await_or_execute
from rclpy.serialization import deserialize_message
from rclpy.subscription import Subscription

RCL_RET_SUBSCRIPTION_TAKE_FAILED = 401
_GID_SIZE = 16   # RMW_GID_STORAGE_SIZE in Jazzy


def take_serialized(sub: Subscription, limit: int | None = None) -> Iterator[tuple[bytes, dict[str, Any]]]:
    """Yield the messages queued on ``sub`` (oldest first) as ``(CDR bytes, info)`` until the
    queue is empty or ``limit`` were taken. ``info`` holds ``source_timestamp`` and
    ``received_timestamp`` [ns], as rclpy's raw callbacks get it."""
    handle = sub.handle
    msg_type = sub.msg_type
    taken = 0
    while limit is None or taken < limit:
        with handle:
            got = handle.take_message(msg_type, True)
        if got is None:
            return
        taken += 1
        yield got


# --------------------------------------------------------------------------- rcl through ctypes
class _Allocator(ctypes.Structure):
    _fields_ = [("allocate", ctypes.c_void_p), ("deallocate", ctypes.c_void_p),
                ("reallocate", ctypes.c_void_p), ("zero_allocate", ctypes.c_void_p), ("state", ctypes.c_void_p)]


class _Uint8Array(ctypes.Structure):            # rcutils_uint8_array_t = rcl_serialized_message_t
    _fields_ = [("buffer", ctypes.POINTER(ctypes.c_uint8)), ("buffer_length", ctypes.c_size_t),
                ("buffer_capacity", ctypes.c_size_t), ("allocator", _Allocator)]


class _Uint8ArrayHead(ctypes.Structure):        # the same struct's first fields, the buffer as an address
    _fields_ = [("buffer", ctypes.c_void_p), ("buffer_length", ctypes.c_size_t)]


class _Gid(ctypes.Structure):                   # rmw_gid_t (Jazzy: 16 bytes of data)
    _fields_ = [("implementation_identifier", ctypes.c_char_p), ("data", ctypes.c_uint8 * _GID_SIZE)]


class _MessageInfo(ctypes.Structure):           # rmw_message_info_t (Jazzy)
    _fields_ = [("source_timestamp", ctypes.c_int64), ("received_timestamp", ctypes.c_int64),
                ("publication_sequence_number", ctypes.c_uint64),
                ("reception_sequence_number", ctypes.c_uint64),
                ("publisher_gid", _Gid), ("from_intra_process", ctypes.c_bool)]


def _load(name: str) -> ctypes.CDLL | None:
    """rclpy's own copy of a ROS library (already loaded by rclpy; else next to the venv)."""
    for cand in (name, str(Path(sys.prefix) / "lib" / name)):
        try:
            return ctypes.CDLL(cand)
        except OSError:
            continue
    return None


_rcl_lib = _load("librcl.so")
_rcutils_lib = _load("librcutils.so")
#: librcl once more, for GidTake.drain's take without argtypes (a CDLL keeps one function object
#: per name, whose argtypes would be shared)
_rcl_raw_lib = _load("librcl.so")
_take_unchecked: Any = None
#: whether the per-message publisher GID is available (librcl and librcutils found)
GID_AVAILABLE = _rcl_lib is not None and _rcutils_lib is not None
_rcl: Any = _rcl_lib
_rcutils: Any = _rcutils_lib
if GID_AVAILABLE:
    _rcutils.rcutils_get_default_allocator.restype = _Allocator
    _rcutils.rcutils_uint8_array_init.argtypes = [ctypes.POINTER(_Uint8Array), ctypes.c_size_t,
                                                  ctypes.POINTER(_Allocator)]
    _rcutils.rcutils_uint8_array_fini.argtypes = [ctypes.POINTER(_Uint8Array)]
    _rcutils.rcutils_reset_error.argtypes = []
    _rcl.rcl_take_serialized_message.argtypes = [ctypes.c_void_p, ctypes.POINTER(_Uint8Array),
                                                 ctypes.POINTER(_MessageInfo), ctypes.c_void_p]
    _rcl.rcl_take_serialized_message.restype = ctypes.c_int
    # drain(): every argument a ctypes object (c_void_p, byref, byref, None), so no conversion by
    # argtypes per call (~0.4 us less per take here, 1 kHz)
    _take_unchecked = _rcl_raw_lib.rcl_take_serialized_message if _rcl_raw_lib is not None else None
    if _take_unchecked is not None:
        _take_unchecked.restype = ctypes.c_int


class GidTake:
    """Takes of one subscription as ``(CDR bytes, info)`` with ``info['publisher_gid']`` (bytes).

    One reusable serialized-message buffer (grown by rmw as needed); use it from one thread at a
    time. Raises RuntimeError if the libraries are missing (:data:`GID_AVAILABLE`)."""

    def __init__(self, sub: Subscription, capacity: int = 1024) -> None:
        if not GID_AVAILABLE:
            raise RuntimeError("librcl/librcutils not found: no per-message publisher GID")
        self.sub = sub
        self._alloc = _rcutils.rcutils_get_default_allocator()
        self._buf = _Uint8Array()
        if _rcutils.rcutils_uint8_array_init(ctypes.byref(self._buf), capacity, ctypes.byref(self._alloc)):
            raise RuntimeError("rcutils_uint8_array_init failed")
        self._info = _MessageInfo()
        self._buf_ref = ctypes.byref(self._buf)
        self._info_ref = ctypes.byref(self._info)
        # for :meth:`drain`: the 16 GID bytes inside the reused message info as a char array
        # (``.raw`` copies them out without a foreign-function call), and the buffer's address
        # and length as plain integers (no pointer object per message; rmw may reallocate the
        # buffer, so both are read after every take)
        self._gid = (ctypes.c_char * _GID_SIZE).from_address(
            ctypes.addressof(self._info) + _MessageInfo.publisher_gid.offset + _Gid.data.offset)
        self._head = _Uint8ArrayHead.from_address(ctypes.addressof(self._buf))
        #: for :meth:`drain`: the serialized buffer as a char array of its current address and
        #: length (``.raw`` copies the bytes out without a foreign-function call such as
        #: ``ctypes.string_at``); rebuilt whenever the take leaves another address or length
        self._view: Any = None
        self._view_at = (0, -1)

    def take(self) -> tuple[bytes, dict[str, Any]] | None:
        """The oldest queued message, or None if there is none."""
        handle = self.sub.handle
        with handle:
            rc = _rcl.rcl_take_serialized_message(handle.pointer, self._buf_ref, self._info_ref, None)
        if rc:
            if rc != RCL_RET_SUBSCRIPTION_TAKE_FAILED:
                _rcutils.rcutils_reset_error()
                raise RuntimeError(f"rcl_take_serialized_message failed: {rc}")
            return None
        i = self._info
        return ctypes.string_at(self._buf.buffer, self._buf.buffer_length), {
            "source_timestamp": i.source_timestamp, "received_timestamp": i.received_timestamp,
            "publication_sequence_number": i.publication_sequence_number,
            "reception_sequence_number": i.reception_sequence_number,
            "publisher_gid": bytes(i.publisher_gid.data)}

    def drain(self, out: list[tuple[int, bytes, bytes | None]]) -> int:
        """Append every queued message, oldest first, to ``out`` as ``(received_timestamp [ns],
        CDR bytes, publisher GID)``; returns how many. The same takes as :meth:`take` without a
        dict per message and with the subscription's handle held once for the whole queue (the
        1 kHz command stream of fake_baxter: ~10 messages per wake-up)."""
        handle = self.sub.handle
        take = _take_unchecked if _take_unchecked is not None else _rcl.rcl_take_serialized_message
        head, buf_ref, info, info_ref, gid = self._head, self._buf_ref, self._info, self._info_ref, self._gid
        append = out.append
        view, view_at = self._view, self._view_at
        n = 0
        try:
            with handle:
                ptr = ctypes.c_void_p(handle.pointer)
                while True:
                    rc = take(ptr, buf_ref, info_ref, None)
                    if rc:
                        if rc != RCL_RET_SUBSCRIPTION_TAKE_FAILED:
                            _rcutils.rcutils_reset_error()
                            raise RuntimeError(f"rcl_take_serialized_message failed: {rc}")
                        return n
                    at = (head.buffer, head.buffer_length)
                    if at != view_at:     # (the same address and length: the same bytes' place)
                        view_at = at
                        view = (ctypes.c_char * at[1]).from_address(at[0]) if at[1] else None
                    append((info.received_timestamp, view.raw if view is not None else b"", gid.raw))
                    n += 1
        finally:
            self._view, self._view_at = view, view_at

    def __iter__(self) -> Iterator[tuple[bytes, dict[str, Any]]]:
        """Every queued message, oldest first."""
        while (got := self.take()) is not None:
            yield got

    def close(self) -> None:
        if self._buf.buffer:
            _rcutils.rcutils_uint8_array_fini(self._buf_ref)


def use_gid_take(sub: Subscription) -> Subscription:
    """Mark ``sub`` so that a :class:`GidExecutor` takes it with :class:`GidTake` (its callback's
    message info then holds ``publisher_gid``). A no-op without the libraries."""
    if GID_AVAILABLE:
        sub._dmp_gid_take = GidTake(sub)  # type: ignore[attr-defined]  # noqa: SLF001
    return sub


class GidExecutor(SingleThreadedExecutor):
    """SingleThreadedExecutor that takes the subscriptions marked by :func:`use_gid_take` with
    the publisher's GID in the message info. Overrides rclpy 7.1.6's private
    ``Executor._take_subscription`` (same structure, another take)."""

    def _take_subscription(self, sub: Subscription) -> Any:
        taker: GidTake | None = getattr(sub, "_dmp_gid_take", None)
        if taker is None:
            return super()._take_subscription(sub)
        try:
            got = taker.take()
        except Exception:  # noqa: BLE001 - InvalidHandle (destroyed) or a failed take: skip it
            return None
        if got is None:
            return None
        raw, info = got
        msg = raw if sub.raw else deserialize_message(raw, sub.msg_type)
        args = (msg,) if sub._callback_type is Subscription.CallbackType.MessageOnly else (msg, info)  # noqa: SLF001

        async def _execute() -> None:
            await await_or_execute(sub.callback, *args)

        return _execute
