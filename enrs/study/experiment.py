"""One sweep point: a configuration with overrides -> its Chapter V table row and 95% intervals.

``notebooks/experiment.ipynb`` is a thin wrapper around :func:`run_point` and
:func:`write_point`; :mod:`enrs.study.sweep` executes it once per grid point.

The pseudorange noise variance the *filter* assumes (Table 5.13: 300 ft^2 for the 69-state
NRS, 30 ft^2 for the 48-state ENRS and 22-state DGPS filters, while the truth keeps 9 ft^2)
is not a key of :meth:`enrs.study.config.Config.with_overrides` (it sits inside the measurement
list), so :func:`experiment_config` rebuilds the configuration's plain-data form with the
new ``R_filter`` and validates it again with :func:`enrs.study.config.parse_config`.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from enrs.study.config import Config, load_config, parse_config

__all__ = ["PSEUDORANGE_MEASUREMENTS", "THESIS_PR_VARIANCE_FT2", "experiment_config", "run_point",
           "write_point"]

#: Configuration measurement names of the GPS (eqs. 3.26-3.33) and DGPS (eqs. 4.8-4.9) pseudorange.
PSEUDORANGE_MEASUREMENTS = ("gps_pr", "dgps_pr")

#: The filter pseudorange R chosen in the thesis (Table 5.13), ft^2, by configuration.
THESIS_PR_VARIANCE_FT2 = {"69-NRS": 300.0, "48-ENRS-P": 30.0, "48-ENRS": 30.0, "22-DGPS-P": 30.0,
                          "22-DGPS-1": 30.0, "22-DGPS-2": 30.0}


def _positive(value, what: str) -> float:
    bad = isinstance(value, bool) or not isinstance(value, (int, float))
    if bad or not math.isfinite(value) or value <= 0:
        raise ValueError(f"{what} must be a positive number, got {value!r}")
    return float(value)


def experiment_config(config: str | Config, runs: int | None = None, seed: int | None = None,
                      duration_s: float | None = None, pr_variance_ft2: float | None = None) -> Config:
    """``config`` with the sweep's overrides applied (None keeps the configuration's value).

    Parameters
    ----------
    config : str or Config
        A configuration name (``configs/<name>.yaml``) or a Config.
    runs, seed : int, optional
    duration_s : float, optional
        Simulated span (s); None = the whole profile.
    pr_variance_ft2 : float, optional
        The filter's R of the GPS or DGPS pseudorange (ft^2); the truth R is unchanged.

    Raises
    ------
    ValueError
        Naming the bad value, or when ``pr_variance_ft2`` is given and the configuration has
        no pseudorange measurement.
    """
    cfg = load_config(config) if isinstance(config, str) else config
    if runs is not None and (isinstance(runs, bool) or not isinstance(runs, (int, np.integer)) or runs < 2):
        raise ValueError(f"runs must be an integer >= 2 (sigma_true needs two runs), got {runs!r}")
    if duration_s is not None:
        duration_s = _positive(duration_s, "duration_s")
    cfg = cfg.with_overrides(runs=None if runs is None else int(runs), seed=seed, duration=duration_s)
    if pr_variance_ft2 is None:
        return cfg
    r = _positive(pr_variance_ft2, "pr_variance_ft2")
    d = cfg.to_dict()
    hits = [m for m in d["measurements"] if m["name"] in PSEUDORANGE_MEASUREMENTS]
    if not hits:
        names = [m["name"] for m in d["measurements"]]
        raise ValueError(f"config {cfg.name!r} has no pseudorange measurement to tune (measurements {names})")
    for m in hits:
        m["R_filter"] = r
    return parse_config(d, cfg.name)


def run_point(config: str | Config = "22-DGPS-P", runs: int | None = 10, seed: int | None = None,
              duration_s: float | None = None, pr_variance_ft2: float | None = None, workers: int = 1,
              level: float = 0.95):
    """Run one point and reduce it to the table row with confidence intervals.

    Parameters
    ----------
    config, runs, seed, duration_s, pr_variance_ft2
        As :func:`experiment_config`.
    workers : int
        Worker processes of the Monte Carlo (results do not depend on it).
    level : float
        Confidence level of the chi-square interval of each temporal average of sigma_true
        (:func:`enrs.engine.stats.sigma_true_ci`, conservative for a temporal average).

    Returns
    -------
    xarray.Dataset
        Dim ``quantity`` (the nine output quantities): ``sigma_true`` (temporal average of
        eq. D.2, the table entry), ``ci_low``, ``ci_high``, ``sigma_filter`` (temporal
        average of the run-mean filter sigma); attributes ``config_name``, ``config``
        (YAML), ``config_key``, ``runs``, ``seed``, ``duration_s`` (-1 = whole profile),
        ``pr_variance_ft2`` (the filter's pseudorange R, -1 if none), ``ci_level``,
        ``seconds``, ``model_version``.
    """
    import xarray as xr

    from enrs import engine
    from enrs.engine import stats
    from enrs.study.problem import build_problem
    from enrs.study.results import check_memory
    from enrs.study.version import MODEL_VERSION

    cfg = experiment_config(config, runs, seed, duration_s, pr_variance_ft2)
    t0 = time.perf_counter()
    prob = build_problem(cfg)
    check_memory(prob, cfg.runs, workers)  # refuse a run count that cannot fit, before allocating
    mc = engine.run_monte_carlo(prob, runs=cfg.runs, seed=cfg.seed, workers=workers)
    seconds = time.perf_counter() - t0
    s_true = stats.temporal_average(stats.sigma_true(mc.q_error))
    s_filt = stats.temporal_average(stats.mean_sigma_filter(mc.q_sigma_filter))
    lo, hi = stats.sigma_true_ci(s_true, cfg.runs, level)
    # the filter R actually used (the measurement's own value when the configuration gives none)
    pr = [s.R_filter for s in prob.measurements if s.meas.name in ("gps_pseudorange", "dgps_pseudorange")]
    units = {"latitude": "ft", "longitude": "ft", "altitude": "ft", "east_velocity": "ft/s",
             "north_velocity": "ft/s", "up_velocity": "ft/s", "east_tilt": "arcsec", "north_tilt": "arcsec",
             "azimuth": "arcsec"}
    q = [str(n) for n in mc.output_names]
    return xr.Dataset(
        {
            "sigma_true": ("quantity", s_true, {"definition": "temporal average of sigma_true (eq. D.2)"}),
            "ci_low": ("quantity", lo, {"definition": f"{level:.0%} chi-square interval, lower"}),
            "ci_high": ("quantity", hi, {"definition": f"{level:.0%} chi-square interval, upper"}),
            "sigma_filter": ("quantity", s_filt, {"definition": "temporal average of the filter sigma"}),
            "unit": ("quantity", [units.get(n, "") for n in q]),
        },
        coords={"quantity": q},
        attrs={
            "config_name": cfg.name, "config": cfg.to_yaml(), "config_key": cfg.key(), "runs": int(cfg.runs),
            "seed": int(cfg.seed), "duration_s": -1.0 if cfg.duration is None else float(cfg.duration),
            "pr_variance_ft2": float(pr[0]) if pr else -1.0, "ci_level": float(level),
            "seconds": float(seconds), "model_version": MODEL_VERSION,
        },
    )


def write_point(ds, result_path: str | Path | None) -> Path | None:
    """Write a point's Dataset atomically (:func:`enrs.study.results.write_atomic`); None writes nothing."""
    if result_path is None:
        return None
    from enrs.study.results import write_atomic

    return write_atomic(ds, result_path)
