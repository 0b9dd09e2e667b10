"""The ``mecanum-mpc`` command line.

Each subcommand lives in ``mecanum_mpc/commands/<name>.py`` and provides ``HELP`` (one line),
``add_arguments(parser)`` and ``run(args) -> int``. Commands are imported only when chosen, so
``mecanum-mpc --help`` stays fast and one command's heavy imports do not slow another.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

from threadpoolctl import threadpool_limits

# name -> module under mecanum_mpc.commands; a command whose module is absent is not offered.
COMMANDS = ("step", "scenarios", "envelope", "run", "bench", "sweep")


class UserError(Exception):
    """A problem with what the user asked for: reported as one line, exit status 2."""


def _available_commands() -> dict[str, object]:
    found = {}
    for name in COMMANDS:
        try:
            found[name] = importlib.import_module(f"mecanum_mpc.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"mecanum_mpc.commands.{name}":
                raise
    return found


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error (no usage dump), exit status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="mecanum-mpc",
        description="MPC toolkit for the three-wheel Mecanum platform (Kubela et al. 2008).",
    )
    sub = parser.add_subparsers(
        dest="command", required=True, metavar="COMMAND", parser_class=_Parser
    )
    for name, module in _available_commands().items():
        cmd = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(cmd)
        cmd.set_defaults(handler=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        with threadpool_limits(limits=1):  # small matrices: BLAS threads only cost time
            return int(args.handler(args) or 0)
    except (UserError, ValueError, FileNotFoundError, KeyError) as exc:
        message = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"mecanum-mpc {args.command}: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"mecanum-mpc {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader (e.g. `| head`) went away: not an error of ours. Point stdout at devnull so
        # the interpreter's final flush does not raise again.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
