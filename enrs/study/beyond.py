"""Beyond the thesis: its recommendations 6.2.2 and 6.2.4, and the smoothed reference.

Three experiments the thesis closes with (Negast 1991, sec. 6.2) or leaves out, each run on the
same seeds as the thesis' filters (configurations in ``configs/``, listed by ``enrs list``):

* **6.2.2, a 93-state INS truth.** The thesis' filters were designed and judged against a truth
  with the 41-state INS; "before real measurements are used ... the 93-state INS model should be
  included in the truth model ... in case further tuning is required". :data:`T93_FILTERS` pairs
  each filter with its configuration against the 93-state truth (``<name>-T93``: INS93 + the same
  aiding truth blocks; 141 states for the ENRS). The 41-state INS of 89-ENRS carries the two level
  accelerometer misalignments sigma_1, sigma_2 of Table A.8, which Table A.3 lacks, so its truth
  is ``INS95``: the 93 states plus those two, whose initial sigma is 0 and which have no noise
  (zero by the Litton frame definition, docs/notes/ins.md). That truth *is* the 93-state one (the
  two extra states stay exactly 0, tested), and the filter is the thesis' 89-ENRS unchanged; the
  alternative, a 39-state INS filter without the two, would change the filter under test.
  :func:`truth_comparison` tabulates each filter's nine quantities against both truths and its
  consistency (sigma_filter / sigma_true); :func:`retune_added_noise` scales the 20-state filters'
  added noise (Table 5.9) by a common factor and reports the smallest factor, if any, that covers
  the 93-state truth again.
* **6.2.4, a 2-state RRS in the filter.** :data:`REDUCED_RRS_FILTERS`: the 45-state filter
  (41-state INS + RRS range and velocity bias + DGPS clock) and the 24-state one (20 + 2 + 2),
  position aiding only, against the 89-state ENRS truth. The range R is raised to cover the
  dropped transponder survey and atmosphere states; its value comes from the papermill sweep
  ``sweeps/range_r_tuning.yaml`` (:func:`choose_range_variance`, the rule of the thesis' Table
  5.13 tuning as docs/notes/sweeps.md reads it: the smallest R at which the filter's own position
  sigma covers the true one). :func:`reduced_rrs_claims` tests the thesis' two predictions.
* **The smoothed reference.** :func:`load_or_run_smoothed` runs a configuration's Monte Carlo with
  the fixed-interval smoother of :mod:`enrs.engine.smoother` and stores the forward and the
  smoothed statistics in one file; :func:`as_smoothed` gives the smoothed statistics in the
  forward schema, so every table and figure helper reads them unchanged.

Where the thesis gives no rule, the rules here are those of the book's Chapter VI (``ALIKE``:
within 30 % is "alike", ``COVERS``: a filter sigma at least 0.8 times the true sigma covers it,
the appendix pages' rule); docs/notes/beyond.md records every choice.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from enrs.study.config import Config, load_config, parse_config

__all__ = [
    "T93_FILTERS",
    "REDUCED_RRS_FILTERS",
    "REDUCED_RRS_BASELINE",
    "BEYOND_CONFIGS",
    "ALIKE",
    "COVERS",
    "RETUNE_FACTORS",
    "QUANTITY_KEYS",
    "POSITION",
    "VELOCITY",
    "ATTITUDE",
    "with_range_variance",
    "range_variance",
    "resized",
    "smoothed_dataset",
    "as_smoothed",
    "smoothed_result_path",
    "load_or_run_smoothed",
    "smoothed_run",
    "run_program",
    "sigma_true_row",
    "sigma_filter_row",
    "table",
    "consistency_ratio",
    "truth_comparison",
    "with_added_noise_factor",
    "retune_added_noise",
    "choose_range_variance",
    "range_sweep_table",
    "reduced_rrs_claims",
    "claims_across_sweep",
    "smoothing_table",
    "seventy_state_question",
    "smoother_memory",
]

#: The thesis' filters rerun against the 93-state INS truth (6.2.2): name -> configuration.
T93_FILTERS = {
    "48-ENRS-P": "48-ENRS-P-T93",
    "48-ENRS": "48-ENRS-T93",
    "22-DGPS-P": "22-DGPS-P-T93",
    "46-CIRIS-P": "46-CIRIS-P-T93",
    "89-ENRS": "89-ENRS-T93",
}
#: The filters with the 2-state RRS of 6.2.4 (position aiding, against the 89-state truth).
REDUCED_RRS_FILTERS = ("45-ENRS-P", "24-ENRS-P")
#: The thesis' filter they are compared with (6.2.4: "reduces the 48-state ENRS filter").
REDUCED_RRS_BASELINE = "48-ENRS-P"
#: Every configuration of this part (all in configs/).
BEYOND_CONFIGS = tuple(T93_FILTERS.values()) + REDUCED_RRS_FILTERS

#: "Alike" / "minimal degradation": at most 30 % worse (the book's Chapter VI rule).
ALIKE = 0.30
#: A filter covers the truth when its sigma is at least this fraction of the true sigma.
COVERS = 0.8
#: Common factors tried on the 20-state filters' added noise (Table 5.9) against the 93-state truth.
RETUNE_FACTORS = (1.0, 10.0, 100.0, 1000.0, 10000.0)

#: Output quantity (enrs.models.errormap.OUTPUT_NAMES) -> table key (units in the key).
QUANTITY_KEYS = {
    "latitude": "latitude_ft", "longitude": "longitude_ft", "altitude": "altitude_ft",
    "east_velocity": "east_vel_fps", "north_velocity": "north_vel_fps", "up_velocity": "up_vel_fps",
    "east_tilt": "east_tilt_arcsec", "north_tilt": "north_tilt_arcsec", "azimuth": "azimuth_arcsec",
}  # fmt: skip
POSITION = ("latitude_ft", "longitude_ft", "altitude_ft")
VELOCITY = ("east_vel_fps", "north_vel_fps", "up_vel_fps")
ATTITUDE = ("east_tilt_arcsec", "north_tilt_arcsec", "azimuth_arcsec")
_KEYS = POSITION + VELOCITY + ATTITUDE

#: Configuration name of the RRS range measurement (eqs. 3.11-3.18; truth R = 4 ft^2).
_RANGE = "range"


# ---------------------------------------------------------------------------
# Configurations
# ---------------------------------------------------------------------------
def with_range_variance(config: str | Config, range_variance_ft2: float | None) -> str | Config:
    """``config`` with the filter's RRS range R set to ``range_variance_ft2`` (ft^2); None: unchanged.

    The truth keeps its range R (4 ft^2, sec. 3.3.2); only the filter's ``R_filter`` changes, as
    Table 5.13 does for the pseudorange. A name stays a name when nothing changes (so a sweep point
    without a range R runs the file as it is).

    Raises
    ------
    ValueError
        A non-positive R, or a configuration without the range measurement.
    """
    if range_variance_ft2 is None:
        return config
    bad = isinstance(range_variance_ft2, bool) or not isinstance(range_variance_ft2, (int, float))
    if bad or not math.isfinite(range_variance_ft2) or range_variance_ft2 <= 0:
        raise ValueError(f"range_variance_ft2 must be a positive number, got {range_variance_ft2!r}")
    cfg = load_config(config) if isinstance(config, str) else config
    d = cfg.to_dict()
    hits = [m for m in d["measurements"] if m["name"] == _RANGE]
    if not hits:
        raise ValueError(f"config {cfg.name!r} has no range measurement to tune "
                         f"(measurements {[m['name'] for m in d['measurements']]})")
    for m in hits:
        m["R_filter"] = float(range_variance_ft2)
    return parse_config(d, cfg.name)


def range_variance(cfg: str | Config) -> float | None:
    """The filter's range R of a configuration (ft^2), None when it keeps the measurement's own."""
    cfg = load_config(cfg) if isinstance(cfg, str) else cfg
    for m in cfg.measurements:
        if m.name == _RANGE:
            return m.R_filter
    return None


def resized(names: Sequence[str], runs: int | None = None, duration_s: float | None = None) -> dict:
    """The configurations ``names`` with ``runs`` and ``duration_s`` (None: the file's), by name."""
    if runs is not None and (isinstance(runs, bool) or int(runs) != runs or runs < 2):
        raise ValueError(f"runs must be an integer >= 2 (sigma_true needs two runs), got {runs!r}")
    if duration_s is not None and not float(duration_s) > 0:
        raise ValueError(f"duration_s must be positive or None, got {duration_s!r}")
    out = {}
    for name in names:
        cfg = load_config(name)
        out[name] = cfg.with_overrides(runs=None if runs is None else int(runs),
                                       duration=None if duration_s is None else float(duration_s))
    return out


# ---------------------------------------------------------------------------
# The smoothed Monte Carlo and its results file
# ---------------------------------------------------------------------------
_SMOOTHED_VARS = {
    "smoothed_error": ("error", ("run", "time", "state"), "x_s - x_true, fixed-interval smoother (D.1 sign)"),
    "smoothed_sigma": ("sigma_filter", ("run", "time", "state"), "sqrt(diag P_s), the smoother's own"),
    "smoothed_q_error": ("q_error", ("run", "time", "quantity"), "M_f x_s - M_t x_true"),
    "smoothed_q_sigma": ("q_sigma_filter", ("run", "time", "quantity"), "sqrt(diag(M P_s M^T))"),
    "smoothed_nees": ("nees", ("run", "time"), "e_s^T P_s^-1 e_s"),
}


def smoothed_dataset(mc, cfg: Config | None = None):
    """The results Dataset (schema of :mod:`enrs.study.results`) plus the smoothed variables.

    Parameters
    ----------
    mc : MonteCarloResult
        From :func:`enrs.engine.run_smoothed_monte_carlo`.
    cfg : Config, optional

    Returns
    -------
    xarray.Dataset
        The forward variables, plus ``smoothed_error``, ``smoothed_sigma`` (run, time, state),
        ``smoothed_q_error``, ``smoothed_q_sigma`` (run, time, quantity; ft, ft/s, arcsec) and
        ``smoothed_nees`` (run, time); attributes ``smoother_block_runs``,
        ``smoother_bytes_per_run`` and ``smoother_peak_store_bytes``.
    """
    from enrs.study.results import to_dataset

    ds = to_dataset(mc, cfg)
    for key, (_, dims, definition) in _SMOOTHED_VARS.items():
        ds[key] = (dims, mc.arrays[key], {"definition": definition})
    info = mc.info.get("smoother", {})
    ds.attrs.update(smoother_block_runs=int(info.get("block_runs", -1)),
                    smoother_bytes_per_run=int(info.get("bytes_per_run", -1)),
                    smoother_peak_store_bytes=int(info.get("peak_store_bytes", -1)))
    return ds


def as_smoothed(ds):
    """The smoothed statistics of ``ds`` in the forward schema (``error``, ``sigma_filter``, ...).

    Every helper that reads a forward result (:func:`enrs.engine.stats.table_row`, the appendix
    panels of :mod:`enrs.report.figures`) then reads the smoother's: ``sigma_filter`` is the
    smoother's own sigma. ``attrs["estimate"]`` is ``"smoothed"``.
    """
    missing = [k for k in _SMOOTHED_VARS if k not in ds]
    if missing:
        raise ValueError(f"the result has no smoothed statistics ({missing[0]} missing): "
                         "run it with load_or_run_smoothed")
    out = ds.drop_vars(list(_SMOOTHED_VARS) + ["min_eig", "asymmetry"])
    for key, (fwd, _, _) in _SMOOTHED_VARS.items():
        out[fwd] = ds[key]
    out.attrs["estimate"] = "smoothed"
    return out


def _code_salt() -> str:
    return hashlib.sha256(Path(__file__).read_bytes()).hexdigest()[:8]


def smoothed_result_path(cfg: Config, directory=None) -> Path:
    """``data/results/<name>-smoothed-<key>.nc``: the configuration's key plus this module's digest."""
    from enrs.study.results import RESULTS_DIR

    d = Path(directory) if directory is not None else RESULTS_DIR
    return d / f"{cfg.name}-smoothed-{cfg.key()}{_code_salt()}.nc"


def load_or_run_smoothed(cfg: Config, workers: int = 1, progress: bool = False, directory=None,
                         force: bool = False, cache: bool = True):
    """The forward and smoothed results of ``cfg``: loaded if cached, else run and written.

    Parameters
    ----------
    cfg : Config
    workers : int
        Worker processes (the numbers do not depend on it).
    progress : bool
    directory : path, optional
        Results directory (default ``data/results``).
    force : bool
        Recompute even when the file exists.
    cache : bool
        False: neither read nor write a file.

    Returns
    -------
    ds : xarray.Dataset
        :func:`smoothed_dataset`.
    cached : bool
    """
    from enrs import engine
    from enrs.study.problem import build_problem
    from enrs.study.results import load_result, write_atomic

    path = smoothed_result_path(cfg, directory)
    if cache and path.is_file() and not force:
        return load_result(path), True
    mc = engine.run_smoothed_monte_carlo(build_problem(cfg), runs=cfg.runs, seed=cfg.seed, workers=workers,
                                         progress=progress)
    ds = smoothed_dataset(mc, cfg)
    if cache:
        write_atomic(ds, path)
    return ds, False


def smoothed_run(cfg: Config, workers: int = 1, progress: bool = False, cache: bool = True):
    """What ``enrs run NAME --smooth`` reports: the smoothed statistics in the forward schema."""
    ds, _ = load_or_run_smoothed(cfg, workers=workers, progress=progress, cache=cache)
    return as_smoothed(ds)


def run_program(names: Sequence[str], runs: int | None = None, duration_s: float | None = None,
                workers: int = 1, smooth: bool = True, directory=None) -> dict:
    """Run or load the configurations ``names`` (forward and, with ``smooth``, smoothed), by name.

    The configurations to compute run side by side, one to a worker process
    (:func:`enrs.engine.parallel.side_by_side`, the most run-seconds first), each writing its
    file as it finishes; then every result is loaded from the store. The numbers do not depend
    on ``workers``.
    """
    from enrs.engine.parallel import side_by_side
    from enrs.study.results import load_or_run_many, run_seconds, warm_workers

    cfgs = resized(names, runs, duration_s)
    if not smooth:
        done = load_or_run_many(list(cfgs.values()), workers=workers, directory=directory)
        return {name: ds for name, (ds, _) in zip(cfgs, done, strict=True)}
    todo = [cfg for cfg in cfgs.values() if not smoothed_result_path(cfg, directory).is_file()]
    side_by_side(lambda cfg, w: load_or_run_smoothed(cfg, workers=w, directory=directory)[1], todo, workers,
                 cost=run_seconds, before_fork=lambda: warm_workers(todo, workers=workers, smoothed=True))
    return {name: load_or_run_smoothed(cfg, directory=directory)[0] for name, cfg in cfgs.items()}


# ---------------------------------------------------------------------------
# Table rows
# ---------------------------------------------------------------------------
def _quantity_average(ds, var: str, reduce) -> pd.Series:
    from enrs.engine.stats import temporal_average

    v = temporal_average(reduce(ds[var].values))
    names = [QUANTITY_KEYS.get(str(q), str(q)) for q in ds["quantity"].values]
    return pd.Series(v, index=names)[list(_KEYS)]


def sigma_true_row(ds, smoothed: bool = False) -> pd.Series:
    """Temporal average of sigma_true (eq. D.2) of the nine quantities (the Chapter V table row)."""
    from enrs.engine.stats import sigma_true

    return _quantity_average(ds, "smoothed_q_error" if smoothed else "q_error", sigma_true)


def sigma_filter_row(ds, smoothed: bool = False) -> pd.Series:
    """Temporal average of the run-mean own sigma of the filter (or the smoother) per quantity."""
    from enrs.engine.stats import mean_sigma_filter

    return _quantity_average(ds, "smoothed_q_sigma" if smoothed else "q_sigma_filter", mean_sigma_filter)


def table(datasets: Mapping, smoothed: bool = False, which: str = "true") -> pd.DataFrame:
    """Rows of :func:`sigma_true_row` (``which="true"``) or :func:`sigma_filter_row` per configuration."""
    fn = sigma_true_row if which == "true" else sigma_filter_row
    t = pd.DataFrame({name: fn(ds, smoothed) for name, ds in datasets.items()}).T
    t.index.name = "filter"
    return t


def consistency_ratio(ds, smoothed: bool = False) -> pd.Series:
    """sigma_filter / sigma_true (temporal averages) per quantity: below :data:`COVERS` is optimistic."""
    return sigma_filter_row(ds, smoothed) / sigma_true_row(ds, smoothed)


# ---------------------------------------------------------------------------
# 6.2.2: the 93-state INS truth
# ---------------------------------------------------------------------------
def truth_comparison(ds41: Mapping, ds93: Mapping) -> pd.DataFrame:
    """Each filter against the 41- and the 93-state INS truth.

    Parameters
    ----------
    ds41, ds93 : mapping filter name -> Dataset
        The thesis' configuration and its ``-T93`` counterpart (keys of :data:`T93_FILTERS`).

    Returns
    -------
    DataFrame
        Index (filter, quantity key); columns ``sigma_true_41``, ``sigma_true_93`` (temporal
        averages, thesis units), ``change`` (93 / 41 - 1), ``ratio_41``, ``ratio_93``
        (sigma_filter / sigma_true), ``covers_41``, ``covers_93`` (ratio >= :data:`COVERS`).
    """
    rows = []
    for name in ds41:
        a, b = ds41[name], ds93[name]
        s41, s93 = sigma_true_row(a), sigma_true_row(b)
        r41, r93 = consistency_ratio(a), consistency_ratio(b)
        for q in _KEYS:
            rows.append({"filter": name, "quantity": q, "sigma_true_41": s41[q], "sigma_true_93": s93[q],
                         "change": s93[q] / s41[q] - 1.0, "ratio_41": r41[q], "ratio_93": r93[q],
                         "covers_41": bool(r41[q] >= COVERS), "covers_93": bool(r93[q] >= COVERS)})
    return pd.DataFrame(rows).set_index(["filter", "quantity"])


def with_added_noise_factor(cfg: Config, factor: float) -> Config:
    """``cfg`` with every added-noise entry (Table 5.9, ``Q_filter_add``) times ``factor``."""
    if not (isinstance(factor, (int, float)) and math.isfinite(factor) and factor > 0):
        raise ValueError(f"factor must be a positive number, got {factor!r}")
    if not cfg.Q_filter_add:
        raise ValueError(f"config {cfg.name!r} has no added noise (Table 5.9) to scale")
    if factor == 1:
        return cfg
    return cfg.with_overrides(Q_filter_add=tuple((n, v * float(factor)) for n, v in cfg.Q_filter_add))


def retune_added_noise(name: str, factors: Sequence[float] = RETUNE_FACTORS, runs: int | None = None,
                       duration_s: float | None = None, workers: int = 1, directory=None,
                       reference=None, reference93=None) -> dict:
    """Scale a 20-state filter's added noise (Table 5.9) against the 93-state truth.

    Rule (the thesis gives none): the filter must cover the 93-state truth wherever it covered
    the 41-state one, i.e. every quantity with sigma_filter / sigma_true >= :data:`COVERS` against
    the 41-state truth must reach it again; the answer is the smallest factor of ``factors``
    that does, or None when none does.

    Parameters
    ----------
    name : str
        A thesis filter with a 20-state INS (key of :data:`T93_FILTERS`).
    factors : sequence of float
        Common factors on all Table 5.9 entries (1 = the thesis' tuning).
    runs, duration_s, workers, directory
        Monte Carlo size (None: the file's) and where the results are cached.
    reference : Dataset, optional
        The filter's result against the 41-state truth (default: run or load it).
    reference93 : Dataset, optional
        Its result against the 93-state truth with the thesis' tuning (factor 1), e.g. the
        forward part of :func:`run_program`'s smoothed run, which then is not run again; it must
        be of that configuration (its ``config_key``), else ValueError.

    Returns
    -------
    dict
        ``ratios`` (DataFrame, factor x quantity: sigma_filter / sigma_true against the 93-state
        truth), ``sigma_true`` (factor x quantity), ``required`` (the quantities that must be
        covered), ``factor`` (the smallest that covers them, or None), ``best`` (the factor with
        the largest worst ratio over the required quantities) and ``ratio_41``.
    """
    from enrs.study.results import load_or_run_many

    if name not in T93_FILTERS:
        raise ValueError(f"no 93-state truth configuration for {name!r} (known: {', '.join(T93_FILTERS)})")
    base41 = resized([name], runs, duration_s)[name]
    base93 = resized([T93_FILTERS[name]], runs, duration_s)[T93_FILTERS[name]]
    scaled = [with_added_noise_factor(base93, float(f)) for f in factors]
    if reference93 is not None and reference93.attrs.get("config_key") != base93.key():
        raise ValueError(f"reference93 is not the result of {base93.name} at this size "
                         f"(config_key {reference93.attrs.get('config_key')!r})")
    given = {i: reference93 for i, f in enumerate(factors) if reference93 is not None and float(f) == 1.0}
    cfgs = ([base41] if reference is None else []) + [c for i, c in enumerate(scaled) if i not in given]
    done = [ds for ds, _ in load_or_run_many(cfgs, workers=workers, directory=directory)]  # side by side
    if reference is None:
        reference = done.pop(0)
    computed = iter(done)
    done = [given[i] if i in given else next(computed) for i in range(len(factors))]
    r41 = consistency_ratio(reference)
    required = [q for q in _KEYS if r41[q] >= COVERS]
    ratios, sigmas = {}, {}
    for f, ds in zip(factors, done, strict=True):
        ratios[float(f)] = consistency_ratio(ds)
        sigmas[float(f)] = sigma_true_row(ds)
    ratios = pd.DataFrame(ratios).T
    sigmas = pd.DataFrame(sigmas).T
    ratios.index.name = sigmas.index.name = "factor"
    worst = ratios[required].min(axis=1) if required else pd.Series(np.inf, index=ratios.index)
    ok = worst[worst >= COVERS]
    return {"ratios": ratios, "sigma_true": sigmas, "required": required,
            "factor": float(ok.index.min()) if len(ok) else None, "best": float(worst.idxmax()),
            "ratio_41": r41}


# ---------------------------------------------------------------------------
# 6.2.4: the 2-state RRS filters
# ---------------------------------------------------------------------------
def range_sweep_table(collected) -> pd.DataFrame:
    """The collected range-R sweep as a table: (config, R ft^2) x (sigma_true, sigma_filter per quantity).

    ``collected`` is :func:`enrs.study.sweep.collect` of ``sweeps/range_r_tuning.yaml`` (dims
    point, quantity; coordinates ``config`` and ``range_variance_ft2`` on point).
    """
    rows = []
    for p in range(collected.sizes["point"]):
        pt = collected.isel(point=p)
        q = [QUANTITY_KEYS.get(str(x), str(x)) for x in pt["quantity"].values]
        row = {"config": str(pt["config"].values), "R_ft2": float(pt["range_variance_ft2"].values)}
        for name, st, sf in zip(q, pt["sigma_true"].values, pt["sigma_filter"].values, strict=True):
            row[f"true:{name}"] = float(st)
            row[f"filter:{name}"] = float(sf)
        rows.append(row)
    return pd.DataFrame(rows).sort_values(["config", "R_ft2"]).set_index(["config", "R_ft2"])


def choose_range_variance(sweep_table: pd.DataFrame, config: str) -> float:
    """The range R (ft^2) the sweep picks for ``config``.

    Rule (Table 5.13's tuning as docs/notes/sweeps.md reads it): the smallest R of the grid at
    which the filter's own position sigma covers the true one, sigma_filter >= sigma_true in
    latitude, longitude and altitude (temporal averages); a smaller R claims more position
    accuracy than the filter delivers. When no R of the grid covers, the largest R.
    """
    t = sweep_table.loc[config].sort_index()
    ok = np.ones(len(t), dtype=bool)
    for q in POSITION:
        ok &= (t[f"filter:{q}"] >= t[f"true:{q}"]).to_numpy()
    return float(t.index[np.flatnonzero(ok)[0]]) if ok.any() else float(t.index[-1])


def reduced_rrs_claims(rows: pd.DataFrame, baseline: str = REDUCED_RRS_BASELINE) -> pd.DataFrame:
    """The thesis' two predictions of sec. 6.2.4 tested on a table of sigma_true rows.

    1. "only a minimal degradation of the navigation solution" from dropping 24 RRS states:
       24-ENRS-P (and 45-ENRS-P) within :data:`ALIKE` (30 %) of ``baseline`` in every position
       and velocity quantity;
    2. the 21 restored INS states are "definitely increasing the filter's ability to estimate
       attitude and velocity": 45-ENRS-P below ``baseline`` in every velocity and attitude
       quantity.

    Parameters
    ----------
    rows : DataFrame
        :func:`table` rows of ``baseline``, ``45-ENRS-P`` and ``24-ENRS-P`` (thesis units).

    Returns
    -------
    DataFrame
        One row per claim: ``claim``, ``filter``, ``quantities``, ``worst`` (the largest ratio
        filter / baseline over them), ``verdict`` ("holds" / "fails").
    """
    out = []
    for name in REDUCED_RRS_FILTERS:
        r = rows.loc[name, list(POSITION + VELOCITY)] / rows.loc[baseline, list(POSITION + VELOCITY)]
        out.append({"claim": "minimal degradation", "filter": name, "quantities": "position and velocity",
                    "worst": float(r.max()), "worst_quantity": str(r.idxmax()),
                    "verdict": "holds" if r.max() <= 1 + ALIKE else "fails"})
    r = rows.loc["45-ENRS-P", list(VELOCITY + ATTITUDE)] / rows.loc[baseline, list(VELOCITY + ATTITUDE)]
    out.append({"claim": "better attitude and velocity", "filter": "45-ENRS-P",
                "quantities": "velocity and attitude", "worst": float(r.max()),
                "worst_quantity": str(r.idxmax()),
                "verdict": "holds" if r.max() < 1 else "fails"})
    return pd.DataFrame(out)


def claims_across_sweep(sweep_table: pd.DataFrame, baseline_row: pd.Series) -> pd.DataFrame:
    """The two predictions of :func:`reduced_rrs_claims` at every range R of the sweep.

    How much the verdicts depend on the tuning: each sweep point is a Monte Carlo of the same
    runs and seeds, so the row at the chosen R is the configuration's own.

    Parameters
    ----------
    sweep_table : DataFrame
        :func:`range_sweep_table`.
    baseline_row : Series
        :func:`sigma_true_row` of :data:`REDUCED_RRS_BASELINE` (same runs and span as the sweep).

    Returns
    -------
    DataFrame
        Index (config, R_ft2); ``degradation`` (largest sigma_true ratio to the baseline over
        position and velocity), ``minimal degradation`` (verdict), ``velocity and attitude`` (largest
        ratio over velocity and attitude, 45-ENRS-P only), ``better attitude and velocity``
        (verdict, 45-ENRS-P only) and ``position covered`` (the tuning rule's test).
    """
    rows = []
    for (config, R), r in sweep_table.iterrows():
        pv = max(r[f"true:{q}"] / baseline_row[q] for q in POSITION + VELOCITY)
        row = {"config": config, "R_ft2": R, "degradation": pv,
               "minimal degradation": "holds" if pv <= 1 + ALIKE else "fails"}
        if config == "45-ENRS-P":
            va = max(r[f"true:{q}"] / baseline_row[q] for q in VELOCITY + ATTITUDE)
            row.update({"velocity and attitude": va,
                        "better attitude and velocity": "holds" if va < 1 else "fails"})
        else:
            row.update({"velocity and attitude": np.nan, "better attitude and velocity": ""})
        row["position covered"] = bool(all(r[f"filter:{q}"] >= r[f"true:{q}"] for q in POSITION))
        rows.append(row)
    return pd.DataFrame(rows).set_index(["config", "R_ft2"])


# ---------------------------------------------------------------------------
# The smoother
# ---------------------------------------------------------------------------
def smoothing_table(datasets: Mapping) -> pd.DataFrame:
    """Filtered and smoothed sigma_true per configuration and quantity.

    Returns
    -------
    DataFrame
        Index (filter, quantity key); columns ``filtered``, ``smoothed`` (temporal averages of
        sigma_true), ``gain`` (smoothed / filtered), ``smoother_ratio`` (the smoother's own sigma
        / its sigma_true).
    """
    rows = []
    for name, ds in datasets.items():
        f, s = sigma_true_row(ds), sigma_true_row(ds, smoothed=True)
        own = consistency_ratio(ds, smoothed=True)
        for q in _KEYS:
            rows.append({"filter": name, "quantity": q, "filtered": f[q], "smoothed": s[q],
                         "gain": s[q] / f[q], "smoother_ratio": own[q]})
    return pd.DataFrame(rows).set_index(["filter", "quantity"])


def seventy_state_question(datasets: Mapping, reference: str = "89-ENRS",
                           candidates: Sequence[str] = ("24-ENRS-P", "45-ENRS-P")) -> pd.DataFrame:
    """Does a smoothed reduced filter (under the thesis' 70-state limit) match the forward 89-ENRS?

    Per candidate and quantity: the smoothed sigma_true over the forward sigma_true of
    ``reference``; a candidate matches when every ratio is at most 1 + :data:`ALIKE`.

    Returns
    -------
    DataFrame
        Index candidate; the nine ratios, ``worst`` and ``matches`` (bool).
    """
    ref = sigma_true_row(datasets[reference])
    rows = {}
    for c in candidates:
        r = sigma_true_row(datasets[c], smoothed=True) / ref
        rows[c] = {**r.to_dict(), "worst": float(r.max()), "matches": bool(r.max() <= 1 + ALIKE)}
    return pd.DataFrame(rows).T


#: The measurement's attributes in the smoothed result file (:func:`smoother_memory`).
_MEMORY_ATTRS = ("memory_peak_traced_bytes", "memory_seconds", "memory_n_filter", "memory_steps")


def smoother_memory(name: str = "48-ENRS", runs: int = 25, duration_s: float | None = None,
                    block_runs: int | None = None, directory=None) -> dict:
    """Peak traced memory (tracemalloc) of a smoothed Monte Carlo of configuration ``name``.

    The problem is built and prepared first (its discretization is shared with the forward
    Monte Carlo and not the smoother's); then the smoothed Monte Carlo runs in this process under
    tracemalloc. That run is the configuration's smoothed result (tracemalloc changes no number):
    with the default blocks it is written to the results store (:func:`load_or_run_smoothed`'s
    file) with the measurement in its attributes, so :func:`run_program` loads it instead of
    computing it again, and a later call reads the measurement back without a run. A stored
    result without the measurement (computed by the program first) is computed again, measured.

    Returns ``peak_bytes``, ``store_bytes`` (the largest forward store of a block),
    ``bytes_per_run`` (estimate), ``block_runs``, ``full_stack_bytes`` (what P(t_j+) at every
    step of every run would take), ``runs``, ``n_filter``, ``steps``, ``seconds`` (of the measured
    run) and ``stored`` (True when read back from the store).
    """
    import time
    import tracemalloc

    import xarray as xr

    from enrs import engine
    from enrs.study.problem import build_problem
    from enrs.study.results import write_atomic

    cfg = resized([name], runs, duration_s)[name]
    path = smoothed_result_path(cfg, directory)
    attrs = None
    if block_runs is None and path.is_file():
        with xr.open_dataset(path) as ds:  # the attributes only: no variable is read
            stored = dict(ds.attrs)
        if all(k in stored for k in _MEMORY_ATTRS):
            attrs, was_stored = dict(stored), True
    if attrs is None:
        prep = engine.prepare(build_problem(cfg))
        tracemalloc.start()
        try:
            t0 = time.perf_counter()
            mc = engine.run_smoothed_monte_carlo(prep, runs=cfg.runs, seed=cfg.seed, block_runs=block_runs)
            seconds = time.perf_counter() - t0
            peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        ds = smoothed_dataset(mc, cfg)
        ds.attrs.update(dict(zip(_MEMORY_ATTRS, (int(peak), float(seconds), int(prep.n_f), int(prep.n_steps)),
                                 strict=True)))
        if block_runs is None:  # other blocks: the same numbers, another memory; not the store's
            write_atomic(ds, path)
        attrs, was_stored = dict(ds.attrs), False
    n_f, steps = int(attrs["memory_n_filter"]), int(attrs["memory_steps"])
    return {"config": name, "runs": cfg.runs, "n_filter": n_f, "steps": steps,
            "peak_bytes": int(attrs["memory_peak_traced_bytes"]),
            "store_bytes": int(attrs["smoother_peak_store_bytes"]),
            "bytes_per_run": int(attrs["smoother_bytes_per_run"]),
            "block_runs": int(attrs["smoother_block_runs"]),
            "full_stack_bytes": int(8 * cfg.runs * (steps + 1) * n_f**2),
            "seconds": float(attrs["memory_seconds"]), "stored": was_stored}
