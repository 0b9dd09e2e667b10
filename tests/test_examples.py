"""Every example script runs in quick mode and writes non-empty PNG figures."""

import importlib.util
from pathlib import Path

import pytest

EXAMPLES = sorted((Path(__file__).parent.parent / "examples").glob("[0-9][0-9]_*.py"))


def _load(path: Path):
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_examples_exist():
    assert len(EXAMPLES) >= 1


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_example_runs_in_quick_mode(path, tmp_path, png_size):
    _load(path).main(tmp_path, quick=True)
    figures = list(tmp_path.glob("*.png"))
    assert figures, f"{path.name} wrote no figure"
    for fig in figures:
        width, height = png_size(fig)
        assert width >= 300
        assert height >= 200
