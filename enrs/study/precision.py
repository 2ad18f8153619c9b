"""Single against double precision with large receiver-clock errors (thesis sec. 5.1.1, Fig. 5.1).

The receiver clock bias of the GPS/DGPS truth models is a random ramp: bias and drift are
random constants of the initial covariance (9e14 ft^2 and 9e10 ft^2/s^2, Tables A.6/A.9,
eqs. 3.19-3.21 and 4.1-4.3), so after two hours the bias is of the order of
sigma_drift * 7200 s = 2e9 ft. A filter that must know it to a foot needs about ten
significant decimal digits; IEEE single precision has about seven (a 24-bit significand:
the spacing of float32 numbers near 1.5e9 is 128 ft). The thesis ran its full-order filters
in single precision with the two clock states' initial variances reduced four orders of
magnitude (``clock_variance_scale: 1e-4``) and its reduced-order filters in double precision.

:func:`precision_study` runs one configuration in the four combinations
(float32, float64) x (scale 1, scale 1e-4) with the same seed, so every combination sees the
same random draws (the scale only multiplies the clock states' initial draws), and returns
the clock-bias truth, estimation error statistics and filter sigma over time plus the
navigation table row of each combination. In exact arithmetic the scale changes nothing but
the magnitude of the (estimated and removed) clock bias: the error dynamics of a linear
filter do not depend on the true state. Whatever changes is round-off.

The engine keeps the truth simulation and the synthesized measurements in float64 and runs
the filter (x_hat, P, Phi, Qd, H, residual) in the configuration's precision; the
residual z - z_hat is formed after rounding both to the filter's precision, as a single
precision program would.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from enrs.study.config import Config, load_config, parse_config

__all__ = [
    "CLOCK_BIAS_STATES",
    "FULL_ORDER_DGPS",
    "full_order_dgps_config",
    "clock_bias_state",
    "float32_spacing",
    "precision_study",
    "study_table",
]

#: Receiver clock-bias states of the GPS (Table A.6) and DGPS (Table A.9) models.
CLOCK_BIAS_STATES = ("gps_clk_b", "dgps_clk_b")

#: Name of the full-order DGPS configuration built by :func:`full_order_dgps_config`.
FULL_ORDER_DGPS = "63-DGPS"


def full_order_dgps_config(runs: int = 10, seed: int = 1991) -> Config:
    """The full-order 63-state DGPS filter: INS41 + DGPS22 against the same truth.

    The thesis' 22-state DGPS filter (sec. 4.5.2) is evaluated against this 63-state truth
    model (sec. 5.1.1: "63-state DGPS ... full-order double precision truth models"); a
    filter of the truth's own order has no reduction error, so any difference between
    precisions is round-off alone. DGPS blocks use the filter tuning of Table 5.12, the INS
    is untuned (full order, sec. 5.2.2) and the pseudorange R is its truth value 9 ft^2
    (sec. 5.6: full-order filters always use 9 ft^2). Built from 22-DGPS-P so profile, step
    and output interval are the thesis' ones.
    """
    d = load_config("22-DGPS-P").to_dict()
    d.update(
        name=FULL_ORDER_DGPS,
        description="Full-order DGPS filter (INS41 + DGPS22) against its own 63-state truth",
        source="thesis sec. 4.2, 5.1.1; Tables A.7-A.9, 5.12",
        filter=[{"block": "INS41", "tuning": "truth"}, {"block": "DGPS22", "tuning": "filter"}],
        measurements=[{"name": "dgps_pr"}],
        Q_filter_add={},
        runs=int(runs),
        seed=int(seed),
        notes=["Built by enrs.study.precision.full_order_dgps_config for the sec. 5.1.1 experiment."],
    )
    return parse_config(d, FULL_ORDER_DGPS)


def clock_bias_state(cfg: Config) -> str:
    """The receiver clock-bias state name of ``cfg``'s filter (GPS or DGPS).

    Raises
    ------
    ValueError
        If the filter has no receiver clock (e.g. the CIRIS filters).
    """
    blocks = {b.block for b in cfg.filter}
    if blocks & {"GPS30", "GPS2"}:
        return "gps_clk_b"
    if blocks & {"DGPS22", "DGPS2"}:
        return "dgps_clk_b"
    raise ValueError(f"config {cfg.name!r} has no receiver clock state (filter blocks {sorted(blocks)})")


def float32_spacing(x) -> np.ndarray:
    """Distance from |x| to the next float32 number (the resolution of single precision at x)."""
    return np.spacing(np.abs(np.asarray(x, dtype=np.float32))).astype(np.float64)


def _check_study_args(runs, precisions, scales):
    if isinstance(runs, bool) or not isinstance(runs, (int, np.integer)) or runs < 2:
        raise ValueError(f"runs must be an integer >= 2 (sigma_true needs two runs), got {runs!r}")
    for p in precisions:
        if p not in ("float32", "float64"):
            raise ValueError(f"unknown precision {p!r} (expected float32 or float64)")
    for s in scales:
        if not (isinstance(s, (int, float)) and np.isfinite(s) and s > 0):
            raise ValueError(f"clock variance scale must be a positive number, got {s!r}")


def precision_study(
    cfg: Config | str,
    runs: int = 10,
    duration: float | None = None,
    seed: int | None = None,
    precisions: Sequence[str] = ("float64", "float32"),
    scales: Sequence[float] = (1.0, 1e-4),
    workers: int = 1,
):
    """Run ``cfg`` in every (precision, clock variance scale) combination.

    Parameters
    ----------
    cfg : Config or str
        A configuration with a receiver clock (a name is loaded with
        :func:`enrs.study.config.load_config`; :data:`FULL_ORDER_DGPS` builds
        :func:`full_order_dgps_config`).
    runs : int
        Monte Carlo runs (>= 2).
    duration : float, optional
        Simulated span (s); default the whole 2-hour profile.
    seed : int, optional
        Root seed (default the configuration's); the same for every combination.
    precisions, scales : sequences
        The filter arithmetic and the clock variance scales to combine.
    workers : int
        Worker processes of each Monte Carlo (results do not depend on it).

    Returns
    -------
    xarray.Dataset
        Dims ``precision``, ``scale``, ``time`` (s), ``run``, ``quantity``:
        ``clock_truth`` (scale, run, time) the true clock bias (ft; the same in both
        precisions, the truth is float64); ``clock_mean_error``, ``clock_sigma_true``
        (eq. D.2), ``clock_sigma_filter`` (run mean) (precision, scale, time) in ft;
        ``clock_nees`` the run mean of e^2 / P of the clock bias; ``table`` (precision,
        scale, quantity) the Chapter V table row (temporal average of sigma_true) and
        ``seconds`` the wall time of each Monte Carlo. Attributes name the configuration,
        the clock state, runs, seed and duration.
    """
    import xarray as xr

    from enrs import engine
    from enrs.engine import stats
    from enrs.study.problem import build_problem

    if isinstance(cfg, str):
        cfg = full_order_dgps_config() if cfg == FULL_ORDER_DGPS else load_config(cfg)
    precisions, scales = tuple(precisions), tuple(float(s) for s in scales)
    _check_study_args(runs, precisions, scales)
    state = clock_bias_state(cfg)
    seed = cfg.seed if seed is None else int(seed)
    base = cfg.with_overrides(runs=int(runs), seed=seed, duration=duration)
    arrays: dict[tuple, dict] = {}
    qnames: tuple = ()
    times = None
    for prec in precisions:
        for sc in scales:
            c = base.with_overrides(precision=prec, clock_variance_scale=sc)
            mc = engine.run_monte_carlo(build_problem(c), runs=c.runs, seed=c.seed, workers=workers)
            i = list(mc.state_names).index(state)
            e, s, tr = mc.error[:, :, i], mc.sigma_filter[:, :, i], mc.truth[:, :, i]
            with np.errstate(divide="ignore", invalid="ignore"):
                nees = np.mean(e**2 / np.where(s > 0, s**2, np.nan), axis=0)
            arrays[(prec, sc)] = {
                "clock_truth": tr, "clock_mean_error": stats.mean_error(e),
                "clock_sigma_true": stats.sigma_true(e), "clock_sigma_filter": stats.mean_sigma_filter(s),
                "clock_nees": nees, "seconds": mc.seconds,
                "table": stats.temporal_average(stats.sigma_true(mc.q_error)),
            }
            times, qnames = mc.times, mc.output_names
    P, S = len(precisions), len(scales)
    get = np.array([[arrays[(p, s)] for s in scales] for p in precisions], dtype=object)

    def stack(key):
        return np.stack([np.stack([get[a, b][key] for b in range(S)]) for a in range(P)])

    truth = np.stack([arrays[(precisions[0], s)]["clock_truth"] for s in scales])
    table = stack("table")
    ds = xr.Dataset(
        {
            "clock_truth": (("scale", "run", "time"), truth, {"units": "ft"}),
            "clock_mean_error": (("precision", "scale", "time"), stack("clock_mean_error"), {"units": "ft"}),
            "clock_sigma_true": (("precision", "scale", "time"), stack("clock_sigma_true"), {"units": "ft"}),
            "clock_sigma_filter": (("precision", "scale", "time"), stack("clock_sigma_filter"),
                                   {"units": "ft"}),
            "clock_nees": (("precision", "scale", "time"), stack("clock_nees")),
            "table": (("precision", "scale", "quantity"), table),
            "seconds": (("precision", "scale"), np.array([[get[a, b]["seconds"] for b in range(S)]
                                                          for a in range(P)], float)),
        },
        coords={"precision": list(precisions), "scale": list(scales), "time": ("time", times, {"units": "s"}),
                "run": np.arange(truth.shape[1]), "quantity": [str(q) for q in qnames]},
        attrs={"config_name": cfg.name, "clock_state": state, "runs": int(runs), "seed": int(seed),
               "duration": -1.0 if duration is None else float(duration)},
    )
    return ds


_NAV = ("latitude", "longitude", "altitude", "east_velocity", "north_velocity", "up_velocity")


def study_table(ds, t_from: float | None = None):
    """One row per (precision, scale): clock-bias and navigation numbers of a study.

    Parameters
    ----------
    ds : xarray.Dataset
        From :func:`precision_study`.
    t_from : float, optional
        Start of the "late" window for the clock-bias averages (default the second half).

    Returns
    -------
    pandas.DataFrame
        Columns: true |bias| at the end (run rms, ft), float32 spacing there (ft),
        clock sigma_true and sigma_filter averaged over the late window (ft), their ratio,
        the maximum clock sigma_true (ft), and the temporal averages of sigma_true of
        latitude, longitude, altitude (ft) and of the three velocities (ft/s).
    """
    import pandas as pd

    t = ds["time"].values
    t_from = 0.5 * (t[0] + t[-1]) if t_from is None else float(t_from)
    late = t >= t_from
    rows = []
    q = [str(x) for x in ds["quantity"].values]
    for p in ds["precision"].values:
        for s in ds["scale"].values:
            tr = ds["clock_truth"].sel(scale=s).values
            end = float(np.sqrt(np.mean(tr[:, -1] ** 2)))
            st = ds["clock_sigma_true"].sel(precision=p, scale=s).values
            sf = ds["clock_sigma_filter"].sel(precision=p, scale=s).values
            tab = ds["table"].sel(precision=p, scale=s).values
            row = {
                "precision": str(p), "clock variance scale": float(s),
                "|bias| at end (ft)": end, "float32 spacing at end (ft)": float(float32_spacing(end)),
                "clock sigma_true, late (ft)": float(st[late].mean()),
                "clock sigma_filter, late (ft)": float(sf[late].mean()),
                "sigma_true / sigma_filter": float(st[late].mean() / sf[late].mean()),
                "max clock sigma_true (ft)": float(st.max()),
            }
            for name in _NAV:
                if name in q:
                    unit = "ft" if name in ("latitude", "longitude", "altitude") else "ft/s"
                    row[f"{name} ({unit})"] = float(tab[q.index(name)])
            rows.append(row)
    return pd.DataFrame(rows).set_index(["precision", "clock variance scale"])
