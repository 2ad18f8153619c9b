"""Write the bytecode of the modules this project's processes import, not of the whole venv.

Compiling every installed module at install (uv's ``--compile-bytecode``, pip's default) is
9,300 files and about 25 CPU-s on the 2-core machine, a third of the venv step (measured
2026-12-25: 12 s on both cores). The test suite and the book import about 3,300 of them. Their
files are listed in ``scripts/bytecode_modules.txt`` (relative to site-packages, recorded by
``make lock`` with ``--record`` for the pinned ``constraints.txt``, whose digest heads the list).
This script, run by the Makefile after uv's install, compiles the listed files and the package's
own modules in a process per core, and writes each ``.pyc`` beside its source as the interpreter
would at import (``py_compile``: the same file, the same source stamp). Compiling the files, not
importing them, skips what the modules execute at import: 9 CPU-s and 4.8 s on the 2-core machine,
against 17 CPU-s and 10.7 s for importing the stacks (2026-12-25, the same 3,289 files).

When the list is missing or was recorded for other constraints (a ``constraints.txt`` changed
without ``make lock``), the stacks are imported instead, side by side with bytecode writing on
(``PYTHONDONTWRITEBYTECODE`` removed from their environment), as before the list existed; a line
says so. What either way misses is not wrong, only slower: a process that imports a module
without bytecode compiles it in memory (every process, under ``PYTHONDONTWRITEBYTECODE=1``), as
with no bytecode at all. A stack that fails to import is reported in one line and the others
still run; the Makefile then compiles the whole venv (``compileall``) instead, so the venv never
ends up without bytecode.

Usage: ``python scripts/compile_bytecode.py`` (exit status 0 when every file compiled or every
stack imported); ``python scripts/compile_bytecode.py --record`` imports the stacks and writes the
list (``make lock``).
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import sysconfig
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: The files of the stacks' modules, relative to site-packages (``--record`` writes it).
MODULE_LIST = ROOT / "scripts" / "bytecode_modules.txt"
CONSTRAINTS = ROOT / "constraints.txt"
#: The package's own modules: compiled from its folder (an editable install), never listed.
PACKAGE = ROOT / "enrs"

#: The stacks, each imported in a process of its own (side by side): the models and the notebooks'
#: scientific imports (every module of the package, which imports what it uses; numba's compiler
#: loads at a first compilation); the notebook kernels, papermill and the sweeps' Dask; the book
#: build (Jupyter Book, Sphinx and docutils whole, the extensions of book/_config.yml and Jupyter
#: Book's defaults); the tests' own tools. ``name.*``: the package and all its modules.
STACKS: dict[str, tuple[str, ...]] = {
    "science": (
        "numpy", "scipy.linalg", "scipy.stats", "scipy.special", "scipy.optimize", "scipy.integrate",
        "scipy.interpolate", "scipy.sparse", "pandas", "xarray", "dask.array", "netCDF4", "matplotlib",
        "matplotlib.pyplot", "matplotlib.figure", "matplotlib.backends.backend_agg", "numba", "numba:compile",
        "llvmlite.binding", "yaml", "pymap3d", "filterpy.kalman", "enrs", "enrs.*",
    ),
    "kernels": (
        "IPython", "ipykernel.kernelapp", "ipykernel.ipkernel", "ipykernel.zmqshell", "ipykernel.debugger",
        "debugpy.server.api", "matplotlib_inline.backend_inline", "papermill", "papermill.cli", "nbclient",
        "nbformat", "jupyter_client", "jupyter_client.manager", "zmq", "tornado", "distributed",
        "dask.distributed", "distributed.nanny", "distributed.worker", "tqdm",
    ),
    "book": (
        "jupyter_book.cli.main", "jupyter_book.sphinx", "sphinx.*", "docutils.*", "myst_nb.*",
        "myst_parser.*", "sphinx_book_theme", "pydata_sphinx_theme", "a11y_pygments.*", "sphinx_design.*",
        "sphinx_togglebutton", "sphinx_copybutton", "sphinx_comments", "sphinx_external_toc",
        "sphinx_multitoc_numbering", "sphinx_thebe", "sphinxcontrib.bibtex", "sphinx_jupyterbook_latex",
        "sphinx-mathjax-offline", "jupyter_cache", "sqlalchemy", "pygments.lexers.python",
        "pygments.formatters.html", "snowballstemmer", "bs4",
    ),
    "tests": ("pytest", "_pytest.*", "xdist.*", "execnet", "playwright.sync_api", "requests", "urllib3"),
}


def module_exists(name: str) -> bool:
    """Whether the module (or package) ``name`` of :data:`STACKS` is installed, found without importing it.

    ``name.*`` and ``name:action`` name the module ``name``.
    """
    import importlib.util
    from pathlib import Path

    parts = name.split(":", 1)[0].removesuffix(".*").split(".")
    top = importlib.util.find_spec(parts[0])  # a top-level lookup imports nothing
    if top is None:
        return False
    dirs = [Path(d) for d in (top.submodule_search_locations or [])]
    for part in parts[1:]:
        hits = [d for d in dirs
                if (d / part).is_dir() or (d / f"{part}.py").exists() or any(d.glob(f"{part}.*.so"))]
        if not hits:
            return False
        dirs = [d / part for d in hits if (d / part).is_dir()]
    return True


_IMPORT = """
import importlib, pkgutil, sys
failed = []
def load(name):
    try:
        return importlib.import_module(name)
    except BaseException as exc:  # a missing optional module: the rest still gets its bytecode
        failed.append(f"{name} ({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})")


