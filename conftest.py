"""Shared pytest fixtures: one strict build of the whole book per test session.

The book tests (tests/test_book_build.py, tests/test_book_browser.py) share a single build: every
notebook is executed with its own small defaults by papermill, then Jupyter Book builds the HTML
strictly (``-W -n --keep-going``) into a temporary directory. The notebooks' kernels are forked
from one pre-imported kernel server (scripts/kernel_zygote.py; ``ENRS_TEST_FRESH_KERNELS=1``
starts each fresh, as ``make book`` does); tests/test_kernel_zygote.py checks that a forked
kernel's outputs are a fresh kernel's. Under pytest-xdist all book tests
carry ``xdist_group("book")`` and the Makefile runs ``--dist loadgroup``, so they land on one
worker and the build happens once.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys
import tempfile
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from contextlib import chdir, contextmanager, nullcontext
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import yaml

# One BLAS thread in every test process and notebook kernel (inherited by the xdist workers and by
# papermill's kernels): the suite already runs two workers and two notebooks on two cores, and the
# small matrices of these models run slower on threads that compete (a stacked 19x19 expm in the
# strapdown test: 0.3 s on one thread, 2-20 s on OpenBLAS's threads of the shared cores).
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):  # as the Makefile's
    os.environ.setdefault(_var, "1")

REPO = Path(__file__).resolve().parent
BOOK_SRC = REPO / "book"
NOTEBOOK_SRC = REPO / "notebooks"
NOTES_SRC = REPO / "docs" / "notes"
#: Executed notebooks land here, relative to the book root; _toc.yml points at this folder.
EXECUTED = "executed"
#: Per-notebook limit when the book tests execute notebooks (each must run in < 60 s).
NOTEBOOK_TIMEOUT_S = int(os.environ.get("ENRS_NOTEBOOK_TIMEOUT_S", "600"))
BOOK_BUILD_TIMEOUT_S = 1800
#: CPU seconds each notebook took at its small defaults (user + system time of papermill and its
#: kernel, from wait4; two at a time in the writers-first order, from a fresh clone's empty results,
#: data/cache and numba caches, on the shared 2-core machine, 2026-12-22, load 5-9), to start the
#: long ones first; 05b and 07 at 180 s (05b loads the analyses 08_anomaly stores at that span). A
#: notebook missing here counts 10 s; the order changes no output.
EXPECTED_S = {
    "05_results": 29, "08_anomaly": 21, "sweep_summary": 20, "07_beyond": 18, "05b_sensitivities": 14,
    "appendix_j_46ciris": 11, "appendix_c_ins_comparison": 10, "05c_error_budget": 9, "03b_ins_model": 9,
    "appendix_i_22dgps": 8, "03a_scenario": 8, "appendix_d_128nrs": 8, "appendix_e_97nrs": 8,
    "appendix_g_89enrs": 7, "05a_precision": 7, "appendix_k_48enrs": 7, "appendix_h_48enrsp": 7,
    "appendix_f_69nrs": 7, "06_conclusions": 6, "03c_aiding_models": 4, "experiment": 4, "02_ekf": 4,
    "01_introduction": 3, "04_enrs": 3, "03_nrs": 3, "appendix_b_dynamics": 2, "appendix_a_states": 2,
}
#: Notebooks that fill the results store, with the calls that mark a reader of what they store:
#: the thesis program and its covariance analyses (05_results; 05c_error_budget reads only the
#: latter) and the velocity-aiding study (08_anomaly). A reader starts only after its writers,
#: so it loads their results and never computes them a second time.
WRITERS = {"05_results": ("thesis_program", "thesis_covariance"),
           # 05b's case_tables reads the baseline analyses 08 stores for its six filters
           "08_anomaly": ("run_study", "case_tables")}
#: The slowest model tests (``pytest --durations``, fresh-clone CI on the 2-core machine,
#: 2026-12-25), queued first: under ``--dist loadgroup`` the book group starts first anyway (the
#: largest work unit) and these start beside it instead of ending the run on one core while the
#: other waits (the list of 2026-12-22 had gone stale: three of its six took 0.2-1.3 s, while
#: tests of 4-7 s, the strapdown kernel's first compilation and a sweep test among them, came near
#: the end of the collection order). Only tests whose time is their own call, not a module fixture
#: that the rest of their module would have to build again.
SLOW_FIRST = (
    # first those that use none of the engine's compiled kernels: they run while the book's kernel
    # server compiles (or loads) those, which the later ones then load from numba's cache
    "tests/test_sweep.py::test_run_resume_and_collect",  # 13
    "tests/test_kernel_zygote.py::test_run_serves_the_commands_kernels_and_returns_its_status",  # 5-9
    "tests/test_sweep.py::test_shrink_status_and_sweep_files_write_collected",  # 5-7
    "tests/test_profiles.py::test_navigation_equations_reproduce_position_and_velocity",  # 3-7
    "tests/test_strapdown.py::test_compiled_integration_matches_the_numpy_reference",  # 4 + 4, own kernel
    "tests/test_reliability.py::test_a_failing_sweep_point_is_one_line_and_the_kernel_is_quiet",  # 5-8
    "tests/test_reliability.py::test_ctrl_c_with_two_workers_is_one_line",  # 5.5
    "tests/test_reference_rows.py::test_rows_do_not_depend_on_the_blas_kernels",  # 5-7
    "tests/test_parallel.py::test_load_or_run_many_equals_load_or_run_alone_bitwise",  # 6-7
    "tests/test_display_figures.py::test_the_package_figures_lie_on_their_canvas",  # 4-5
    "tests/test_display_figures.py::test_panel_titles_at_the_top_edge_are_the_automatic_placement_to_the_byte",
)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Queue :data:`SLOW_FIRST` before the other tests (a stable sort: the rest keep their order)."""
    rank = {nodeid: i for i, nodeid in enumerate(SLOW_FIRST)}
    items.sort(key=lambda item: rank.get(item.nodeid.split("[", 1)[0], len(rank)))


