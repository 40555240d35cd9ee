"""The project's named errors share one base, so the command line can tell a bad input
(a one-line message, exit 2) from a bug (a traceback). Bottom layer: imports nothing
from handeye."""

from __future__ import annotations


class HandeyeError(Exception):
    """A bad input or state that the project names: its message says which file, key or
    flag is at fault and what was expected. Every named error derives from it as well as
    from its usual builtin base (ValueError, RuntimeError)."""
