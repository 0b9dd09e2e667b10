"""Robustness sweeps: aggregates agree with the individual runs; a Dask cluster started here
(loopback only) gives the same results as the process pool for the same seeds."""

import dataclasses
import os
import signal
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

import mecanum_mpc.sweep as sweep_module
from mecanum_mpc.benchmark import run_one
from mecanum_mpc.controllers.registry import ControllerKind
from mecanum_mpc.sweep import (
    SweepGrid,
    SweepWorkerError,
    random_cases,
    run_case,
    run_sweep,
)
from mecanum_mpc.sweep_summary import summarize

GRID = SweepGrid(
    scenarios=("paper_step",),
    controllers=(ControllerKind.PI, ControllerKind.LMPC),
    friction_coefficients=(0.8, 0.25),
    friction_margins=(0.0, 0.2),
    horizon=10,
    duration_s=0.6,
)


def _deterministic(result):
    # Everything but timings, which vary run to run.
    return dataclasses.astuple(result)


@pytest.fixture(scope="module")
def pool_results():
    return run_sweep(GRID.cases(), max_workers=2)


def test_grid_is_the_full_product_with_pi_once_per_margin_set():
    cases = GRID.cases()
    # PI: 2 μ values at one margin; LMPC: 2 μ × 2 margins.
    assert len(cases) == 2 + 4
    assert len(set(cases)) == len(cases)


def test_aggregates_match_the_individual_runs(pool_results):
    summaries = {s.controller: s for s in summarize(pool_results)}
    for name, summary in summaries.items():
        mine = [r for r in pool_results if r.spec.controller.value == name]
        assert summary.runs == len(mine)
        # Recompute each aggregate from a fresh run of the same case (a second method).
        fresh = [run_one(r.spec).metrics for r in mine]
        slipped = np.mean([m.steps_slipping > 0 for m in fresh])
        assert summary.slip_rate == pytest.approx(slipped)
        errors = [np.hypot(*m.rms_velocity_error[:2]) for m in fresh]
        assert summary.tracking_error_max_m_s == pytest.approx(max(errors), rel=1e-9)
        assert summary.tracking_error_p50_m_s == pytest.approx(np.median(errors), rel=1e-9)
        assert summary.voltage_violation_rate == 0.0
        assert summary.peak_friction_effort_max == pytest.approx(
            max(m.peak_friction_effort for m in fresh), rel=1e-9
        )


def test_low_friction_floor_makes_the_pi_slip_and_not_on_the_nominal_floor(pool_results):
    pi = {
        r.spec.plant.friction_coefficient: r
        for r in pool_results
        if r.spec.controller is ControllerKind.PI
    }
    assert not pi[0.8].slipped
    assert pi[0.25].slipped


def test_random_cases_are_reproducible():
    a = random_cases(GRID, 3, seed=7)
    b = random_cases(GRID, 3, seed=7)
    assert a == b
    assert a != random_cases(GRID, 3, seed=8)
    mus = {c.plant.friction_coefficient for c in a}
    assert all(0.4 <= mu <= 0.9 for mu in mus)


def _local_cluster(distributed, n_workers):
    return distributed.LocalCluster(
        n_workers=n_workers,
        threads_per_worker=2,  # dask worker's default; CasADi construction must be locked
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
    )


def test_dask_cluster_gives_the_process_pool_results(pool_results):
    """On multi-threaded workers (the configuration that crashed before the CasADi lock),
    through the client, with loss reporting (none here)."""
    distributed = pytest.importorskip("distributed")
    losses = []
    with _local_cluster(distributed, 2) as cluster, distributed.Client(cluster) as client:
        dask_results = run_sweep(GRID.cases(), client, on_worker_lost=losses.append)
    assert [_deterministic(r) for r in dask_results] == [_deterministic(r) for r in pool_results]
    assert losses == []


def test_threads_give_the_process_pool_results(pool_results):
    with ThreadPoolExecutor(4) as pool:
        threaded = run_sweep(GRID.cases(), pool)
    assert [_deterministic(r) for r in threaded] == [_deterministic(r) for r in pool_results]


def _die(spec):
    os._exit(3)


def test_a_dead_pool_process_is_an_error_naming_the_lost_run(monkeypatch):
    monkeypatch.setattr(sweep_module, "run_case", _die)  # inherited by the forked workers
    with pytest.raises(SweepWorkerError, match=r"died abruptly.*0 of 6 runs.*run 0 \(pi on"):
        run_sweep(GRID.cases(), max_workers=2)


@pytest.mark.slow
def test_a_dask_worker_killed_mid_sweep_is_reported_and_its_runs_rerun():
    distributed = pytest.importorskip("distributed")
    cases = dataclasses.replace(GRID, duration_s=3.0, controllers=(ControllerKind.LMPC,)).cases()
    losses = []
    with _local_cluster(distributed, 2) as cluster, distributed.Client(cluster) as client:
        pids = client.run(os.getpid)
        with ThreadPoolExecutor(1) as side:
            sweep = side.submit(run_sweep, cases, client, on_worker_lost=losses.append)
            deadline = time.monotonic() + 60.0
            while time.monotonic() < deadline:
                busy = [w for w, keys in client.processing().items() if keys]
                if busy:
                    break
                time.sleep(0.05)
            assert busy, "no run started within 60 s"
            victim = busy[0]
            os.kill(pids[victim], signal.SIGKILL)
            results = sweep.result(timeout=300)
    assert len(results) == len(cases)  # the nanny restarted the worker; Dask reran its runs
    assert [loss.worker for loss in losses] == [victim]
    assert losses[0].runs, "the runs the dead worker held are named"
    assert "died; Dask reruns run" in losses[0].message(cases)


def test_case_runner_is_a_plain_function_of_its_spec():
    spec = GRID.cases()[0]
    assert _deterministic(run_case(spec)) == _deterministic(run_case(spec))


def test_offset_free_dimension_runs_each_mpc_both_ways_and_removes_the_load_offset():
    grid = SweepGrid(
        scenarios=("paper_step",),
        controllers=(ControllerKind.PI, ControllerKind.LMPC),
        payloads_kg=(5.0,),
        load_torques_nm=((0.3, 0.3, 0.3),),
        offset_free=(False, True),
        horizon=10,
        duration_s=2.0,
    )
    cases = grid.cases()
    # The PI takes no load estimate: once; the LMPC plain and offset-free.
    assert [(c.controller, c.options.offset_free) for c in cases] == [
        (ControllerKind.PI, False),
        (ControllerKind.LMPC, False),
        (ControllerKind.LMPC, True),
    ]
    results = [run_case(c) for c in cases]
    summaries = {s.controller: s for s in summarize(results)}
    assert set(summaries) == {"pi", "lmpc", "lmpc+offset-free"}
    assert all(s.runs == 1 for s in summaries.values())
    # Equal wheel loads turn the robot: the plain MPC keeps a yaw-rate offset that the
    # offset-free one removes (the step reaches its hold after ~0.8 s, so it dominates the RMS).
    plain = next(r for r in results if r.label == "lmpc")
    free = next(r for r in results if r.label == "lmpc+offset-free")
    assert free.rms_velocity_error[2] < 0.2 * plain.rms_velocity_error[2]
    # One run per group: the group's median yaw-rate error is that run's.
    assert summaries["lmpc"].yaw_rate_error_p50_rad_s == plain.rms_velocity_error[2]
    assert summaries["lmpc+offset-free"].voltage_violation_rate == 0.0