for name in sys.argv[1:]:
    if name == "numba:compile":  # numba's compiler modules load at the first compilation
        import numba
        numba.njit(cache=False)(lambda x: x + 1)(1)
    elif name.endswith(".*"):  # the whole package (its modules that import without error)
        pkg = load(name[:-2])
        for info in pkgutil.walk_packages(pkg.__path__ if pkg else [], name[:-1], onerror=lambda n: None):
            if info.name.rsplit(".", 1)[-1] == "__main__":  # a command line, run at import
                continue
            try:
                importlib.import_module(info.name)
            except BaseException:  # a module needing what is not installed (sphinx.testing's fixtures...)
                pass
    else:
        load(name)
if failed:
    print("cannot import: " + "; ".join(failed), file=sys.stderr)
    sys.exit(1)
"""
#: Appended to :data:`_IMPORT` by ``--record``: the files of every module the stack loaded.
_REPORT = """
import json
files = (getattr(m, "__file__", None) for m in list(sys.modules.values()))
print(json.dumps(sorted({f for f in files if isinstance(f, str)})))
"""


def constraints_digest(path: Path = CONSTRAINTS) -> str:
    """The first 16 hex digits of the SHA-256 of ``path``'s bytes: the list's header names it."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def site_packages() -> Path:
    """The running interpreter's site-packages (the venv's, run as ``.venv/bin/python``)."""
    return Path(sysconfig.get_path("purelib")).resolve()


def read_list(path: Path = MODULE_LIST, constraints: Path = CONSTRAINTS) -> list[str] | None:
    """The listed files (relative to site-packages), or None when the list is missing or its header
    names another ``constraints`` digest (a stale list)."""
    try:
        lines = Path(path).read_text().splitlines()
    except FileNotFoundError:
        return None
    if not lines or lines[0] != f"# constraints {constraints_digest(constraints)}":
        return None
    return [line for line in lines[1:] if line and not line.startswith("#")]


def _compile_chunk(files: list[str]) -> int:
    import py_compile

    TIMESTAMP = py_compile.PycInvalidationMode.TIMESTAMP  # noqa: N806 - the enum member's name
    done = 0
    for f in files:
        # the .pyc the import system would write for it: its source stamp (not the hash that
        # SOURCE_DATE_EPOCH would select), at cache_from_source's path
        try:
            py_compile.compile(f, doraise=True, quiet=2, invalidation_mode=TIMESTAMP)
            done += 1
        except (py_compile.PyCompileError, OSError):  # a file this platform lacks, or a broken one
            pass
    return done


