"""argparse types that check a flag's value where it is parsed.

A value the toolkit would refuse later (a negative ``--dt``, ``--seed -1``, ``--velocity nan``)
is refused here instead, so that the one-line error names the flag (``argument --dt: must be
> 0 s, got -0.01``) rather than an internal field (``sample_time_s``), and comes before
anything has run or been printed. The bounds are those of the objects the flags feed
(``ControllerOptions``, ``ConstraintSettings``, ``PlantOptions``, ``CapabilityEnvelope``).
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Callable
from enum import Enum
from pathlib import Path
from typing import TYPE_CHECKING, TypeVar

from mecanum_mpc.controllers.qp_solver import QPSolver
from mecanum_mpc.controllers.tuning import TrackingMode
from mecanum_mpc.messages import plain

if TYPE_CHECKING:
    from mecanum_mpc.localisation import LocalisationConfig
    from mecanum_mpc.params import PlatformParams
    from mecanum_mpc.platform import Platform

__all__ = [
    "add_advance_argument",
    "add_design_arguments",
    "add_localisation_argument",
    "add_platform_argument",
    "comma_floats",
    "figure_path",
    "finite_float",
    "fraction_below_1",
    "localisation_from_args",
    "nonnegative_float",
    "nonnegative_int",
    "npz_path",
    "platform_from_args",
    "positive_float",
    "positive_int",
    "share",
    "writable_file",
]


E = TypeVar("E", bound=Enum)


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None


def _checked(
    parse: Callable[[str], float], ok: Callable[[float], bool], what: str
) -> Callable[[str], float]:
    def check(text: str) -> float:
        value = parse(text)
        if not ok(value):
            raise argparse.ArgumentTypeError(f"must be {what}, got {plain(value)}")
        return value

    check.__name__ = what  # argparse names the type in some messages
    return check


finite_float = _checked(_number, math.isfinite, "a finite number")
positive_float = _checked(_number, lambda v: math.isfinite(v) and v > 0.0, "a finite number > 0")
nonnegative_float = _checked(
    _number, lambda v: math.isfinite(v) and v >= 0.0, "a finite number >= 0"
)
fraction_below_1 = _checked(_number, lambda v: 0.0 <= v < 1.0, "in [0, 1)")
share = _checked(_number, lambda v: 0.0 < v <= 1.0, "in (0, 1]")
positive_int = _checked(_integer, lambda v: v >= 1, "a whole number >= 1")
nonnegative_int = _checked(_integer, lambda v: v >= 0, "a whole number >= 0")


def comma_floats(element: Callable[[str], float]) -> Callable[[str], tuple[float, ...]]:
    """argparse type: a comma-separated list of numbers, each checked by ``element``."""

    def parse(text: str) -> tuple[float, ...]:
        values = tuple(element(v.strip()) for v in text.split(",") if v.strip())
        if not values:
            raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}")
        return values

    return parse


def enum_choice(kind: type[E], flag: str) -> Callable[[str], E]:
    """argparse type for ``flag`` taking one of the values of the enum ``kind``."""

    def parse(text: str) -> E:
        try:
            return kind(text)
        except ValueError:
            choices = ", ".join(m.value for m in kind)
            raise argparse.ArgumentTypeError(f"unknown {flag} {text!r}; choose {choices}") from None

    parse.__name__ = kind.__name__
    return parse


track_mode = enum_choice(TrackingMode, "--track")  # velocity or pose
qp_solver = enum_choice(QPSolver, "--qp-solver")  # osqp or daqp


def writable_file(text: str) -> Path:
    """argparse type: a file path that can be written, checked before a long run rather than
    after: not a folder, and its folder either exists and is writable or can be created (the
    commands create missing folders) below the nearest existing one."""
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a folder, expected a file name")
    existing = path.parent
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise argparse.ArgumentTypeError(f"cannot write {text}: {existing} is a file, not a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise argparse.ArgumentTypeError(f"cannot write {text}: no write permission in {existing}")
    return path


# What matplotlib's Agg, PDF, PS, SVG and PGF backends write, by suffix.
FIGURE_SUFFIXES = frozenset(
    [
        ".eps",
        ".jpeg",
        ".jpg",
        ".pdf",
        ".pgf",
        ".png",
        ".ps",
        ".raw",
        ".rgba",
        ".svg",
        ".svgz",
        ".tif",
        ".tiff",
        ".webp",
    ]
)


def figure_path(text: str) -> Path:
    """argparse type for ``--plot``: an image file name with a suffix matplotlib writes. Without
    one matplotlib would append ``.png`` (``--plot out`` writing ``out.png``); with an unknown
    one it would fail only after the run."""
    path = writable_file(text)
    if path.suffix.lower() not in FIGURE_SUFFIXES:
        raise argparse.ArgumentTypeError(
            f"expected an image file name ending in one of {', '.join(sorted(FIGURE_SUFFIXES))}"
            f" (e.g. run.png), got {text!r}"
        )
    return path


def npz_path(text: str) -> Path:
    """argparse type for ``--save``: a ``.npz`` file name. Another suffix is refused rather
    than silently extended (``numpy.savez`` would write ``out.txt.npz`` for ``out.txt``)."""
    path = writable_file(text)
    if path.suffix != ".npz":
        raise argparse.ArgumentTypeError(
            f"the log is an .npz archive: give a name ending in .npz, got {text!r}"
        )
    return path


PLATFORM_HELP = (
    "the robot: a preset (mecanum-mpc platforms) or a platform file "
    "(default: kubela2008, the paper's robot)"
)

CLOSED_LOOP_PLATFORM_HELP = (
    "; both the simulated robot and the controllers' model (--payload, --mu and the other "
    "mismatch options act on top of it). A scenario beyond its capability envelope is run as "
    "given, as on the paper's robot, to test constraint handling (run prints a note)"
)


def add_platform_argument(parser: argparse.ArgumentParser, closed_loop: bool = False) -> None:
    """``--platform NAME|FILE.toml``, one definition for every command. ``closed_loop`` adds
    what it means for ``run``, ``bench`` and ``sweep`` (plant and model, envelope policy).

    The value is resolved by :func:`platform_from_args` at the start of the command, so that a
    bad file exits 2 naming the file and the key before anything runs."""
    parser.add_argument(
        "--platform",
        default=None,
        metavar="NAME|FILE.toml",
        help=PLATFORM_HELP + (CLOSED_LOOP_PLATFORM_HELP if closed_loop else ""),
    )


def platform_from_args(args: argparse.Namespace) -> PlatformParams | Platform:
    """The platform ``--platform`` names: without the flag the paper's ``PlatformParams()``
    itself (its code path and published numbers exactly as they were), else the preset or
    file as a :class:`~mecanum_mpc.platform.Platform`.

    Raises ``ValueError`` naming the file and key of a bad platform file, or listing the
    presets for an unknown name (the command line exits 2)."""
    if getattr(args, "platform", None) is None:
        from mecanum_mpc.params import PlatformParams

        return PlatformParams()
    from mecanum_mpc.platform_file import resolve_platform

    return resolve_platform(args.platform)


def add_localisation_argument(parser: argparse.ArgumentParser) -> None:
    """``--localisation``, one definition for ``run``, ``bench`` and ``sweep``."""
    parser.add_argument(
        "--localisation",
        action="store_true",
        help="a localisation sensor on the robot (world-pose fixes at 20 Hz, 5 mm / 5 mrad of "
        "noise, 50 ms late, 5 %% lost) and a pose estimator fusing them with the wheel "
        "odometry beside the controller; its error is reported",
    )


def localisation_from_args(args: argparse.Namespace) -> LocalisationConfig | None:
    """The sensor ``--localisation`` asks for (its typical settings), else None."""
    if not getattr(args, "localisation", False):
        return None
    from mecanum_mpc.localisation import LocalisationConfig

    return LocalisationConfig.typical()


def add_advance_argument(parser: argparse.ArgumentParser) -> None:
    """``--advance``, one definition for ``run``, ``bench`` and ``sweep``: the closed loop's
    ``advance`` (:func:`~mecanum_mpc.closed_loop.run_closed_loop`)."""
    parser.add_argument(
        "--advance",
        action="store_true",
        help="prepare each next step after its voltage is applied (the feedback/preparation "
        "split: the LMPC's and the RTI's prepare_next; IPOPT, pose tracking and the "
        "offset-free and adaptive-traction wrappers run plain steps); off by default",
    )


def add_design_arguments(parser: argparse.ArgumentParser) -> None:
    """``--dt``, ``--horizon`` and ``--friction-margin``: the MPC's design, shared by ``run``,
    ``bench``, ``sweep`` and ``export``."""
    parser.add_argument("--dt", type=positive_float, default=0.01, help="control period [s] (0.01)")
    parser.add_argument(
        "--horizon", type=positive_int, default=25, help="MPC horizon N [steps] (25)"
    )
    parser.add_argument(
        "--friction-margin",
        type=fraction_below_1,
        default=0.0,
        help="MPC friction bound is 1 - margin (default 0)",
    )