@dataclass(frozen=True)
class BookBuild:
    """Outcome of the session's book build.

    Attributes
    ----------
    root : Path
        Book source root of the build (a copy of ``book/`` with executed notebooks).
    html : Path
        The built HTML directory.
    returncode : int
        Exit status of the strict ``jupyter-book build``.
    log : str
        Combined output of that build.
    notebook_failures : dict
        Notebook stem -> tail of the papermill error, for notebooks that failed to execute.
    kernels : list of str or None
        The kernel server's log, a line per kernel (``fork PID`` pre-imported, ``exec PID KEYS``
        started fresh); None with ``ENRS_TEST_FRESH_KERNELS=1``.
    temp_leftovers : list of str
        What the notebooks left in their temporary directory (``TMPDIR``, a folder of this build):
        every path under it, relative.
    """

    root: Path
    html: Path
    returncode: int
    log: str
    notebook_failures: dict[str, str]
    kernels: list[str] | None = None
    temp_leftovers: list[str] = field(default_factory=list)


def _bin(name: str) -> str:
    """Path of a console script of the running interpreter's environment (else found on PATH)."""
    candidate = Path(sys.executable).parent / name
    found = str(candidate) if candidate.exists() else shutil.which(name)
    if not found:
        raise FileNotFoundError(f"console script {name!r} is not installed")
    return found


@pytest.fixture(scope="session")
def toc_files() -> list[str]:
    """Every page of book/_toc.yml in toc order (root first), as toc paths without suffix."""
    toc = yaml.safe_load((BOOK_SRC / "_toc.yml").read_text())
    files = [toc["root"]]

    def walk(entries: list[dict]) -> None:
        for entry in entries:
            # a glob entry (the notes pages book/_ext/enrs_notes.py generates) names no one page
            if "file" in entry:
                files.append(entry["file"])
            walk(entry.get("sections", []))

    for part in toc.get("parts", []):
        walk(part["chapters"])
    walk(toc.get("chapters", []))
    return files


@pytest.fixture(scope="session")
def venv_bin():
    """Function giving the path of a console script (ruff, papermill, ...) of this environment."""
    return _bin


#: The notebooks' kernels are forked from one pre-imported process (scripts/kernel_zygote.py):
#: about 2 CPU-s less per notebook (the imports of ipykernel, pandas, xarray with dask and the
#: package, and the compiled kernels' loading), the same outputs. ``ENRS_TEST_FRESH_KERNELS=1``
#: starts every kernel fresh instead, as ``make book`` does.
FRESH_KERNELS = os.environ.get("ENRS_TEST_FRESH_KERNELS", "0") == "1"


def _load_script(name: str):
    spec = importlib.util.spec_from_file_location(name, REPO / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@contextmanager
def _kernel_server(work: Path):
    """Serve pre-imported kernels to this process' papermill runs (its JUPYTER_PATH set meanwhile).

    The server gets this process' environment: a kernel launched from here with it forks.
    """
    zygote = _load_script("kernel_zygote")
    jupyter = work / "jupyter"
    # a short path: AF_UNIX allows 107 bytes, which a deep TMPDIR can exceed
    sock_dir = Path(tempfile.mkdtemp(prefix="enrs-kernels-", dir="/tmp" if os.path.isdir("/tmp") else None))
    sock = sock_dir / "sock"
    zygote.write_kernel_spec(jupyter, sock)
    saved = os.environ.get("JUPYTER_PATH")
    os.environ["JUPYTER_PATH"] = os.pathsep.join([str(jupyter), *filter(None, [saved])])
    env = dict(os.environ)
    log = work / "kernels.log"
    # what it imports and calls before it forks: the script's PRELOAD and CALLS, as make book's
    cmd = [sys.executable, str(REPO / "scripts" / "kernel_zygote.py"), "serve", str(sock),
           "--preload", *zygote.PRELOAD, "--call", *zygote.CALLS, "--log", str(log)]
    err = work / "kernels.err"
    with open(err, "w") as err_file:  # a file, not a pipe: nobody reads it while notebooks run
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=err_file, text=True)
    try:
        if proc.stdout.readline().strip() != "listening" or proc.stdout.readline().strip() != "ready":
            proc.wait(timeout=30)
            raise RuntimeError(f"the kernel server did not start: {err.read_text()[-2000:]}")
        yield log
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
        proc.stdout.close()
        shutil.rmtree(sock_dir, ignore_errors=True)
        if saved is None:
            os.environ.pop("JUPYTER_PATH", None)
        else:
            os.environ["JUPYTER_PATH"] = saved