def compile_files(files: list[str], workers: int | None = None) -> int:
    """Compile ``files`` (paths of ``.py`` files) to their ``__pycache__`` bytecode, ``workers``
    processes side by side (default: one per core); returns how many were compiled."""
    workers = max(1, min(workers or os.cpu_count() or 1, len(files) or 1))
    if workers == 1:
        return _compile_chunk(files)
    from concurrent.futures import ProcessPoolExecutor

    chunks = [files[i::workers] for i in range(workers)]  # interleaved: each chunk a mix of sizes
    with ProcessPoolExecutor(workers) as pool:
        return sum(pool.map(_compile_chunk, chunks))


def _import_stacks(report: bool) -> tuple[list[str], set[str]]:
    """Import every stack in a process of its own, side by side, bytecode writing on.

    Returns the stacks that failed and, with ``report``, the files of the modules they loaded.
    """
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    # pyplot without a display; debugpy's note that frozen modules may hide breakpoints, not shown
    env.update(MPLBACKEND="Agg", PYDEVD_DISABLE_FILE_VALIDATION="1")
    code = _IMPORT + (_REPORT if report else "")
    procs = {name: subprocess.Popen([sys.executable, "-c", code, *mods], env=env,
                                    stdout=subprocess.PIPE if report else subprocess.DEVNULL,
                                    stderr=subprocess.PIPE, text=True)
             for name, mods in STACKS.items()}
    outs = {name: proc.communicate() for name, proc in procs.items()}
    failed = [name for name, proc in procs.items() if proc.returncode != 0]
    for name in failed:
        err = outs[name][1].strip()
        print(f"compile_bytecode: stack {name} did not import entirely: "
              + (err.splitlines()[-1] if err else f"exit {procs[name].returncode}"), file=sys.stderr)
    files: set[str] = set()
    if report:
        for name, (out, _) in outs.items():
            if name not in failed:
                files.update(json.loads(out.strip().splitlines()[-1]))
    return failed, files


def record(path: Path = MODULE_LIST) -> int:
    """Import the stacks and write the list of their module files under site-packages; 0 if all imported."""
    failed, files = _import_stacks(report=True)
    if failed:
        return 1
    site = site_packages()
    rel = sorted({str(Path(f).resolve().relative_to(site)) for f in files
                  if f.endswith(".py") and Path(f).resolve().is_relative_to(site)})
    Path(path).write_text("\n".join([f"# constraints {constraints_digest()}", *rel]) + "\n")
    print(f"compile_bytecode: {len(rel)} module files of {len(STACKS)} import stacks listed in {path.name}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Compile the listed modules (or import every stack when the list is stale); 0 on success."""
    argv = sys.argv[1:] if argv is None else argv
    if argv == ["--record"]:
        return record()
    if argv:
        print(f"compile_bytecode: unknown arguments {argv!r} (none, or --record)", file=sys.stderr)
        return 2
    start = time.perf_counter()
    listed = read_list()
    if listed is not None:
        site = site_packages()
        files = [str(site / f) for f in listed] + sorted(str(p) for p in PACKAGE.rglob("*.py"))
        done = compile_files(files)
        print(f"compile_bytecode: the bytecode of {done} modules (the list's and the package's) written in "
              f"{time.perf_counter() - start:.0f} s")
        return 0
    print(f"compile_bytecode: {MODULE_LIST.name} is missing or for other constraints ('make lock' records "
          "it): importing the stacks instead", file=sys.stderr)
    failed, _ = _import_stacks(report=False)
    secs = time.perf_counter() - start
    if failed:
        return 1
    print(f"compile_bytecode: the bytecode of {len(STACKS)} import stacks written in {secs:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
