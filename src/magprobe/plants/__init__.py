"""Plants other than the twin: a replay of a recorded run and a plant in another process.

* :class:`ReplayPlant` — a run log or CSV recording played back (open loop).
* :class:`RemotePlant` — the plant contract over TCP to ``magprobe serve``
  (:func:`serve`; the protocol is in :mod:`magprobe.plants.wire`).
"""

from .remote import PlantConnectionLost, PlantTimeout, RemotePlant
from .replay import ReplayEnded, ReplayPlant
from .server import serve

__all__ = ["PlantConnectionLost", "PlantTimeout", "RemotePlant", "ReplayEnded", "ReplayPlant",
           "serve"]
