"""Serve a plant over the wire protocol (:mod:`magprobe.plants.wire`): ``magprobe serve``.

One client at a time on a TCP socket (localhost by default).  The server is the side
next to the coils, so it keeps the safety contract itself: it zeroes the currents when
the client disconnects, sends garbage, or (with ``watchdog``) stays silent longer than
the watchdog time.  A plant error (e.g. the twin's bead leaving the valid region) goes
back to the client as an error reply after zeroing the currents.
"""

from __future__ import annotations

import socket
import time

import numpy as np

from . import wire


def _handle(plant, op, payload):
    """Run one request on the plant → reply payload."""
    if op == wire.OPS["measure"]:
        return wire.pack_measurement(plant.measure())
    if op == wire.OPS["apply"]:
        u = np.frombuffer(payload, dtype="<f8")
        if u.size != plant.n_poles:
            raise ValueError(f"apply: expected {plant.n_poles} inputs, got {u.size}")
        plant.apply(u.astype(float))
        return b""
    if op == wire.OPS["advance"]:
        (dt,) = np.frombuffer(payload, dtype="<f8", count=1)
        plant.advance(float(dt))
        return b""
    if op == wire.OPS["zero"]:
        plant.zero_currents()
        return b""
    if op == wire.OPS["status"]:
        return wire.STATUS.pack(int(plant.n_poles), wire.DRIVE_CODES.get(plant.drive, 0),
                                float(plant.camera_period), float(getattr(plant, "t", np.nan)))
    raise ValueError(f"op: expected one of {sorted(wire.OP_NAMES)}, got {op}")


def _reply(conn, op, status, seq, payload):
    conn.sendall(wire.REPLY.pack(wire.MAGIC, wire.VERSION, op, status, seq, time.monotonic(),
                                 len(payload)) + payload)


def _session(conn, plant, watchdog):
    """Serve one client until it disconnects (currents zeroed on the way out)."""
    conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    conn.settimeout(watchdog)
    try:
        while True:
            try:
                head = wire.recv_exact(conn, wire.REQUEST.size)
            except TimeoutError:            # watchdog: a silent client → safe state
                plant.zero_currents()
                continue
            magic, version, op, seq, _t_sent, length = wire.REQUEST.unpack(head)
            if magic != wire.MAGIC or version != wire.VERSION or length > wire.MAX_PAYLOAD:
                raise ConnectionError(f"bad request header {head!r}")
            payload = wire.recv_exact(conn, length) if length else b""
            try:
                out, status = _handle(plant, op, payload), wire.OK
            except (ValueError, TypeError, RuntimeError, FloatingPointError) as exc:
                plant.zero_currents()
                out, status = f"{type(exc).__name__}: {exc}".encode(), wire.ERROR
            _reply(conn, op, status, seq, out)
    except (ConnectionError, OSError):
        pass
    finally:
        plant.zero_currents()
        conn.close()


def serve(plant, host="127.0.0.1", port=0, *, watchdog=None, once=False, ready=None):
    """Serve ``plant`` on ``host:port`` until interrupted (or after one client, ``once``).

    Parameters
    ----------
    plant : magprobe.plant.Plant
    host : str
        Interface to listen on (default loopback only).
    port : int
        TCP port; 0 picks a free one (passed to ``ready``).
    watchdog : float, s, optional
        Zero the currents when the client sends nothing for this long.
    once : bool
        Return after the first client disconnects.
    ready : callable(host, port), optional
        Called once the socket listens (``magprobe serve`` prints the address).
    """
    with socket.create_server((host, int(port))) as srv:
        h, p = srv.getsockname()[:2]
        if ready is not None:
            ready(h, p)
        while True:
            conn, _addr = srv.accept()
            _session(conn, plant, watchdog)
            if once:
                return


__all__ = ["serve"]
