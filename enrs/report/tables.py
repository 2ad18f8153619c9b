"""Tables 5.1-5.8: our numbers beside the thesis', with the ratio and a 95 % interval.

For N runs, (N - 1) s^2 / sigma^2 is chi-square with N - 1 degrees of freedom at one time
(:func:`enrs.engine.stats.sigma_true_ci`); applied to the temporal average it is conservative,
because within a run the errors are strongly correlated in time.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from enrs.engine.stats import sigma_true_ci
from enrs.report.display import MyST, fmt_ci, fmt_num, md_escape, tex
from enrs.report.program import table_filters
from enrs.report.quantities import QUANTITIES, QUANTITY_LABELS, load_thesis_table

DATA = Path(__file__).resolve().parents[2] / "data"
#: The mark of a thesis value outside our 95 % interval, in the book's results tables.
OUTSIDE_MARK = "\u2020"
#: The mark of a thesis value far from the exact (covariance-analysis) value: more than
#: :data:`FAR_FACTOR` times larger or smaller.
FAR_MARK = "\u2021"
#: A thesis value counts as far from the exact one beyond this factor either way (the CI of ten
#: runs spans about -30 %/+80 %: a factor 2 is beyond what sampling can explain, and the factor
#: within which a replication on public stand-in INS values can be expected to agree).
FAR_FACTOR = 2.0


def far_from_exact(thesis: float, exact: float, factor: float = FAR_FACTOR) -> bool:
    """Whether ``thesis`` is more than ``factor`` times above or below ``exact`` (False if one is missing)."""
    if not (np.isfinite(thesis) and np.isfinite(exact)) or thesis <= 0 or exact <= 0:
        return False
    r = thesis / exact
    return bool(r > factor or r < 1.0 / factor)

def comparison_table(ours: pd.DataFrame, runs: pd.Series | dict, level: float = 0.95) -> pd.DataFrame:
    """Our table rows beside the thesis' rows.

    Parameters
    ----------
    ours : DataFrame
        Indexed by filter name (``"48-ENRS"``), columns :data:`QUANTITIES` (temporal averages of
        sigma_true, thesis units).
    runs : mapping filter -> int
        Runs behind each of our rows.
    level : float
        Confidence level of the interval.

    Returns
    -------
    DataFrame
        Long format, one row per (filter, quantity): ``ours``, ``ci_low``, ``ci_high``,
        ``thesis``, ``ratio`` (ours / thesis) and ``thesis_in_ci``.
    """
    missing = [q for q in QUANTITIES if q not in ours.columns]
    if missing:
        raise ValueError(f"our table lacks the column(s) {missing}")
    thesis = load_thesis_table()
    rows = []
    for name in ours.index:
        if name not in thesis.index:
            raise ValueError(f"filter {name!r} is not in the thesis' Table 5.8")
        n = int(dict(runs)[name])
        for q in QUANTITIES:
            v = float(ours.loc[name, q])
            lo, hi = sigma_true_ci(v, n, level)
            t = float(thesis.loc[name, q])
            rows.append(
                {
                    "filter": name,
                    "quantity": q,
                    "runs": n,
                    "ours": v,
                    "ci_low": float(lo),
                    "ci_high": float(hi),
                    "thesis": t,
                    "ratio": v / t if t else np.nan,
                    "thesis_in_ci": bool(lo <= t <= hi),
                }
            )
    return pd.DataFrame(rows)


def wide_comparison(ours: pd.DataFrame, table: str = "5.8", level: float = 0.95) -> pd.DataFrame:
    """One thesis table with our rows beside it: per filter the rows thesis, ours, 95 % CI, ratio.

    Parameters
    ----------
    ours : DataFrame
        :func:`our_table` (needs the ``runs`` column).
    table : str
        "5.1" ... "5.8": which filters to show (those of that thesis table we have).
    level : float
        Confidence level.

    Returns
    -------
    DataFrame
        MultiIndex (filter, row) with row in ``thesis``, ``ours``, ``ci_low``, ``ci_high``,
        ``ratio``; columns :data:`QUANTITIES`. The CIRIS specification comes first.
    """
    names = [n for n in table_filters(table) if n in ours.index]
    if not names:
        raise ValueError(f"our table has none of the filters of Table {table}")
    long = comparison_table(ours.loc[names, list(QUANTITIES)], ours.loc[names, "runs"], level)
    thesis = load_thesis_table()
    blocks = [pd.DataFrame([thesis.loc["CIRIS", list(QUANTITIES)].astype(float)],
                           index=pd.MultiIndex.from_tuples([("CIRIS", "specification")]))]
    for name in names:
        sub = long[long["filter"] == name].set_index("quantity")
        b = pd.DataFrame({r: sub[r] for r in ("thesis", "ours", "ci_low", "ci_high", "ratio")}).T
        b.index = pd.MultiIndex.from_product([[name], b.index])
        blocks.append(b[list(QUANTITIES)])
    out = pd.concat(blocks)
    out.index.names = ["filter", "row"]
    return out.astype(float)


def format_sig(x, digits: int = 3) -> str:
    """``x`` with ``digits`` significant digits (blank for NaN), for the book's tables."""
    if x is None or not np.isfinite(x):
        return ""
    return f"{x:.{digits}g}" if abs(x) >= 1e-3 or x == 0 else f"{x:.{digits - 1}e}"


