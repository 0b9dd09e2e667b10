"""A per-user cache of compiled CasADi functions, loaded only when it can be trusted.

A shared library is code: loading one runs it with the user's rights. The cache therefore
loads a library only when

* the cache folder belongs to the user and nobody else can write to it (not group- or
  world-writable): otherwise anyone who can write there could plant a library under the
  expected name. Such a folder is refused with :class:`JITCacheError` (naming the folder and
  the fix), never silently used; compiling elsewhere on every construction (~30 s) would hide
  the problem;
* the library file belongs to the user and is not group- or world-writable, and its bytes
  have the SHA-256 recorded beside it (``<library>.sha256``) when it was compiled. A library
  that fails either check (tampered, truncated, or left by an older version without a
  record) is deleted and compiled anew, with a ``RuntimeWarning``.

The library's name carries a hash of the generated C code, the compiler flags and the CasADi
version, so a changed problem compiles anew and an unchanged one is only verified and loaded.
What is left: between the check and the load only the user (or root) can change the file, as
the folder is theirs alone. On systems without POSIX owners (Windows) only the hash is
checked.
"""

from __future__ import annotations

import hashlib
import os
import stat
import subprocess
import tempfile
import warnings

import casadi as ca

__all__ = ["JITCacheError", "compiled_function", "default_jit_cache_dir", "library_digest"]


class JITCacheError(ValueError):
    """The JIT cache folder cannot be trusted (owned by someone else, or writable by others)."""


def default_jit_cache_dir() -> str:
    """``$MECANUM_MPC_JIT_CACHE``, else ``$XDG_CACHE_HOME/mecanum_mpc/jit`` (``~/.cache``)."""
    explicit = os.environ.get("MECANUM_MPC_JIT_CACHE")
    if explicit:
        return explicit
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "mecanum_mpc", "jit")


def library_digest(path: str) -> str:
    """SHA-256 of the file's bytes, hex."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _untrusted(info: os.stat_result) -> str | None:
    """Why a file or folder with this ``stat`` is not the user's alone, or None."""
    if hasattr(os, "getuid") and info.st_uid != os.getuid():
        return f"owned by uid {info.st_uid}, not by you (uid {os.getuid()})"
    if info.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        return f"writable by others (mode {stat.filemode(info.st_mode)})"
    return None


def _trusted_folder(cache_dir: str) -> None:
    os.makedirs(cache_dir, mode=0o700, exist_ok=True)
    problem = _untrusted(os.stat(cache_dir))
    if problem is not None:
        raise JITCacheError(
            f"JIT cache folder {cache_dir} is {problem}: a library there could be anyone's "
            "code. Use a folder of your own (NMPCConfig.jit_cache_dir or $MECANUM_MPC_JIT_CACHE)"
            " or make it yours alone (chmod go-w)"
        )


def _verified(library: str) -> bool:
    """The library exists, is the user's alone and matches its recorded hash; a library
    that does not is deleted (with a warning) so that it is compiled again."""
    if not os.path.exists(library):
        return False
    record = library + ".sha256"
    info = os.lstat(library)
    problem = _untrusted(info) if stat.S_ISREG(info.st_mode) else "not a regular file"
    if problem is None:
        try:
            with open(record) as handle:
                expected = handle.read().strip()
        except OSError:
            problem = "without its hash record"
        else:
            if library_digest(library) != expected:
                problem = "not what was compiled (its SHA-256 differs from the record)"
    if problem is None:
        return True
    warnings.warn(
        f"JIT cache: {library} is {problem}; compiling it again", RuntimeWarning, stacklevel=3
    )
    for path in (library, record):
        if os.path.lexists(path):
            os.remove(path)
    return False


def compiled_function(function: ca.Function, flags: tuple[str, ...], cache_dir: str) -> ca.Function:
    """``function`` compiled to a shared library once per machine, then loaded from a cache.

    ≈ 1 s (code generation, hashing and the checks above) instead of the ≈ 30 s compile. The
    compiler is ``$CC`` (default ``gcc``). The library and its hash record are written to
    temporary files and renamed, so concurrent processes never load a half-written library
    (at worst one compiles it twice).

    Raises
    ------
    JITCacheError : ``cache_dir`` is not the user's alone
    RuntimeError : the compiler failed (its message attached)
    """
    generator = ca.CodeGenerator(f"{function.name()}.c")
    generator.add(function)
    source = generator.dump()
    key = hashlib.sha256("\0".join([source, *flags, ca.__version__]).encode()).hexdigest()[:24]
    _trusted_folder(cache_dir)
    library = os.path.join(cache_dir, f"{function.name()}_{key}.so")
    if not _verified(library):
        _compile(function.name(), source, flags, cache_dir, library)
    return ca.external(function.name(), library)


def _compile(name: str, source: str, flags: tuple[str, ...], cache_dir: str, library: str) -> None:
    with tempfile.TemporaryDirectory(dir=cache_dir) as tmp:
        c_file, out = os.path.join(tmp, "f.c"), os.path.join(tmp, "f.so")
        with open(c_file, "w") as handle:
            handle.write(source)
        command = [os.environ.get("CC", "gcc"), *flags, "-fPIC", "-shared", c_file, "-o", out]
        done = subprocess.run(command, capture_output=True, text=True, check=False)
        if done.returncode != 0:
            raise RuntimeError(f"compiling {name} failed: {done.stderr[-2000:]}")
        os.chmod(out, 0o700)  # the user's alone, whatever the umask
        record = os.path.join(tmp, "f.sha256")
        with open(record, "w") as handle:
            handle.write(library_digest(out) + "\n")
        # The record first: a reader that sees the new library sees its record too.
        os.replace(record, library + ".sha256")
        os.replace(out, library)
