"""The ``mecanum-mpc`` command line.

Each subcommand lives in ``mecanum_mpc/commands/<name>.py`` and provides ``HELP`` (one line),
``add_arguments(parser)`` and ``run(args) -> int``. The command modules import only what their
arguments need; each ``run`` imports its heavy machinery itself, so ``mecanum-mpc --help`` stays
fast and one command's imports do not slow another.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import sys
from collections.abc import Sequence

from threadpoolctl import threadpool_limits

from mecanum_mpc.messages import plain_message

# The subcommands, each a module under mecanum_mpc.commands, in the order --help lists them.
COMMANDS = ("step", "scenarios", "envelope", "run", "bench", "sweep", "platforms", "export")


def _commands() -> dict[str, object]:
    return {name: importlib.import_module(f"mecanum_mpc.commands.{name}") for name in COMMANDS}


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
    for name, module in _commands().items():
        cmd = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(cmd)
        cmd.set_defaults(handler=module.run)
    return parser


# The fields behind the flags, as the library's validation messages name them ("sample_time_s
# must be > 0 s"). The flags' own types check most values at parsing; this catches the rest.
FLAG_OF_FIELD = {
    "sample_time_s": "--dt",
    "dt": "--dt",
    "horizon": "--horizon",
    "duration_s": "--duration",
    "friction_margin": "--friction-margin",
    "friction_coefficient": "--mu",
    "payload_kg": "--payload",
    "load_torque_nm": "--load-torque",
    "seed": "--seed",
    "SweepGrid.seeds": "--seeds",
    "n_samples": "--random",
    "max_workers": "--workers",
    "friction_usage": "--friction-usage",
    "voltage_usage": "--voltage-usage",
}
_FIELD = re.compile(
    r"(?<![\w./-])(" + "|".join(re.escape(f) for f in FLAG_OF_FIELD) + r")(?= must\b)"
)


def user_message(message: str) -> str:
    """A library error as the command line reports it: on one line, internal field names
    replaced by their flags, numbers as typed (no ``np.float64(...)``)."""
    one_line = "; ".join(line.strip() for line in message.splitlines() if line.strip())
    return _FIELD.sub(lambda m: FLAG_OF_FIELD[m.group(1)], plain_message(one_line))


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        with threadpool_limits(limits=1):  # small matrices: BLAS threads only cost time
            return int(args.handler(args) or 0)
    except (ValueError, FileNotFoundError, KeyError) as exc:
        message = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"mecanum-mpc {args.command}: error: {user_message(str(message))}", file=sys.stderr)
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
