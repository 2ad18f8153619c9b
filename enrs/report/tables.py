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
from enrs.report.program import table_filters
from enrs.report.quantities import QUANTITIES, QUANTITY_LABELS, load_thesis_table

DATA = Path(__file__).resolve().parents[2] / "data"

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
