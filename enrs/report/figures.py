"""Figures: the appendix panel style and the thesis' figure set of Appendices D-K.

Each panel shows the mean error (D.1), the mean error +/- sigma_true (D.2) and
0 +/- sigma_filter (:func:`plot_panel`); :func:`appendix_figures` builds a filter's set from
the states its result has; :func:`consistency_table` summarizes sigma_filter / sigma_true.
"""

from __future__ import annotations

import functools

import numpy as np
import pandas as pd

from enrs.report.display import panel_title

#: One consistent style for every appendix panel (the thesis' three traces).
PANEL_STYLE = {
    "mean": {"color": "black", "linestyle": "-", "linewidth": 1.0, "label": "mean error (D.1)"},
    "true": {
        "color": "tab:blue",
        "linestyle": ":",
        "linewidth": 1.2,
        "label": r"mean $\pm\,\sigma_{true}$ (D.2)",
    },
    "filter": {"color": "tab:red", "linestyle": "--", "linewidth": 1.0, "label": r"$0 \pm \sigma_{filter}$"},
    "exact": {"color": "tab:green", "linestyle": "-", "linewidth": 1.4, "alpha": 0.85,
              "label": r"exact $\pm\,\sigma_{true}$ (covariance analysis)"},
}


def plot_panel(ax, t_s, mean_error, sigma_true, sigma_filter, ylabel: str = "", minutes: bool = True,
               settle_s: float = 300.0, exact_sigma=None, exact_mean=None):
    """Draw one appendix panel: mean error, mean +/- sigma_true, 0 +/- sigma_filter (and the exact curve).

    Parameters
    ----------
    ax : matplotlib Axes
    t_s : array (time,)
        Time in seconds.
    mean_error, sigma_true, sigma_filter : array (time,)
        Thesis eqs D.1, D.2 and the mean filter-computed standard deviation.
    ylabel : str
    minutes : bool
        Plot time in minutes (the thesis' axes).
    settle_s : float
        The vertical scale is set by the traces after the first ``settle_s`` seconds (their 95th
        percentile), so that the initial uncertainty (often 10-100 times the settled errors), a
        slower transient or a spike at the end does not flatten the rest of the flight; the
        clipped parts are still drawn. 0 scales to everything.
    exact_sigma, exact_mean : array (time,), optional
        The covariance analysis' sigma_true and mean error at the same times: drawn as the exact
        mean +/- sigma_true (solid green), the limit of the dotted traces for infinitely many runs.
    """
    t = np.asarray(t_s) / (60.0 if minutes else 1.0)
    m = np.asarray(mean_error)
    st = np.asarray(sigma_true)
    sf = np.asarray(sigma_filter)
    ax.plot(t, m, **PANEL_STYLE["mean"])
    style = dict(PANEL_STYLE["true"])
    ax.plot(t, m + st, **style)
    style.pop("label")
    ax.plot(t, m - st, **style)
    style = dict(PANEL_STYLE["filter"])
    ax.plot(t, sf, **style)
    style.pop("label")
    ax.plot(t, -sf, **style)
    traces = [m + st, m - st, sf]
    if exact_sigma is not None:
        xs = np.asarray(exact_sigma)
        xm = np.zeros_like(xs) if exact_mean is None else np.asarray(exact_mean)
        style = dict(PANEL_STYLE["exact"])
        ax.plot(t, xm + xs, **style)
        style.pop("label")
        ax.plot(t, xm - xs, **style)
        traces += [xm + xs, xm - xs]
    later = np.asarray(t_s) - np.asarray(t_s)[0] >= settle_s
    if settle_s > 0 and later.any():
        # the 95th percentile, not the maximum: a late transient (the azimuth of a filter that settles
        # in ten minutes) or a spike at the end would otherwise set the scale for the whole flight
        env = np.nanpercentile(np.abs(np.concatenate([tr[later] for tr in traces])), 95)
        if np.isfinite(env) and env > 0:
            ax.set_ylim(-1.25 * env, 1.25 * env)
    ax.set_xlabel("time (min)" if minutes else "time (s)")
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    return ax


# ---------------------------------------------------------------------------
# Appendices D-K: the thesis' figure set, built from the states a result has
# ---------------------------------------------------------------------------
#: The thesis' figures of Appendices D-K after the profile figure, in its order: (title,
#: panels). A panel is ``"q:<quantity>"`` (an output quantity of enrs.models.errormap) or a state
#: name; a figure keeps the panels whose state the filter has and is dropped if none is left.
#: The GPS and DGPS rows name both models' states: a filter has one or the other.
APPENDIX_FIGURES = (
    ("Latitude, longitude and altitude errors", ("q:latitude", "q:longitude", "q:altitude")),
    ("East, north and vertical velocity errors", ("q:east_velocity", "q:north_velocity", "q:up_velocity")),
    ("East tilt, north tilt and azimuth errors", ("q:east_tilt", "q:north_tilt", "q:azimuth")),
    ("Lagged altitude, delta-S3 and baro-altimeter errors", ("dh_L", "dS3", "dh_B")),
    ("RRS range bias, RRS velocity bias and T1 atmosphere errors", ("rrs_br", "rrs_bv", "rrs_T1_atm")),
    ("T1 x, y and z position errors", ("rrs_T1_x", "rrs_T1_y", "rrs_T1_z")),
    ("User clock bias, user clock drift (and SV1 code loop) errors",
     ("gps_clk_b", "gps_clk_d", "gps_sv1_cl", "dgps_clk_b", "dgps_clk_d")),
    ("SV1 troposphere, ionosphere (and SV clock) errors",
     ("gps_sv1_trop", "gps_sv1_ion", "gps_sv1_clk", "dgps_sv1_trop", "dgps_sv1_ion")),
    ("SV1 x, y and z position errors",
     ("gps_sv1_x", "gps_sv1_y", "gps_sv1_z", "dgps_sv1_x", "dgps_sv1_y", "dgps_sv1_z")),
)

