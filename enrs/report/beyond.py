"""Tables and figures of the part "Beyond the thesis" (recommendations 6.2.2, 6.2.4, the smoother).

Everything computed lives in :mod:`enrs.study.beyond`; the functions here only arrange its
results for the reader: quantity labels with units in the headers, three significant figures,
numbered captions ("Table 7.k", "Figure 7.k"), and the appendix panel style of
:mod:`enrs.report.figures`.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from enrs.report.figures import _QUANTITY_PANELS, PANEL_STYLE, plot_panel
from enrs.report.quantities import QUANTITIES, QUANTITY_LABELS
from enrs.report.tables import format_sig

__all__ = [
    "label_quantities",
    "styled",
    "truth_table",
    "retune_summary",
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


def label_quantities(df: pd.DataFrame, axis: str = "columns") -> pd.DataFrame:
    """Replace quantity keys (``latitude_ft``) by reader labels with units (``Latitude (ft)``)."""
    if axis == "columns":
        return df.rename(columns=QUANTITY_LABELS)
    return df.rename(index=QUANTITY_LABELS, level=-1 if isinstance(df.index, pd.MultiIndex) else None)


def styled(df: pd.DataFrame, caption: str, digits: int = 3, percent: tuple = ()):
    """A Styler with ``digits`` significant figures (``percent`` columns as signed per cent)."""
    fmt = {c: (lambda v: f"{100 * v:+.0f} %" if np.isfinite(v) else "") if c in percent
           else (lambda v, d=digits: format_sig(v, d)) for c in df.columns if df[c].dtype.kind == "f"}
    return df.style.format(fmt).set_caption(caption)


def truth_table(comparison: pd.DataFrame) -> pd.DataFrame:
    """Table of :func:`enrs.study.beyond.truth_comparison` for the reader (index filter, quantity)."""
    t = comparison.rename(columns={
        "sigma_true_41": "σ_true, 41-state INS truth", "sigma_true_93": "σ_true, 93-state INS truth",
        "change": "change", "ratio_41": "σ_filter/σ_true (41)", "ratio_93": "σ_filter/σ_true (93)"})
    t = t.drop(columns=["covers_41", "covers_93"])
    return label_quantities(t, axis="index").rename_axis(["filter", "quantity (unit)"])


def retune_summary(retunes: dict) -> pd.DataFrame:
    """One row per retuned filter: what had to be covered, the worst ratio at each factor, the answer."""
    rows = {}
    for name, out in retunes.items():
        worst = out["ratios"][out["required"]].min(axis=1) if out["required"] else None
        row = {"quantities covered against the 41-state truth": len(out["required"])}
        for f in out["ratios"].index:
            row[f"worst σ_filter/σ_true, factor {f:g}"] = float(worst[f]) if worst is not None else np.nan
        f = out["factor"]
        row["factor that covers the 93-state truth"] = "none of those tried" if f is None else f"{f:g}"
        rows[name] = row
    t = pd.DataFrame(rows).T
    t.index.name = "filter"
    for c in t.columns:
        if c.startswith("worst") or c.startswith("quantities"):
            t[c] = t[c].astype(float)
    return t


def reduced_rrs_table(rows: pd.DataFrame, baseline: str = "48-ENRS-P") -> pd.DataFrame:
    """sigma_true rows of the 6.2.4 filters and their ratio to ``baseline`` (index filter, row kind)."""
    out = {}
    for name in rows.index:
        out[(name, "σ_true")] = rows.loc[name, list(QUANTITIES)]
        if name != baseline:
            base = rows.loc[baseline, list(QUANTITIES)]
            out[(name, f"ratio to {baseline}")] = rows.loc[name, list(QUANTITIES)] / base
    t = pd.DataFrame(out).T
    t.index.names = ["filter", ""]
    return label_quantities(t)


def claims_table(claims: pd.DataFrame) -> pd.DataFrame:
    """:func:`enrs.study.beyond.reduced_rrs_claims` with reader labels."""
    t = claims.copy()
    t["worst_quantity"] = t["worst_quantity"].map(QUANTITY_LABELS)
    return t.rename(columns={"claim": "thesis' prediction", "quantities": "tested on",
                             "worst": "largest ratio to 48-ENRS-P", "worst_quantity": "at"}).set_index(
        ["thesis' prediction", "filter"])


def sweep_claims_table(table: pd.DataFrame) -> pd.DataFrame:
    """:func:`enrs.study.beyond.claims_across_sweep` with reader labels."""
    t = table.rename(columns={"degradation": "largest ratio, position and velocity",
                              "velocity and attitude": "largest ratio, velocity and attitude"})
    t["position covered"] = ["yes" if v else "no" for v in t["position covered"]]
    t.index = pd.MultiIndex.from_tuples([(c, f"{r:g}") for c, r in t.index],
                                        names=["filter", "range R (ft²)"])
    return t


def smoothing_wide(table: pd.DataFrame, column: str) -> pd.DataFrame:
    """One column of :func:`enrs.study.beyond.smoothing_table` as filter x quantity (labels with units)."""
    w = table[column].unstack("quantity")[list(QUANTITIES)]
    w = w.loc[list(dict.fromkeys(table.index.get_level_values("filter")))]
    return label_quantities(w)


def seventy_table(question: pd.DataFrame) -> pd.DataFrame:
    """:func:`enrs.study.beyond.seventy_state_question` with reader labels."""
    t = label_quantities(question.drop(columns=["matches"]).astype(float))
    t["matches 89-ENRS (within 30 %)"] = ["yes" if m else "no" for m in question["matches"]]
    return t.rename(columns={"worst": "largest ratio"})


def memory_table(mem: dict) -> pd.DataFrame:
    """The smoother's memory (MiB) beside what a full (runs x steps x n x n) stack would take."""
    mib = 2.0**20
    values = [f"{mem['runs']:d}", f"{mem['n_filter']:d}", f"{mem['steps']:d}", f"{mem['block_runs']:d}",
              format_sig(mem["bytes_per_run"] / mib), format_sig(mem["store_bytes"] / mib),
              format_sig(mem["peak_bytes"] / mib), f"{mem['full_stack_bytes'] / mib:,.0f}",
              format_sig(mem["seconds"])]
    return pd.DataFrame({"value": values}, index=[
        "runs", "filter states", "steps of 2 s", "runs per block", "store per run, estimate (MiB)",
        "largest forward store of a block (MiB)", "peak traced memory (MiB)",
        "P(t_j+) at every step of every run (MiB)", "wall time (s)"])