def style_comparison(wide: pd.DataFrame, digits: int = 3):
    """A pandas Styler of :func:`wide_comparison`: 3 significant digits, ratios highlighted.

    Ratios (ours / thesis) within [0.5, 2] are shaded green, beyond a factor 2 orange.
    """
    labels = {q: QUANTITY_LABELS[q] for q in QUANTITIES}
    shown = wide.rename(columns=labels)

    def colour(row):
        if row.name[1] != "ratio":
            return [""] * len(row)
        out = []
        for v in row:
            if not np.isfinite(v):
                out.append("")
            elif 0.5 <= v <= 2.0:
                out.append("background-color: #d9f2d9")
            else:
                out.append("background-color: #fde0c5")
        return out

    return shown.style.format(lambda v: format_sig(v, digits)).apply(colour, axis=1)


# ---------------------------------------------------------------------------
# The book's layout of Tables 5.1-5.8 (MyST cells for enrs.report.display.myst_table)
# ---------------------------------------------------------------------------
def new_filters(table: str) -> tuple[str, ...]:
    """The filters whose row first appears in thesis Table ``table`` (Table 5.6: the 22-DGPS ones)."""
    first = load_thesis_table(printed=True)["first_table"]
    return tuple(n for n in table_filters(table) if first[n] == table)


def _thesis_cell(printed: str, outside: bool, far: bool = False) -> str:
    if not printed:
        return ""
    marks = (OUTSIDE_MARK if outside else "") + (FAR_MARK if far else "")
    if outside:
        return f"[{printed}{marks}]{{.thesis .outside}}"
    return f"[{printed}{marks}]{{.thesis}}"


def _exact_cell(exact, name: str, q: str, digits: int) -> str:
    """The exact value of a cell, in italics ("" without an exact table or row)."""
    if exact is None or name not in exact.index:
        return ""
    return f"[*{fmt_num(float(exact.loc[name, q]), digits)}*]{{.exact}}"


def _far(exact, name: str, q: str, thesis: float) -> bool:
    return exact is not None and name in exact.index and far_from_exact(thesis, float(exact.loc[name, q]))