#: Panel titles and display units (value in package units times ``scale``).
_PANEL_LABELS = {
    "dh_L": ("Lagged altitude", "ft", 1.0),
    "dS3": (r"$\delta S_3$", r"ft/s$^2$", 1.0),
    "dh_B": ("Baro-altimeter", "ft", 1.0),
    "rrs_br": ("RRS range bias", "ft", 1.0),
    "rrs_bv": ("RRS velocity bias", "ft/s", 1.0),
    "rrs_T1_atm": ("T1 atmosphere", "ft", 1.0),  # eq. 3.18 as printed; PPM under the fraction reading
    "rrs_T1_x": ("T1 x position", "ft", 1.0),
    "rrs_T1_y": ("T1 y position", "ft", 1.0),
    "rrs_T1_z": ("T1 z position", "ft", 1.0),
    "gps_clk_b": ("User clock bias", "ft", 1.0),
    "gps_clk_d": ("User clock drift", "ft/s", 1.0),
    "gps_sv1_cl": ("SV1 code loop", "ft", 1.0),
    "gps_sv1_trop": ("SV1 troposphere", "ft", 1.0),
    "gps_sv1_ion": ("SV1 ionosphere", "ft", 1.0),
    "gps_sv1_clk": ("SV1 clock", "ft", 1.0),
    "gps_sv1_x": ("SV1 x position", "ft", 1.0),
    "gps_sv1_y": ("SV1 y position", "ft", 1.0),
    "gps_sv1_z": ("SV1 z position", "ft", 1.0),
    "dgps_clk_b": ("User clock bias", "ft", 1.0),
    "dgps_clk_d": ("User clock drift", "ft/s", 1.0),
    "dgps_sv1_trop": ("SV1 troposphere (residual)", "ft", 1.0),
    "dgps_sv1_ion": ("SV1 ionosphere (residual)", "ft", 1.0),
    "dgps_sv1_x": ("SV1 x position (residual)", "ft", 1.0),
    "dgps_sv1_y": ("SV1 y position (residual)", "ft", 1.0),
    "dgps_sv1_z": ("SV1 z position (residual)", "ft", 1.0),
}
_QUANTITY_PANELS = {
    "latitude": ("Latitude", "ft"),
    "longitude": ("Longitude", "ft"),
    "altitude": ("Altitude", "ft"),
    "east_velocity": ("East velocity", "ft/s"),
    "north_velocity": ("North velocity", "ft/s"),
    "up_velocity": ("Vertical velocity", "ft/s"),
    "east_tilt": ("East tilt", "arcsec"),
    "north_tilt": ("North tilt", "arcsec"),
    "azimuth": ("Azimuth", "arcsec"),
}


def figure_plan(ds) -> list[tuple[str, tuple[str, ...]]]:
    """The thesis' figures (after the profile) that apply to result ``ds``: (title, panels).

    Panels are those of :data:`APPENDIX_FIGURES` whose state (``ds.state``) or output
    quantity (``ds.quantity``) the result has, in the thesis' order.
    """
    states = {str(s) for s in ds["state"].values}
    quants = {str(q) for q in ds["quantity"].values} if "quantity" in ds.coords else set()
    plan = []
    for title, panels in APPENDIX_FIGURES:
        keep = tuple(p for p in panels if (p[2:] in quants if p.startswith("q:") else p in states))
        if keep:
            plan.append((title, keep))
    return plan


def _atmosphere_reading(ds) -> str:
    """The ``rrs_atmosphere`` reading of the result's configuration (baseline ``range_ft``)."""
    return _atmosphere_reading_of(ds.attrs.get("config", "") or "")


@functools.lru_cache(maxsize=64)
def _atmosphere_reading_of(config_text: str) -> str:
    # asked once per figure panel (dozens per appendix) of the same result: parse its YAML once
    import yaml

    cfg = yaml.safe_load(config_text) or {}
    readings = cfg.get("readings") or {}
    if isinstance(readings, list):
        readings = dict(readings)
    return str(readings.get("rrs_atmosphere", "range_ft"))


