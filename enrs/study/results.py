"""Results: the xarray Dataset of a Monte Carlo, its cache key and atomic netCDF files.

Schema (dims ``run``, ``time``, ``state``, ``quantity``)
-------------------------------------------------------
* ``error`` (run, time, state): x_hat - x_true of the filter states (eq. D.1 sign;
  the truth-minus-estimate error is its negative).
* ``truth`` (run, time, state): the truth-model value of the filter states.
* ``sigma_filter`` (run, time, state): sqrt of the diagonal of the filter's P.
* ``q_error``, ``q_sigma_filter`` (run, time, quantity): the same for the output
  quantities of Tables 5.1-5.8 (latitude, longitude, altitude ft; east, north, up
  velocity ft/s; east, north tilt and azimuth arcsec), sigma = sqrt(M P M^T).
* ``nees`` (run, time), ``asymmetry`` (run, time), ``min_eig`` (run, time; NaN unless
  computed): filter consistency and the health of P.
* attributes: ``config`` (YAML text), ``config_name``, ``config_key``, ``seed``, ``runs``,
  ``enrs_version``, ``model_version``, ``precision``, ``seconds``, ``n_updates``,
  ``check_psd`` (1 when ``min_eig`` was computed).

The store
---------
Files live under ``data/results/<NAME>-<key>.nc``, where the key hashes the configuration
(with its run count and seed) and :data:`enrs.study.config.MODEL_VERSION`; a finished
configuration is loaded, not recomputed. Files are written to a temporary name in the same
directory and moved into place with ``os.replace``, so a reader never sees half a file.

* **Verified on load.** A cached file must open and carry the expected ``config_key``, the
  run count and the variables of the schema; a truncated, empty or foreign file is recomputed
  (and replaced) with a one-line :class:`ResultsWarning`, never served and never an ``OSError``.
* **A write error loses nothing.** When the results directory is not writable, the finished
  Monte Carlo is still returned, with a one-line :class:`ResultsWarning` (``on_write_error="warn"``,
  the default for library callers), or :class:`ResultNotSavedError` carrying the Dataset is
  raised (``"raise"``, what ``enrs run`` uses: it prints the table, then fails in one line).
* **Stale temporaries are cleaned.** A temporary's name carries the host and the pid of its
  writer (``.<stem>~<host>~<pid>~<random><suffix>.tmp``). :func:`clean_stale_temporaries`
  removes one whose writer is not running on this host, and any temporary older than
  :data:`STALE_AGE_S` (no write takes that long; this also covers other hosts and names without
  a pid). ``load_or_run`` cleans its directory before computing; sweeps clean their point folders.
* **Memory is estimated first.** :func:`check_memory` refuses a run count whose recorded arrays
  and per-run state would not fit in the available memory, naming both numbers, before anything
  is allocated.
"""

from __future__ import annotations

import os
import re
import socket
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

import enrs
from enrs.study.config import Config
from enrs.study.version import MODEL_VERSION

__all__ = ["RESULTS_DIR", "STALE_AGE_S", "ResultsWarning", "ResultNotSavedError", "to_dataset",
           "write_atomic", "result_path", "load_or_run", "load_or_run_many", "run_seconds", "load_result",
           "load_or_run_covariance_many",
           "verify_result", "clean_stale_temporaries", "temporary_prefix", "memory_estimate",
           "available_memory", "check_memory"]

#: Where generated result files go (ignored by git, see data/results/.gitignore).
RESULTS_DIR = Path(__file__).resolve().parents[2] / "data" / "results"

#: A temporary older than this (s) is stale whoever wrote it (the longest thesis run takes minutes).
STALE_AGE_S = 6 * 3600.0

#: Variables every result file holds (a file without them is not a result of this schema).
_SCHEMA_VARS = ("error", "truth", "sigma_filter", "q_error", "q_sigma_filter", "nees", "asymmetry", "min_eig")


