"""Write the bytecode of the modules this project's processes import, not of the whole venv.

Compiling every installed module at install (uv's ``--compile-bytecode``, pip's default) is
9,300 files and about 25 CPU-s on the 2-core machine, a third of the venv step (measured
2026-12-25: 12 s on both cores). The test suite and the book import about 3,200 of them (the
``.pyc`` files a whole ``make test`` wrote with bytecode writing on). This script, run by the
Makefile after uv's install, imports the project's stacks in a few processes side by side with
bytecode writing on (``PYTHONDONTWRITEBYTECODE`` removed from their environment), so that every
module they import is compiled once and written beside its source, as the interpreter does.

What it misses is not wrong, only slower: a process that imports a module without bytecode
compiles it in memory (every process, under ``PYTHONDONTWRITEBYTECODE=1``), as with no bytecode
at all. A stack that fails to import is reported in one line and the others still run; the
Makefile then compiles the whole venv (``compileall``) instead, so the venv never ends up
without bytecode.

Usage: ``python scripts/compile_bytecode.py`` (exit status 0 when every stack imported).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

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


def main() -> int:
    """Import every stack of :data:`STACKS` side by side with bytecode writing on; 0 if all imported."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    # pyplot without a display; debugpy's note that frozen modules may hide breakpoints, not shown
    env.update(MPLBACKEND="Agg", PYDEVD_DISABLE_FILE_VALIDATION="1")
    start = time.perf_counter()
    procs = {name: subprocess.Popen([sys.executable, "-c", _IMPORT, *mods], env=env,
                                    stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
             for name, mods in STACKS.items()}
    errors = {name: proc.communicate()[1] for name, proc in procs.items()}
    failed = [name for name, proc in procs.items() if proc.returncode != 0]
    secs = time.perf_counter() - start
    if failed:
        lines = [errors[name].strip().splitlines()[-1] if errors[name].strip()
                 else f"exit {procs[name].returncode}" for name in failed]
        print(f"compile_bytecode: stacks {', '.join(failed)} did not import entirely ({secs:.0f} s): "
              + " | ".join(lines), file=sys.stderr)
        return 1
    print(f"compile_bytecode: the bytecode of {len(STACKS)} import stacks written in {secs:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