def _exact_trace(exact, panel: str, times) -> tuple[np.ndarray, np.ndarray] | None:
    """(sigma_true, mean error) of ``panel`` from a covariance analysis, on the times ``times``."""
    if exact is None:
        return None
    if panel.startswith("q:"):
        names, sig, mean = exact.output_names, exact.q_sigma_true, exact.q_mean_error
        key = panel[2:]
    else:
        names, sig, mean = exact.state_names, exact.sigma_true, exact.mean_error
        key = panel
    names = [str(n) for n in names]
    if key not in names:
        what = "output quantity" if panel.startswith("q:") else "state"
        raise ValueError(f"the covariance analysis has no {what} {key!r}")
    i = names.index(key)
    te = np.asarray(exact.times, float)
    t = np.asarray(times, float)
    if te.shape == t.shape and np.allclose(te, t):
        return sig[:, i], mean[:, i]
    if t[0] < te[0] - 1e-6 or t[-1] > te[-1] + 1e-6:
        raise ValueError(f"the covariance analysis spans {te[0]:g}-{te[-1]:g} s, "
                         f"the result {t[0]:g}-{t[-1]:g} s")
    return np.interp(t, te, sig[:, i]), np.interp(t, te, mean[:, i])


def panel_series(ds, panel: str, exact=None) -> dict:
    """The traces of one panel: time, mean error, sigma_true, sigma_filter, labels (and the exact ones).

    Uses eq. D.1 (:func:`enrs.engine.stats.mean_error`), eq. D.2 (:func:`enrs.engine.stats.sigma_true`)
    and the run-averaged filter sigma, in display units. With ``exact`` (a
    :class:`enrs.engine.CovarianceResult` of the same configuration), also ``exact_sigma`` and
    ``exact_mean`` (None without it).
    """
    from enrs.engine.stats import mean_error, mean_sigma_filter, sigma_true

    if panel.startswith("q:"):
        name = panel[2:]
        qs = [str(q) for q in ds["quantity"].values]
        if name not in qs:
            raise ValueError(f"the result has no output quantity {name!r}")
        i = qs.index(name)
        e = ds["q_error"].values[:, :, i]
        sf = ds["q_sigma_filter"].values[:, :, i]
        title, unit = _QUANTITY_PANELS.get(name, (name, ""))
        scale = 1.0
    else:
        names = [str(s) for s in ds["state"].values]
        if panel not in names:
            raise ValueError(f"the result has no state {panel!r}")
        i = names.index(panel)
        e = ds["error"].values[:, :, i]
        sf = ds["sigma_filter"].values[:, :, i]
        title, unit, scale = _PANEL_LABELS.get(panel, (panel, "", 1.0))
        fraction = _atmosphere_reading(ds).startswith("fraction")
        if panel.startswith("rrs_") and panel.endswith("_atm") and fraction:
            unit, scale = "PPM", 1.0e6  # the state is a dimensionless fraction of range
    ex = _exact_trace(exact, panel, ds["time"].values)
    return {
        "t": ds["time"].values,
        "mean": scale * mean_error(e),
        "sigma_true": scale * sigma_true(e),
        "sigma_filter": scale * mean_sigma_filter(sf),
        "exact_sigma": None if ex is None else scale * ex[0],
        "exact_mean": None if ex is None else scale * ex[1],
        "title": title,
        "unit": unit,
    }


def _join(words: list[str]) -> str:
    """"a", "a and b", "a, b and c"."""
    return words[0] if len(words) == 1 else ", ".join(words[:-1]) + " and " + words[-1]


def _legend(fig, ax) -> None:
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=2 if len(labels) > 3 else 3, frameon=False,
               fontsize=9)


def appendix_figures(ds, cfg=None, letter: str = "", first: int = 2,
                     title: bool = True, exact=None) -> list[tuple[str, object]]:
    """The appendix figure set of one filter: one figure of three panels per thesis figure.

    Parameters
    ----------
    ds : xarray.Dataset
        A result of :func:`enrs.study.results.load_or_run` (per-state ``error`` and
        ``sigma_filter``, output quantities ``q_error`` and ``q_sigma_filter``).
    cfg : enrs.study.config.Config, optional
        Its configuration (the figure titles name the filter and profile).
    letter : str
        Appendix letter for the captions ("D"); empty for none.
    first : int
        Number of the first figure (the thesis' figure 1 of each appendix is the profile).
    title : bool
        Draw the caption above the panels as well (the book gives it a real caption instead).
    exact : enrs.engine.CovarianceResult, optional
        The configuration's covariance analysis: every panel gets its exact sigma_true curve.

    Returns
    -------
    list of (caption, matplotlib Figure)
    """
    import matplotlib.pyplot as plt

    name = cfg.name if cfg is not None else str(ds.attrs.get("config_name", "filter"))
    profile = f", {cfg.profile} profile" if cfg is not None else ""
    runs = int(ds.sizes["run"])
    out = []
    for j, (_, panels) in enumerate(figure_plan(ds)):
        series = [panel_series(ds, panel, exact) for panel in panels]
        what = _join([s["title"] for s in series]) + " errors"
        fig, axes = plt.subplots(len(panels), 1, figsize=(7.0, 2.3 * len(panels) + 0.8), sharex=True,
                                 squeeze=False, layout="constrained")
        for ax, s in zip(axes[:, 0], series, strict=True):
            plot_panel(ax, s["t"], s["mean"], s["sigma_true"], s["sigma_filter"], s["unit"],
                       exact_sigma=s["exact_sigma"], exact_mean=s["exact_mean"])
            panel_title(ax, s["title"], fontsize=10, loc="left")
            if ax is not axes[-1, 0]:
                ax.set_xlabel("")
        number = f"{letter}.{first + j}. " if letter else ""
        caption = f"Figure {number}{name}{profile}: {what} ({runs} runs)"
        if title:
            fig.suptitle(caption, fontsize=10)
        _legend(fig, axes[0, 0])
        out.append((caption, fig))
    return out


