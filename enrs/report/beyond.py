"""Tables and figures of the part "Beyond the thesis" (recommendations 6.2.2, 6.2.4, the smoother).

Everything computed lives in :mod:`enrs.study.beyond`; the functions here only arrange its
results for the reader, in the book's conventions (:mod:`enrs.report.display`): flat tables with
quantity labels and units in the headers (three significant figures by ``show_table``), figures as
items with a label, a MyST caption and alt text for ``show_figure``, in the appendix panel style of
:mod:`enrs.report.figures`.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from enrs.report.display import panel_title
from enrs.report.figures import _QUANTITY_PANELS, PANEL_STYLE, plot_panel
from enrs.report.quantities import QUANTITIES, QUANTITY_LABELS

__all__ = [
    "label_quantities",
    "truth_table",
    "coverage_table",
    "retune_summary",
    "range_choice_table",
    "reduced_rrs_table",
    "claims_table",
    "sweep_claims_table",
    "smoothing_wide",
    "seventy_table",
    "range_sweep_figure",
    "smoothed_figures",
    "memory_table",
]

#: Quantity key -> the output-quantity name of the results files.
_NAME = {"latitude_ft": "latitude", "longitude_ft": "longitude", "altitude_ft": "altitude",
         "east_vel_fps": "east_velocity", "north_vel_fps": "north_velocity", "up_vel_fps": "up_velocity",
         "east_tilt_arcsec": "east_tilt", "north_tilt_arcsec": "north_tilt", "azimuth_arcsec": "azimuth"}


def _pct(v: float) -> str:
    return "" if not np.isfinite(v) else f"{100 * v:+.0f}\u00a0%".replace("-", "\u2212")


def label_quantities(df: pd.DataFrame) -> pd.DataFrame:
    """Columns named by quantity key (``latitude_ft``) renamed to reader labels (``Latitude (ft)``)."""
    return df.rename(columns=QUANTITY_LABELS)


def truth_table(comparison: pd.DataFrame) -> pd.DataFrame:
    """sigma_true against the 93-state INS truth, with its change from the 41-state truth, per filter.

    From :func:`enrs.study.beyond.truth_comparison`; cells "1.58 (+3 %)", thesis units in the headers.
    """
    from enrs.report.display import fmt_num

    rows = {}
    for name in dict.fromkeys(comparison.index.get_level_values("filter")):
        c = comparison.loc[name]
        rows[name] = {q: f"{fmt_num(c.loc[q, 'sigma_true_93'])} ({_pct(c.loc[q, 'change'])})"
                      for q in QUANTITIES}
    t = label_quantities(pd.DataFrame(rows).T[list(QUANTITIES)])
    t.index.name = "Filter"
    return t


def coverage_table(comparison: pd.DataFrame) -> pd.DataFrame:
    """sigma_filter / sigma_true against the 93-state truth (and, in parentheses, the 41-state one)."""
    from enrs.report.display import fmt_num

    rows = {}
    for name in dict.fromkeys(comparison.index.get_level_values("filter")):
        c = comparison.loc[name]
        rows[name] = {q: f"{fmt_num(c.loc[q, 'ratio_93'])} ({fmt_num(c.loc[q, 'ratio_41'])})"
                      for q in QUANTITIES}
    t = label_quantities(pd.DataFrame(rows).T[list(QUANTITIES)])
    t.index.name = "Filter"
    return t


def retune_summary(retunes: dict) -> pd.DataFrame:
    """One row per retuned filter: the worst sigma_filter / sigma_true at each factor, and the answer.

    The worst ratio is over the quantities the filter covered against the 41-state truth
    (:func:`enrs.study.beyond.retune_added_noise`).
    """
    rows = {}
    for name, out in retunes.items():
        worst = out["ratios"][out["required"]].min(axis=1) if out["required"] else None
        row = {"Quantities to cover": int(len(out["required"]))}
        for f in out["ratios"].index:
            row[f"Factor {f:g}"] = float(worst[f]) if worst is not None else np.nan
        f = out["factor"]
        row["Covering factor"] = "none tried" if f is None else f"{f:g}"
        rows[name] = row
    t = pd.DataFrame(rows).T
    t["Quantities to cover"] = t["Quantities to cover"].astype(int)
    for c in t.columns:
        if c.startswith("Factor"):
            t[c] = t[c].astype(float)
    t.index.name = "Filter"
    return t


def range_choice_table(chosen: dict, in_file: dict) -> pd.DataFrame:
    """The range R the sweep's rule picks beside the configuration file's value (ft^2)."""
    t = pd.DataFrame({"Sweep's choice (ft²)": pd.Series(chosen, dtype=float),
                      "Configuration file (ft²)": pd.Series(in_file, dtype=float)})
    t.index.name = "Filter"
    return t


def reduced_rrs_table(rows: pd.DataFrame, baseline: str = "48-ENRS-P") -> pd.DataFrame:
    """sigma_true rows of the 6.2.4 filters, each followed by its ratio to ``baseline``."""
    out = {}
    base = rows.loc[baseline, list(QUANTITIES)]
    for name in rows.index:
        out[name] = rows.loc[name, list(QUANTITIES)]
        if name != baseline:
            out[f"{name} / {baseline}"] = rows.loc[name, list(QUANTITIES)] / base
    t = label_quantities(pd.DataFrame(out).T.astype(float))
    t.index.name = "Filter"
    return t


def claims_table(claims: pd.DataFrame) -> pd.DataFrame:
    """:func:`enrs.study.beyond.reduced_rrs_claims` for readers."""
    t = pd.DataFrame({
        "Tested on": claims["quantities"].to_numpy(),
        "Largest ratio to 48-ENRS-P": claims["worst"].astype(float).to_numpy(),
        "At": claims["worst_quantity"].map(QUANTITY_LABELS).to_numpy(),
        "Verdict": claims["verdict"].to_numpy(),
    }, index=[f"{c.capitalize()}: {f}" for c, f in zip(claims["claim"], claims["filter"], strict=True)])
    t.index.name = "Prediction (sec. 6.2.4)"
    return t


def sweep_claims_table(table: pd.DataFrame) -> pd.DataFrame:
    """:func:`enrs.study.beyond.claims_across_sweep` for readers (one row per filter and R)."""
    t = pd.DataFrame({
        "Largest ratio, position and velocity": table["degradation"].astype(float).to_numpy(),
        "Minimal degradation": table["minimal degradation"].to_numpy(),
        "Largest ratio, velocity and attitude": table["velocity and attitude"].astype(float).to_numpy(),
        "Better attitude and velocity": table["better attitude and velocity"].to_numpy(),
        "Position covered": table["position covered"].to_numpy(),
    }, index=[f"{c}, R = {r:g} ft²" for c, r in table.index])
    t.index.name = "Filter and range R"
    return t


def smoothing_wide(table: pd.DataFrame, column: str) -> pd.DataFrame:
    """One column of :func:`enrs.study.beyond.smoothing_table` as filter x quantity (labels with units)."""
    w = table[column].unstack("quantity")[list(QUANTITIES)]
    w = w.loc[list(dict.fromkeys(table.index.get_level_values("filter")))]
    w = label_quantities(w)
    w.index.name = "Filter"
    w.columns.name = None
    return w


def seventy_table(question: pd.DataFrame) -> pd.DataFrame:
    """:func:`enrs.study.beyond.seventy_state_question` for readers."""
    t = label_quantities(question.drop(columns=["matches"]).astype(float))
    t = t.rename(columns={"worst": "Largest"})
    t["Matches"] = ["yes" if m else "no" for m in question["matches"].astype(bool)]
    t.index.name = "Smoothed"
    return t


def memory_table(mem: dict) -> pd.DataFrame:
    """The smoother's memory (MiB) beside what a full (runs x steps x n x n) stack would take."""
    from enrs.report.display import fmt_num

    mib = 2.0**20
    values = [fmt_num(mem["runs"]), fmt_num(mem["n_filter"]), fmt_num(mem["steps"]),
              fmt_num(mem["block_runs"]),
              fmt_num(mem["bytes_per_run"] / mib), fmt_num(mem["store_bytes"] / mib),
              fmt_num(mem["peak_bytes"] / mib), fmt_num(mem["full_stack_bytes"] / mib),
              fmt_num(mem["seconds"])]
    t = pd.DataFrame({"Value": values}, index=[
        "Runs", "Filter states", "Steps of 2 s", "Runs per block", "Store per run, estimate (MiB)",
        "Largest forward store of a block (MiB)", "Peak traced memory (MiB)",
        "P(t_j+) at every step of every run (MiB)", "Wall time (s)"])
    t.index.name = "Smoothed 48-ENRS Monte Carlo"
    return t