def range_sweep_figure(sweep_table: pd.DataFrame, chosen: dict, number: str = "7.1"):
    """sigma_true and sigma_filter of the position quantities against the filter's range R.

    Parameters
    ----------
    sweep_table : DataFrame
        :func:`enrs.study.beyond.range_sweep_table`.
    chosen : mapping config -> R (ft^2)
        The rule's choice, drawn as a dotted line.
    number : str
        Figure number of the caption.

    Returns
    -------
    (caption, matplotlib Figure)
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
            ax.set_title(f"{c}: {QUANTITY_LABELS[q]}", fontsize=9, loc="left")
            ax.grid(True, alpha=0.3)
            if r == len(configs) - 1:
                ax.set_xlabel(r"filter range R (ft$^2$)")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=3, frameon=False, fontsize=9)
    caption = (f"Figure {number}. Temporal averages of the true and the filter's position sigma against the "
               "filter's RRS range noise variance R (truth R = 4 ft²); dotted: the R the tuning rule picks")
    fig.suptitle(caption, fontsize=9)
    return caption, fig


def smoothed_figures(ds, name: str, numbers) -> list:
    """Appendix-style panels of the smoother's nine quantities, with the filter's sigma_true beside.

    Each panel shows the smoothed mean error (D.1), the smoothed mean +/- sigma_true (D.2), zero
    +/- the smoother's own sigma (the appendix style), and in grey the *filter's* sigma_true, so
    the gain of smoothing is read off directly.

    Parameters
    ----------
    ds : xarray.Dataset
        A result of :func:`enrs.study.beyond.load_or_run_smoothed`.
    name : str
        Filter name for the captions.
    numbers : sequence of str
        The three figure numbers (position, velocity, attitude).

    Returns
    -------
    list of (caption, matplotlib Figure)
    """
    import matplotlib.pyplot as plt

    from enrs.engine.stats import mean_error, mean_sigma_filter, sigma_true

    q = [str(x) for x in ds["quantity"].values]
    groups = (("position", QUANTITIES[:3]), ("velocity", QUANTITIES[3:6]), ("attitude", QUANTITIES[6:]))
    t = ds["time"].values
    runs = int(ds.sizes["run"])
    out = []
    for (group, keys), number in zip(groups, numbers, strict=True):
        fig, axes = plt.subplots(3, 1, figsize=(7.0, 7.7), sharex=True, layout="constrained")
        for ax, key in zip(axes, keys, strict=True):
            i = q.index(_NAME[key])
            e_s = ds["smoothed_q_error"].values[:, :, i]
            own = mean_sigma_filter(ds["smoothed_q_sigma"].values[:, :, i])
            plot_panel(ax, t, mean_error(e_s), sigma_true(e_s), own, _QUANTITY_PANELS[_NAME[key]][1])
            st_f = sigma_true(ds["q_error"].values[:, :, i])
            ax.plot(t / 60.0, st_f, color="0.6", lw=0.9, label=r"filter's $\sigma_{true}$")
            ax.plot(t / 60.0, -st_f, color="0.6", lw=0.9)
            ax.set_title(_QUANTITY_PANELS[_NAME[key]][0], fontsize=10, loc="left")
            if ax is not axes[-1]:
                ax.set_xlabel("")
        caption = (f"Figure {number}. {name}, fighter profile: smoothed {group} errors ({runs} runs); "
                   "black: smoothed mean error, dotted: mean ± smoothed σ_true, dashed: ± the smoother's "
                   "own σ, grey: ± the forward filter's σ_true")
        fig.suptitle(caption, fontsize=9, wrap=True)
        handles, labels = axes[0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="outside lower center", ncol=2, frameon=False, fontsize=8)
        out.append((caption, fig))
    return out
