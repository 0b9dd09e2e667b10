"""Issue 13's sweep grid of floors the controller does not know (``bench_floor.py --grid``).

The grid: μ_true ∈ {0.8, 0.7, 0.6, 0.45, 0.3} × {uniform floor, a wet patch crossed mid-run} ×
CG height {0 (``kubela2008``), 0.10 m (``benchmarks/platforms/kubela2008_cg10.toml``)} ×
scenarios {aggressive, paper_step, warehouse_aisle, fast_reversal
(``benchmarks/scenarios/fast_reversal.toml``)} × {lmpc, nmpc-rti} × {plain, adaptive traction}.
Each controller believes the platform's μ = 0.8 and its CG height; the plant has measurement
noise on (encoder 0.3 rad/s with a 0.15 rad/s quantum, current 0.02 A), seed 0, and the
offline step budget (results do not depend on the machine's load). The wet patch is the
shipped ``wet_strip`` (0.8 m <= X <= 1.4 m) for the scenarios that cross it, ``wet_band``
(0.4 m <= Y <= 1.0 m) for the fast reversal, which never reaches X = 0.8 m; μ_true on the
patch, 0.8 elsewhere (at μ_true = 0.8 the wet floor is the uniform one and is skipped).

Columns: share of steps slipping (a wheel faster than 10 mm/s), peak slip velocity, final
position drift, RMS planar velocity error (tracking), steps the traction estimator flagged
(on the nominal floor every flag is a false slip detection), and the flags not backed by a
true slip (flagged at t_k while no wheel slipped faster than 5 mm/s over [t_{k−1}, t_k]).
The cases run in ``jobs`` processes (at most 2 on the shared machine), each with a controller
built for it, so that no row depends on the runs before it (a controller reset and reused gave
other voltages, up to 0.07 V over a run, before the step-0 work on the reset path; since then
1e-11 V).
"""

from __future__ import annotations

import dataclasses
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from mecanum_mpc.closed_loop import ClosedLoopLog

HERE = Path(__file__).resolve().parent
FAST_REVERSAL = HERE / "scenarios" / "fast_reversal.toml"
RAISED_CG = HERE / "platforms" / "kubela2008_cg10.toml"
MUS = (0.8, 0.7, 0.6, 0.45, 0.3)
SCENARIOS = ("aggressive", "paper_step", "warehouse_aisle", "fast_reversal")
CONTROLLERS = ("lmpc", "nmpc-rti")
PLATFORMS = {"cg0": "kubela2008", "cg10": str(RAISED_CG)}
NOISE = {"speed_noise_std_rad_s": 0.3, "speed_quantum_rad_s": 0.15, "current_noise_std_a": 0.02}
SLIP_THRESHOLD_M_S = 0.01
UNBACKED_FLAG_M_S = 0.005


@dataclass(frozen=True)
class Case:
    """One run of the grid."""

    platform: str  # key of PLATFORMS
    scenario: str
    mu: float
    floor: str  # "uniform" or "wet"
    controller: str
    adaptive: bool
    seed: int = 0
    imu: bool = False
    launch: bool = True  # the cautious launch on demand (the default TractionTuning); False: off


@dataclass(frozen=True)
class Outcome:
    """What one run measured (SI units)."""

    case: Case
    steps: int
    steps_slipping: int
    peak_slip_m_s: float
    final_drift_m: float
    tracking_m_s: float
    flagged_steps: int
    unbacked_flags: int
    fallbacks: int
    wall_s: float


def grid_cases(
    mus=MUS, scenarios=SCENARIOS, controllers=CONTROLLERS, platforms=tuple(PLATFORMS), seed=0
) -> list[Case]:
    """Every case of the grid, plain before adaptive within each (for the table's pairs)."""
    cases = []
    for platform in platforms:
        for scenario in scenarios:
            for mu in mus:
                for floor in ("uniform", "wet"):
                    if floor == "wet" and mu == 0.8:
                        continue  # the wet floor at the nominal μ is the uniform one
                    for controller in controllers:
                        for adaptive in (False, True):
                            cases.append(
                                Case(platform, scenario, mu, floor, controller, adaptive, seed)
                            )
    return cases


