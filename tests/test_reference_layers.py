"""The reference and the envelope depend one way: profile -> envelope -> reference.

The envelope judges a scenario by its Ruckig profile and the reference applies the envelope's
policy; before, each imported the other inside a function (a cycle hidden at call time)."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import mecanum_mpc
from mecanum_mpc import reference, reference_profile

PACKAGE = Path(mecanum_mpc.__file__).parent


def _imports(module: str) -> list[tuple[str, bool]]:
    """(imported module, at module level) for every import statement in ``module``."""
    tree = ast.parse((PACKAGE / f"{module}.py").read_text())
    top = set(map(id, tree.body))
    guarded = {  # `if TYPE_CHECKING:` blocks count as module level: they never run
        id(n) for stmt in tree.body if isinstance(stmt, ast.If) for n in stmt.body
    }
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module:
            found.append((node.module, id(node) in top or id(node) in guarded))
        elif isinstance(node, ast.Import):
            found += [(a.name, id(node) in top or id(node) in guarded) for a in node.names]
    return found


def test_importing_the_envelope_does_not_import_the_reference():
    code = (
        "import sys, mecanum_mpc.envelope; "
        "print('mecanum_mpc.reference' in sys.modules, 'mecanum_mpc.reference_profile' in "
        "sys.modules)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout.split()
    assert out == ["False", "True"]


def test_no_import_at_call_time_between_reference_and_envelope():
    for module, other in (("reference", "envelope"), ("envelope", "reference")):
        for name, top_level in _imports(module):
            if name.startswith(f"mecanum_mpc.{other}"):
                assert top_level, f"{module} imports {name} inside a function"
    assert not any(n == "mecanum_mpc.reference" for n, _ in _imports("envelope"))
    assert not any(n.startswith("mecanum_mpc.envelope") for n, _ in _imports("reference_profile"))
    assert not any(n == "mecanum_mpc.reference" for n, _ in _imports("reference_profile"))


def test_the_reference_types_are_the_profiles():
    assert reference.Reference is reference_profile.Reference
    assert reference.SampledReference is reference_profile.SampledReference
    assert reference.MAX_REFERENCE_SAMPLES == reference_profile.MAX_REFERENCE_SAMPLES