def results_table(ours: pd.DataFrame, table: str, level: float = 0.95, digits: int = 3,
                  names=None, exact: pd.DataFrame | None = None) -> pd.DataFrame:
    """Thesis Table ``table`` (5.1-5.7) in the book's compact layout: its new rows beside the thesis'.

    One row per output quantity (label with unit), a column with the CIRIS specification, and one
    column per filter new in that table (or ``names``): each cell holds the thesis value as
    printed, ours beneath it (``digits`` significant digits), our 95 % interval beneath that and,
    with ``exact`` (:func:`enrs.report.budget.exact_table`), the covariance-analysis value in
    italics last. A thesis value outside our interval carries :data:`OUTSIDE_MARK`; one more than
    :data:`FAR_FACTOR` times from the exact value, :data:`FAR_MARK`.

    Returns
    -------
    DataFrame of :class:`~enrs.report.display.MyST` cells, indexed by the quantity labels, for
    :func:`enrs.report.display.myst_table`.
    """
    names = [n for n in (new_filters(table) if names is None else names) if n in ours.index]
    if not names:
        raise ValueError(f"our table has none of the new filters of Table {table}")
    long = comparison_table(ours.loc[names, list(QUANTITIES)], ours.loc[names, "runs"], level)
    printed = load_thesis_table(printed=True)
    out = pd.DataFrame(index=[QUANTITY_LABELS[q] for q in QUANTITIES])
    out["CIRIS specification"] = [MyST(md_escape(printed.loc["CIRIS", q])) for q in QUANTITIES]
    for name in names:
        sub = long[long["filter"] == name].set_index("quantity")
        cells = []
        for q in QUANTITIES:
            r = sub.loc[q]
            far = _far(exact, name, q, r["thesis"])
            lines = [_thesis_cell(printed.loc[name, q], not r["thesis_in_ci"], far),
                     f"[{fmt_num(r['ours'], digits)}]{{.ours}}",
                     f"[{fmt_ci(r['ci_low'], r['ci_high'], digits)}]{{.ci}}",
                     _exact_cell(exact, name, q, digits)]
            cells.append(MyST("\\\n".join(line for line in lines if line)))
        out[name] = cells
    out.index.name = "quantity"
    return out


def summary_table(ours: pd.DataFrame, level: float = 0.95, digits: int = 3, names=None,
                  exact: pd.DataFrame | None = None) -> pd.DataFrame:
    """Thesis Table 5.8 in the book's layout: every filter (rows) and quantity (columns).

    Each cell holds the thesis value as printed, ours beneath it and, with ``exact``, the
    covariance-analysis value in italics last; a thesis value outside our 95 % interval carries
    :data:`OUTSIDE_MARK`, one more than :data:`FAR_FACTOR` times from the exact value
    :data:`FAR_MARK`. The first row is the CIRIS specification.

    Returns
    -------
    DataFrame of :class:`~enrs.report.display.MyST` cells indexed by filter, columns the quantity
    labels.
    """
    names = [n for n in (table_filters("5.8") if names is None else names) if n in ours.index]
    if not names:
        raise ValueError("our table has none of the filters of Table 5.8")
    long = comparison_table(ours.loc[names, list(QUANTITIES)], ours.loc[names, "runs"], level)
    printed = load_thesis_table(printed=True)
    rows = {"CIRIS spec.": [MyST(md_escape(printed.loc["CIRIS", q])) for q in QUANTITIES]}
    for name in names:
        sub = long[long["filter"] == name].set_index("quantity")
        rows[name] = []
        for q in QUANTITIES:
            lines = [_thesis_cell(printed.loc[name, q], not sub.loc[q, "thesis_in_ci"],
                                  _far(exact, name, q, sub.loc[q, "thesis"])),
                     f"[{fmt_num(sub.loc[q, 'ours'], digits)}]{{.ours}}", _exact_cell(exact, name, q, digits)]
            rows[name].append(MyST("\\\n".join(line for line in lines if line)))
    out = pd.DataFrame.from_dict(rows, orient="index", columns=[QUANTITY_LABELS[q] for q in QUANTITIES])
    out.index.name = "filter"
    return out


def outside_count(ours: pd.DataFrame, names=None, level: float = 0.95) -> tuple[int, int]:
    """(entries whose thesis value lies outside our interval, entries compared) over ``names``."""
    names = [n for n in (table_filters("5.8") if names is None else names) if n in ours.index]
    long = comparison_table(ours.loc[names, list(QUANTITIES)], ours.loc[names, "runs"], level)
    return int((~long["thesis_in_ci"]).sum()), int(len(long))