def profile_figure(profile: str = "fighter", letter: str = "", number: int = 1, title: bool = True):
    """The thesis' figure 1 of an appendix: latitude, longitude and altitude of the profile.

    Returns
    -------
    (caption, matplotlib Figure)
    """
    import matplotlib.pyplot as plt

    from enrs.scenario.build import build_scenario

    # the trajectory at the filter step, from the scenario disk cache: every appendix draws it
    traj = build_scenario(profile, 2.0).traj
    t = np.asarray(traj.t) / 60.0
    fig, axes = plt.subplots(3, 1, figsize=(7.0, 6.5), sharex=True, layout="constrained")
    for ax, y, label in zip(
        axes,
        (np.degrees(traj.lat), np.degrees(traj.lon), np.asarray(traj.h)),
        ("Latitude (deg)", "Longitude (deg)", "Altitude (ft)"),
        strict=True,
    ):
        ax.plot(t, y, color="black", linewidth=1.0)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time (min)")
    number_s = f"{letter}.{number}. " if letter else ""
    caption = f"Figure {number_s}2-hour {profile} flight profile: latitude, longitude and altitude"
    if title:
        fig.suptitle(caption, fontsize=10)
    return caption, fig


def consistency_table(ds, panels=None, settle_s: float = 300.0) -> pd.DataFrame:
    """Per panel: temporal averages of sigma_true and sigma_filter and their ratio, once settled.

    A ratio sigma_filter / sigma_true near or above 1 is a conservatively tuned filter, well
    below 1 an optimistic one (section 2.4: the filter should not claim more accuracy than it
    has). ``panels`` default: every panel of :func:`figure_plan`. The averages (and the largest
    mean error in sigma_true units) are over the times after the first ``settle_s`` seconds, the
    window the panels are scaled to (:func:`plot_panel`): the start-up transient, where the
    receiver clock's sigma is millions of feet, would otherwise dominate every average. 0 takes
    every time.
    """
    if panels is None:
        panels = [p for _, ps in figure_plan(ds) for p in ps]
    rows = []
    for p in panels:
        s = panel_series(ds, p)
        t = np.asarray(s["t"], dtype=float)
        keep = t - t[0] >= settle_s
        if settle_s <= 0 or not keep.any():
            keep = np.ones_like(t, dtype=bool)
        true, filt, mean = s["sigma_true"][keep], s["sigma_filter"][keep], s["mean"][keep]
        st, sf = float(np.mean(true)), float(np.mean(filt))
        rows.append({"panel": s["title"], "unit": s["unit"], "sigma_true": st, "sigma_filter": sf,
                     "filter_over_true": sf / st if st > 0 else np.nan,
                     "max_abs_mean_over_sigma": float(np.max(np.abs(mean) / np.maximum(true, 1e-300)))})
    return pd.DataFrame(rows).set_index("panel")


def ratio_figure(ours: pd.DataFrame):
    """Ours / thesis for every filter and quantity of Table 5.8, as a log2 colour map with the ratios.

    Returns
    -------
    matplotlib Figure
    """
    import matplotlib.pyplot as plt

    from enrs.report.display import fmt_num
    from enrs.report.quantities import QUANTITIES, QUANTITY_LABELS, load_thesis_table

    q = list(QUANTITIES)
    thesis = load_thesis_table().loc[ours.index, q].astype(float)
    ratio = ours[q].astype(float) / thesis
    fig, ax = plt.subplots(figsize=(8, 0.32 * len(ratio) + 2.2), layout="constrained")
    im = ax.imshow(np.log2(ratio.to_numpy()), cmap="RdBu_r", vmin=-3, vmax=3, aspect="auto")
    ax.set_xticks(range(len(q)), [QUANTITY_LABELS[c] for c in q], rotation=35, ha="right")
    ax.set_yticks(range(len(ratio)), ratio.index)
    for i in range(ratio.shape[0]):
        for j in range(ratio.shape[1]):
            v = ratio.iat[i, j]
            ax.text(j, i, fmt_num(v, 2), ha="center", va="center", fontsize=8,
                    color="white" if np.isfinite(v) and abs(np.log2(v)) > 2 else "black")
    cb = fig.colorbar(im, ax=ax, ticks=[-3, -2, -1, 0, 1, 2, 3])
    cb.ax.set_yticklabels(["1/8", "1/4", "1/2", "1", "2", "4", "8"])
    cb.set_label("ours / thesis")
    ax.grid(False)
    return fig


#: Colours of the model blocks (INS, RRS, GPS, DGPS) in the composition figure.
BLOCK_COLOURS = {"INS": "#4c72b0", "RRS": "#dd8452", "GPS": "#55a868", "DGPS": "#c44e52"}


