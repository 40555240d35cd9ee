"""Progress for long loops: rich's bar on a terminal, a plain line every few seconds
elsewhere (a log file, CI, a pipe), so a long job shows that it moves either way."""

from __future__ import annotations

import sys
import time
from collections.abc import Iterator, Sequence
from typing import Any, TypeVar

from rich.console import Console
from rich.progress import Progress, TaskID

T = TypeVar("T")


class Bar(Progress):
    """A :class:`rich.progress.Progress` that, when its console is not a terminal, writes
    ``description: completed/total`` to stderr at most every ``every`` seconds (and once
    when a task completes) instead of drawing nothing until it stops."""

    def __init__(self, *columns: Any, every: float = 5.0, **kwargs: Any) -> None:
        kwargs.setdefault("console", Console(stderr=True))  # stdout stays the command's
        super().__init__(*columns, **kwargs)
        self.plain = not self.console.is_terminal and not self.disable
        self.every = every
        self._last = time.monotonic()

    def advance(self, task_id: TaskID, advance: float = 1) -> None:
        super().advance(task_id, advance)
        self._line(task_id)

    def update(self, task_id: TaskID, **kwargs: Any) -> None:
        super().update(task_id, **kwargs)
        self._line(task_id)

    def _line(self, task_id: TaskID) -> None:
        if not self.plain:
            return
        task = next(t for t in self.tasks if t.id == task_id)
        now = time.monotonic()
        if now - self._last < self.every and not task.finished:
            return
        self._last = now
        total = "?" if task.total is None else f"{task.total:.0f}"
        print(
            f"{task.description}: {task.completed:.0f}/{total} ({task.elapsed or 0:.0f} s)",
            file=sys.stderr,
            flush=True,
        )


def track(
    sequence: Sequence[T], description: str, disable: bool = False, every: float = 5.0
) -> Iterator[T]:
    """Iterate over ``sequence`` with a :class:`Bar` (what :func:`rich.progress.track`
    does, with plain lines when stderr is not a terminal)."""
    with Bar(*Progress.get_default_columns(), disable=disable, every=every) as bar:
        yield from bar.track(sequence, total=len(sequence), description=description)