def _scenario_source(name: str) -> str | Path:
    return FAST_REVERSAL if name == "fast_reversal" else name


def _wet_floor(scenario: str, mu: float):
    from mecanum_mpc.floor import resolve_floor

    floor = resolve_floor("wet_band" if scenario == "fast_reversal" else "wet_strip")
    patch = dataclasses.replace(floor.patches[0], friction_coefficient=mu)
    return dataclasses.replace(floor, patches=(patch,))


def _controller(case: Case, params):
    """The case's controller; adaptive by composition (as the registry builds it), with the
    cautious launch when the case asks for it."""
    from mecanum_mpc.controllers.adaptive_traction import AdaptiveTractionController
    from mecanum_mpc.controllers.registry import ControllerOptions, make_controller
    from mecanum_mpc.controllers.tuning import OFFLINE_STEP_BUDGET_S
    from mecanum_mpc.model import PlatformModel
    from mecanum_mpc.traction import TractionEstimator, TractionTuning

    options = ControllerOptions(step_budget_s=OFFLINE_STEP_BUDGET_S)
    controller = make_controller(case.controller, params, options)
    if not case.adaptive:
        return controller
    tuning = TractionTuning() if case.launch else TractionTuning(launch_slip_m_s=0.0)
    estimator = TractionEstimator(PlatformModel(params), options.sample_time_s, tuning)
    return AdaptiveTractionController(controller, estimator)


def run_case(case: Case) -> tuple[Outcome, ClosedLoopLog]:
    """Run one case; returns its outcome and the closed-loop log."""
    from mecanum_mpc.closed_loop import run_closed_loop
    from mecanum_mpc.imu import IMUConfig
    from mecanum_mpc.metrics import compute_metrics
    from mecanum_mpc.params import PlatformParams
    from mecanum_mpc.platform_file import resolve_platform
    from mecanum_mpc.reference import EnvelopePolicy, generate_reference
    from mecanum_mpc.scenario import load_scenario
    from mecanum_mpc.simulator import PlantConfig, Simulator

    start = time.perf_counter()
    name = PLATFORMS[case.platform]
    params = PlatformParams() if name == "kubela2008" else resolve_platform(name)
    reference = generate_reference(
        load_scenario(_scenario_source(case.scenario)), 0.01, params, policy=EnvelopePolicy.PASS
    )
    if case.floor == "wet":
        true, floor = params, _wet_floor(case.scenario, case.mu)
    else:
        true, floor = params.replace(friction_coefficient=case.mu), None
    imu = IMUConfig.typical() if case.imu else None
    plant = Simulator(PlantConfig(params=true, floor=floor, seed=case.seed, imu=imu, **NOISE))
    controller = _controller(case, params)
    log = run_closed_loop(plant, controller, reference)
    m = compute_metrics(log, plant.params, slip_threshold_m_s=SLIP_THRESHOLD_M_S)
    flags = log.traction_slipping.any(axis=1)
    # Row k's flag is about the interval that ended at t_k: row k − 1's true slip.
    slipped_before = np.concatenate([[False], m_slip(log)[:-1]])
    outcome = Outcome(
        case=case,
        steps=m.n_steps,
        steps_slipping=m.steps_slipping,
        peak_slip_m_s=m.peak_slip_m_s,
        final_drift_m=m.final_position_drift_m,
        tracking_m_s=float(np.hypot(*m.rms_velocity_error[:2])),
        flagged_steps=int(flags.sum()),
        unbacked_flags=int((flags & ~slipped_before).sum()),
        fallbacks=m.fallback_count,
        wall_s=time.perf_counter() - start,
    )
    return outcome, log


def m_slip(log) -> np.ndarray:
    """(K,) whether some wheel slipped faster than the unbacked-flag level in each interval."""
    return np.abs(log.slip_velocity_peak).max(axis=1) > UNBACKED_FLAG_M_S


