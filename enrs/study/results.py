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
  ``enrs_version``, ``model_version``, ``precision``, ``seconds``, ``n_updates``.

Files live under ``data/results/<NAME>-<key>.nc``, where the key hashes the configuration
(with its run count and seed) and :data:`enrs.study.config.MODEL_VERSION`; a finished
configuration is loaded, not recomputed. Files are written to a temporary name in the same
directory and moved into place with ``os.replace``, so a reader never sees half a file.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

import enrs
from enrs.study.config import Config
from enrs.study.version import MODEL_VERSION

__all__ = ["RESULTS_DIR", "to_dataset", "write_atomic", "result_path", "load_or_run", "load_result"]

#: Where generated result files go (ignored by git, see data/results/.gitignore).
RESULTS_DIR = Path(__file__).resolve().parents[2] / "data" / "results"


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
    }
    if cfg is not None:
        attrs["config"] = cfg.to_yaml()
        attrs["config_key"] = cfg.key()
    return xr.Dataset(data, coords=coords, attrs=attrs)


def write_atomic(ds, path: str | os.PathLike) -> Path:
    """Write ``ds`` to netCDF at ``path`` atomically (temporary file + ``os.replace``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}-", suffix=".nc.tmp", dir=path.parent)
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


def load_or_run(cfg: Config, workers: int = 1, progress: bool = False, directory=None, force: bool = False,
                problem=None):
    """The result Dataset of ``cfg``: loaded if its file exists, else computed and written.

    Parameters
    ----------
    cfg : Config
    workers : int
        Worker processes of the Monte Carlo (results do not depend on it).
    progress : bool
        tqdm progress bar.
    directory : path, optional
        Results directory (default :data:`RESULTS_DIR`).
    force : bool
        Recompute even if the file exists.
    problem : enrs.engine.Problem, optional
        A pre-built problem for ``cfg`` (default: :func:`enrs.study.config.build_problem`).

    Returns
    -------
    ds : xarray.Dataset
    cached : bool
        True when loaded from the file.
    """
    from enrs import engine
    from enrs.study.problem import build_problem

    path = result_path(cfg, directory)
    if path.is_file() and not force:
        return load_result(path), True
    prob = problem if problem is not None else build_problem(cfg)
    mc = engine.run_monte_carlo(prob, runs=cfg.runs, seed=cfg.seed, workers=workers, progress=progress)
    ds = to_dataset(mc, cfg)
    write_atomic(ds, path)
    return ds, False
