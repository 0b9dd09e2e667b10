"""The parts every exported C project shares: the folder, OSQP's and CasADi's generated C,
the Makefile, the compiler and the record of what was written.

An exported project is one folder, self-contained C99 with no Python and no CasADi runtime::

    <name>.h            the controller's documented API (written by the controller's exporter)
    <name>.c            hand-written glue: the control flow of one step (idem)
    <name>_casadi.c/.h  the per-step numerics, CasADi functions generated as plain C
    osqp/               OSQP's generated solver (``OSQP.codegen``: its sources, the workspace)
    example.c           an example program (replays a recorded sequence, times each step)
    Makefile            ``make`` builds lib<name>.a and the example program

:func:`write_osqp_solver`, :func:`write_casadi_functions` and :func:`write_makefile` write
those parts; :class:`ExportedProject` records them and builds the project with the system
compiler (:func:`find_c_compiler`). A missing compiler is not an error for writing a project,
only for building it (:class:`CompilerNotFoundError`).
"""

from __future__ import annotations

import math
import os
import re
import shutil
import subprocess
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import casadi as ca

__all__ = [
    "CompilerNotFoundError",
    "ExportedProject",
    "StaticMemory",
    "c_array",
    "find_c_compiler",
    "prepare_directory",
    "static_memory",
    "write_casadi_functions",
    "write_daqp_solver",
    "write_makefile",
    "write_osqp_solver",
]

# Written into every project, so that a later export with ``force`` knows the folder is one.
MARKER = ".mecanum_mpc_export"

# Flags of the generated project: C99, optimised, no dynamic allocation needed at run time.
CFLAGS = "-std=c99 -O2 -Wall -Wno-unused-variable -Wno-unused-but-set-variable -fPIC"


class CompilerNotFoundError(FileNotFoundError):
    """No C compiler (``$CC``, ``cc``, ``gcc``, ``clang``) to build an exported project."""


@dataclass(frozen=True)
class StaticMemory:
    """Static memory of a built library, from ``size`` on its objects  [bytes].

    Attributes
    ----------
    data : initialised variables (.data): the solver's and controller's workspace
    bss : zero-initialised variables (.bss)
    text : code and read-only constants (.text, .rodata: flash on a microcontroller)
    """

    data: int
    bss: int
    text: int

    @property
    def ram(self) -> int:
        """Read-write static memory, data + bss  [bytes]."""
        return self.data + self.bss


@dataclass(frozen=True)
class ExportedProject:
    """What an export wrote (and, after :meth:`build`, built).

    Attributes
    ----------
    directory : the project's folder
    name : the API prefix and library name (``lib<name>.a``)
    controller : the exported controller kind (``lmpc``, ``nmpc-rti``)
    header : the API header
    library : the static library ``make`` builds (exists after :meth:`build`)
    example : the example program ``make`` builds (exists after :meth:`build`)
    static_memory : the library's static memory, None until built
    notes : what the export supports and how it differs from the Python controller
    """

    directory: Path
    name: str
    controller: str
    header: Path
    library: Path
    example: Path
    static_memory: StaticMemory | None = None
    notes: tuple[str, ...] = ()

    @property
    def static_memory_bytes(self) -> int | None:
        """Read-write static memory (data + bss) of the built library  [bytes], or None."""
        return None if self.static_memory is None else self.static_memory.ram

    def build(
        self,
        compiler: str | None = None,
        *,
        shared: bool = False,
        cflags: str | None = None,
        jobs: int = 1,
    ) -> ExportedProject:
        """Run ``make`` in the project (``shared``: also the shared library for ctypes;
        ``cflags``: instead of the Makefile's, e.g. ``-O0`` for a quick test build; ``jobs``:
        parallel compilations).

        Returns the record with :attr:`static_memory` filled in. Raises
        :class:`CompilerNotFoundError` when there is no compiler, ``RuntimeError`` with the
        compiler's output when the build fails.
        """
        cc = compiler or find_c_compiler()
        if cc is None:
            raise CompilerNotFoundError(
                "no C compiler found (set CC or install gcc/clang): the project in "
                f"{self.directory} was written but cannot be built here"
            )
        if shutil.which("make") is None:
            raise CompilerNotFoundError(f"no make found: cannot build {self.directory}")
        targets = ["all", "shared"] if shared else ["all"]
        proc = subprocess.run(
            [
                "make",
                f"-j{int(jobs)}",
                f"CC={cc}",
                *([f"CFLAGS={cflags}"] if cflags else []),
                *targets,
            ],
            cwd=self.directory,
            capture_output=True,
            text=True,
            check=False,
        )
        if proc.returncode != 0:
            raise RuntimeError(
                f"building {self.directory} failed (make exit {proc.returncode}):\n"
                f"{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}"
            )
        return replace(self, static_memory=static_memory(self.library))

    @property
    def shared_library(self) -> Path:
        """The shared library ``make shared`` builds (for loading with ctypes in tests)."""
        return self.directory / f"lib{self.name}.so"