class ResultsWarning(UserWarning):
    """A cached result file was replaced, or a computed result could not be written."""


class ResultNotSavedError(OSError):
    """The Monte Carlo finished but its file could not be written; ``dataset`` holds the result."""

    def __init__(self, message: str, dataset=None, path=None):
        super().__init__(message)
        self.dataset = dataset
        self.path = path


def to_dataset(mc, cfg: Config | None = None):
    """The xarray Dataset of an :class:`enrs.engine.MonteCarloResult`."""
    import xarray as xr

    a = mc.arrays
    coords = {
        "run": np.asarray(mc.info.get("run_ids", range(mc.runs)), dtype=np.int64),
        "time": ("time", np.asarray(mc.times, float), {"units": "s"}),
        "state": np.asarray(mc.state_names, dtype=object).astype(str),
        "quantity": np.asarray(mc.output_names, dtype=object).astype(str),
    }
    data = {
        "error": (("run", "time", "state"), a["error"], {"definition": "x_hat - x_true (thesis eq. D.1)"}),
        "truth": (("run", "time", "state"), a["truth"], {"definition": "truth-model value"}),
        "sigma_filter": (("run", "time", "state"), a["sigma_filter"], {"definition": "sqrt(diag P)"}),
        "q_error": (("run", "time", "quantity"), a["q_error"], {"definition": "M_f x_hat - M_t x_true"}),
        "q_sigma_filter": (("run", "time", "quantity"), a["q_sigma_filter"],
                           {"definition": "sqrt(diag(M P M^T))"}),
        "nees": (("run", "time"), a["nees"], {"definition": "e^T P^-1 e"}),
        "asymmetry": (("run", "time"), a["asymmetry"], {"definition": "max |P - P^T|"}),
        "min_eig": (("run", "time"), a["min_eig"],
                    {"definition": "smallest eigenvalue of the correlation-normalized P"}),
    }
    attrs = {
        "config_name": mc.problem_name,
        "seed": int(mc.seed),
        "runs": int(mc.runs),
        "enrs_version": enrs.__version__,
        "model_version": MODEL_VERSION,
        "precision": str(mc.info.get("precision", "")),
        "seconds": float(mc.seconds),
        "n_updates": int(mc.n_updates),
        "dt": float(mc.info.get("dt", np.nan)),
        "n_truth": int(mc.info.get("n_truth", -1)),
        "n_filter": int(mc.info.get("n_filter", -1)),
        # netCDF has no boolean attribute: 1 when min_eig was computed
        "check_psd": int(bool(np.isfinite(np.asarray(a["min_eig"])).any())),
    }
    if cfg is not None:
        attrs["config"] = cfg.to_yaml()
        attrs["config_key"] = cfg.key()
    return xr.Dataset(data, coords=coords, attrs=attrs)


def _host() -> str:
    return re.sub(r"[^A-Za-z0-9-]", "-", socket.gethostname())[:40] or "host"


def temporary_prefix(stem: str) -> str:
    """``.<stem>~<host>~<pid>~``: prefix of this process' temporaries (:func:`clean_stale_temporaries`)."""
    return f".{stem}~{_host()}~{os.getpid()}~"


_TEMP_RE = re.compile(r"~(?P<host>[A-Za-z0-9-]+)~(?P<pid>\d+)~[^~/]*$")


def _pid_running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    except OSError:
        return True
    return True


def _is_stale(path: Path, now: float, max_age_s: float) -> bool:
    try:
        age = now - path.stat().st_mtime
    except OSError:
        return False
    if age > max_age_s:
        return True
    m = _TEMP_RE.search(path.name)
    if m is None or m["host"] != _host():
        return False  # another host's writer, or no pid in the name: only the age rule applies
    return int(m["pid"]) != os.getpid() and not _pid_running(int(m["pid"]))


