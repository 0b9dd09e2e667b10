"""``--advance`` on ``run``, ``bench`` and ``sweep``: the flag reaches ``run_closed_loop``, and a
closed loop with it prepares every next step and still holds its constraints (issue 11)."""

from __future__ import annotations

import numpy as np
import pytest

import mecanum_mpc.benchmark as benchmark
import mecanum_mpc.sweep as sweep
from mecanum_mpc.benchmark import RunSpec, run_one
from mecanum_mpc.cli import main
from mecanum_mpc.controllers.lmpc import LinearMPC
from mecanum_mpc.controllers.nmpc import NonlinearMPC
from mecanum_mpc.controllers.registry import ControllerKind, ControllerOptions
from mecanum_mpc.controllers.tuning import OFFLINE_STEP_BUDGET_S
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.sweep import SweepGrid, random_cases


@pytest.fixture
def advances(monkeypatch) -> list[bool]:
    """The ``advance`` of every closed loop the commands run (in this process)."""
    seen: list[bool] = []
    real = benchmark.run_closed_loop

    def recording(*args, advance=False, **kwargs):
        seen.append(advance)
        return real(*args, advance=advance, **kwargs)

    monkeypatch.setattr(benchmark, "run_closed_loop", recording)
    return seen


@pytest.fixture
def in_process_sweep(monkeypatch) -> list[RunSpec]:
    """``run_sweep`` run here, case by case (a pool's workers would not see the recorder)."""
    cases: list[RunSpec] = []

    def local(specs, *args, progress=None, **kwargs):
        cases.extend(specs)
        return [sweep.run_case(spec) for spec in specs]

    monkeypatch.setattr(sweep, "run_sweep", local)
    return cases


SHORT = ["--scenarios", "paper_step", "--duration", "0.05", "--quiet"]


@pytest.mark.parametrize("flag", [[], ["--advance"]])
def test_run_passes_advance(advances, flag, capsys):
    assert main(["run", "--duration", "0.05", "--quiet", *flag]) == 0
    assert advances == [bool(flag)]


@pytest.mark.parametrize("flag", [[], ["--advance"]])
def test_bench_passes_advance(advances, flag, tmp_path, capsys):
    args = ["bench", *SHORT, "--controllers", "pi,lmpc", "--no-plots", "--out", str(tmp_path)]
    assert main([*args, *flag]) == 0
    assert advances == [bool(flag)] * 2
    assert ("--advance" in (tmp_path / "table.md").read_text()) == bool(flag)


@pytest.mark.parametrize("flag", [[], ["--advance"]])
def test_sweep_passes_advance(advances, in_process_sweep, flag, tmp_path, capsys):
    args = ["sweep", *SHORT, "--controllers", "lmpc", "--out", str(tmp_path)]
    assert main([*args, *flag]) == 0
    assert [c.advance for c in in_process_sweep] == [bool(flag)]
    assert advances == [bool(flag)]


def test_sweep_grid_and_random_cases_carry_advance():
    grid = SweepGrid(controllers=(ControllerKind.PI, ControllerKind.LMPC), advance=True)
    assert all(c.advance for c in grid.cases())
    assert all(c.advance for c in random_cases(grid, 2))
    assert not any(c.advance for c in SweepGrid().cases())


@pytest.mark.parametrize(
    ("kind", "cls"), [(ControllerKind.LMPC, LinearMPC), (ControllerKind.NMPC_RTI, NonlinearMPC)]
)
def test_closed_loop_with_advance_prepares_each_step_and_holds_the_limits(kind, cls, monkeypatch):
    """aggressive (a saturating launch), 0.4 s: every step but the last prepares the next one,
    every solve is accepted (no fallback), no planned voltage above U_max and the demanded
    friction effort within the issue's 1.02."""
    calls = []
    real = cls.prepare_next

    def counting(self, result, preview):
        prepared = real(self, result, preview)
        calls.append(prepared is not None)
        return prepared

    monkeypatch.setattr(cls, "prepare_next", counting)
    options = ControllerOptions(step_budget_s=OFFLINE_STEP_BUDGET_S)
    spec = RunSpec("aggressive", kind, options=options, duration_s=0.4, advance=True)
    log = run_one(spec).log
    n = log.time_s.shape[0]
    assert len(calls) == n - 1
    assert all(calls)  # nothing refused: no fallback, velocity tracking
    assert set(log.fallback.tolist()) == {"none"}
    u_max = PlatformParams().supply_voltage_v
    assert np.abs(log.planned_voltages).max() <= u_max * (1 + 1e-9)
    assert log.demanded_friction_effort_peak.max() <= 1.02