def range_sweep_figure(sweep_table: pd.DataFrame, chosen: dict) -> dict:
    """sigma_true and sigma_filter of the position quantities against the filter's range R.

    Parameters
    ----------
    sweep_table : DataFrame
        :func:`enrs.study.beyond.range_sweep_table`.
    chosen : mapping config -> R (ft^2)
        The rule's choice, drawn as a dotted line.

    Returns
    -------
    dict
        ``label``, ``caption`` (MyST), ``alt`` and ``figure``, for
        :func:`enrs.report.display.show_figure`.
    """
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullLocator

    configs = list(dict.fromkeys(sweep_table.index.get_level_values("config")))
    keys = ("latitude_ft", "longitude_ft", "altitude_ft")
    fig, axes = plt.subplots(len(configs), 3, figsize=(9.0, 2.6 * len(configs) + 0.8), squeeze=False,
                             sharex=True, layout="constrained")
    for r, c in enumerate(configs):
        t = sweep_table.loc[c].sort_index()
        R = t.index.to_numpy(float)
        for ax, q in zip(axes[r], keys, strict=True):
            ax.plot(R, t[f"true:{q}"], "o-", color=PANEL_STYLE["true"]["color"], ms=3, lw=1,
                    label=r"$\sigma_{true}$ (D.2)")
            ax.plot(R, t[f"filter:{q}"], "s--", color=PANEL_STYLE["filter"]["color"], ms=3, lw=1,
                    label=r"$\sigma_{filter}$")
            if c in chosen:
                ax.axvline(chosen[c], color="black", ls=":", lw=1, label="chosen R")
            ax.set_xscale("log")
            ax.set_xticks(R, [f"{x:g}" for x in R], rotation=45)
            ax.xaxis.set_minor_locator(NullLocator())
            panel_title(ax, f"{c}: {QUANTITY_LABELS[q]}", fontsize=9, loc="left")
            ax.grid(True, alpha=0.3)
            if r == len(configs) - 1:
                ax.set_xlabel(r"filter range R (ft$^2$)")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=3, frameon=False, fontsize=9)
    caption = ("Temporal averages of the true position sigma (solid) and the filter's own (dashed) "
               "against the filter's RRS range noise variance $R$ (the truth keeps 4 ft²), one Monte Carlo "
               "per point; dotted: the $R$ the tuning rule picks.")
    alt = (f"{len(configs)} rows of three panels (latitude, longitude, altitude) of sigma_true and "
           "sigma_filter in feet against the range R on a logarithmic axis, one row per filter.")
    return {"label": "fig-beyond-range-sweep", "caption": caption, "alt": alt, "figure": fig}


