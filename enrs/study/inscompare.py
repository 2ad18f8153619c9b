"""Appendix C: the free-inertial 93- versus 41-state LN-93 comparison (sec. 3.4, 6.1.1.1).

The thesis ran a 10-run Monte Carlo of the 93-state LN-93 truth model and of the 41-state
reduction (Tables A.7-A.8) over the 2-hour fighter profile, with no measurements and "no
alignment performed previous to the start of the flight" (Appendix C), and plotted the
position, velocity and attitude errors of both (Figures 3.1, C.2-C.4). It concluded that the
41-state model follows the 93-state one "to within one percent" (sec. 6.1.1.1).

This module rebuilds that experiment from the engine's pieces and adds what the thesis could
not afford, the exact covariance:

* :func:`free_model` - an LN-93 model (93 or 41 states) with the initial covariance of an
  unaligned INS (:class:`UnalignedStart`) or of the parameter file (ground-aligned), and
  optionally the gyro misalignment and compliance variances set to zero (the states the
  41-state model drops that dominate its shortfall, docs/notes/ins.md);
* :func:`free_problem` / :func:`run_free_mc` - the Monte Carlo as the thesis ran it: the
  engine with filter = truth and no measurements, so x_hat stays 0, the recorded error is
  ``-x_true`` and sigma_true (eq. D.2) is the spread of the truth samples;
* :func:`exact_sigma` - the sigma of the nine output quantities from the propagated
  covariance ``P_{k+1} = Phi_k P_k Phi_k^T + Qd_k`` (eqs. 2.18-2.19; no sampling noise);
* :func:`comparison_table`, :func:`chi2_band`, :func:`plot_figure` - the numbers and the
  figures of the notebook.

Why not a configuration file: ``configs/*.yaml`` has no key for the initial covariance or for
parameter variants (only ``clock_variance_scale``), so the problem is built here; see
docs/notes/appendix_c.md.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from enrs.engine import stats
from enrs.models import errormap
from enrs.scenario import earth

__all__ = [
    "QUANTITIES",
    "UNITS",
    "FIGURES",
    "ALIGNMENTS",
    "VARIANTS",
    "UnalignedStart",
    "START_SOURCES",
    "negligible_states",
    "StartModel",
    "free_model",
    "head",
    "free_problem",
    "run_free_mc",
    "mc_sigma",
    "exact_sigma",
    "sigma_ratio",
    "comparison_table",
    "chi2_band",
    "fraction_inside",
    "plot_figure",
    "plot_ratio",
    "figure_panels",
]

#: Output quantities (enrs.models.errormap, thesis units) and their units.
QUANTITIES: tuple[str, ...] = tuple(errormap.OUTPUT_NAMES)
UNITS: tuple[str, ...] = tuple(errormap.OUTPUT_UNITS)

#: The thesis' figures of this comparison and the quantities of their three panels.
FIGURES: dict[str, tuple[str, str, str]] = {
    "3.1": ("latitude", "east_velocity", "east_tilt"),
    "C.2": ("latitude", "longitude", "altitude"),
    "C.3": ("east_velocity", "north_velocity", "up_velocity"),
    "C.4": ("east_tilt", "north_tilt", "azimuth"),
}

#: "none": initial covariance of an INS without fine alignment (Appendix C);
#: "ground": the parameter file's P0 (a completed ground alignment, data/ln93_parameters.csv).
ALIGNMENTS = ("none", "ground")
#: "baseline": parameter file as is; "negligible": gyro misalignment and compliance variances 0.
VARIANTS = ("baseline", "negligible")

_MODEL_STATES = {93: "INS93", 41: "INS41"}


@dataclass(frozen=True)
class UnalignedStart:
    """Initial 1-sigma errors of an INS that starts navigating after a coarse alignment only.

    The thesis gives no values ("no alignment was performed", Appendix C; the Litton document,
    ref. 11, is not public). An INS cannot navigate with no attitude at all, so "no alignment"
    is read as no *fine* alignment: leveling from the accelerometers and heading from a short
    gyrocompass, both disturbed by the parked aircraft's motion (see :data:`START_SOURCES`).
    Only these three groups differ from the parameter file; position, altitude and the sensor
    states keep their values there.

    Parameters
    ----------
    tilt_arcsec : float
        Level tilts phi_x, phi_y (Table A.1 #4-5).
    azimuth_arcsec : float
        Azimuth (heading) error phi_z (Table A.1 #6).
    velocity_fps : float
        Horizontal and vertical velocity errors dV_x, dV_y, dV_z (Table A.1 #7-9).
    """

    tilt_arcsec: float = 180.0
    azimuth_arcsec: float = 3600.0
    velocity_fps: float = 1.0

    def __post_init__(self) -> None:
        for key in ("tilt_arcsec", "azimuth_arcsec", "velocity_fps"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ValueError(f"UnalignedStart: {key} must be a finite number >= 0, got {v!r}")

    def sigma0(self) -> dict[str, float]:
        """Initial 1-sigma of the overridden states, thesis units (rad, ft/s), by state name."""
        tilt = self.tilt_arcsec / earth.ARCSEC_PER_RAD
        return {
            "phi_x": tilt,
            "phi_y": tilt,
            "phi_z": self.azimuth_arcsec / earth.ARCSEC_PER_RAD,
            "dV_x": float(self.velocity_fps),
            "dV_y": float(self.velocity_fps),
            "dV_z": float(self.velocity_fps),
        }


#: Where the default :class:`UnalignedStart` values come from (assumptions, stated).
START_SOURCES: dict[str, str] = {
    "tilt_arcsec": "assumption: 180 arcsec (0.05 deg) coarse leveling; Kang et al. 2014 (Math. Probl. Eng. "
                   "593692) report pitch/roll to 0.05 deg after a 60 s coarse alignment; the bias limit "
                   "(25 micro-g / g = 5 arcsec, the aligned value) is not reached without fine alignment",
    "azimuth_arcsec": "assumption: 1 deg coarse gyrocompass heading; the gyro-bias limit "
                      "0.005 deg/hr / (15.04 deg/hr cos 33 deg) = 82 arcsec needs minutes of quiet "
                      "averaging; an EKF fine alignment is normally started from a heading of 'a few "
                      "degrees' SD (NAVIGATION 73(1), navi.751); 1 deg is in between",
    "velocity_fps": "assumption: 1 ft/s per axis, velocity not zeroed by a stationary alignment "
                    "(engine run-up motion of the parked aircraft)",
}


def negligible_states(states) -> tuple[str, ...]:
    """The gyro misalignment and gyro compliance states of ``states`` (Tables A.2, A.4).

    These are the dropped states that dominate the 93-state excess over the 41-state model
    (docs/notes/ins.md); chosen by category and definition in the LN-93 registry.
    """
    from enrs.models.ln93 import MASTER

    out = []
    for n in states.names:
        s = MASTER[n]
        if s.category == "compliance" or (s.category == "gyro" and "misalignment" in s.definition):
            out.append(n)
    return tuple(out)


@dataclass(frozen=True, eq=False)
class StartModel:
    """An error model with another initial covariance (ErrorModel contract).

    F, Qc and the discretization cache key are the base model's (P0 does not enter Phi or
    Qd, so the 93-state discretization is shared by every start and variant).
    """

    base: Any
    P0_matrix: np.ndarray
    label: str = ""

    def __post_init__(self) -> None:
        n = len(self.base.states)
        P = np.array(self.P0_matrix, dtype=float)
        if P.shape != (n, n):
            raise ValueError(f"StartModel: P0 has shape {P.shape}, the model has {n} states")
        P.setflags(write=False)
        object.__setattr__(self, "P0_matrix", P)
        object.__setattr__(self, "states", self.base.states)
        object.__setattr__(self, "time_invariant", bool(self.base.time_invariant))

    def __repr__(self) -> str:
        return f"StartModel({self.label or self.base!r}, {len(self.states)} states)"

    def cache_key(self) -> tuple:
        """The base model's key (the discretization does not depend on P0)."""
        return self.base.cache_key()

    def F(self, traj, k: int) -> np.ndarray:
        return self.base.F(traj, k)

    def F_history(self, traj, ks) -> np.ndarray:
        return self.base.F_history(traj, ks)

    def Qc(self, traj=None, k: int = 0) -> np.ndarray:
        return self.base.Qc(traj, k)

    def P0(self) -> np.ndarray:
        return self.P0_matrix


def _base_model(n_states: int):
    from enrs.models import ln93

    if isinstance(n_states, bool) or n_states not in _MODEL_STATES:
        raise ValueError(f"n_states must be 93 or 41, got {n_states!r}")
    key = ("base", n_states)
    if key not in _MODELS:
        _MODELS[key] = ln93.LN93Model(getattr(ln93, _MODEL_STATES[n_states]))
    return _MODELS[key]


_MODELS: dict = {}


def free_model(n_states: int, alignment: str = "none", variant: str = "baseline",
               start: UnalignedStart | None = None) -> StartModel:
    """The free-inertial LN-93 model of Appendix C.

    Parameters
    ----------
    n_states : {93, 41}
        The full model (Tables A.1-A.4) or the 41-state reduction (Tables A.7-A.8).
    alignment : {"none", "ground"}
        "none": the initial sigmas of :class:`UnalignedStart` replace those of the tilts,
        azimuth and velocity errors; "ground": the parameter file's (aligned) P0.
    variant : {"baseline", "negligible"}
        "negligible" sets the initial variance of every gyro misalignment and compliance state
        (:func:`negligible_states`; random constants with no process noise) to zero.
    start : UnalignedStart, optional
        The unaligned start (default values when None); ignored for "ground".

    Returns
    -------
    StartModel
    """
    if alignment not in ALIGNMENTS:
        raise ValueError(f"unknown alignment {alignment!r} (known: {', '.join(ALIGNMENTS)})")
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r} (known: {', '.join(VARIANTS)})")
    if start is not None and not isinstance(start, UnalignedStart):
        raise ValueError(f"start must be an UnalignedStart, got {type(start).__name__}")
    base = _base_model(n_states)
    st = base.states
    P = np.array(base.P0(), dtype=float)
    if alignment == "none":
        for n, s in (start or UnalignedStart()).sigma0().items():
            i = st.index(n)
            P[i, :] = 0.0
            P[:, i] = 0.0
            P[i, i] = s**2
    if variant == "negligible":
        for n in negligible_states(st):
            i = st.index(n)
            P[i, :] = 0.0
            P[:, i] = 0.0
    return StartModel(base, P, f"INS{n_states} {alignment} {variant}")


def _trajectory(traj):
    """A trajectory, or the named profile's (default the fighter's), from the scenario cache.

    The scenario's trajectory is the profile's own (:func:`enrs.scenario.build.build_scenario`
    samples it with :func:`~enrs.scenario.profiles.build_profile`, same ``dt``), but the scenario
    is kept on disk: a fresh process loads it instead of integrating the profile (2.7 s).
    """
    if traj is None:
        traj = "fighter"
    if isinstance(traj, str):
        from enrs.scenario.build import build_scenario

        return build_scenario(traj).traj
    return traj


def head(traj, duration: float | None):
    """The first ``duration`` seconds of a trajectory (samples 0..duration/dt), or ``traj`` itself.

    Every per-sample array of the (frozen) trajectory is cut; the name gets a suffix so that
    discretization caches never confuse the two.
    """
    import dataclasses

    if duration is None:
        return traj
    t = np.asarray(traj.t)
    span = float(t[-1] - t[0])
    if not (0 < duration <= span + 1e-9):
        raise ValueError(f"duration {duration!r} s is outside the trajectory span {span:.6g} s")
    n = int(np.searchsorted(t - t[0], duration - 1e-9)) + 1
    n = min(len(t), n + 1)  # one sample beyond the end: the mean hold of the last step needs it
    if n >= len(t):
        return traj
    kw = {}
    for f in dataclasses.fields(traj):
        v = getattr(traj, f.name)
        if isinstance(v, np.ndarray) and v.ndim >= 1 and v.shape[0] == len(t):
            kw[f.name] = v[:n]
    kw["name"] = f"{traj.name}[0:{n}]"
    return dataclasses.replace(traj, **kw)


def free_problem(model, traj=None, duration: float | None = None, dt: float = 2.0,
                 output_interval: float = 10.0):
    """An engine :class:`~enrs.engine.Problem`: truth = filter = ``model``, no measurements.

    Parameters
    ----------
    model : ErrorModel
        Usually from :func:`free_model`.
    traj : Trajectory or str, optional
        Default the fighter profile (``enrs.scenario.profiles.build_profile("fighter")``).
    duration : float, optional
        Simulated span (s); None = the whole profile.
    dt, output_interval : float
        Propagation step and spacing of the stored times (s), as in ``configs/*.yaml``.
    """
    from enrs.engine import Problem
    from enrs.study.problem import disk_cache_on

    disk_cache_on()  # its discretization on disk, as exact_sigma's and a configuration's
    # only the simulated span: the engine discretizes every step of the trajectory it is given
    traj = head(_trajectory(traj), duration)
    name = getattr(model, "label", "") or f"INS{len(model.states)} free"
    return Problem(name=name, traj=traj, truth=model, filt=model, measurements=(), dt=float(dt),
                   output_interval=float(output_interval), duration=duration,
                   output_fn=errormap.output_matrix, output_names=QUANTITIES)


def run_free_mc(model, runs: int, seed: int = 1991, traj=None, duration: float | None = None,
                dt: float = 2.0, output_interval: float = 10.0, workers: int = 1):
    """The Monte Carlo of Appendix C for one model (engine, no measurements).

    Returns
    -------
    MonteCarloResult
        ``q_error`` (runs, times, 9) is ``-(M x_true)``; ``q_sigma_filter`` is the engine's
        own propagated sigma (the same in every run).
    """
    from enrs.engine import run_monte_carlo

    if isinstance(runs, bool) or not isinstance(runs, (int, np.integer)) or runs < 2:
        raise ValueError(f"runs must be an integer >= 2 (sigma_true needs two runs), got {runs!r}")
    prob = free_problem(model, traj, duration, dt, output_interval)
    return run_monte_carlo(prob, int(runs), seed=seed, workers=workers)


def mc_sigma(result) -> np.ndarray:
    """sigma_true (eq. D.2, unbiased form) of the nine quantities: (times, 9)."""
    return stats.sigma_true(np.asarray(result.q_error, float))


def exact_sigma(model, traj=None, dt_step: float = 10.0, output_interval: float = 10.0,
                duration: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sigma of the output quantities from the propagated covariance (no sampling).

    ``P_{k+1} = Phi_k P_k Phi_k^T + Qd_k`` with Phi, Qd from
    :func:`enrs.engine.discretize.discretize_along` (F held at its mean over each step), from
    ``P_0 = model.P0()``; the quantity sigma is ``sqrt(diag(M P M^T))`` with
    ``M = errormap.output_matrix``.

    Parameters
    ----------
    model : ErrorModel
    traj : Trajectory or str, optional
    dt_step : float
        Propagation step (s), a multiple of the trajectory step.
    output_interval : float
        Spacing of the returned times (s), a multiple of ``dt_step``.
    duration : float, optional
        Span from the start (s); None = the whole profile.

    Returns
    -------
    t : ndarray (m,)
        Times since the start (s), t[0] = 0.
    sigma_q : ndarray (m, 9)
        Sigma of :data:`QUANTITIES`.
    sigma_x : ndarray (m, n)
        Sigma of the model's states.
    """
    from enrs.engine.discretize import discretize_along, step_indices
    from enrs.study.problem import disk_cache_on

    disk_cache_on()  # on disk, as a configuration's: Appendix C and 05b propagate the same models
    traj = _trajectory(traj)
    if not (dt_step > 0):
        raise ValueError(f"dt_step must be > 0, got {dt_step!r}")
    stride = output_interval / dt_step
    if not (output_interval > 0) or abs(stride - round(stride)) > 1e-9 * max(1.0, stride):
        raise ValueError(f"output_interval {output_interval!r} is not a positive multiple of "
                         f"dt_step {dt_step!r}")
    stride = int(round(stride))
    traj = head(traj, duration)
    Phi, Qd = discretize_along(model, traj, dt_step)
    ks = step_indices(traj, dt_step)
    n_steps = len(Phi) if duration is None else min(len(Phi), int(math.floor(duration / dt_step + 1e-9)))
    P = np.array(model.P0(), dtype=float)
    st = model.states
    times, sq, sx = [], [], []

    def record(k: int, t: float) -> None:
        M = np.asarray(errormap.output_matrix(traj, int(k), st), float)
        times.append(t)
        sq.append(np.sqrt(np.clip(np.einsum("qi,ij,qj->q", M, P, M), 0.0, None)))
        sx.append(np.sqrt(np.clip(np.diag(P), 0.0, None)))

    record(int(ks[0]), 0.0)
    per_step = int(round(dt_step / float(traj.dt)))  # trajectory samples per step
    for j in range(n_steps):
        P = Phi[j] @ P @ Phi[j].T + Qd[j]
        if (j + 1) % stride == 0:
            k_end = int(ks[j]) + per_step
            record(k_end, float(traj.t[k_end] - traj.t[0]))
    return np.array(times), np.array(sq), np.array(sx)


def sigma_ratio(s41: np.ndarray, s93: np.ndarray) -> np.ndarray:
    """sigma_41 / sigma_93 elementwise (NaN where sigma_93 is 0)."""
    a = np.asarray(s41, float)
    b = np.asarray(s93, float)
    if a.shape != b.shape:
        raise ValueError(f"sigma arrays differ in shape: {a.shape} vs {b.shape}")
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(b > 0, a / np.where(b > 0, b, 1.0), np.nan)


def comparison_table(times: np.ndarray, s93: np.ndarray, s41: np.ndarray, t_from: float = 600.0,
                     at: float | None = None):
    """The 93- versus 41-state comparison of one pair of sigma histories, per quantity.

    Parameters
    ----------
    times : ndarray (m,)
        Times since the start (s).
    s93, s41 : ndarray (m, 9)
        Sigma of :data:`QUANTITIES` of the two models (MC or exact).
    t_from : float
        The ratio extremes are taken over ``t >= t_from`` (both models share P0, so the ratio
        is 1 at t = 0 by construction).
    at : float, optional
        The "end" time (s) of the table; default the last time (2 h on the full profile).

    Returns
    -------
    pandas.DataFrame
        Index quantity; columns unit, max sigma of each model, sigma of each at ``at``,
        ratio 41/93 at ``at``, min and max of the ratio over ``t >= t_from``, the largest
        deviation |1 - ratio| in percent, and the largest |sigma_41 - sigma_93| over
        ``t >= t_from`` as a percentage of the peak sigma_93 (how far apart the two curves of a
        figure are on its own scale; the ratio is large where a sigma passes near zero).
    """
    import pandas as pd

    t = np.asarray(times, float)
    a, b = np.asarray(s93, float), np.asarray(s41, float)
    if a.shape != b.shape or a.shape != (len(t), len(QUANTITIES)):
        raise ValueError(f"sigma arrays must both be (times, {len(QUANTITIES)}) = ({len(t)}, "
                         f"{len(QUANTITIES)}), got {a.shape} and {b.shape}")
    keep = t >= t_from
    if not keep.any():
        raise ValueError(f"no time at or after t_from = {t_from!r} s (last time {t[-1]:.6g} s)")
    i_end = len(t) - 1 if at is None else int(np.argmin(np.abs(t - at)))
    if at is not None and abs(t[i_end] - at) > 0.5 * (t[1] - t[0] if len(t) > 1 else 1.0):
        raise ValueError(f"no stored time near at = {at!r} s")
    r = sigma_ratio(b, a)
    rows = []
    for q, (name, unit) in enumerate(zip(QUANTITIES, UNITS, strict=True)):
        rk = r[keep, q]
        rows.append({
            "quantity": name, "unit": unit,
            "max sigma 93": float(a[:, q].max()), "max sigma 41": float(b[:, q].max()),
            "sigma 93 end": float(a[i_end, q]), "sigma 41 end": float(b[i_end, q]),
            "ratio end": float(r[i_end, q]),
            "ratio min": float(np.nanmin(rk)), "ratio max": float(np.nanmax(rk)),
            "max |1-ratio| %": float(100 * np.nanmax(np.abs(1 - rk))),
            "max |diff|/peak %": float(100 * np.abs(b[keep, q] - a[keep, q]).max() / a[:, q].max())
            if a[:, q].max() > 0 else float("nan"),
        })
    return pd.DataFrame(rows).set_index("quantity")


def chi2_band(sigma: np.ndarray, runs: int, level: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """Where a sample sigma_true of ``runs`` runs falls with probability ``level`` at one time.

    (N-1) s^2 / sigma^2 ~ chi^2(N-1) for Gaussian errors with known sigma (the exact one), so
    s lies in [sigma sqrt(chi2_{a/2}/(N-1)), sigma sqrt(chi2_{1-a/2}/(N-1))].
    """
    from scipy import stats as st

    if isinstance(runs, bool) or not isinstance(runs, (int, np.integer)) or runs < 2:
        raise ValueError(f"runs must be an integer >= 2, got {runs!r}")
    if not 0 < level < 1:
        raise ValueError(f"level must be in (0, 1), got {level!r}")
    dof = int(runs) - 1
    s = np.asarray(sigma, float)
    lo = math.sqrt(st.chi2.ppf(0.5 - level / 2, dof) / dof)
    hi = math.sqrt(st.chi2.ppf(0.5 + level / 2, dof) / dof)
    return s * lo, s * hi


def fraction_inside(s_mc: np.ndarray, sigma: np.ndarray, runs: int, level: float = 0.95,
                    t_mask: np.ndarray | None = None) -> np.ndarray:
    """Fraction of stored times at which the MC sigma lies in :func:`chi2_band`, per quantity."""
    lo, hi = chi2_band(sigma, runs, level)
    s = np.asarray(s_mc, float)
    if s.shape != lo.shape:
        raise ValueError(f"MC sigma shape {s.shape} differs from the exact sigma shape {lo.shape}")
    inside = (s >= lo) & (s <= hi)
    if t_mask is not None:
        inside = inside[np.asarray(t_mask, bool)]
    return inside.mean(axis=0)


#: Line styles: the thesis' (93 solid, 41 dotted) for the Monte Carlo, thin for the exact sigma.
STYLE = {
    ("93", "mc"): {"color": "black", "linestyle": "-", "linewidth": 1.2},
    ("41", "mc"): {"color": "tab:red", "linestyle": ":", "linewidth": 1.6},
    ("93", "exact"): {"color": "tab:gray", "linestyle": "-", "linewidth": 3.0, "alpha": 0.45},
    ("41", "exact"): {"color": "tab:orange", "linestyle": "--", "linewidth": 1.4},
}

_LABEL = {
    "latitude": "latitude", "longitude": "longitude", "altitude": "altitude",
    "east_velocity": "east velocity", "north_velocity": "north velocity", "up_velocity": "vertical velocity",
    "east_tilt": "east tilt", "north_tilt": "north tilt", "azimuth": "azimuth",
}  # fmt: skip


def plot_figure(fig_id: str, curves: Mapping[tuple[str, str], tuple[np.ndarray, np.ndarray]],
                title: str = "", runs: int | None = None):
    """One of the thesis' figures (:data:`FIGURES`): three stacked sigma panels, 93 vs 41.

    Parameters
    ----------
    fig_id : {"3.1", "C.2", "C.3", "C.4"}
    curves : mapping
        (model, kind) -> (times in s, sigma (m, 9)); model "93" or "41", kind "mc" (10-run
        sigma_true) or "exact" (propagated covariance); any subset.
    title : str
    runs : int, optional
        Number of runs, for the legend.

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib.pyplot as plt

    if fig_id not in FIGURES:
        raise ValueError(f"unknown figure {fig_id!r} (known: {', '.join(FIGURES)})")
    for key in curves:
        if key not in STYLE:
            raise ValueError(f"unknown curve {key!r} (expected (model, kind) in {sorted(STYLE)})")
    fig, axes = plt.subplots(3, 1, figsize=(7.0, 7.5), sharex=True)
    for ax, q in zip(axes, FIGURES[fig_id], strict=True):
        i = QUANTITIES.index(q)
        for key in sorted(curves, key=lambda k: (k[1] != "exact", k[0] != "93")):
            t, s = curves[key]
            model, kind = key
            what = f"{runs}-run $\\sigma_{{true}}$" if kind == "mc" and runs else (
                "$\\sigma_{true}$ (MC)" if kind == "mc" else "exact $\\sigma$")
            ax.plot(np.asarray(t) / 60.0, np.asarray(s)[:, i], label=f"{model}-state, {what}", **STYLE[key])
        ax.set_ylabel(f"{_LABEL[q]} ({UNITS[i]})")
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper left")
    axes[-1].set_xlabel("time (min)")
    fig.suptitle(title or f"Figure {fig_id}: 93- vs 41-state INS, 1-sigma errors", fontsize=11)
    fig.tight_layout()
    return fig


def plot_ratio(curves: Mapping[str, tuple[np.ndarray, np.ndarray]], band: float = 0.01,
               title: str = "", t_from: float = 0.0):
    """sigma_41 / sigma_93 over time for the nine quantities (3 x 3 panels).

    Parameters
    ----------
    curves : mapping
        label -> (times in s, ratio (m, 9)), e.g. from :func:`sigma_ratio`.
    band : float
        Shade 1 +/- ``band`` (the thesis' "within one percent", sec. 6.1.1.1).
    title : str
    t_from : float
        Draw from this time on (s).
    """
    import matplotlib.pyplot as plt

    if not curves:
        raise ValueError("plot_ratio needs at least one curve")
    if not (0 <= band < 1):
        raise ValueError(f"band must be in [0, 1), got {band!r}")
    fig, axes = plt.subplots(3, 3, figsize=(10.0, 7.5), sharex=True)
    styles = ("-", "--", ":", "-.")
    for i, (ax, q) in enumerate(zip(axes.ravel(), QUANTITIES, strict=True)):
        ax.axhspan(1 - band, 1 + band, color="tab:green", alpha=0.15, lw=0)
        for c, (label, (t, r)) in enumerate(curves.items()):
            t = np.asarray(t, float)
            keep = t >= t_from
            ax.plot(t[keep] / 60.0, np.asarray(r)[keep, i], linestyle=styles[c % len(styles)],
                    color=f"C{c}", linewidth=1.2, label=label)
        ax.set_title(_LABEL[q], fontsize=9, y=1.0)  # y: no automatic placement (nothing above; faster)
        ax.grid(True, alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("time (min)")
    for ax in axes[:, 0]:
        ax.set_ylabel(r"$\sigma_{41} / \sigma_{93}$")
    axes[0, 0].legend(fontsize=7, loc="lower left")
    fig.suptitle(title or r"41- over 93-state sigma (shaded: $\pm$1 %)", fontsize=11)
    fig.tight_layout()
    return fig


def figure_panels(fig_id: str) -> Sequence[str]:
    """The quantities of a figure's three panels (see :data:`FIGURES`)."""
    if fig_id not in FIGURES:
        raise ValueError(f"unknown figure {fig_id!r} (known: {', '.join(FIGURES)})")
    return FIGURES[fig_id]
