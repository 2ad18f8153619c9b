"""Helpers for the narrative chapters I-IV of the book (presentation only).

Nothing here changes a result: the functions read the configurations, the model registries
and the measurement objects, and assemble what the chapter notebooks show (the map of the
twelve filters, the Table 5.13 starting-guess rule, a small order-reduction demonstration
on the engine, Jacobian checks). It is outside the results digest (``enrs.study.version``).

* :func:`block_states`, :func:`config_states`, :func:`filter_map` -- state counts of every
  configured truth and filter model, from the registries (no scenario, no Monte Carlo).
* :func:`prior_variance`, :func:`r_starting_guess` -- "add the eliminated states' variance
  to R" (thesis sec. 2.4, 3.6, 4.4), evaluated on the aiding models' own numbers.
* :class:`UniformGrid`, :class:`LinearMeasurement`, :func:`reduction_demo` -- a two-state
  truth model, a full-order and two reduced-order filters, run by :mod:`enrs.engine`.
* :func:`h_row`, :func:`jacobian_check`, :func:`rate_position_gradient` -- an H row's nonzero
  states and a central-difference check of a measurement's Jacobian (eqs. 2.17, 4.19, 4.29).
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Mapping, Sequence

import numpy as np
import pandas as pd

from enrs.models.states import State, StateSet
from enrs.study.config import MODEL_BLOCKS, Config, load_config

__all__ = [
    "THESIS_ORDER",
    "block_states",
    "config_states",
    "filter_map",
    "prior_variance",
    "r_starting_guess",
    "UniformGrid",
    "LinearMeasurement",
    "reduction_demo",
    "h_row",
    "jacobian_check",
    "rate_position_gradient",
]


# ---------------------------------------------------------------------------
# State counts of the configured models
# ---------------------------------------------------------------------------
#: The filters in the order of the thesis' Chapter V (Tables 5.1-5.8).
THESIS_ORDER = ("128-NRS", "97-NRS", "69-NRS", "89-ENRS", "48-ENRS-P", "22-DGPS-P", "22-DGPS-1", "22-DGPS-2",
                "46-CIRIS-P", "46-CIRIS-1", "46-CIRIS-2", "48-ENRS")

def block_states(block: str) -> StateSet:
    """The state set of a model block of :data:`enrs.study.config.MODEL_BLOCKS` (``"INS41"``, ``"DGPS22"``).

    INS blocks are the LN-93 subsets (Tables A.1-A.4, A.7-A.8); aiding blocks are built with
    their truth tuning (the state set does not depend on the tuning).

    Raises
    ------
    ValueError
        Unknown block name.
    """
    if block not in MODEL_BLOCKS:
        raise ValueError(f"unknown model block {block!r} (known: {', '.join(MODEL_BLOCKS)})")
    module, factory, kw = MODEL_BLOCKS[block]
    mod = importlib.import_module(module)
    if "states" in kw:
        return getattr(mod, kw["states"])
    return getattr(mod, factory)(**kw).states


def config_states(cfg: Config | str) -> tuple[StateSet, StateSet]:
    """Truth and filter state sets of a configuration (by name or :class:`Config`)."""
    cfg = load_config(cfg) if isinstance(cfg, str) else cfg
    truth = StateSet.concat(f"{cfg.name} truth", [block_states(b.block) for b in cfg.truth])
    filt = StateSet.concat(f"{cfg.name} filter", [block_states(b.block) for b in cfg.filter])
    truth.map_to(filt)  # raises if a filter state is not a truth state
    return truth, filt


def _blocks_text(specs) -> str:
    return " + ".join(f"{b.block} ({len(block_states(b.block))})" for b in specs)


def _measurement_text(cfg: Config) -> str:
    out = []
    for m in cfg.measurements:
        extra = [f"R_f={m.R_filter:g}"] if m.R_filter is not None and m.R_filter != m.R_truth else []
        extra += [f"{k}={v}" for k, v in m.options]
        out.append(m.name + (f" [{', '.join(extra)}]" if extra else ""))
    return ", ".join(out)


def filter_map(names: Sequence[str] | None = None) -> pd.DataFrame:
    """One row per configuration: truth and filter blocks with their state counts, and the setup.

    Parameters
    ----------
    names : sequence of str, optional
        Configuration names (default: the thesis' twelve, :data:`THESIS_ORDER`; pass
        :func:`enrs.study.config.list_configs` for every file in ``configs/``).

    Returns
    -------
    DataFrame indexed by configuration name with columns ``truth model``, ``n truth``,
    ``filter model``, ``n filter``, ``measurements``, ``profile``, ``runs``, ``precision``,
    ``source``. The counts are the lengths of the built state sets.
    """
    rows = []
    for name in names if names is not None else THESIS_ORDER:
        cfg = load_config(name)
        truth, filt = config_states(cfg)
        rows.append({
            "filter": cfg.name,
            "truth model": _blocks_text(cfg.truth),
            "n truth": len(truth),
            "filter model": _blocks_text(cfg.filter),
            "n filter": len(filt),
            "measurements": _measurement_text(cfg),
            "profile": cfg.profile,
            "runs": cfg.runs,
            "precision": cfg.precision,
            "source": cfg.source,
        })
    df = pd.DataFrame(rows)
    rank = {n: i for i, n in enumerate(THESIS_ORDER)}
    df["_rank"] = [rank.get(n, len(rank)) for n in df["filter"]]
    return df.sort_values(["_rank", "filter"]).drop(columns="_rank").set_index("filter")


# ---------------------------------------------------------------------------
# Table 5.13 starting-guess rule: add the eliminated states' variance to R
# ---------------------------------------------------------------------------
def prior_variance(model, name: str, which: str = "P0") -> float:
    """A state's variance from a (time-invariant) model: initial or stationary.

    Parameters
    ----------
    model : ErrorModel
        Needs ``states``, ``F()``, ``Qc()``, ``P0()`` (aiding models are constant).
    name : str
        State name.
    which : {"P0", "stationary", "max"}
        ``P0``: the initial variance; ``stationary``: for a first-order Markov state
        (``F_ii = -1/tau < 0``) the steady value ``Q tau / 2``, for a random constant its P0;
        ``max``: the larger of the two (a state that starts below its stationary level grows).
    """
    if which not in ("P0", "stationary", "max"):
        raise ValueError(f"which must be 'P0', 'stationary' or 'max', got {which!r}")
    i = model.states.index(name)
    p0 = float(model.P0()[i, i])
    f = float(np.asarray(model.F())[i, i])
    q = float(np.asarray(model.Qc())[i, i])
    stationary = -q / (2.0 * f) if f < 0 else p0  # Q tau / 2 with tau = -1/F
    return {"P0": p0, "stationary": stationary, "max": max(p0, stationary)}[which]


def r_starting_guess(model, coefficients: Mapping[str, float], R: float, which: str = "P0") -> pd.DataFrame:
    """The sec. 2.4 rule: R_filter ~ R + sum of (coefficient^2 x variance) of the eliminated states.

    Parameters
    ----------
    model : ErrorModel
        The truth model block that holds the eliminated states.
    coefficients : mapping state name -> float
        The eliminated states' entries in the measurement's H row (e.g. -1 for an additive
        pseudorange error, the line-of-sight component for an SV position error, or 1 per
        axis for the thesis' sum over axes).
    R : float
        The measurement noise variance of the truth model.
    which : str
        Variance used (see :func:`prior_variance`).

    Returns
    -------
    DataFrame with one row per eliminated state (``coefficient``, ``variance``,
    ``contribution``), then rows ``measurement noise R`` and ``total``.
    """
    if not (isinstance(R, (int, float)) and math.isfinite(R) and R > 0):
        raise ValueError(f"R must be a positive number, got {R!r}")
    rows = []
    for name, c in coefficients.items():
        v = prior_variance(model, name, which)
        rows.append({"state": name, "coefficient": float(c), "variance": v,
                     "contribution": float(c) ** 2 * v})
    rows.append({"state": "measurement noise R", "coefficient": 1.0, "variance": float(R),
                 "contribution": float(R)})  # fmt: skip
    df = pd.DataFrame(rows).set_index("state")
    df.loc["total"] = [np.nan, np.nan, df["contribution"].sum()]
    return df


# ---------------------------------------------------------------------------
# A small order-reduction demonstration on the engine
# ---------------------------------------------------------------------------
class UniformGrid:
    """A time grid with the two members the engine reads from a trajectory (``t``, ``index_at``)."""

    def __init__(self, span: float, dt: float = 1.0):
        if not (span > 0 and dt > 0):
            raise ValueError(f"span and dt must be > 0, got span={span!r}, dt={dt!r}")
        self.name = "grid"
        self.dt = float(dt)
        self.t = np.arange(0.0, span + dt / 2, dt)

    def __len__(self) -> int:
        return len(self.t)

    def index_at(self, t: float) -> int:
        return int(round((t - self.t[0]) / self.dt))


class LinearMeasurement:
    """A scalar measurement ``z = sum_j c_j x_j`` over named states (Measurement contract).

    The filter's row holds the coefficients of the states it has; an eliminated state's
    coefficient is simply absent from it (the situation of secs. 3.6 and 4.4).
    """

    def __init__(self, truth_states: StateSet, filter_states: StateSet, coefficients: Mapping[str, float],
                 interval_s: float = 10.0, R: float = 9.0, name: str = "linear"):
        unknown = [n for n in coefficients if n not in truth_states]
        if unknown:
            raise ValueError(f"{name}: coefficient for unknown state {unknown[0]!r}")
        self.name, self.interval_s, self.R = name, float(interval_s), float(R)
        self._ht = np.array([coefficients.get(n, 0.0) for n in truth_states.names])
        self._hf = np.array([coefficients.get(n, 0.0) for n in filter_states.names])

    def channels(self, k: int) -> tuple[int, ...]:
        return (0,)

    def synthesize(self, k, ch, x_truth, x_truth_prev=None):
        return np.asarray(x_truth) @ self._ht

    def predict(self, k, ch, x_filt, x_filt_prev=None):
        x = np.asarray(x_filt)
        return x @ self._hf.astype(x.dtype), np.broadcast_to(self._hf.astype(x.dtype), x.shape)


def _state_set(label: str, spec: Sequence[tuple[str, str, str]]) -> StateSet:
    return StateSet(label, tuple(State(n, n, u, d) for n, u, d in spec))


def reduction_demo(runs: int = 40, seed: int = 1, span: float = 3600.0, sigma_m: float = 5.0,
                   tau_m: float = 300.0, q_p: float = 0.05, R: float = 9.0,
                   R_reduced: float | None = None) -> dict:
    """Full-order vs reduced-order filters on a two-state truth model, by Monte Carlo.

    Truth: a random walk ``p`` (the "navigation error", strength ``q_p`` ft^2/s, P0 = 100 ft^2)
    and a first-order Markov error ``m`` (sigma ``sigma_m`` ft, correlation time ``tau_m`` s)
    that enters the measurement ``z = p + m + v`` (R ft^2, every 10 s), as an atmospheric or
    SV error enters a pseudorange. Three filters: the full-order one (both states, matched);
    a reduced one without ``m`` and R unchanged; the same with R increased by the variance of
    ``m`` (sec. 2.4, the Table 5.13 starting guess), or by ``R_reduced - R`` if given.

    Returns
    -------
    dict: ``times`` (s) and, per filter label, a dict with ``sigma_true`` and ``sigma_filter``
    of ``p`` (ft) over time and their temporal averages after the first 10 minutes.
    """
    from enrs.engine import MeasurementSlot, Problem, run_monte_carlo, stats
    from enrs.models.base import CompositeModel, ConstantModel

    if not (sigma_m > 0 and tau_m > 0 and q_p >= 0 and R > 0):
        raise ValueError("sigma_m, tau_m, R must be > 0 and q_p >= 0")
    p_states = _state_set("P", [("p", "ft", "navigation error (random walk)")])
    m_states = _state_set("M", [("m", "ft", "eliminated Markov error in the measurement")])
    p_block = ConstantModel(p_states, np.zeros((1, 1)), np.array([[q_p]]), np.array([[100.0]]))
    m_block = ConstantModel(m_states, np.array([[-1.0 / tau_m]]), np.array([[2.0 * sigma_m**2 / tau_m]]),
                            np.array([[sigma_m**2]]))  # fmt: skip
    truth = CompositeModel("demo truth", (p_block, m_block))
    full = CompositeModel("demo full", (p_block, m_block))
    reduced = CompositeModel("demo reduced", (p_block,))
    grid = UniformGrid(span, 1.0)
    R_rule = R + sigma_m**2 if R_reduced is None else float(R_reduced)
    cases = {
        "full order (p, m)": (full, R),
        "reduced (p), R unchanged": (reduced, R),
        f"reduced (p), R = {R_rule:g}": (reduced, R_rule),
    }
    out: dict = {}
    for label, (filt, R_f) in cases.items():
        meas = LinearMeasurement(truth.states, filt.states, {"p": 1.0, "m": 1.0}, 10.0, R)
        prob = Problem(label, grid, truth, filt, (MeasurementSlot(meas, R, R_f),), dt=2.0,
                       output_interval=10.0)  # fmt: skip
        mc = run_monte_carlo(prob, runs=runs, seed=seed)
        i = list(mc.state_names).index("p")
        st = stats.sigma_true(mc.error[:, :, i])
        sf = stats.mean_sigma_filter(mc.sigma_filter[:, :, i])
        late = mc.times >= 600.0
        out["times"] = mc.times
        out[label] = {"sigma_true": st, "sigma_filter": sf, "avg_sigma_true": float(st[late].mean()),
                      "avg_sigma_filter": float(sf[late].mean()), "R_filter": R_f}  # fmt: skip
    return out


# ---------------------------------------------------------------------------
# Measurement rows and Jacobian checks
# ---------------------------------------------------------------------------
def h_row(meas, k: int, ch: int, x=None) -> pd.Series:
    """Nonzero entries of the EKF's H row (eq. 2.17) of ``meas`` at sample ``k``, channel ``ch``.

    ``x`` is the filter estimate (default zero, the start of a run).
    """
    n = len(meas.filter_states)
    x = np.zeros((1, n)) if x is None else np.atleast_2d(np.asarray(x, dtype=float))
    _, H = meas.predict(k, ch, x)
    H = np.asarray(H)[0]
    nz = np.flatnonzero(H)
    return pd.Series(H[nz], index=[meas.filter_states.names[j] for j in nz], name=f"H ({meas.name})")


def jacobian_check(meas, k: int, ch: int, x, target: float = 1e-3) -> dict:
    """Compare a measurement's analytic H with central differences of its nonlinear function.

    Each state is stepped so that its first-order effect on ``h`` is about ``target`` (in
    the measurement's unit), which keeps truncation and rounding errors both small.

    Returns
    -------
    dict with ``H`` (analytic), ``H_fd`` (central difference), ``max_abs_error`` and
    ``max_rel_error`` (relative to max |H| over the row).
    """
    x = np.atleast_2d(np.asarray(x, dtype=float))
    if x.shape[0] != 1:
        raise ValueError(f"x must be one state vector, got shape {x.shape}")
    n = x.shape[1]
    _, H = meas.predict(k, ch, x)
    H = np.asarray(H)[0]
    scale = np.where(np.abs(H) > 0, target / np.where(np.abs(H) > 0, np.abs(H), 1.0), 1.0)
    X = np.repeat(x, 2 * n, axis=0)
    j = np.arange(n)
    X[2 * j, j] += scale
    X[2 * j + 1, j] -= scale
    f = meas.function(k, ch, X, which="filter")
    H_fd = (f[0::2] - f[1::2]) / (2.0 * scale)
    err = np.abs(H_fd - H)
    return {"H": H, "H_fd": H_fd, "max_abs_error": float(err.max()),
            "max_rel_error": float(err.max() / np.abs(H).max())}  # fmt: skip


def rate_position_gradient(d, w, printed: bool = False) -> np.ndarray:
    """Gradient of the range rate ``S/R`` (``S = d.w``, ``R = |d|``) with respect to the position ``d``.

    ``printed=False``: the correct ``w/R - S d / R^3``; ``printed=True``: the form printed in
    eqs. 4.19-4.20 and 4.29-4.30, ``w/R - S d / R^(3/2)`` (wrong by dimension: its second term
    carries ft^(3/2)/s where the first carries 1/s).
    """
    d = np.asarray(d, dtype=float)
    w = np.asarray(w, dtype=float)
    R = float(np.sqrt(d @ d))
    S = float(d @ w)
    return w / R - S * d / R ** (1.5 if printed else 3.0)