def model_blocks_figure(names, limit: int = 70):
    """The truth and filter model of each configuration, block by block (state counts), beside the
    ``limit`` on the filter's states.

    Returns
    -------
    matplotlib Figure
    """
    import matplotlib.pyplot as plt

    from enrs.report.chapters import block_states
    from enrs.study.config import load_config

    names = list(names)
    fig, axes = plt.subplots(1, 2, figsize=(10, 0.33 * len(names) + 1.4), sharey=True, layout="constrained")
    for ax, side in zip(axes, ("truth", "filter"), strict=True):
        for row, name in enumerate(names):
            left = 0
            for spec in getattr(load_config(name), side):
                n = len(block_states(spec.block))
                kind = spec.block.rstrip("0123456789")
                ax.barh(row, n, left=left, color=BLOCK_COLOURS[kind], edgecolor="white", label=kind)
                if n >= 10:
                    ax.text(left + n / 2, row, str(n), ha="center", va="center", fontsize=8, color="white")
                left += n
            ax.text(left + 1.5, row, str(left), va="center", fontsize=9)
        panel_title(ax, f"{side} model", fontsize=11)
        ax.set_xlabel("error states")
        ax.set_xlim(0, 145)
        ax.grid(axis="x", alpha=0.3)
        ax.grid(axis="y", visible=False)
    axes[1].axvline(limit, color="black", lw=0.8, ls="--")
    axes[1].text(limit + 1.5, -0.7, f"{limit}-state limit", fontsize=9, va="bottom")
    axes[0].set_yticks(range(len(names)), names)
    axes[0].invert_yaxis()
    handles, labels = axes[0].get_legend_handles_labels()
    unique = dict(zip(labels, handles, strict=True))
    fig.legend(unique.values(), unique.keys(), loc="outside lower center", ncol=len(unique), frameon=False)
    return fig


def reduction_figure(demo: dict):
    """The order-reduction demonstration (:func:`enrs.report.chapters.reduction_demo`): sigma_true and
    sigma_filter of the navigation error p over time, one panel per filter.

    Returns
    -------
    matplotlib Figure
    """
    import matplotlib.pyplot as plt

    labels = [k for k in demo if k != "times"]
    t_min = np.asarray(demo["times"]) / 60.0
    fig, axes = plt.subplots(1, len(labels), figsize=(10, 3.3), sharey=True, layout="constrained")
    for ax, label in zip(np.atleast_1d(axes), labels, strict=True):
        d = demo[label]
        ax.plot(t_min, d["sigma_true"], color="black", lw=1.2, label=r"$\sigma_{true}$")
        ax.plot(t_min, d["sigma_filter"], color="tab:red", lw=1.2, ls="--", label=r"$\sigma_{filter}$")
        panel_title(ax, label, fontsize=10)
        ax.set_xlabel("time (min)")
        ax.grid(True, alpha=0.3)
    axes[0].set_ylabel("error of p (ft)")
    axes[0].set_ylim(0, None)
    axes[0].legend()
    return fig


# ---------------------------------------------------------------------------
# Chapter III: the flight scenario
# ---------------------------------------------------------------------------
#: One colour per flight profile, on every scenario figure.
PROFILE_COLOURS = {"fighter": "tab:blue", "straight": "tab:green", "racetrack": "tab:orange"}


def profiles_figure(scenarios: dict):
    """Latitude, longitude and altitude against time, one column per flight (the thesis' layout of
    Figs. D.1, I.7 and J.8). ``scenarios``: name -> :class:`enrs.scenario.build.Scenario`."""
    import matplotlib.pyplot as plt

    n = len(scenarios)
    fig, axes = plt.subplots(3, n, figsize=(2.6 * n + 0.6, 6.6), sharex=True, squeeze=False,
                             layout="constrained")
    for j, (name, sc) in enumerate(scenarios.items()):
        tr = sc.traj
        tmin = tr.t / 60.0
        for i, y in enumerate((np.degrees(tr.lat), np.degrees(tr.lon), tr.h / 1000.0)):
            axes[i, j].plot(tmin, y, color=PROFILE_COLOURS.get(name, "black"), lw=1.2)
        panel_title(axes[0, j], name)
        axes[2, j].set_xlabel("time (min)")
    for a in axes.ravel():
        a.ticklabel_format(axis="y", useOffset=False)
        a.grid(True, alpha=0.3)
        lo, hi = a.get_ylim()
        if hi - lo < 1e-3 * max(1.0, abs(hi)):  # a constant trace: give it a readable range
            a.set_ylim(lo - 0.5, hi + 0.5)
    axes[0, 0].set_ylabel("latitude (deg N)")
    axes[1, 0].set_ylabel("longitude (deg E)")
    axes[2, 0].set_ylabel("altitude (1000 ft)")
    return fig


