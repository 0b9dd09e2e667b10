"""The JIT cache loads only the user's own, unmodified libraries (issue 11, dependencies).

Refused: a cache folder owned by someone else or writable by others (an error); a library that
is not the one compiled (tampered, no hash record, writable by others, someone else's): it is
deleted and compiled again, with a warning.
"""

import os
import shutil
import stat

import casadi as ca
import numpy as np
import pytest

from mecanum_mpc.controllers.nmpc import jit_cache
from mecanum_mpc.controllers.nmpc.jit_cache import JITCacheError, compiled_function, library_digest

pytestmark = pytest.mark.skipif(
    shutil.which(os.environ.get("CC", "gcc")) is None, reason="no C compiler"
)


def _probe():
    x = ca.SX.sym("x")
    return ca.Function("jit_probe", [x], [ca.sin(x) * 2.0])


def _cache(tmp_path):
    folder = tmp_path / "cache"
    folder.mkdir(mode=0o700)
    folder.chmod(0o700)  # whatever the umask
    return folder


def _library(folder):
    (lib,) = folder.glob("jit_probe_*.so")
    return lib


@pytest.fixture
def compiles(monkeypatch):
    """Counts the compiler runs."""
    count = []
    real = jit_cache._compile

    def counting(*args, **kwargs):
        count.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(jit_cache, "_compile", counting)
    return count


def _value(function):
    return float(function(0.3))


def test_compiled_once_with_a_record_then_loaded(tmp_path, compiles):
    folder = _cache(tmp_path)
    first = compiled_function(_probe(), ("-O1",), str(folder))
    lib = _library(folder)
    assert (folder / (lib.name + ".sha256")).read_text().strip() == library_digest(str(lib))
    assert not lib.stat().st_mode & (stat.S_IWGRP | stat.S_IWOTH)
    again = compiled_function(_probe(), ("-O1",), str(folder))
    assert len(compiles) == 1
    assert _value(first) == _value(again) == pytest.approx(2.0 * np.sin(0.3), rel=1e-15)


def _tamper(lib):
    data = bytearray(lib.read_bytes())
    data[-1] ^= 0xFF  # one flipped byte at the end: still loads, but is not what was compiled
    lib.write_bytes(bytes(data))


@pytest.mark.parametrize(
    ("spoil", "why"),
    [
        (_tamper, "SHA-256 differs"),
        (lambda lib: os.remove(str(lib) + ".sha256"), "without its hash record"),
        (lambda lib: lib.chmod(0o777), "writable by others"),
    ],
    ids=["tampered", "no record", "world-writable file"],
)
def test_a_library_that_fails_a_check_is_compiled_again(tmp_path, compiles, spoil, why):
    folder = _cache(tmp_path)
    compiled_function(_probe(), ("-O1",), str(folder))
    lib = _library(folder)
    spoil(lib)
    with pytest.warns(RuntimeWarning, match=why):
        function = compiled_function(_probe(), ("-O1",), str(folder))
    assert len(compiles) == 2
    assert _value(function) == pytest.approx(2.0 * np.sin(0.3), rel=1e-15)
    assert (folder / (lib.name + ".sha256")).read_text().strip() == library_digest(str(lib))


@pytest.mark.parametrize("mode", [0o777, 0o770], ids=["world-writable", "group-writable"])
def test_a_folder_others_can_write_is_refused(tmp_path, compiles, mode):
    folder = _cache(tmp_path)
    folder.chmod(mode)
    with pytest.raises(JITCacheError, match=r"writable by others.*chmod go-w"):
        compiled_function(_probe(), ("-O1",), str(folder))
    assert compiles == []
    assert list(folder.iterdir()) == []


def _foreign_uid():
    if not hasattr(os, "geteuid") or os.geteuid() != 0:
        pytest.skip("changing a file's owner needs root")
    return 65534 if os.getuid() != 65534 else 65533  # "nobody"


def test_a_folder_owned_by_someone_else_is_refused(tmp_path, compiles):
    folder = _cache(tmp_path)
    os.chown(folder, _foreign_uid(), -1)
    with pytest.raises(JITCacheError, match=r"owned by uid \d+, not by you"):
        compiled_function(_probe(), ("-O1",), str(folder))
    assert compiles == []


def test_a_library_owned_by_someone_else_is_compiled_again(tmp_path, compiles):
    folder = _cache(tmp_path)
    compiled_function(_probe(), ("-O1",), str(folder))
    os.chown(_library(folder), _foreign_uid(), -1)
    with pytest.warns(RuntimeWarning, match="owned by uid"):
        compiled_function(_probe(), ("-O1",), str(folder))
    assert len(compiles) == 2
    assert _library(folder).stat().st_uid == os.getuid()


def test_a_new_cache_folder_is_private(tmp_path):
    folder = tmp_path / "fresh" / "jit"
    compiled_function(_probe(), ("-O1",), str(folder))
    assert stat.S_IMODE(folder.stat().st_mode) & 0o077 == 0