def runs_text(ours: pd.DataFrame, names=None) -> str:
    """"10 runs (25 for 48-ENRS)": the run counts behind our rows, in words."""
    names = [n for n in (ours.index if names is None else names) if n in ours.index]
    runs = ours.loc[names, "runs"].astype(int)
    common = int(runs.mode().iloc[0])
    others = {n: int(r) for n, r in runs.items() if int(r) != common}
    text = f"{common} runs"
    if others:
        text += " (" + ", ".join(f"{r} for {n}" for n, r in others.items()) + ")"
    return text



#: What each thesis table of results compares (its List of Tables, shortened).
THESIS_TABLE_TITLES = {
    "5.1": "Stacey's 128-state NRS filter",
    "5.2": "the 97-state NRS filter",
    "5.3": "the 69-state NRS filter",
    "5.4": "the 89-state ENRS filter",
    "5.5": "the 48-state ENRS filter with position aiding (48-ENRS-P)",
    "5.6": "the 22-state DGPS (velocity aiding) filters",
    "5.7": "the 46-state CIRIS (velocity aiding) filters",
    "5.8": "all filters",
}


def span_text(duration_s) -> str:
    """"the 2-hour flight" or "the first 600 s of the flight"."""
    if duration_s is None:
        return "the 2-hour flight"
    return f"the first {fmt_num(float(duration_s), keep_zeros=False)} s of the flight"


def far_count(exact: pd.DataFrame, names=None, factor: float = FAR_FACTOR) -> tuple[int, int]:
    """(entries whose thesis value is more than ``factor`` times from the exact one, entries compared)."""
    thesis = load_thesis_table()
    names = [n for n in (table_filters("5.8") if names is None else names) if n in exact.index]
    flags = [far_from_exact(float(thesis.loc[n, q]), float(exact.loc[n, q]), factor)
             for n in names for q in QUANTITIES]
    return int(sum(flags)), len(flags)


def results_caption(table: str, ours: pd.DataFrame, duration_s=None, level: float = 0.95,
                    exact: pd.DataFrame | None = None) -> str:
    """The caption of the book's Table ``table`` (5.1-5.8): what it shows, the runs and span behind
    ours and, with ``exact``, the covariance-analysis value and the rule of :data:`FAR_MARK`."""
    if table not in THESIS_TABLE_TITLES:
        raise ValueError(f"unknown results table {table!r}")
    names = new_filters(table) if table != "5.8" else table_filters("5.8")
    runs = runs_text(ours, [n for n in names if n in ours.index])
    pct = f"{100 * level:.0f} %"
    head = (f"Temporal average of the ensemble $\\sigma_{{true}}$ for {THESIS_TABLE_TITLES[table]}, thesis "
            f"units. ")
    factor = fmt_num(FAR_FACTOR, keep_zeros=False)
    if exact is not None:
        far_rule = (f" {FAR_MARK} marks a thesis value more than {factor} times larger or smaller than the "
                    "exact one")
    if table == "5.8":
        k, n = outside_count(ours, level=level)
        text = (head + f"Each cell: the thesis value as printed, ours beneath it ({runs} over "
                f"{span_text(duration_s)})")
        if exact is not None:
            kf, nf = far_count(exact, [m for m in names if m in ours.index])
            text += ", and in italics the exact value from covariance analysis (no sampling noise)"
        text += f". {OUTSIDE_MARK} marks a thesis value outside our {pct} interval ({k} of {n} entries)"
        if exact is not None:
            text += f";{far_rule} ({kf} of {nf})"
        return text + "."
    text = (head + f"Each cell: the thesis value as printed, ours beneath it ({runs} over "
            f"{span_text(duration_s)}), our {pct} interval")
    if exact is not None:
        text += " and, in italics, the exact value from covariance analysis (no sampling noise)"
    text += f"; {OUTSIDE_MARK} marks a thesis value outside that interval"
    if exact is not None:
        text += f";{far_rule}"
    return text + "."