def clean_stale_temporaries(directory, patterns=("*.tmp",), max_age_s: float = STALE_AGE_S) -> list[Path]:
    """Remove the temporaries left in ``directory`` by writers that were killed.

    A file matching ``patterns`` is stale when its name carries this host and the pid of a process
    that no longer runs (names made by :func:`temporary_prefix`), or when it is older than
    ``max_age_s`` whatever its name. A live writer's file is never touched (its pid runs).

    Parameters
    ----------
    directory : path-like
        Searched non-recursively; a missing or unreadable directory is no error.
    patterns : sequence of str
        Glob patterns of temporaries.
    max_age_s : float

    Returns
    -------
    list of Path
        The files removed.
    """
    d = Path(directory)
    removed: list[Path] = []
    now = time.time()
    try:
        candidates = {p for pat in patterns for p in d.glob(pat) if p.is_file()}
    except OSError:
        return removed
    for p in sorted(candidates):
        if _is_stale(p, now, max_age_s):
            try:
                p.unlink()
                removed.append(p)
            except OSError:  # a read-only directory: nothing to clean here, not an error
                pass
    return removed


def write_atomic(ds, path: str | os.PathLike) -> Path:
    """Write ``ds`` to netCDF at ``path`` atomically (temporary file + ``os.replace``).

    The temporary (``.<stem>~<host>~<pid>~<random><suffix>.tmp`` beside ``path``) is removed on any
    error; one left by a killed process is removed later by :func:`clean_stale_temporaries`.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=temporary_prefix(path.stem), suffix=f"{path.suffix}.tmp",
                               dir=path.parent)
    os.close(fd)
    try:
        ds.to_netcdf(tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the file ordinary permissions
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def result_path(cfg: Config, directory: str | os.PathLike | None = None) -> Path:
    """``data/results/<name>-<key>.nc`` for ``cfg`` (key: config hash + MODEL_VERSION)."""
    d = Path(directory) if directory is not None else RESULTS_DIR
    return d / f"{cfg.name}-{cfg.key()}.nc"


def load_result(path: str | os.PathLike):
    """Open a result file fully into memory (the file is closed afterwards)."""
    import xarray as xr

    with xr.open_dataset(path) as ds:
        return ds.load()


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return f"{type(exc).__name__}: {text.splitlines()[0]}" if text else type(exc).__name__


def verify_result(path: str | os.PathLike, cfg: Config):
    """Load the cached file ``path`` of ``cfg`` if it is one: (Dataset, None) or (None, reason).

    The file must open as netCDF, carry ``cfg.key()`` in its ``config_key`` attribute, hold
    ``cfg.runs`` runs and every variable of the schema. ``reason`` is a short phrase for a warning.
    """
    try:
        ds = load_result(path)
    except Exception as exc:  # noqa: BLE001 - truncated, empty or not netCDF: whatever the backend raises
        return None, f"cannot be read ({_first_line(exc)})"
    key = ds.attrs.get("config_key")
    if key != cfg.key():
        return None, f"carries key {key!r}, not {cfg.key()!r}"
    missing = [v for v in _SCHEMA_VARS if v not in ds.variables]
    if missing:
        return None, f"lacks variable {missing[0]!r}"
    if ds.sizes.get("run") != cfg.runs:
        return None, f"holds {ds.sizes.get('run')} runs, not {cfg.runs}"
    return ds, None


# --- memory ------------------------------------------------------------------------
def _fmt_bytes(n: float) -> str:
    for unit in ("B", "KB", "MB", "GB", "TB", "PB"):
        if abs(n) < 1024 or unit == "PB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024.0
    return f"{n:.1f} PB"  # pragma: no cover


def memory_estimate(problem, runs: int, workers: int = 1) -> int:
    """Bytes a Monte Carlo of ``problem`` over ``runs`` runs needs, about (within a factor 1.3).

    Counts the recorded arrays (three (run, time, state) and two (run, time, quantity) float64
    arrays and three (run, time)) twice (the engine concatenates the blocks; four times with
    ``workers > 1``: each worker's block is also pickled back to the parent), and the per-run
    working state: the filter's P with its work copies (about eight n_f^2 arrays), the chunk of
    process noise (256 steps of the truth states, drawn and stacked) and the measurement noise.
    Measured against tracemalloc's peak (22-DGPS-P, 22-DGPS-1, 48-ENRS-P, 128-NRS): 0.98-1.26 of it.
    """
    traj_t = np.asarray(problem.traj.t, float)
    span = float(traj_t[-1] - traj_t[0]) if problem.duration is None else float(problem.duration)
    n_out = int(span // float(problem.output_interval)) + 1
    n_steps = int(span // float(problem.dt))
    n_t, n_f = len(problem.truth.states), len(problem.filt.states)
    nq = len(problem.output_names)
    recorded = n_out * (3 * n_f + 2 * nq + 3) * 8
    noise = 256 * n_t * 8
    for slot in problem.measurements:  # up to eight channels (six transponders, four SVs)
        noise += (int(n_steps * float(problem.dt) // float(slot.meas.interval_s)) + 1) * 8 * 8
    state = 8 * n_f * n_f * 8 + 4 * n_t * 8
    per_run = recorded * (4 if workers > 1 else 2) + 2 * noise + state
    return int(per_run) * int(runs)


def available_memory() -> int | None:
    """Bytes of memory available now (MemAvailable, capped by a cgroup limit), None if unknown."""
    avail = None
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    avail = int(line.split()[1]) * 1024
                    break
    except OSError:
        pass
    if avail is None:
        try:
            avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (ValueError, OSError, AttributeError):
            avail = None
    try:  # cgroup v2: a container's limit is lower than the host's free memory
        limit = Path("/sys/fs/cgroup/memory.max").read_text().strip()
        used = int(Path("/sys/fs/cgroup/memory.current").read_text().strip())
        if limit != "max":
            room = max(int(limit) - used, 0)
            avail = room if avail is None else min(avail, room)
    except (OSError, ValueError):
        pass
    return avail


def check_memory(problem, runs: int, workers: int = 1, available: int | None = None) -> int:
    """Refuse ``runs`` runs of ``problem`` that would not fit in memory; returns the estimate (bytes).

    Raises
    ------
    ValueError
        One line with the estimate, the available memory and the largest run count that fits.
    """
    need = memory_estimate(problem, runs, workers)
    avail = available_memory() if available is None else int(available)
    if avail is not None and need > avail:
        per_run = max(memory_estimate(problem, 1, workers), 1)
        fit = avail // per_run
        raise ValueError(f"{runs} runs of {problem.name} need about {_fmt_bytes(need)} of memory "
                         f"({_fmt_bytes(per_run)} per run), {_fmt_bytes(avail)} is available: "
                         f"use at most {fit} runs")
    return need


# --- the store -------------------------------------------------------------------------
def _health_of_cached(ds, cfg: Config) -> None:
    """Re-issue the engine's filter-health warnings for a result loaded from the store.

    A cached result never reruns the engine, so without this a diverged filter would warn only
    the first time it is computed.
    """
    from enrs import engine

    arrays = {k: ds[k].values for k in ("nees", "error", "sigma_filter", "min_eig") if k in ds}
    if "nees" not in arrays:
        return
    precision = str(ds.attrs.get("precision", cfg.precision))
    _, messages = engine.filter_health(arrays, ds["time"].values, precision, cfg.name)
    for msg in messages:
        warnings.warn(msg, engine.FilterHealthWarning, stacklevel=3)


def load_or_run(cfg: Config, workers: int = 1, progress: bool = False, directory=None, force: bool = False,
                problem=None, check_psd: bool = False, on_write_error: str = "warn"):
    """The result Dataset of ``cfg``: loaded if its file exists and verifies, else computed and written.

    Parameters
    ----------
    cfg : Config
    workers : int
        Worker processes of the Monte Carlo.
    progress : bool
        tqdm progress bar.
    directory : path, optional
        Results directory (default :data:`RESULTS_DIR`).
    force : bool
        Recompute even if the file exists.
    problem : enrs.engine.Problem, optional
        A pre-built problem for ``cfg`` (default: :func:`enrs.study.problem.build_problem`).
    check_psd : bool
        Compute ``min_eig`` (the smallest eigenvalue of the normalized P); a cached file made
        without it is recomputed (and replaced: the numbers are the same, plus ``min_eig``).
    on_write_error : {"warn", "raise"}
        When the file cannot be written: ``"warn"`` returns the computed result with a one-line
        :class:`ResultsWarning`; ``"raise"`` raises :class:`ResultNotSavedError` whose ``dataset``
        is the result (so a caller can show it before failing).

    Returns
    -------
    ds : xarray.Dataset
    cached : bool
        True when loaded from the file.

    Warns
    -----
    ResultsWarning
        A cached file that does not verify (:func:`verify_result`) is recomputed and replaced.
    """
    from enrs import engine
    from enrs.study.problem import build_problem

    if on_write_error not in ("warn", "raise"):
        raise ValueError(f"on_write_error must be 'warn' or 'raise', got {on_write_error!r}")
    path = result_path(cfg, directory)
    clean_stale_temporaries(path.parent)
    if path.is_file() and not force:
        ds, reason = verify_result(path, cfg)
        if ds is not None and check_psd and not ds.attrs.get("check_psd", 0):
            ds, reason = None, "has no min_eig (made without check_psd)"
        if ds is not None:
            _health_of_cached(ds, cfg)
            return ds, True
        warnings.warn(f"results file {path.name} {reason}; recomputing it", ResultsWarning, stacklevel=2)
    prob = problem if problem is not None else build_problem(cfg, check_psd=check_psd)
    check_memory(prob, cfg.runs, workers)
    mc = engine.run_monte_carlo(prob, runs=cfg.runs, seed=cfg.seed, workers=workers, progress=progress)
    ds = to_dataset(mc, cfg)
    try:
        write_atomic(ds, path)
    except OSError as exc:
        msg = f"result not saved: cannot write {path} ({_first_line(exc)})"
        if on_write_error == "raise":
            raise ResultNotSavedError(msg, ds, path) from None
        warnings.warn(msg, ResultsWarning, stacklevel=2)
    return ds, False


def load_or_run_many(cfgs, workers: int = 1, progress: bool = False, directory=None,
                     force: bool = False) -> list:
    """:func:`load_or_run` of several configurations, the ones to compute side by side.

    A thesis Monte Carlo of 10 runs is one block of runs (:mod:`enrs.engine.montecarlo`): its
    cost is mostly per step, so splitting it over two workers buys little wall time for twice
    the CPU. Here the configurations to compute are spread over ``workers`` forked processes
    instead, one Monte Carlo to a process (:func:`enrs.engine.parallel.side_by_side`), the ones
    with the most run-seconds first; a single one left to compute gets all the workers. Each
    result file is written by the process that computed it, atomically, as it finishes, so a
    failure in one configuration keeps the others' files. The numbers are those of
    :func:`load_or_run` alone, for any ``workers``.

    Parameters
    ----------
    cfgs : sequence of Config
    workers : int
        Worker processes.
    progress : bool
        tqdm progress bars (only when the configurations are computed one after the other).
    directory : path, optional
        Results directory (default :data:`RESULTS_DIR`).
    force : bool
        Recompute even the configurations whose files exist.

    Returns
    -------
    list of (xarray.Dataset, bool)
        ``(dataset, cached)`` of each configuration, in the order of ``cfgs``.
    """
    from enrs.engine.parallel import check_workers, side_by_side

    cfgs = list(cfgs)
    workers = check_workers(workers)
    out: list = [None] * len(cfgs)
    todo = []
    for i, cfg in enumerate(cfgs):
        if not force and result_path(cfg, directory).is_file():
            out[i] = load_or_run(cfg, directory=directory)  # verifies; recomputes a bad file here
        else:
            todo.append(i)

    def run(i, w):  # progress bars only in this process (w == workers: not forked)
        return load_or_run(cfgs[i], workers=w, progress=progress and w == workers, directory=directory,
                           force=force)

    done = side_by_side(run, todo, workers, cost=lambda i: run_seconds(cfgs[i]),
                        before_fork=lambda: warm_workers([cfgs[i] for i in todo], workers=workers))
    for i, res in zip(todo, done, strict=True):
        out[i] = res
    return out


def warm_workers(cfgs=(), covariance: bool = False, workers: int = 1, profiles=(),
                 smoothed: bool = False) -> None:
    """Load once, before a study forks its workers, what each of them would load for itself.

    The compiled kernels (numba, read from its cache or compiled): the scalar update for each
    precision of ``cfgs`` (default double), the NEES and the measurement models' evaluation
    (with ``covariance``, the covariance analysis' filter updates instead of the first two; with
    ``smoothed``, the smoother's backward update as well);
    and xarray with the ``dask.array`` it imports on its first Dataset (a worker's result). A
    fresh process pays about 1.5 s for these (2-core machine, 2026-12-23), and each worker
    again when they are not loaded before the fork. The workers' numbers do not change.

    The scenarios of ``cfgs`` (and of ``profiles``) not yet in the on-disk cache are built side
    by side first, one to a worker, when two or more are missing: otherwise the first jobs of two
    workers may need the same scenario, and one waits for the other's build (the cache's lock)
    while the builds of the others come later. With one missing, or the cache off, the jobs
    build them as before.
    """
    import xarray as xr

    from enrs.engine import covariance_analysis, smoother
    from enrs.engine.kalman import warm_compiled
    from enrs.engine.parallel import check_workers, side_by_side
    from enrs.models.measurements import warm_kernel
    from enrs.scenario import build

    needed = [c.profile for c in cfgs] + list(profiles)
    missing = sorted(set(needed), key=lambda p: (-needed.count(p), p))  # the most used first
    missing = [p for p in missing if build.cache_dir() is not None and not build.on_disk(p)]
    if check_workers(workers) > 1 and len(missing) > 1:
        side_by_side(lambda p, _w: build.fill_disk_cache(p), missing, workers)  # each writes its file
    if smoothed:
        smoother.warm_compiled()
    if covariance:
        covariance_analysis.warm_compiled()
    else:
        for dtype in sorted({np.float32 if c.precision == "float32" else np.float64 for c in cfgs}
                            or {np.float64}, key=str):
            warm_compiled(dtype)
    warm_kernel()
    xr.Dataset({"warm": ("x", np.zeros(1))})  # xarray finds its duck-array modules (dask) here


def run_seconds(cfg: Config) -> float:
    """Runs times simulated seconds of ``cfg``: the order of :func:`load_or_run_many` (longest first)."""
    return cfg.runs * (cfg.duration or 7200.0)


# --- covariance analysis ------------------------------------------------------------
def covariance_path(cfg: Config, budget: bool = False, directory: str | os.PathLike | None = None) -> Path:
    """``data/results/<name>-covariance[-budget]-<key>.nc``: the mode is part of the file key.

    The key is the configuration's hash (:meth:`Config.key`, with MODEL_VERSION); it includes the
    run count and seed, which the analysis does not use, so a change of ``runs`` recomputes it.
    """
    d = Path(directory) if directory is not None else RESULTS_DIR
    return d / f"{cfg.name}-covariance{'-budget' if budget else ''}-{cfg.key()}.nc"


def load_or_run_covariance_many(cfgs, budget: bool = False, workers: int = 1, directory=None) -> list:
    """:func:`load_or_run_covariance` of several configurations, the missing ones side by side.

    The twin of :func:`load_or_run_many` for the covariance analysis: every distinct
    configuration (by key: two that differ only in statistics readings share one file) not yet
    stored is computed once, one to a worker process (:func:`enrs.engine.parallel.side_by_side`),
    and its file written by that worker; then every result is read from the store here, in the
    order of ``cfgs``. The analysis is exact (no seeds), so the numbers do not depend on
    ``workers``.

    Returns
    -------
    list of (CovarianceResult, bool)
        ``(result, cached)`` of each configuration, ``cached`` as a second call would report it.
    """
    from enrs.engine.parallel import check_workers, side_by_side

    cfgs = list(cfgs)
    workers = check_workers(workers)
    todo = list({c.key(): c for c in cfgs if not covariance_path(c, budget, directory).is_file()}.values())
    # each worker writes its file
    side_by_side(lambda c, _w: load_or_run_covariance(c, budget=budget, directory=directory)[1], todo,
                 workers, before_fork=lambda: warm_workers(todo, covariance=True, workers=workers))
    return [load_or_run_covariance(c, budget=budget, directory=directory) for c in cfgs]


def verify_covariance(path: str | os.PathLike, cfg: Config, budget: bool = False):
    """Load the cached covariance-analysis file of ``cfg``: (Dataset, None) or (None, reason)."""
    try:
        ds = load_result(path)
    except Exception as exc:  # noqa: BLE001 - truncated, empty or not netCDF
        return None, f"cannot be read ({_first_line(exc)})"
    if ds.attrs.get("mode") != "covariance":
        return None, f"holds mode {ds.attrs.get('mode')!r}, not 'covariance'"
    if ds.attrs.get("config_key") != cfg.key():
        return None, f"carries key {ds.attrs.get('config_key')!r}, not {cfg.key()!r}"
    need = ("sigma_true", "sigma_filter", "q_sigma_true", "q_sigma_filter")
    need += ("q_var_budget",) if budget else ()
    missing = [v for v in need if v not in ds.variables]
    if missing:
        return None, f"lacks variable {missing[0]!r}"
    return ds, None


def load_or_run_covariance(cfg: Config, budget: bool = False, directory=None, force: bool = False,
                           problem=None, on_write_error: str = "warn"):
    """The covariance analysis of ``cfg`` (with ``budget``, its error budget): loaded or computed.

    The store's rules apply as for :func:`load_or_run`: a file that does not verify is recomputed
    with a one-line :class:`ResultsWarning`; a write error warns (``"warn"``) or raises
    :class:`ResultNotSavedError` carrying the result (``"raise"``).

    Returns
    -------
    result : enrs.engine.CovarianceResult
    cached : bool
    """
    from enrs.engine import CovarianceResult
    from enrs.study import budget as _budget

    if on_write_error not in ("warn", "raise"):
        raise ValueError(f"on_write_error must be 'warn' or 'raise', got {on_write_error!r}")
    path = covariance_path(cfg, budget, directory)
    clean_stale_temporaries(path.parent)
    if path.is_file() and not force:
        ds, reason = verify_covariance(path, cfg, budget)
        if ds is not None:
            return CovarianceResult.from_dataset(ds), True
        warnings.warn(f"results file {path.name} {reason}; recomputing it", ResultsWarning, stacklevel=2)
    res = _budget.run_config_covariance(cfg, budget=budget, problem=problem)
    try:
        write_atomic(_budget.covariance_dataset(res, cfg), path)
    except OSError as exc:
        msg = f"result not saved: cannot write {path} ({_first_line(exc)})"
        if on_write_error == "raise":
            raise ResultNotSavedError(msg, res, path) from None
        warnings.warn(msg, ResultsWarning, stacklevel=2)
    return res, False
