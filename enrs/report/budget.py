"""Exact sigma_true and error budgets of the thesis program for the book (issue 13, item 5).

One covariance analysis per configuration, carrying the error budget
(:func:`enrs.study.budget.error_budget`), computed once and stored by
:func:`enrs.study.results.load_or_run_covariance`; the budget run includes the total, so the
exact table row (:func:`exact_table`), the appendix curves and the budget charts all read the
same file. Shares (:func:`budget_fractions`) are each source's part of the table entry (the
temporal average of sigma_true), i.e. its share of sigma_true^2 averaged over the flight with
weight sigma_true (:meth:`enrs.engine.CovarianceResult.budget_average`), so they add up to 1.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from enrs.report.display import panel_title
from enrs.report.quantities import QUANTITIES, QUANTITY_LABELS, QUANTITY_NAMES

__all__ = [
    "thesis_covariance",
    "finding_text",
    "exact_table",
    "source_label",
    "budget_fractions",
    "budget_values",
    "stand_in_sources",
    "top_sources",
    "budget_colours",
    "budget_figure",
    "budget_figure_item",
    "dominant_table",
    "dominant_display",
    "budget_cause",
    "covariance_seconds",
    "budget_summary",
    "far_entries",
    "far_entries_display",
    "far_summary",
]

#: Reader names of the measurements' R sources (Measurement.name of enrs.models.measurements).
MEASUREMENT_LABELS = {
    "rrs_range": "RRS range noise",
    "rrs_range_rate": "RRS range-rate noise",
    "gps_pseudorange": "GPS pseudorange noise",
    "dgps_pseudorange": "DGPS pseudorange noise",
    "dgps_delta_range": "DGPS delta-range noise",
}


def thesis_covariance(names=None, runs: int | None = None, duration_s: float | None = None,
                      directory=None, workers: int = 1) -> dict:
    """Covariance analysis with error budget of the thesis' filters, run once and stored.

    The same configurations as :func:`enrs.report.thesis_program` (``runs`` only enters the
    store key, the analysis does not sample); each goes through the hash-keyed store
    (:func:`enrs.study.results.load_or_run_covariance` with ``budget=True``), so every notebook
    asking for it reuses one file.

    Parameters
    ----------
    names, runs, duration_s
        As :func:`enrs.report.thesis_configs`.
    directory : path, optional
        Results directory (default the store's).
    workers : int
        Worker processes for the configurations not yet stored (one configuration each; the
        numbers do not depend on it). The results are then loaded from the store.

    Returns
    -------
    dict
        filter name -> :class:`enrs.engine.CovarianceResult` (with ``q_var_budget``).
    """
    from enrs.report.program import thesis_configs
    from enrs.study.results import load_or_run_covariance_many

    cfgs = thesis_configs(names, runs, duration_s)
    # Table 5.8's order puts the slowest (128-NRS) first, so the pool ends evenly
    done = load_or_run_covariance_many(cfgs.values(), budget=True, workers=workers, directory=directory)
    return {name: res for name, (res, _) in zip(cfgs, done, strict=True)}


def exact_table(results: dict) -> pd.DataFrame:
    """The Chapter V table from covariance analysis: filter x :data:`QUANTITIES`, plus ``seconds``.

    ``results``: filter name -> CovarianceResult (:func:`thesis_covariance`). Values are the
    temporal average of the exact sigma_true (the limit of eq. D.2 for infinitely many runs).
    """
    from enrs.report.program import THESIS_FILTERS
    from enrs.study.budget import covariance_table_row

    rows = {}
    for name, res in results.items():
        row = covariance_table_row(res)
        row["seconds"] = float(res.seconds)
        rows[name] = row
    order = [n for n in THESIS_FILTERS if n in rows] + [n for n in rows if n not in THESIS_FILTERS]
    t = pd.DataFrame.from_dict(rows, orient="index").loc[order]
    t.index.name = "filter"
    return t[list(QUANTITIES) + ["seconds"]]


def covariance_seconds(results: dict) -> float:
    """Total wall time of the covariance analyses (as stored when each was computed)."""
    return float(sum(float(r.seconds) for r in results.values()))


def source_label(source: str) -> str:
    """A reader's name of a budget source: "P0 gyro drift" -> "initial gyro drift",
    "Q gravity" -> "gravity noise", "Q gyro noise" -> "gyro noise", "R rrs_range" -> "RRS range noise"."""
    kind, _, what = str(source).partition(" ")
    if kind == "P0":
        return f"initial {what}"
    if kind == "Q":
        return what if what.endswith("noise") else f"{what} noise"
    if kind == "R":
        return MEASUREMENT_LABELS.get(what, f"{what} noise")
    return str(source)


def _budget(result) -> pd.DataFrame:
    from enrs.study.budget import budget_table

    return budget_table(result)


def budget_values(result) -> pd.DataFrame:
    """The budget in the quantity's unit: :data:`QUANTITIES` x source, plus ``total`` (the exact
    table entry; the sources add up to it)."""
    return _budget(result).loc[list(QUANTITIES)]


def budget_fractions(result) -> pd.DataFrame:
    """Each source's share of every table entry (rows :data:`QUANTITIES`, columns sources; rows sum to 1)."""
    df = budget_values(result)
    total = df.pop("total")
    return df.div(total.where(total > 0, 1.0), axis=0)