def smoothed_figures(ds, name: str) -> list[dict]:
    """Appendix-style panels of the smoother's nine quantities, with the filter's sigma_true beside.

    Each panel shows the smoothed mean error (D.1), the smoothed mean +/- sigma_true (D.2), zero
    +/- the smoother's own sigma (the appendix style), and in grey the *filter's* sigma_true, so
    the gain of smoothing is read off directly.

    Parameters
    ----------
    ds : xarray.Dataset
        A result of :func:`enrs.study.beyond.load_or_run_smoothed`.
    name : str
        Filter name for the captions and labels.

    Returns
    -------
    list of dict
        Three items (position, velocity, attitude) with ``label``, ``caption``, ``alt`` and ``figure``.
    """
    import matplotlib.pyplot as plt

    from enrs.engine.stats import mean_error, mean_sigma_filter, sigma_true

    q = [str(x) for x in ds["quantity"].values]
    groups = (("position", QUANTITIES[:3]), ("velocity", QUANTITIES[3:6]), ("attitude", QUANTITIES[6:]))
    t = ds["time"].values
    runs = int(ds.sizes["run"])
    out = []
    for group, keys in groups:
        fig, axes = plt.subplots(3, 1, figsize=(7.0, 7.4), sharex=True, layout="constrained")
        titles = []
        for ax, key in zip(axes, keys, strict=True):
            i = q.index(_NAME[key])
            e_s = ds["smoothed_q_error"].values[:, :, i]
            own = mean_sigma_filter(ds["smoothed_q_sigma"].values[:, :, i])
            plot_panel(ax, t, mean_error(e_s), sigma_true(e_s), own, _QUANTITY_PANELS[_NAME[key]][1])
            st_f = sigma_true(ds["q_error"].values[:, :, i])
            ax.plot(t / 60.0, st_f, color="0.6", lw=0.9, label=r"$\pm$ filter's $\sigma_{true}$")
            ax.plot(t / 60.0, -st_f, color="0.6", lw=0.9)
            title = _QUANTITY_PANELS[_NAME[key]][0]
            titles.append(title)
            panel_title(ax, title, fontsize=10, loc="left")
            if ax is not axes[-1]:
                ax.set_xlabel("")
        handles, labels = axes[0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="outside lower center", ncol=2, frameon=False, fontsize=8)
        parts = ", ".join(f"({'abc'[k]}) {x.lower()}" for k, x in enumerate(titles))
        caption = (f"{name}, fighter flight, {runs} runs, smoothed: {parts} errors. Solid: smoothed mean "
                   "error (eq. D.1); dotted: mean $\\pm\\,\\sigma_{true}$ of the smoother (eq. D.2); "
                   "dashed: $0 \\pm$ the smoother's own $\\sigma$; grey: $\\pm\\,\\sigma_{true}$ of the "
                   "forward filter.")
        alt = (f"Three stacked panels against time in minutes, the smoothed {group} errors of {name}: the "
               "mean error, the mean plus and minus sigma_true, zero plus and minus the smoother's sigma, "
               "and the forward filter's sigma_true in grey.")
        slug = name.lower().replace(" ", "-")
        out.append({"label": f"fig-beyond-{slug}-{group}", "caption": caption, "alt": alt, "figure": fig})
    return out
