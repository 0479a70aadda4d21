"""A plant in another process: :class:`RemotePlant` speaks the wire protocol of
:mod:`magprobe.plants.wire` to ``magprobe serve`` (or a hardware driver's server).

Failures surface as the loop's plant errors: no reply within ``timeout`` →
:class:`PlantTimeout` (a ``TimeoutError``), a closed or reset connection →
:class:`PlantConnectionLost` (a ``ConnectionError``), an error reply → ``RuntimeError``
with the server's message.  After a timeout or a lost connection the client is broken:
every later call raises at once (a late reply can never be taken for a new one), so
``run_loop`` stops in the sample it happened, flagged ``PLANT_TIMEOUT | STOPPED``.
"""

from __future__ import annotations

import socket
import time

import numpy as np

from .._validation import as_positive
from . import wire


class PlantTimeout(TimeoutError):
    """The remote plant did not answer within the timeout."""


class PlantConnectionLost(ConnectionError):
    """The connection to the remote plant is closed, reset or corrupt."""


def parse_address(address) -> tuple[str, int]:
    """``"host:port"`` or ``(host, port)`` → (host, port)."""
    if isinstance(address, str):
        host, sep, port = address.rpartition(":")
        if not sep or not port.isdigit():
            raise ValueError(f"address: expected 'host:port', got {address!r}")
        return host or "127.0.0.1", int(port)
    try:
        host, port = address
        return str(host), int(port)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"address: expected 'host:port' or (host, port), got "
                        f"{address!r}") from exc


class RemotePlant:
    """The plant contract over TCP (see :mod:`magprobe.plants.wire`).

    Parameters
    ----------
    address : str or (host, port)
        E.g. ``"127.0.0.1:5555"``.
    timeout : float, s
        Longest wait for each reply (default 0.1 s; also the connect timeout × 10).

    Attributes
    ----------
    round_trips : list of float or None
        When ``record_round_trips=True``: the wall time of every request, s.
    """

    def __init__(self, address, timeout=0.1, *, record_round_trips=False):
        self.address = parse_address(address)
        self.timeout = as_positive(timeout, "timeout")
        self._seq = 0
        self._broken = None
        try:
            self._sock = socket.create_connection(self.address, timeout=10 * self.timeout)
        except OSError as exc:
            raise PlantConnectionLost(f"cannot connect to {self.address[0]}:"
                                      f"{self.address[1]}: {exc}") from exc
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._sock.settimeout(self.timeout)
        self.round_trips = [] if record_round_trips else None
        self.server_time = float("nan")
        n, drive, period, _t = wire.STATUS.unpack(self._request("status"))
        self._n, self._period = int(n), float(period)
        self._drive = {v: k for k, v in wire.DRIVE_CODES.items()}.get(drive, "current")

    # ------------------------------------------------------------------ transport
    def _request(self, name, payload=b""):
        if self._broken is not None:
            raise PlantConnectionLost(f"remote plant unusable after an earlier failure: "
                                      f"{self._broken}")
        op = wire.OPS[name]
        self._seq = (self._seq + 1) & 0xFFFFFFFF
        t0 = time.perf_counter()
        try:
            self._sock.sendall(wire.REQUEST.pack(wire.MAGIC, wire.VERSION, op, self._seq,
                                                 time.monotonic(), len(payload)) + payload)
            head = wire.recv_exact(self._sock, wire.REPLY.size)
            magic, version, rop, status, seq, t_srv, length = wire.REPLY.unpack(head)
            if magic != wire.MAGIC or version != wire.VERSION or rop != op or \
                    seq != self._seq or length > wire.MAX_PAYLOAD:
                raise ConnectionError(f"bad reply to {name} #{self._seq}: op {rop}, seq {seq}")
            body = wire.recv_exact(self._sock, length) if length else b""
        except TimeoutError as exc:
            self._fail(f"no reply to {name} within {self.timeout} s")
            raise PlantTimeout(self._broken) from exc
        except OSError as exc:
            self._fail(f"connection lost during {name}: {exc}")
            raise PlantConnectionLost(self._broken) from exc
        if self.round_trips is not None:
            self.round_trips.append(time.perf_counter() - t0)
        self.server_time = t_srv
        if status != wire.OK:
            raise RuntimeError(f"remote plant: {body.decode(errors='replace')}")
        return body

    def _fail(self, why):
        self._broken = why
        self._sock.close()

    def close(self) -> None:
        """Close the connection (the server zeroes the currents)."""
        if self._broken is None:
            self._fail("closed")

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    # ------------------------------------------------------------------ contract
    @property
    def camera_period(self) -> float:
        return self._period

    @property
    def n_poles(self) -> int:
        return self._n

    @property
    def drive(self) -> str:
        return self._drive

    def measure(self):
        return wire.unpack_measurement(self._request("measure"), self._n)

    def apply(self, inputs) -> None:
        u = np.asarray(inputs, dtype="<f8")
        if u.shape != (self._n,):
            raise ValueError(f"inputs: expected shape ({self._n},), got {u.shape}")
        self._request("apply", u.tobytes())

    def advance(self, dt) -> None:
        self._request("advance", np.array([as_positive(dt, "dt")], dtype="<f8").tobytes())

    def zero_currents(self) -> None:
        self._request("zero")

    def status(self) -> dict:
        """The server's n_poles, drive, camera_period (s) and plant time (s)."""
        n, drive, period, t = wire.STATUS.unpack(self._request("status"))
        return {"n_poles": n, "drive": {v: k for k, v in wire.DRIVE_CODES.items()}[drive],
                "camera_period": period, "t": t}


__all__ = ["PlantConnectionLost", "PlantTimeout", "RemotePlant", "parse_address"]