def top_sources(result, min_share: float = 0.05) -> list[str]:
    """Sources with at least ``min_share`` of some quantity, largest (over the quantities) first."""
    f = budget_fractions(result)
    peak = f.max(axis=0)
    return list(peak[peak >= min_share].sort_values(ascending=False).index)


def stand_in_sources(result) -> set[str]:
    """The sources whose inputs are public stand-ins, not thesis values: P0 and Q of LN-93 states.

    The thesis prints no LN-93 parameter (Litton's document is not public;
    data/ln93_parameters.csv), whereas the aiding models' and the measurements' values are its
    Tables A.5-A.9 and 5.10-5.13.
    """
    from enrs.models import ln93
    from enrs.study.budget import family

    ins = set(ln93.MASTER.names)
    fams = {f"{kind} {family(n, kind)}" for n in ins for kind in ("P0", "Q")}
    return {s for s in budget_values(result).columns if s in fams}


_PALETTE = ("#4c72b0", "#dd8452", "#55a868", "#c44e52", "#8172b3", "#937860", "#da8bc3", "#8c8c8c",
            "#ccb974", "#64b5cd", "#1f3b73", "#a6461d", "#2d6a3e", "#7d1f26", "#4b3f86", "#5c4a3a",
            "#b85a9b", "#c5a13a", "#2a8aa3", "#9fb8e0", "#f2a65a", "#8fd19e", "#e8888f", "#b9a7e0")
OTHER_COLOUR = "#d9d9d9"


def budget_colours(results: dict, min_share: float = 0.05) -> dict[str, str]:
    """One colour per source shown in any of ``results`` (the same source, the same colour in every chart)."""
    seen: list[str] = []
    for res in results.values():
        for s in top_sources(res, min_share):
            if s not in seen:
                seen.append(s)
    return {s: _PALETTE[i % len(_PALETTE)] for i, s in enumerate(seen)}


def budget_figure(result, name: str = "", colours: dict | None = None, min_share: float = 0.05):
    """Horizontal stacked bars: each output quantity's exact sigma_true split into its sources.

    One bar per quantity (Table 5.8's order, top to bottom), the segments the shares of
    :func:`budget_fractions`; sources below ``min_share`` in every quantity are merged into "other".
    """
    import matplotlib.pyplot as plt

    f = budget_fractions(result)
    shown = top_sources(result, min_share)
    colours = dict(colours or {})
    for i, s in enumerate(shown):
        colours.setdefault(s, _PALETTE[i % len(_PALETTE)])
    fig, ax = plt.subplots(figsize=(7.0, 4.3), layout="constrained")
    y = np.arange(len(QUANTITIES))[::-1]
    left = np.zeros(len(QUANTITIES))
    for s in shown:
        w = f[s].to_numpy()
        ax.barh(y, w, left=left, color=colours[s], label=source_label(s), edgecolor="white", linewidth=0.5)
        left += w
    other = 1.0 - left
    if np.any(other > 1e-9):
        ax.barh(y, np.clip(other, 0, None), left=left, color=OTHER_COLOUR, label="other sources",
                edgecolor="white", linewidth=0.5)
    ax.set_yticks(y, [QUANTITY_LABELS[q] for q in QUANTITIES])
    ax.set_xlim(0, 1)
    ax.xaxis.set_major_formatter(plt.FuncFormatter(lambda v, _: f"{100 * v:.0f} %"))
    ax.set_xlabel(r"share of the exact $\sigma_{true}$ (time average)")
    if name:
        panel_title(ax, name, fontsize=10, loc="left")
    ax.grid(True, axis="x", alpha=0.3)
    fig.legend(loc="outside lower center", ncol=3, frameon=False, fontsize=8)
    return fig


def budget_figure_item(result, name: str, label: str, colours: dict | None = None,
                       min_share: float = 0.05) -> dict:
    """:func:`budget_figure` for the book: ``figure``, ``label``, ``caption`` and ``alt`` text."""
    fig = budget_figure(result, "", colours, min_share)
    shown = top_sources(result, min_share)
    caption = (f"Error budget of {name}: the share of each error source in the time average of the exact "
               "$\\sigma_{true}$ of every output quantity (covariance analysis; a source's share of "
               "$\\sigma_{true}^2$ averaged over the flight with weight $\\sigma_{true}$, so the shares add "
               f"up to the table entry). Sources below {100 * min_share:.0f} % in every quantity are "
               "merged into \"other sources\" (grey).")
    alt = (f"Nine horizontal bars, one per output quantity of {name}, each split into coloured segments "
           f"for {len(shown)} error sources ({', '.join(source_label(s) for s in shown)}) and the rest, "
           "from 0 to 100 percent.")
    return {"figure": fig, "label": label, "caption": caption, "alt": alt}