def ground_track_figure(scenarios: dict):
    """The ground tracks of the flights over the six transponder sites."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 7.0), layout="constrained")
    for name, sc in scenarios.items():
        tr = sc.traj
        ax.plot(np.degrees(tr.lon), np.degrees(tr.lat), lw=1.0, color=PROFILE_COLOURS.get(name), label=name)
    sites = next(iter(scenarios.values())).transponders.sites
    for s in sites:
        lon, lat = np.degrees(s.lon), np.degrees(s.lat)
        ax.plot(lon, lat, "o", ms=8, mfc="white", mec="black", zorder=3)
        # labels on the side away from the centre of the field, so they keep clear of each other
        right = lon >= np.mean([np.degrees(x.lon) for x in sites])
        ax.annotate(f"{s.id} {s.name}", (lon, lat), xytext=(8 if right else -8, 6),
                    textcoords="offset points", ha="left" if right else "right", fontsize=9,
                    bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.8})
    ax.set_xlabel("longitude (deg E)")
    ax.set_ylabel("latitude (deg N)")
    # room on the east for the longest site label (T6 Sacramento Peak), which else crosses the frame
    ax.set_xlim(-107.1, -105.1)
    ax.set_ylim(31.9, 33.9)
    ax.set_xticks(np.arange(-107.0, -105.1, 0.5))
    ax.set_aspect(1.0 / np.cos(np.radians(33.0)))
    ax.ticklabel_format(useOffset=False)
    ax.grid(True, alpha=0.3)
    if "straight" in scenarios:
        ax.annotate("straight: 30.5 N to 35.5 N", (-106.35, 33.85), xytext=(8, -4),
                    textcoords="offset points", fontsize=9, color=PROFILE_COLOURS["straight"])
    ax.legend(loc="lower left")
    return fig


def load_factor_figure(scenarios: dict):
    """The normal load factor of each flight against time."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8.0, 3.0), layout="constrained")
    for name, sc in scenarios.items():
        ax.plot(sc.traj.t / 60.0, sc.traj.load_factor, lw=0.9, color=PROFILE_COLOURS.get(name), label=name)
    ax.set_xlabel("time (min)")
    ax.set_ylabel("normal load factor (g)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right")
    return fig


def sky_figure(scenario, name: str = ""):
    """The four tracked GPS channels in a sky plot, the visible count and the GDOP over the flight."""
    import matplotlib.pyplot as plt

    from enrs.scenario.constellation import elevation_azimuth

    tr, sel = scenario.traj, scenario.selection
    con = sel.constellation
    r_all, _ = con.state(tr.t)
    el, az = elevation_azimuth(tr.r_ecef, r_all)
    fig = plt.figure(figsize=(9.0, 4.4), layout="constrained")
    sub = fig.subfigures(1, 2, width_ratios=[1.0, 1.1])
    ax = sub[0].add_subplot(1, 1, 1, projection="polar")
    ax.set_theta_zero_location("N")
    ax.set_theta_direction(-1)
    for s in range(len(con.slots)):
        m = el[:, s] > np.radians(sel.mask_deg)
        if m.any():
            ax.plot(az[m, s], 90 - np.degrees(el[m, s]), ".", ms=0.5, color="0.75")
    idx = np.arange(len(tr))
    el_c, az_c = el[idx[:, None], sel.slots], az[idx[:, None], sel.slots]
    for c in range(sel.slots.shape[1]):
        ax.plot(az_c[:, c], 90 - np.degrees(el_c[:, c]), ".", ms=1.2, label=f"channel {c}")
    ax.set_rmax(90)
    ax.set_rticks([30, 60, 90 - sel.mask_deg])
    ax.set_yticklabels(["60", "30", f"{sel.mask_deg:g}"])
    # matplotlib's automatic placement: it lifts the title over the polar axes' 0-degree label
    ax.set_title(f"{name}: tracked SVs" if name else "tracked SVs", fontsize=10)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.06), ncol=2, markerscale=8, fontsize=8,
              frameon=False)
    ax2, ax3 = sub[1].subplots(2, 1, sharex=True)
    ax2.plot(tr.t / 60, sel.n_visible, color="black", lw=1)
    ax2.set_ylabel("visible SVs")
    ax3.plot(tr.t / 60, sel.gdop, color="black", lw=1)
    ax3.set_ylabel("GDOP (tracked 4)")
    ax3.set_xlabel("time (min)")
    for e in scenario.sv_events:
        for a in (ax2, ax3):
            a.axvline(e.t / 60, color="tab:red", lw=0.6, ls=":")
    for a in (ax2, ax3):
        a.grid(True, alpha=0.3)
    return fig


# ---------------------------------------------------------------------------
# Section 5.1.1: single against double precision (enrs.study.precision)
# ---------------------------------------------------------------------------
def clock_bias_figure(study):
    """The true receiver clock bias of each run against the float32 spacing at its size (Figure 5.1),
    one panel per clock variance scale of a :func:`enrs.study.precision.precision_study`."""
    import matplotlib.pyplot as plt

    from enrs.study.precision import float32_spacing

    minutes = study["time"].values / 60.0
    scales = study["scale"].values
    fig, axes = plt.subplots(1, len(scales), figsize=(9, 3.4), sharey=True, squeeze=False,
                             layout="constrained")
    for ax, scale in zip(axes[0], scales, strict=True):
        tr = study["clock_truth"].sel(scale=scale).values
        for r in range(tr.shape[0]):
            ax.semilogy(minutes, np.abs(tr[r]), lw=0.8, color="tab:blue", alpha=0.6,
                        label="true |clock bias|, one line per run" if r == 0 else None)
        rms = np.sqrt(np.mean(tr**2, axis=0))
        ax.semilogy(minutes, float32_spacing(rms), "k--", lw=1, label="float32 spacing at that size")
        panel_title(ax, f"clock variance scale {scale:g}", fontsize=10)
        ax.set_xlabel("time (min)")
        ax.grid(True, alpha=0.3)
    axes[0, 0].set_ylabel("ft")
    axes[0, 0].legend(loc="lower right", fontsize=8)
    return fig