def _work(case: Case) -> Outcome:
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        return run_case(case)[0]


def run_grid(cases: list[Case], jobs: int = 1, progress=None) -> list[Outcome]:
    """Every case, in order, in ``jobs`` processes (1: in this one)."""
    if jobs <= 1:
        outcomes = []
        for case in cases:
            outcomes.append(_work(case))
            if progress:
                progress(outcomes[-1])
        return outcomes
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        outcomes = []
        for outcome in pool.map(_work, cases, chunksize=1):
            outcomes.append(outcome)
            if progress:
                progress(outcome)
    return outcomes


HEADER = (
    "| CG | scenario | μ_true | floor | controller | slipping | peak slip [mm/s] "
    "| final drift [mm] | tracking [mm/s] | flagged steps | unbacked flags |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|"
)


def row(o: Outcome) -> str:
    """One markdown row."""
    c = o.case
    name = c.controller + ("+traction" if c.adaptive else "")
    name += "-launch" if c.adaptive and not c.launch else ""
    name += "+imu" if c.imu and c.adaptive else ""
    cg = "0" if c.platform == "cg0" else "0.10 m"
    flags = f"{o.flagged_steps}" if c.adaptive else "–"
    unbacked = f"{o.unbacked_flags}" if c.adaptive else "–"
    return (
        f"| {cg} | {c.scenario} | {c.mu:g} | {c.floor} | {name} "
        f"| {100 * o.steps_slipping / o.steps:.1f} % ({o.steps_slipping}/{o.steps}) "
        f"| {1e3 * o.peak_slip_m_s:.0f} | {1e3 * o.final_drift_m:.0f} "
        f"| {1e3 * o.tracking_m_s:.1f} | {flags} | {unbacked} |"
    )


def summary(outcomes: list[Outcome]) -> list[str]:
    """The goals of issue 13 against the grid, one line each."""
    adaptive = [o for o in outcomes if o.case.adaptive]
    if not adaptive:
        return ["no adaptive runs"]
    worst_share = max(adaptive, key=lambda o: o.steps_slipping / o.steps)
    worst_peak = max(adaptive, key=lambda o: o.peak_slip_m_s)
    lines = [
        f"with adaptation ({len(adaptive)} runs): steps slipping at most "
        f"{100 * worst_share.steps_slipping / worst_share.steps:.1f} % ({_name(worst_share)}); "
        f"runs above 3 %: {sum(o.steps_slipping > 0.03 * o.steps for o in adaptive)}",
        f"with adaptation: peak slip at most {1e3 * worst_peak.peak_slip_m_s:.0f} mm/s "
        f"({_name(worst_peak)}); runs above 150 mm/s: "
        f"{sum(o.peak_slip_m_s > 0.15 for o in adaptive)}",
        f"fallbacks with adaptation: {sum(o.fallbacks for o in adaptive)}",
    ]
    nominal = [o for o in adaptive if o.case.mu == 0.8]
    if nominal:
        false_runs = [o for o in nominal if o.flagged_steps > 0]
        lines.append(
            f"nominal floor: {len(false_runs)} of {len(nominal)} adaptive runs with a false "
            f"slip detection ({sum(o.flagged_steps for o in nominal)} flagged steps)"
        )
        plain = {_key(o.case): o for o in outcomes if not o.case.adaptive and o.case.mu == 0.8}
        ratios = [
            o.tracking_m_s / plain[_key(o.case)].tracking_m_s
            for o in nominal
            if _key(o.case) in plain and plain[_key(o.case)].tracking_m_s > 0
        ]
        if ratios:
            lines.append(
                f"nominal floor: tracking with / without adaptation {min(ratios):.3f}–"
                f"{max(ratios):.3f}"
            )
    return lines


def _key(c: Case) -> tuple:
    return (c.platform, c.scenario, c.mu, c.floor, c.controller, c.seed)


def _name(o: Outcome) -> str:
    c = o.case
    return f"{c.platform} {c.scenario} μ {c.mu:g} {c.floor} {c.controller}"