def dominant_table(results: dict) -> pd.DataFrame:
    """The largest source of every filter's every quantity: long format.

    Columns ``filter``, ``quantity``, ``source``, ``share`` (of the table entry), ``value``
    (its part, quantity unit), ``total`` (the exact entry), ``second`` and ``second_share``.
    """
    rows = []
    for name, res in results.items():
        v = budget_values(res)
        for q in QUANTITIES:
            total = float(v.loc[q, "total"])
            parts = v.loc[q].drop("total").sort_values(ascending=False)
            share = parts / total if total > 0 else parts * 0.0
            rows.append({"filter": name, "quantity": q, "source": parts.index[0],
                         "share": float(share.iloc[0]), "value": float(parts.iloc[0]), "total": total,
                         "second": parts.index[1] if len(parts) > 1 else "",
                         "second_share": float(share.iloc[1]) if len(parts) > 1 else 0.0})
    return pd.DataFrame(rows)


#: The three column groups of :func:`dominant_display` (the thesis' position / velocity / attitude).
DISPLAY_GROUPS = {
    "Position": ("latitude_ft", "longitude_ft", "altitude_ft"),
    "Velocity": ("east_vel_fps", "north_vel_fps", "up_vel_fps"),
    "Attitude": ("east_tilt_arcsec", "north_tilt_arcsec", "azimuth_arcsec"),
}


def dominant_display(results: dict) -> pd.DataFrame:
    """:func:`dominant_table` for readers: one row per filter, one column per group of quantities
    (:data:`DISPLAY_GROUPS`), one line per quantity ("East velocity: gravity noise, 45 %"), so that
    the long source names fit a column."""
    from enrs.report.display import MyST, md_escape

    d = dominant_table(results)
    out = {}
    for name, sub in d.groupby("filter", sort=False):
        sub = sub.set_index("quantity")

        def line(q, sub=sub):
            src = md_escape(source_label(sub.loc[q, "source"]))
            return f"{QUANTITY_NAMES[q]}: {src}, {100 * sub.loc[q, 'share']:.0f} %"

        out[name] = [MyST("\\\n".join(line(q) for q in qs)) for qs in DISPLAY_GROUPS.values()]
    t = pd.DataFrame.from_dict(out, orient="index", columns=list(DISPLAY_GROUPS))
    t.index.name = "filter"
    return t


def budget_cause(result, name: str, quantity: str, thesis: float | None = None, top: int = 2) -> str:
    """The dominant cause of one table entry in words, from its error budget.

    E.g. "89-ENRS north tilt 8.41 arcsec exact, 3.1× the thesis' 2.7: 45 % gravity noise (a public
    stand-in: the thesis gives no LN-93 value), 20 % gyro noise (stand-in)".
    """
    from enrs.report.display import fmt_num
    from enrs.report.quantities import QUANTITY_UNITS

    v = budget_values(result)
    total = float(v.loc[quantity, "total"])
    parts = v.loc[quantity].drop("total").sort_values(ascending=False)
    stand = stand_in_sources(result)
    text = f"{name} {QUANTITY_NAMES[quantity].lower()} {fmt_num(total, 3)} {QUANTITY_UNITS[quantity]} exact"
    if thesis is not None and np.isfinite(thesis) and thesis > 0:
        text += f", {total / thesis:.2g}\u00d7 the thesis' {fmt_num(thesis, 3, keep_zeros=False)}"
    bits = []
    for k, (s, p) in enumerate(parts.iloc[:top].items()):
        share = p / total if total > 0 else 0.0
        note = ""
        if s in stand:
            note = (" (a public stand-in value: the thesis gives no LN-93 parameter)" if k == 0
                    else " (stand-in)")
        bits.append(f"{100 * share:.0f} % {source_label(s)}{note}")
    return text + ": " + ", ".join(bits)