def clock_sigma_figure(study):
    """sigma_true and sigma_filter of the clock-bias error in the four precision / scale combinations."""
    import matplotlib.pyplot as plt

    minutes = study["time"].values / 60.0
    precs, scales = study["precision"].values, study["scale"].values
    fig, axes = plt.subplots(len(precs), len(scales), figsize=(9, 5.6), sharex=True, sharey=True,
                             squeeze=False, layout="constrained")
    top = 2 * float(study["clock_sigma_true"].isel(time=slice(1, None)).max())
    for i, prec in enumerate(precs):
        for j, scale in enumerate(scales):
            ax = axes[i, j]
            st = study["clock_sigma_true"].sel(precision=prec, scale=scale).values
            sf = study["clock_sigma_filter"].sel(precision=prec, scale=scale).values
            ax.semilogy(minutes[1:], st[1:], color="tab:blue", lw=1, label=r"$\sigma_{true}$ (D.2)")
            ax.semilogy(minutes[1:], sf[1:], color="tab:red", ls="--", lw=1, label=r"$\sigma_{filter}$")
            panel_title(ax, f"{prec}, clock variance scale {scale:g}", fontsize=10)
            ax.set_ylim(0.1, top)
            ax.grid(True, alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("time (min)")
    for ax in axes[:, 0]:
        ax.set_ylabel("clock bias error (ft)")
    axes[0, 0].legend(fontsize=8)
    return fig


def appendix_figure_set(ds, cfg, letter: str, first: int = 2, exact=None) -> list[dict]:
    """The figures of one filter's appendix (section) for the book: number, label, caption, alt text.

    As :func:`appendix_figures` (the thesis' figures D.2 ... of the filter's states), without the
    title drawn into the image: each item is a dict with ``number`` ("D.2"), ``label``
    (``fig-d-2``, which gives the figure the thesis' number in the book), ``caption`` (MyST, the
    thesis' wording: the filter, the flight, the (a), (b), (c) panels) and ``alt``, and ``figure``.
    With ``exact`` (the configuration's covariance analysis) every panel also shows the exact
    sigma_true, and the caption and alt text say so.
    """
    out = []
    plan = figure_plan(ds)
    runs = int(ds.sizes["run"])
    figures = appendix_figures(ds, cfg, letter, first, title=False, exact=exact)
    for j, ((_, panels), (_, fig)) in enumerate(zip(plan, figures, strict=True)):
        n = first + j
        titles = [panel_series(ds, p)["title"] for p in panels]
        parts = [f"({'abc'[i]}) {t}" for i, t in enumerate(titles)]
        what = _join(parts) + " errors"
        caption = (f"{cfg.name}, {cfg.profile} flight, {runs} runs: {what}. Solid: mean error (eq. D.1); "
                   "dotted: mean $\\pm\\,\\sigma_{true}$ (eq. D.2); dashed: $0 \\pm \\sigma_{filter}$.")
        if exact is not None:
            caption += (" Solid green: the exact mean $\\pm\\,\\sigma_{true}$ from covariance analysis, the "
                        "limit of the dotted traces for infinitely many runs.")
        plain = _join([t.replace("$", "").replace("\\delta ", "delta ").replace("\\delta", "delta")
                       for t in titles])
        alt = (f"{len(panels)} stacked panels against time in minutes, the {plain} errors of {cfg.name}: the "
               "mean error, the mean plus and minus sigma_true, and zero plus and minus sigma_filter"
               + (", with the exact sigma_true of covariance analysis over them." if exact is not None
                  else "."))
        out.append({"number": f"{letter}.{n}", "label": f"fig-{letter.lower()}-{n}", "caption": caption,
                    "alt": alt, "figure": fig})
    return out


def profile_figure_item(profile: str, letter: str, number: int = 1) -> dict:
    """The profile figure (figure 1 of an appendix, I.7, J.8) as an item of :func:`appendix_figure_set`."""
    _, fig = profile_figure(profile, letter, number, title=False)
    return {"number": f"{letter}.{number}", "label": f"fig-{letter.lower()}-{number}",
            "caption": f"2-hour {profile} flight profile: (a) latitude, (b) longitude and (c) altitude.",
            "alt": f"Three stacked panels of the latitude, longitude and altitude of the {profile} flight "
                   "against time in minutes.", "figure": fig}


def appendix_items(ds, cfg, letter: str, first: int = 2, exact=None) -> list[dict]:
    """A filter's whole appendix section for the book: its flight profile (figure ``first - 1``, as
    in the thesis: D.1, or I.7 for Section I.2) and :func:`appendix_figure_set` after it (with
    ``exact``, the covariance analysis' sigma_true on every panel)."""
    return ([profile_figure_item(cfg.profile, letter, first - 1)]
            + appendix_figure_set(ds, cfg, letter, first, exact=exact))


def consistency_display(cons: pd.DataFrame) -> pd.DataFrame:
    """:func:`consistency_table` for readers: typeset panel names and units, one header per column."""
    from enrs.report.display import MyST

    out = pd.DataFrame({
        "Unit": [MyST(u) for u in cons["unit"]],
        MyST("$\\sigma_{true}$"): cons["sigma_true"].to_numpy(),
        MyST("$\\sigma_{filter}$"): cons["sigma_filter"].to_numpy(),
        MyST("$\\sigma_{filter} / \\sigma_{true}$"): cons["filter_over_true"].to_numpy(),
        MyST("Largest mean / $\\sigma_{true}$"): cons["max_abs_mean_over_sigma"].to_numpy(),
    }, index=[MyST(p) for p in cons.index])
    out.index.name = "Panel"
    return out


# ---------------------------------------------------------------------------
# The sweeps (enrs.study.sweep): pseudorange R and the number of runs
# ---------------------------------------------------------------------------
#: Units of the output quantities as the sweeps name them ("latitude", ...).
SWEEP_UNITS = {"latitude": "ft", "longitude": "ft", "altitude": "ft", "east_velocity": "ft/s",
                "north_velocity": "ft/s", "up_velocity": "ft/s", "east_tilt": "arcsec",
                "north_tilt": "arcsec", "azimuth": "arcsec"}


def _sweep_grid(quantities):
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 3, figsize=(9.5, 7.8), sharex=True, layout="constrained")
    axes = axes.ravel()
    for ax, q in zip(axes, quantities, strict=False):
        panel_title(ax, f"{q.replace('_', ' ')} ({SWEEP_UNITS.get(q, '')})", fontsize=10)
        ax.grid(True, alpha=0.3)
    return fig, axes


