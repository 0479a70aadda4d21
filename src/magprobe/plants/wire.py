"""The wire protocol of ``magprobe serve``: struct-packed messages over one TCP connection.

Why TCP + :mod:`struct`: the standard library only (no extra dependency), one small
request and one reply per plant call with ``TCP_NODELAY``, and a format a C or
LabVIEW driver on the other end can speak without a messaging library.

Every message is a fixed header followed by ``length`` payload bytes, little-endian::

    request  "<2sBBIdI"   magic b"MP", version 1, op, seq (uint32), t_sent (float64, s,
                          the client's monotonic clock), length
    reply    "<2sBBBIdI"  magic b"MP", version 1, op (echoed), status (0 ok, 1 error),
                          seq (echoed), t_server (float64, s, the server's monotonic clock
                          when the reply was packed), length

Operations and payloads (float64 ``d``, int64 ``q``; n = number of poles):

    op  name     request payload        reply payload
    1   measure  —                      "<dqqB" t, frame_index, flags, has (bit 0 emf,
                                        bit 1 truth), then float64 position (3), hall (n),
                                        currents (n), [emf (n)], [true position (3),
                                        flux (n), force (3)]
    2   apply    n float64 inputs       —
    3   advance  float64 dt, s          —
    4   zero     —                      —      (zero currents now)
    5   status   —                      "<IBdd" n_poles, drive (0 current, 1 hall),
                                        camera_period (s), plant time (s)

An error reply (status 1) carries a UTF-8 message; the client raises it as a
``RuntimeError``.  A reply whose ``seq`` differs from the request's is refused (a stale
reply after a timeout).
"""

from __future__ import annotations

import socket
import struct

import numpy as np

from ..plant import Measurement, Truth

MAGIC = b"MP"
VERSION = 1
REQUEST = struct.Struct("<2sBBIdI")
REPLY = struct.Struct("<2sBBBIdI")
MEASURE_HEAD = struct.Struct("<dqqB")
STATUS = struct.Struct("<IBdd")
OPS = {"measure": 1, "apply": 2, "advance": 3, "zero": 4, "status": 5}
OP_NAMES = {v: k for k, v in OPS.items()}
OK, ERROR = 0, 1
HAS_EMF, HAS_TRUTH = 1, 2
DRIVE_CODES = {"current": 0, "hall": 1}
MAX_PAYLOAD = 1 << 20


def recv_exact(sock: socket.socket, n: int) -> bytes:
    """Read exactly n bytes; ConnectionError when the peer closed the connection."""
    buf = bytearray(n)
    view = memoryview(buf)
    got = 0
    while got < n:
        r = sock.recv_into(view[got:], n - got)
        if r == 0:
            raise ConnectionError("the connection was closed by the peer")
        got += r
    return bytes(buf)


def pack_measurement(m: Measurement) -> bytes:
    """Reply payload of ``measure``."""
    has = (HAS_EMF if m.emf is not None else 0) | (HAS_TRUTH if m.truth is not None else 0)
    parts = [m.position, m.hall_voltages, m.currents]
    if m.emf is not None:
        parts.append(m.emf)
    if m.truth is not None:
        parts += [m.truth.position, m.truth.flux, m.truth.force]
    body = np.concatenate([np.asarray(p, dtype="<f8").ravel() for p in parts])
    return MEASURE_HEAD.pack(float(m.t), int(m.frame_index), int(m.flags), has) + \
        body.tobytes()


def unpack_measurement(payload: bytes, n_poles: int) -> Measurement:
    """Inverse of :func:`pack_measurement`."""
    t, frame, flags, has = MEASURE_HEAD.unpack_from(payload)
    v = np.frombuffer(payload, dtype="<f8", offset=MEASURE_HEAD.size).astype(float)
    n = n_poles
    expect = 3 + 2 * n + (n if has & HAS_EMF else 0) + (6 + n if has & HAS_TRUTH else 0)
    if v.size != expect:
        raise ConnectionError(f"measure: expected {expect} values for {n} poles, got "
                              f"{v.size}")
    pos, hall, cur = v[:3], v[3:3 + n], v[3 + n:3 + 2 * n]
    i = 3 + 2 * n
    emf = None
    if has & HAS_EMF:
        emf, i = v[i:i + n], i + n
    truth = None
    if has & HAS_TRUTH:
        truth = Truth(position=v[i:i + 3], flux=v[i + 3:i + 3 + n],
                      force=v[i + 3 + n:i + 6 + n])
    return Measurement(t=t, position=pos, hall_voltages=hall, currents=cur, flags=flags,
                       frame_index=frame, emf=emf, truth=truth)


__all__ = ["DRIVE_CODES", "ERROR", "MAGIC", "OK", "OPS", "OP_NAMES", "REPLY", "REQUEST",
           "STATUS", "VERSION", "pack_measurement", "recv_exact", "unpack_measurement"]