def budget_summary(results: dict, span: str = "") -> str:
    """A paragraph of computed facts about the budgets: what dominates how many entries.

    Counts the entries (filter x quantity) whose largest source is a stand-in (LN-93) source and
    the sources that dominate most entries; gives the covariance analyses' wall time.
    """
    d = dominant_table(results)
    stand = set().union(*(stand_in_sources(r) for r in results.values())) if results else set()
    n = len(d)
    k = int(d["source"].isin(stand).sum())
    counts = d["source"].value_counts()
    most = ", ".join(f"{source_label(s)} ({c})" for s, c in counts.iloc[:4].items())
    over = d[d["share"] >= 0.5]
    text = (f"Covariance analysis with the error budget of {len(results)} configurations"
            + (f" over {span}" if span else "") + f" took {covariance_seconds(results):.0f} s in all "
            "(as stored when each was computed). "
            f"Of the {n} table entries, {k} have a largest source among the LN-93 stand-in values and "
            f"{n - k} one the thesis gives (aiding models and measurement noise). The sources that "
            f"dominate most entries: {most}. In {len(over)} of the {n} entries one source makes up "
            "half or more.")
    return text


def far_entries(results: dict, factor: float | None = None) -> pd.DataFrame:
    """The entries whose thesis value is more than ``factor`` times from the exact one, with their causes.

    Parameters
    ----------
    results : mapping filter -> CovarianceResult
        With budget (:func:`thesis_covariance`).
    factor : float, optional
        Default :data:`enrs.report.tables.FAR_FACTOR` (the rule of the tables' double dagger).

    Returns
    -------
    DataFrame
        One row per far entry (Table 5.8 order): ``filter``, ``quantity``, ``exact``, ``thesis``,
        ``ratio`` (exact / thesis), ``source``, ``share``, ``second``, ``second_share`` and
        ``stand_in`` (the largest source is an LN-93 stand-in).
    """
    from enrs.report.quantities import load_thesis_table
    from enrs.report.tables import FAR_FACTOR, far_from_exact

    factor = FAR_FACTOR if factor is None else float(factor)
    thesis = load_thesis_table()
    d = dominant_table(results)
    rows = []
    for _, r in d.iterrows():
        t = float(thesis.loc[r["filter"], r["quantity"]]) if r["filter"] in thesis.index else float("nan")
        if far_from_exact(t, r["total"], factor):
            rows.append({"filter": r["filter"], "quantity": r["quantity"], "exact": r["total"], "thesis": t,
                         "ratio": r["total"] / t, "source": r["source"], "share": r["share"],
                         "second": r["second"], "second_share": r["second_share"],
                         "stand_in": r["source"] in stand_in_sources(results[r["filter"]])})
    cols = ["filter", "quantity", "exact", "thesis", "ratio", "source", "share", "second", "second_share",
            "stand_in"]
    return pd.DataFrame(rows, columns=cols)


def far_entries_display(results: dict, factor: float | None = None) -> pd.DataFrame:
    """:func:`far_entries` for readers: entry, exact, thesis, ratio and the two largest sources."""
    from enrs.report.display import fmt_num

    f = far_entries(results, factor)
    out = pd.DataFrame({
        "Quantity": [QUANTITY_LABELS[q] for q in f["quantity"]],
        "Exact": [fmt_num(v, 3) for v in f["exact"]],
        "Thesis": [fmt_num(v, 3, keep_zeros=False) for v in f["thesis"]],
        "Exact / thesis": [f"{v:.2g}" for v in f["ratio"]],
        "Largest source": [f"{source_label(s)}, {100 * p:.0f} %" + (" (stand-in)" if si else "")
                           for s, p, si in zip(f["source"], f["share"], f["stand_in"], strict=True)],
        "Second": [f"{source_label(s)}, {100 * p:.0f} %" for s, p in zip(f["second"], f["second_share"],
                                                                       strict=True)],
    }, index=pd.Index(f["filter"].to_numpy(), name="Filter"))
    return out


def finding_text(results: dict, factor: float | None = None) -> str:
    """The book's opening finding on the error budgets (MyST, one paragraph, computed, linking the page)."""
    return ("**Where our numbers are far from the thesis', the error budget names the cause.** "
            + far_summary(results, factor)
            + " ({doc}`Error budgets </executed/05c_error_budget>`).")


def far_summary(results: dict, factor: float | None = None) -> str:
    """One computed sentence on :func:`far_entries`: how many, and which sources lead them."""
    from enrs.report.display import fmt_num
    from enrs.report.tables import FAR_FACTOR

    factor = FAR_FACTOR if factor is None else float(factor)
    f = far_entries(results, factor)
    n = 9 * len(results)
    if f.empty:
        return (f"No thesis value is more than {fmt_num(factor, keep_zeros=False)} times from the exact one "
                f"(of {n} entries).")
    counts = f["source"].value_counts()
    lead = ", ".join(f"{source_label(s)} in {c}" for s, c in counts.iloc[:3].items())
    k = fmt_num(factor, keep_zeros=False)
    return (f"{len(f)} of the {n} thesis values are more than {k} times from the exact one; the largest "
            f"source of the exact value is {lead} of them, and a public stand-in "
            f"(LN-93) source in {int(f['stand_in'].sum())} of the {len(f)}.")