def sweep_r_figure(data, thesis_r: dict | None = None):
    """sigma_true (with its 95 % interval) and sigma_filter against the filter's pseudorange R, per
    configuration of an R sweep (:func:`enrs.study.sweep.collect`); dotted: the thesis' choice of R."""
    from matplotlib.ticker import NullFormatter, ScalarFormatter

    quantities = [str(q) for q in data["quantity"].values]
    fig, axes = _sweep_grid(quantities)
    configs = sorted(set(data["config"].values.tolist()))
    shift = np.linspace(-0.03, 0.03, len(configs)) if len(configs) > 1 else [0.0]  # keep the bars apart
    colours = [f"C{i}" for i in range(len(configs))]
    for c, colour, dx in zip(configs, colours, shift, strict=True):
        d = data.where(data["config"] == c, drop=True).sortby("pr_variance_ft2")
        r = d["pr_variance_ft2"].values.astype(float) * (1 + dx)
        for ax, q in zip(axes, quantities, strict=False):
            st = d["sigma_true"].sel(quantity=q).values
            lo, hi = d["ci_low"].sel(quantity=q).values, d["ci_high"].sel(quantity=q).values
            ax.errorbar(r, st, yerr=[st - lo, hi - st], color=colour, marker="o", ms=3, lw=1, capsize=2,
                        label=f"{c} $\\sigma_{{true}}$")
            ax.plot(r, d["sigma_filter"].sel(quantity=q).values, color=colour, ls="--", lw=1,
                    label=f"{c} $\\sigma_{{filter}}$")
            if thesis_r and c in thesis_r:
                ax.axvline(thesis_r[c], color=colour, ls=":", lw=1)
    ticks = sorted(set(data["pr_variance_ft2"].values.astype(float).tolist()))
    for ax in axes[: len(quantities)]:
        ax.set_xscale("log")
        ax.set_xticks(ticks)
        ax.xaxis.set_major_formatter(ScalarFormatter())
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.tick_params(axis="x", labelrotation=45, labelsize=8)
    for ax in axes[6:]:
        ax.set_xlabel("filter pseudorange R (ft$^2$)")
    axes[0].legend(fontsize=7)
    return fig


def sweep_runs_figure(data):
    """The table value (temporal average of sigma_true) and its 95 % interval against the number of
    runs of a run-count sweep (:func:`enrs.study.sweep.collect`), with sigma_filter dashed."""
    from matplotlib.ticker import NullFormatter, ScalarFormatter

    d = data.sortby("runs")
    quantities = [str(q) for q in d["quantity"].values]
    runs = d["runs"].values.astype(int)
    fig, axes = _sweep_grid(quantities)
    for ax, q in zip(axes, quantities, strict=False):
        st = d["sigma_true"].sel(quantity=q).values
        ax.fill_between(runs, d["ci_low"].sel(quantity=q).values, d["ci_high"].sel(quantity=q).values,
                        color="tab:blue", alpha=0.2, lw=0, label="95 % interval")
        ax.plot(runs, st, "o-", color="tab:blue", ms=3, lw=1, label=r"$\sigma_{true}$")
        ax.plot(runs, d["sigma_filter"].sel(quantity=q).values, ls="--", color="tab:red", lw=1,
                label=r"$\sigma_{filter}$")
        ax.set_xscale("log")
        ax.set_xticks(runs)
        ax.xaxis.set_major_formatter(ScalarFormatter())
        ax.xaxis.set_minor_formatter(NullFormatter())
    for ax in axes[6:]:
        ax.set_xlabel("Monte Carlo runs")
    axes[0].legend(fontsize=7)
    return fig
