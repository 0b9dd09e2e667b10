"""The private OSQP fast path is used only behind a version guard (issue 11, dependencies).

An osqp-python outside the supported range fails at import with a message naming the versions;
a version the private path is not verified on, or a compiled solver without the attributes it
calls, falls back to the public API, with the same solutions.
"""

import subprocess
import sys
import textwrap
import types

import numpy as np
import osqp
import pytest
import scipy.sparse as sp

from mecanum_mpc.controllers import osqp_workspace
from mecanum_mpc.controllers.osqp_workspace import (
    OSQP_SUPPORTED,
    RAW_PATH_VERSIONS,
    OSQPSettings,
    OSQPWorkspace,
    check_osqp,
    osqp_version,
)


def test_installed_osqp_is_supported_and_pinned_alike():
    check_osqp()  # does not raise
    assert OSQP_SUPPORTED[0] <= osqp_version() < OSQP_SUPPORTED[1]
    assert osqp_version(types.SimpleNamespace(__version__="1.1.3rc1")) == (1, 1, 3)
    assert osqp_version(types.SimpleNamespace()) == ()
    # pyproject.toml states the same range as the guard.
    import tomllib
    from pathlib import Path

    project = tomllib.loads(Path(__file__).parents[1].joinpath("pyproject.toml").read_text())
    assert "osqp>=1.0,<2" in project["project"]["dependencies"]
    assert OSQP_SUPPORTED == ((1, 0), (2, 0))


@pytest.mark.parametrize(
    ("fake", "found"),
    [
        (types.SimpleNamespace(__version__="0.6.7", OSQP=object), "found 0.6.7, lacking"),
        (types.SimpleNamespace(__version__="2.0.0", OSQP=object, SolverStatus=object), "2.0.0"),
        (types.SimpleNamespace(OSQP=object, SolverStatus=object), "found unknown"),
    ],
)
def test_an_incompatible_osqp_is_refused_with_the_versions_named(fake, found):
    with pytest.raises(ImportError, match=r"needs osqp >= 1\.0, < 2\.0 \(found ") as info:
        check_osqp(fake)
    assert found in str(info.value)


def test_importing_the_controller_with_an_old_osqp_fails_clearly():
    """A fake osqp 0.6 in place of the real one: the import stops with the guard's message
    (before: an AttributeError about ``osqp.SolverStatus``)."""
    script = """
        import sys, types
        sys.modules["osqp"] = types.SimpleNamespace(__version__="0.6.3", OSQP=object)
        try:
            import mecanum_mpc.controllers.lmpc
        except ImportError as exc:
            print(exc)
        else:
            print("imported")
    """
    res = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(script)], capture_output=True, text=True, timeout=120
    )
    assert res.returncode == 0, res.stderr
    assert "mecanum_mpc needs osqp >= 1.0, < 2.0 (found 0.6.3" in res.stdout


def _small_qp():
    """min ½xᵀPx + qᵀx s.t. l ≤ Ax ≤ u with a known solution: P = I, q = (−2, −2), x ≤ 1
    componentwise and x₁ + x₂ ≤ 1.5 → x* = (0.75, 0.75) (symmetric, on the sum constraint)."""
    P = sp.csc_matrix(np.eye(2))
    q = np.array([-2.0, -2.0])
    A = sp.csc_matrix(np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]))
    lo = np.array([-1e3, -1e3, -1e3])
    hi = np.array([1.0, 1.0, 1.5])
    return P, q, A, lo, hi


def _solve(workspace):
    _, q, _, lo, hi = _small_qp()
    workspace.update(q, lo, hi, None)
    workspace.warm_start(np.zeros(2), np.zeros(3))
    return workspace.solve()


def _workspace():
    settings = OSQPSettings(eps_abs=1e-9, eps_rel=1e-9, max_iter=10000).osqp_kwargs()
    return OSQPWorkspace(*_small_qp(), settings)


def test_fast_path_on_verified_versions_and_its_answer():
    workspace = _workspace()
    if RAW_PATH_VERSIONS[0] <= osqp_version() < RAW_PATH_VERSIONS[1]:
        assert workspace._raw is not None
    out = _solve(workspace)
    assert out.status == osqp.SolverStatus.OSQP_SOLVED
    np.testing.assert_allclose(out.x, [0.75, 0.75], atol=1e-6)


@pytest.mark.parametrize("how", ["unverified version", "compiled solver lacks an attribute"])
def test_public_api_fallback_gives_the_same_solution(monkeypatch, how):
    reference = _solve(_workspace())
    if how == "unverified version":
        monkeypatch.setattr(osqp_workspace, "osqp_version", lambda module=osqp: (1, 9, 0))
    else:
        real_raw = osqp_workspace._raw_solver

        def without_warm_start(solver, version):
            stripped = types.SimpleNamespace(_solver=types.SimpleNamespace(solve=None))
            assert real_raw(stripped, version) is None
            return real_raw(stripped, version)

        monkeypatch.setattr(osqp_workspace, "_raw_solver", without_warm_start)
    workspace = _workspace()
    assert workspace._raw is None
    out = _solve(workspace)
    assert out.status == osqp.SolverStatus.OSQP_SOLVED
    np.testing.assert_allclose(out.x, [0.75, 0.75], atol=1e-6)
    np.testing.assert_allclose(out.x, reference.x, atol=1e-8)
    np.testing.assert_allclose(out.y, reference.y, atol=1e-6)


def test_linear_mpc_on_the_public_path_gives_the_fast_paths_voltages(monkeypatch):
    from mecanum_mpc.closed_loop import run_closed_loop
    from mecanum_mpc.controllers.lmpc import LinearMPC, LMPCConfig
    from mecanum_mpc.controllers.tuning import OFFLINE_STEP_BUDGET_S, MPCTuning
    from mecanum_mpc.params import PlatformParams
    from mecanum_mpc.reference import SampledReference
    from mecanum_mpc.simulator import Simulator

    def run():
        # The offline budget: a wall-clock one stops solves wherever the machine's load says.
        tuning = MPCTuning(horizon=8, step_budget_s=OFFLINE_STEP_BUDGET_S)
        config = LMPCConfig(params=PlatformParams(), tuning=tuning)
        reference = SampledReference.step(np.array([0.5, 0.1, 0.0]), 0.01, 0.1)
        return run_closed_loop(Simulator(), LinearMPC(config), reference)

    fast = run()
    monkeypatch.setattr(osqp_workspace, "osqp_version", lambda module=osqp: (1, 9, 0))
    public = run()
    # Same algorithm, same data: the voltages agree to far below the solver tolerance's effect.
    np.testing.assert_allclose(public.applied_voltages, fast.applied_voltages, atol=1e-6)