def _execute(notebook: Path, out_dir: Path) -> tuple[str, str | None]:
    """Run one notebook with its defaults; return (stem, error text or None).

    papermill runs in this process (one thread per notebook, about 0.5 CPU-s less per notebook
    than its command), each notebook in a kernel of its own, started in the working directory
    :func:`built_book` sets for the whole run (papermill's own ``cwd`` changes it per call). A
    kernel that dies before its first reply is started again, as a sweep point's
    (:func:`enrs.study.sweep.restarting_dead_kernels`).
    """
    import papermill

    from enrs.study.sweep import restarting_dead_kernels

    try:
        restarting_dead_kernels(lambda: papermill.execute_notebook(
            str(notebook), str(out_dir / notebook.name), kernel_name="python3", progress_bar=False,
            log_output=False, execution_timeout=NOTEBOOK_TIMEOUT_S))
    except Exception as exc:  # noqa: BLE001 - the notebook's error is the test's message
        return notebook.stem, str(exc)[-3000:]
    return notebook.stem, None


def _execute_all(notebooks: list[Path], out_dir: Path, slots: int) -> list[tuple[str, str | None]]:
    """Execute ``notebooks`` ``slots`` at a time, longest first (:data:`EXPECTED_S`).

    The writers (:data:`WRITERS`) go first; a notebook that reads what a writer stores waits until
    it has finished (failed or not: it then computes what it needs itself, and fails on its own).
    """
    order = sorted(notebooks, key=lambda nb: (nb.stem not in WRITERS, -EXPECTED_S.get(nb.stem, 10), nb.name))
    present = {nb.stem for nb in order}
    waits = {nb: {w for w, markers in WRITERS.items()
                  if w in present and w != nb.stem and any(m in nb.read_text() for m in markers)}
             for nb in order}
    finished: set[str] = set()
    results: list[tuple[str, str | None]] = []
    with ThreadPoolExecutor(max_workers=slots) as pool:
        running: dict = {}
        while order or running:
            while order and len(running) < slots:
                nb = next((n for n in order if waits[n] <= finished), None)
                if nb is None:
                    break
                order.remove(nb)
                running[pool.submit(_execute, nb, out_dir)] = nb
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            for fut in done:
                nb = running.pop(fut)
                results.append(fut.result())
                finished.add(nb.stem)
    return sorted(results)


@pytest.fixture(scope="session")
def built_book(tmp_path_factory: pytest.TempPathFactory) -> BookBuild:
    """Execute all notebooks (small defaults) and build the book strictly into a temp dir."""
    work = tmp_path_factory.mktemp("book-build")
    root = work / "book"
    # Same relative layout as the repository, so book/reproduction_notes.md's
    # ``{include} ../docs/notes/*.md`` resolves in the copy as well.
    shutil.copytree(BOOK_SRC, root, ignore=shutil.ignore_patterns("_build", EXECUTED))
    shutil.copytree(NOTES_SRC, work / "docs" / "notes")
    out_dir = root / EXECUTED
    out_dir.mkdir()
    notebooks = sorted(NOTEBOOK_SRC.glob("*.ipynb"))
    # The kernels' temporary directory is a folder of this build, so that what they leave there is seen
    # (set before the kernel server starts: it and the launchers then share one environment).
    temp = work / "tmp"
    temp.mkdir()
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("TMPDIR", str(temp))
        with nullcontext() if FRESH_KERNELS else _kernel_server(work) as kernel_log, chdir(NOTEBOOK_SRC):
            results = _execute_all(notebooks, out_dir, slots=2)
    failures = {stem: err for stem, err in results if err is not None}
    cmd = [_bin("jupyter-book"), "build", "-W", "-n", "--keep-going", str(root)]
    proc = subprocess.run(
        cmd, capture_output=True, text=True, check=False, timeout=BOOK_BUILD_TIMEOUT_S, cwd=work
    )
    return BookBuild(
        root=root,
        html=root / "_build" / "html",
        returncode=proc.returncode,
        log=proc.stdout + proc.stderr,
        notebook_failures=failures,
        kernels=kernel_log.read_text().splitlines() if kernel_log and kernel_log.exists() else None,
        temp_leftovers=sorted(str(p.relative_to(temp)) for p in temp.rglob("*")),
    )
