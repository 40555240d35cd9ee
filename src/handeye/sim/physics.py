"""The physics steps of one cell's client, counted and probed, shared by its pieces."""

from __future__ import annotations

import contextlib
import functools
import sys
from collections.abc import Callable
from contextlib import AbstractContextManager
from typing import Any

import pybullet
from pybullet_utils.bullet_client import BulletClient

from handeye.errors import HandeyeError

#: what a cell calls around each batch of physics steps (``("physics", n)``) and each
#: render (``("render", 1)``); the context manager it returns is entered for the call's
#: length. Benchmarks set :attr:`handeye.sim.cell.SimCell.probe` to time and count these
#: calls.
Probe = Callable[[str, int], AbstractContextManager[object]]


def no_probe(phase: str, n: int) -> AbstractContextManager[object]:
    """The default :data:`Probe`: nothing measured."""
    return contextlib.nullcontext()


class Client(BulletClient):
    """A PyBullet client in its own physics server (``DIRECT``) that binds each PyBullet
    function to itself once, on first use: the base class makes a new
    ``functools.partial`` on every call, a cost an attempt's many calls add up
    (docs/notes/speed-history.md, "Moved from docstrings")."""

    def __init__(self) -> None:
        super().__init__(connection_mode=pybullet.DIRECT)

    def __del__(self) -> None:
        """Disconnect, except while the interpreter shuts down (the server goes with the
        process then, and PyBullet's own state may already be gone) or where no server was
        ever connected (a signal that landed inside ``pybullet.connect``)."""
        if not sys.is_finalizing() and "_client" in vars(self):
            super().__del__()

    def __getattr__(self, name: str) -> Any:
        if name == "disconnect":  # what was bound to this client must not outlive it
            for bound in [k for k, v in vars(self).items() if isinstance(v, functools.partial)]:
                del self.__dict__[bound]
        attribute = super().__getattr__(name)
        if isinstance(attribute, functools.partial) and name != "disconnect":
            self.__dict__[name] = attribute
        return attribute


class SimulationError(RuntimeError, HandeyeError):
    """The simulation could not be brought back to a valid state."""


class Physics:
    """Steps a client's world: every batch of steps is counted and seen by the probe.

    One per cell; it outlives the cell's rebuilds, so its count does too."""

    def __init__(self, client: BulletClient) -> None:
        self.client = client
        self.steps = 0  # for benchmarks
        self.probe: Probe = no_probe  # for benchmarks: physics and render calls

    def step(self, n: int) -> None:
        """Advance the world ``n`` fixed time steps."""
        with self.probe("physics", n):
            for _ in range(n):
                self.client.stepSimulation()
        self.steps += n