# ---------------------------------------------------------------------------
# The book's layout of Tables 5.9-5.13 (enrs.report.tuning builds them)
# ---------------------------------------------------------------------------
def _q_unit(unit: str) -> MyST:
    """The unit of a white-noise strength of a state in ``unit``: (unit)^2/s, typeset."""
    u = (unit or "").strip()
    if not u or u == "1":
        return MyST("1/s")
    u = u.replace("^2", "²").replace("^3", "³")
    return MyST(md_escape(f"{u}²/s" if "/" not in u and " " not in u else f"({u})²/s"))


def ins_tuning_display(t59: pd.DataFrame) -> pd.DataFrame:
    """Table 5.9 (:func:`enrs.report.ins_tuning_table`) for readers: symbols typeset, units, one format."""
    from enrs.models import ln93

    units = {s.name: s.unit for s in ln93.INS41.states}
    out = pd.DataFrame({
        "State": t59["number"].astype(int).to_numpy(),
        "Symbol": [tex(sym) for sym in t59["symbol"]],
        "Unit of Q": [_q_unit(units[s]) for s in t59["state"]],
        "Truth, ours": t59["Q_truth"].to_numpy(),
        "Truth, thesis": t59["thesis_Q_truth"].to_numpy(),
        "Filter, ours": t59["Q_filter"].to_numpy(),
        "Filter, thesis (as printed)": [md_escape(p.replace("^2", "²").replace("^3", "³").replace("sec", "s"))
                                        for p in t59["thesis_printed"]],
    })
    return out.set_index("State")


def aiding_tuning_display(table: pd.DataFrame) -> pd.DataFrame:
    """Tables 5.10-5.12 (:func:`enrs.report.aiding_tuning_table`) for readers."""
    out = pd.DataFrame({
        "States": [md_escape(n.replace(",", ", ")) for n in table["numbers"]],
        "Symbol": [tex(s) for s in table["symbol"]],
        "Truth, ours": table["Q_truth"].to_numpy(),
        "Truth, thesis": table["thesis_Q_truth"].to_numpy(),
        "Filter, ours": table["Q_filter"].to_numpy(),
        "Filter, thesis": table["thesis_Q_filter"].to_numpy(),
        "Filter, ours / thesis": table["filter_ratio"].to_numpy(),
    })
    return out.set_index("States")


def r_tuning_display(table: pd.DataFrame) -> pd.DataFrame:
    """Table 5.13 (:func:`enrs.report.r_tuning_table`) for readers (R in ft²)."""
    what = {"gps_pr": "GPS pseudorange", "dgps_pr": "DGPS pseudorange"}
    out = pd.DataFrame({
        "Filter": table["filter"].to_numpy(),
        "Measurement": [what.get(m, m) for m in table["measurement"]],
        "Truth R, ours (ft²)": table["R_truth"].to_numpy(),
        "Filter R, ours (ft²)": table["R_filter"].to_numpy(),
        "Truth R, thesis (ft²)": table["thesis_R_truth"].to_numpy(),
        "Filter R, thesis (ft²)": table["thesis_R_filter"].to_numpy(),
    })
    return out.set_index("Filter")


def ranking_table(ours: pd.DataFrame, digits: int = 3) -> pd.DataFrame:
    """Horizontal position error (rms of the latitude and longitude averages) and rank, ours and thesis."""
    thesis = load_thesis_table().loc[ours.index]

    def horizontal(t):
        return np.sqrt((t["latitude_ft"].astype(float) ** 2 + t["longitude_ft"].astype(float) ** 2) / 2)

    h_ours, h_thesis = horizontal(ours), horizontal(thesis)
    out = pd.DataFrame({
        "Horizontal error, ours (ft)": [fmt_num(v, digits) for v in h_ours],
        "Rank, ours": h_ours.rank(method="min").astype(int).to_numpy(),
        "Horizontal error, thesis (ft)": [fmt_num(v, 2, keep_zeros=True) for v in h_thesis],
        "Rank, thesis": h_thesis.rank(method="min").astype(int).to_numpy(),
    }, index=ours.index)
    out.index.name = "Filter"
    return out
