"""Shared test helpers."""

import struct
from pathlib import Path

import pytest
from threadpoolctl import threadpool_limits


@pytest.fixture(autouse=True, scope="session")
def single_threaded_blas():
    """The toolkit's matrices are small: a threaded BLAS only adds contention (as in the CLI)."""
    with threadpool_limits(limits=1):
        yield


def read_png_size(path: Path) -> tuple[int, int]:
    """(width, height) from the PNG header; fails on anything that is not a PNG."""
    data = Path(path).read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"
    assert len(data) > 1000, f"{path} is suspiciously small"
    return struct.unpack(">II", data[16:24])


@pytest.fixture
def png_size():
    """The PNG-size reader, as a fixture."""
    return read_png_size
