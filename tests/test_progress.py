"""Progress when stderr is not a terminal: plain lines, never a silent wait."""

from __future__ import annotations

import io

from rich.console import Console

from handeye.progress import Bar, track


def test_bar_writes_plain_lines_when_not_a_terminal(capsys) -> None:
    console = Console(file=io.StringIO(), force_terminal=False)
    with Bar(console=console, every=0.0) as bar:
        task = bar.add_task("sessions", total=3)
        for _ in range(3):
            bar.advance(task)
    lines = capsys.readouterr().err.splitlines()
    assert [line.split(" (")[0] for line in lines] == [
        "sessions: 1/3",
        "sessions: 2/3",
        "sessions: 3/3",
    ]


def test_bar_throttles_and_reports_completion(capsys) -> None:
    console = Console(file=io.StringIO(), force_terminal=False)
    with Bar(console=console, every=3600.0) as bar:
        task = bar.add_task("epoch 1", total=50)
        for _ in range(50):
            bar.advance(task)
    assert [line.split(" (")[0] for line in capsys.readouterr().err.splitlines()] == [
        "epoch 1: 50/50"
    ]


def test_bar_is_quiet_on_a_terminal_and_when_disabled(capsys) -> None:
    for kwargs in (
        {"console": Console(file=io.StringIO(), force_terminal=True)},
        {"disable": True},
    ):
        with Bar(every=0.0, **kwargs) as bar:  # type: ignore[arg-type]
            bar.advance(bar.add_task("x", total=2))
    assert capsys.readouterr().err == ""


def test_track_yields_everything_and_keeps_stdout_clean(capsys) -> None:
    assert list(track([1, 2, 3], "items", every=0.0)) == [1, 2, 3]
    out = capsys.readouterr()
    assert out.out == ""
    assert "items: 3/3" in out.err