def find_c_compiler(env: Mapping[str, str] | None = None) -> str | None:
    """The C compiler to build with: ``$CC`` if set and found, else ``cc``, ``gcc`` or
    ``clang`` on the PATH; None when there is none."""
    environ = os.environ if env is None else env
    candidates = [environ.get("CC", "").strip(), "cc", "gcc", "clang"]
    for name in candidates:
        if name:
            found = shutil.which(name.split()[0])
            if found is not None:
                return name
    return None


def check_c_name(name: str) -> None:
    """Refuse an API prefix that is not a C identifier (ASCII letters, digits, underscores, not
    starting with a digit): every exported symbol and file is named after it."""
    if not (name.isidentifier() and name.isascii()):
        raise ValueError(f"name must be a C identifier, got {name!r}")


def prepare_directory(out_dir: str | Path, *, force: bool) -> Path:
    """Create the project folder; refuse an existing non-empty one unless ``force``.

    With ``force`` the files the export writes replace those of the same name; nothing else
    in the folder is deleted. Raises ``ValueError`` naming the folder.
    """
    path = Path(out_dir)
    if path.exists() and not path.is_dir():
        raise ValueError(f"--out {path} is a file, expected a folder for the C project")
    if path.is_dir() and any(path.iterdir()) and not force:
        raise ValueError(
            f"--out {path} exists and is not empty; choose another folder or pass --force "
            "to write over it"
        )
    path.mkdir(parents=True, exist_ok=True)
    (path / MARKER).write_text("written by mecanum-mpc export\n")
    return path


def write_osqp_solver(
    solver: object, directory: Path, *, prefix: str, parameters: str = "matrices"
) -> tuple[list[str], list[str]]:
    """Write OSQP's generated solver (``OSQP.codegen``) into ``directory/osqp``.

    The generated workspace holds the solver exactly as ``solver`` (an ``osqp.OSQP``) is now:
    its scaled data, factorisation, ρ and iterate. ``parameters='matrices'`` lets the C code
    update A's values (embedded mode 2, with the factorisation code); ``'vectors'`` only q, l, u.

    Returns (the C sources, the include folders), relative to ``directory``. The workspace
    variable is ``<prefix>solver``.
    """
    if parameters not in ("vectors", "matrices"):
        raise ValueError(f"parameters must be 'vectors' or 'matrices', got {parameters!r}")
    folder = directory / "osqp"
    solver.codegen(  # type: ignore[attr-defined]
        str(folder),
        parameters=parameters,
        prefix=prefix,
        extension_name=None,
        force_rewrite=True,
    )
    # OSQP's own Makefile and example are replaced by the project's.
    for extra in ("Makefile", "emosqp.c"):
        (folder / extra).unlink(missing_ok=True)
    sources = sorted(f"osqp/src/{p.name}" for p in (folder / "src").glob("*.c"))
    sources += sorted(f"osqp/{p.name}" for p in folder.glob("*workspace.c"))
    includes = ["osqp/inc/public", "osqp/inc/private", "osqp"]
    return sources, includes


def write_daqp_solver(directory: Path) -> tuple[list[str], list[str]]:
    """Copy the vendored DAQP (``c/daqp``: its C sources, headers and MIT licence; see
    ``c/daqp/VENDORED.md``) into ``directory/daqp``.

    Returns (the C sources, the include folders), relative to ``directory``.
    """
    from importlib import resources

    origin = resources.files("mecanum_mpc.export") / "c" / "daqp"
    folder = directory / "daqp"
    sources = []
    for sub in ("src", "include"):
        (folder / sub).mkdir(parents=True, exist_ok=True)
        for item in sorted(origin.joinpath(sub).iterdir(), key=lambda p: p.name):
            if item.name.endswith((".c", ".h")):
                (folder / sub / item.name).write_bytes(item.read_bytes())
                if item.name.endswith(".c"):
                    sources.append(f"daqp/src/{item.name}")
    for extra in ("LICENSE", "VENDORED.md"):
        (folder / extra).write_bytes(origin.joinpath(extra).read_bytes())
    return sources, ["daqp/include"]


# DAQP's sources are built with the flags of its PyPI wheel (daqp 0.11.0's setup.py, without
# its -DPROFILING timer), so that the C solver rounds as the Python controller's does.
DAQP_CFLAGS = "-std=c99 -O3 -fassociative-math -fno-signed-zeros -fno-trapping-math -fPIC -w"
# The Makefile rule that builds the vendored DAQP with those flags (``write_makefile``'s rules).
DAQP_RULES = (
    f"DAQP_CFLAGS ?= {DAQP_CFLAGS}\n"
    "daqp/src/%.o: daqp/src/%.c\n"
    "\t$(CC) $(DAQP_CFLAGS) -Idaqp/include -c $< -o $@\n"
)


