"""The ``handeye`` command. Each subcommand parses its arguments (and config) and calls
one library function; no logic lives here.

Subcommands register themselves with :func:`command`; keep one block per subcommand.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

Handler = Callable[[argparse.Namespace], int | None]
Builder = Callable[[argparse.ArgumentParser], Handler]
_COMMANDS: dict[str, tuple[str, Builder]] = {}


def command(name: str, help: str) -> Callable[[Builder], Builder]:
    """Register a subcommand: the decorated function adds its arguments, returns its handler."""

    def register(build: Builder) -> Builder:
        _COMMANDS[name] = (help, build)
        return build

    return register


# ---------------------------------------------------------------- cameras / demo (sim)


@command("cameras", "contact sheet of the robots' camera views (the paper's Fig. 7)")
def _cameras(p: argparse.ArgumentParser) -> Handler:
    p.add_argument("--robots", type=int, default=14, help="robot ids 0..N-1")
    p.add_argument("--out", required=True, help="PNG file to write")
    p.add_argument("--config", default=None, help="cell config YAML (default: built-in)")
    p.add_argument("--size", type=int, default=None, help="image side in pixels")

    def run(a: argparse.Namespace) -> int:
        from handeye.sim.sheet import write_contact_sheet

        path = write_contact_sheet(a.robots, a.out, config_path=a.config, size=a.size)
        print(f"wrote {path}")
        return 0

    return run


# ---------------------------------------------------------------- entry point


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="handeye", description="Learning hand-eye coordination for robotic grasping."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (help_, build) in _COMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_)
        p.set_defaults(_run=build(p))
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args._run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
