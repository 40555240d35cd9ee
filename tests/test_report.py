"""The shared report writer (Markdown tables, Agg figures) and the Ray session helper."""

from __future__ import annotations

import logging
import sys
import types
from pathlib import Path

import pytest

from handeye import report
from handeye.ray_session import ray_session


def test_markdown_table_has_header_rule_and_rows() -> None:
    text = report.markdown_table([("a", "b"), (1, "x"), (2.5, None)], title="T")
    assert text == "**T**\n\n| a | b |\n|---|---|\n| 1 | x |\n| 2.5 | None |\n"
    assert report.markdown_table([("only",)]) == "| only |\n|---|\n"
    with pytest.raises(ValueError, match="header"):
        report.markdown_table([])


def test_figures_leave_the_callers_backend_and_pyplot_alone(tmp_path: Path) -> None:
    import matplotlib

    from handeye.evaluate.protocols import Rate
    from handeye.evaluate.report import bar_plot

    before = matplotlib.get_backend()
    matplotlib.use("svg")
    try:
        out = bar_plot([Rate("servo", "first 10", 2, 10)], tmp_path / "bars.png")
        fig, ax = report.figure((2.0, 2.0))
        ax.plot([0, 1], [0, 1])
        line = report.save_figure(fig, tmp_path / "line.png")
        assert matplotlib.get_backend() == "svg"
        assert out.read_bytes()[:8] == line.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        if "matplotlib.pyplot" in sys.modules:
            assert not sys.modules["matplotlib.pyplot"].get_fignums()
    finally:
        matplotlib.use(before)


class FakeRay(types.ModuleType):
    def __init__(self, running: bool = False) -> None:
        super().__init__("ray")
        self.running, self.calls = running, []  # type: ignore[var-annotated]

    def is_initialized(self) -> bool:
        return self.running

    def init(self, **kwargs: object) -> None:
        self.calls.append(("init", kwargs))
        self.running = True

    def shutdown(self) -> None:
        self.calls.append(("shutdown", {}))
        self.running = False


def test_ray_session_starts_and_stops_only_its_own(monkeypatch: pytest.MonkeyPatch) -> None:
    fake = FakeRay()
    monkeypatch.setitem(sys.modules, "ray", fake)
    # the fake cluster's address answers (the check itself: tests/test_cli_errors.py)
    monkeypatch.setattr("handeye.ray_session.check_address", lambda address: None)
    with ray_session(num_cpus=3) as started:
        assert started and fake.running
        with ray_session("ray://x:1") as inner:  # nested: shares the outer session
            assert not inner
    assert fake.calls == [
        ("init", {"include_dashboard": False, "log_to_driver": False, "num_cpus": 3}),
        ("shutdown", {}),
    ]
    fake.calls.clear()
    with pytest.raises(RuntimeError), ray_session("ray://x:1", num_cpus=3, log_to_driver=True):
        raise RuntimeError("a failed stage still stops Ray")
    assert fake.calls == [
        (
            "init",
            {
                "include_dashboard": False,
                "log_to_driver": True,
                "address": "ray://x:1",
                "logging_level": logging.WARNING,
            },
        ),
        ("shutdown", {}),
    ]
    fake.calls.clear()
    with ray_session(needed=False) as started:
        assert not started
    assert fake.calls == []