def write_casadi_functions(
    functions: Sequence[ca.Function], directory: Path, *, name: str
) -> tuple[str, str]:
    """Generate ``functions`` as plain C (``name``.c and ``name``.h, no CasADi runtime).

    Each function ``f`` becomes ``int f(const casadi_real** arg, casadi_real** res,
    casadi_int* iw, casadi_real* w, int mem)``; the work sizes it needs are written beside it
    as ``#define`` s (``<F>_SZ_ARG``, ``_SZ_RES``, ``_SZ_IW``, ``_SZ_W``, ``F`` upper-cased), so
    the glue can give it static buffers. Returns the source and header file names.
    """
    gen = ca.CodeGenerator(
        f"{name}.c",
        {"with_header": True, "casadi_real": "double", "casadi_int": "long long int"},
    )
    for f in functions:
        gen.add(f)
    cwd = os.getcwd()
    try:
        os.chdir(directory)  # CasADi writes into the working folder
        gen.generate()
    finally:
        os.chdir(cwd)
    sizes = [
        f"#define {f.name().upper()}_SZ_{what.upper()} {getattr(f, 'sz_' + what)()}"
        for f in functions
        for what in ("arg", "res", "iw", "w")
    ]
    header = directory / f"{name}.h"
    extra = "\n/* Work sizes of the functions above (mecanum-mpc export). */\n" + "\n".join(sizes)
    header.write_text(header.read_text() + extra + "\n")
    return f"{name}.c", f"{name}.h"


def write_makefile(
    directory: Path,
    *,
    name: str,
    sources: Iterable[str],
    includes: Iterable[str],
    example: str,
    libs: str = "-lm",
    rules: str = "",
) -> Path:
    """A Makefile: ``make`` builds ``lib<name>.a`` and the program ``example``;
    ``make shared`` also ``lib<name>.so`` (for ctypes); ``make clean``. ``rules``: extra
    Makefile text before the generic ``%.o`` rule (e.g. a vendored library's own flags)."""
    srcs = " \\\n\t".join(sources)
    incs = " ".join(f"-I{i}" for i in includes)
    text = f"""# Generated by mecanum-mpc export.
# make: lib{name}.a and ./example; make shared: lib{name}.so
CC ?= cc
CFLAGS ?= {CFLAGS}
INCLUDES = -I. {incs}
LDLIBS = {libs}

SRCS = {srcs}
OBJS = $(SRCS:.c=.o)

.PHONY: all shared clean
all: lib{name}.a example
{rules}
%.o: %.c
\t$(CC) $(CFLAGS) $(INCLUDES) -c $< -o $@

lib{name}.a: $(OBJS)
\tar rcs $@ $^

example: {example} lib{name}.a
\t$(CC) $(CFLAGS) $(INCLUDES) -o $@ {example} lib{name}.a $(LDLIBS)

shared: lib{name}.so
lib{name}.so: $(OBJS)
\t$(CC) -shared -o $@ $^ $(LDLIBS)

clean:
\trm -f $(OBJS) lib{name}.a lib{name}.so example
"""
    path = directory / "Makefile"
    path.write_text(text)
    return path


_SIZE_LINE = re.compile(r"^\s*(\d+)\s+(\d+)\s+(\d+)\s+\d+\s+[0-9a-fA-F]+\s+(.*)$")


def static_memory(library: Path) -> StaticMemory | None:
    """Sum of ``size``'s text, data and bss over the objects of a static library; None when
    ``size`` is not installed."""
    tool = shutil.which("size")
    if tool is None:
        return None
    out = subprocess.run(
        [tool, str(library)], capture_output=True, text=True, check=True
    ).stdout.splitlines()
    text = data = bss = 0
    for line in out:
        m = _SIZE_LINE.match(line)
        if m:
            text += int(m.group(1))
            data += int(m.group(2))
            bss += int(m.group(3))
    return StaticMemory(data=data, bss=bss, text=text)


def c_array(values: Iterable[float | int], *, per_line: int = 4, integer: bool = False) -> str:
    """Comma-separated C literals (doubles as ``%.17g``, which round-trip exactly)."""
    vals = list(values)
    if not integer and not all(math.isfinite(float(v)) for v in vals):
        raise ValueError("c_array: a constant of the exported controller is not finite")
    items = [str(int(v)) if integer else f"{float(v):.17g}" for v in vals]
    if not integer:
        items = [s if any(c in s for c in ".eE") else s + ".0" for s in items]
    lines = [", ".join(items[i : i + per_line]) for i in range(0, len(items), per_line)]
    return ",\n    ".join(lines) if lines else "0"
