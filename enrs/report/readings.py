"""The book section "How much each reading matters": display tables of :mod:`enrs.study.sensitivity`.

The study layer computes (covariance tables per case, their changes, the verdict flips, the
41- vs 93-state agreement); these functions only turn its DataFrames into the cells of
:func:`enrs.report.display.myst_table` (MyST: signed percentages with a true minus, changes of
5 % or more in bold, verdicts coloured as in Chapter VI) and judge the Chapter VI claims on each
case's table (:func:`case_verdicts`, the one place that joins the two layers).
"""

from __future__ import annotations

import pandas as pd

from enrs.report.claims import claim_verdicts, verdict_text
from enrs.report.display import MINUS, MyST, fmt_num, md_escape
from enrs.report.quantities import QUANTITIES, QUANTITY_LABELS
from enrs.study import sensitivity as S
from enrs.study.config import READINGS

__all__ = [
    "BOLD_PCT",
    "fmt_pct",
    "readings_display",
    "effect_display",
    "largest_effects",
    "case_verdicts",
    "flips_display",
    "verdict_matrix",
    "baseline_change_display",
    "agreement_grid_display",
    "agreement_limits_display",
]

#: Changes at least this large (percent) are set in bold.
BOLD_PCT = 5.0


def fmt_pct(v: float, bold: float | None = BOLD_PCT, digits: int = 1) -> MyST:
    """A signed percentage ("+4.9", "\u22123.2"), bold from ``bold`` percent on; "" for NaN."""
    if v is None or v != v:
        return MyST("")
    s = f"{v:+.{digits}f}".replace("-", MINUS)
    if s.lstrip("+" + MINUS).strip("0.") == "":
        s = f"{0:.{digits}f}"
    return MyST(f"**{s}**" if bold is not None and abs(v) >= bold else s)


def _case_label(case: str) -> str:
    return case.split("=", 1)[1] if "=" in case else case.replace("_", " ")


def readings_display() -> pd.DataFrame:
    """The readings (:data:`enrs.study.config.READINGS`): baseline, alternatives, where they act, source."""
    rows = {}
    for r in READINGS.values():
        rows[MyST(f"`{r.name}`")] = {
            "baseline": MyST(f"`{r.baseline}`: {md_escape(r.meaning(r.baseline))}"),
            "alternatives": MyST("\\\n".join(f"`{v}`: {md_escape(r.meaning(v))}" for v in r.alternatives)),
            "acts on": md_escape(r.applies_to),
            "thesis": md_escape(r.where),
        }
    out = pd.DataFrame.from_dict(rows, orient="index")
    out.index.name = "reading"
    return out


def effect_display(effects: pd.DataFrame, reading: str) -> pd.DataFrame:
    """The rows of :func:`enrs.study.sensitivity.effect_table` for one reading, as display cells.

    Index "value, filter" (the value only when the reading has one alternative: then "filter");
    columns the quantity labels; cells :func:`fmt_pct`.
    """
    cases = [c for c in effects.index.get_level_values("case").unique() if c.split("=", 1)[0] == reading]
    if not cases:
        raise ValueError(f"no effects of reading {reading!r}")
    one = len(READINGS[reading].alternatives) == 1
    rows = {}
    for c in cases:
        for name, row in effects.loc[c].iterrows():
            key = name if one else f"{_case_label(c)}, {name}"
            rows[key] = {QUANTITY_LABELS[q]: fmt_pct(row[q]) for q in QUANTITIES}
    out = pd.DataFrame.from_dict(rows, orient="index")
    out.index.name = "filter" if one else "value, filter"
    return out


def largest_effects(effects: pd.DataFrame, order=None) -> pd.DataFrame:
    """Per case: the largest |change| (percent) over the configurations and quantities, and where."""
    rows = {}
    cases = order or list(effects.index.get_level_values("case").unique())
    for c in cases:
        if c not in effects.index.get_level_values("case"):
            continue
        e = effects.loc[c][list(QUANTITIES)]
        a = e.abs().stack()
        f, q = a.idxmax()
        rows[MyST(f"`{c}`")] = {"largest change %": fmt_pct(float(e.loc[f, q]), bold=None),
                                "where": md_escape(f"{f}, {QUANTITY_LABELS[q]}"),
                                "configurations": len(e),
                                "median |change| %": fmt_num(float(a.median()), 2)}
    out = pd.DataFrame.from_dict(rows, orient="index")
    out.index.name = "case"
    return out


def case_verdicts(tables: dict, reference: str = S.BASELINE):
    """:func:`enrs.study.sensitivity.verdict_changes` with the Chapter VI claims (:func:`claim_verdicts`)."""
    return S.verdict_changes(tables, claim_verdicts, reference)


def flips_display(flips: pd.DataFrame, reference_header: str = "baseline",
                  case_header: str = "with the reading") -> pd.DataFrame:
    """The verdict flips as display cells: case, claim, both verdicts and the statistic behind them."""
    rows = []
    for _, r in flips.iterrows():
        ref = f"{verdict_text(r['reference'])} ({fmt_num(r['reference_value'])})"
        new = f"{verdict_text(r['verdict'])} ({fmt_num(r['case_value'])})"
        rows.append({"case": MyST(f"`{r['case']}`"),
                     "claim": md_escape(f"{r['claim_id']} ({r['section']}): {r['claim']}"),
                     reference_header: MyST(ref), case_header: MyST(new)})
    return pd.DataFrame(rows, columns=["case", "claim", reference_header, case_header])


#: One mark per verdict in :func:`verdict_matrix`, coloured as :func:`verdict_text` colours the words.
VERDICT_MARKS = {"reproduced": "✓", "not reproduced": "✗", "explained": "e", "not tested": "–"}


def verdict_matrix(verdicts: pd.DataFrame, cases=None) -> pd.DataFrame:
    """Cases x claims, each verdict a coloured mark (:data:`VERDICT_MARKS`); computed claims only.

    One row per case and marks rather than words, so that every computed claim fits the column.
    """
    cases = cases or [c for c in verdicts.columns if c != "section"]
    v = verdicts[verdicts[S.BASELINE] != ""]
    rows = {}
    for c in cases:
        rows[MyST(f"`{c}`")] = {str(cid): MyST(f"[{VERDICT_MARKS[x]}]{{.verdict-{x.replace(' ', '-')}}}")
                                if x else "" for cid, x in v[c].items()}
    out = pd.DataFrame.from_dict(rows, orient="index")
    out.index.name = "case"
    return out


def baseline_change_display(change: pd.DataFrame, digits: int = 3) -> pd.DataFrame:
    """:func:`enrs.study.sensitivity.baseline_change` as one row per filter, one column per quantity.

    Each cell: the thesis value (muted), the new baseline (bold) and the old number with the change.
    """
    rows = {}
    for name in change.index.get_level_values("filter").unique():
        sub = change.loc[name]
        cells = {}
        for q in QUANTITIES:
            r = sub.loc[q]
            lines = []
            if "thesis" in r and r["thesis"] == r["thesis"]:
                lines.append(f"[{fmt_num(r['thesis'], digits)}]{{.thesis}}")
            lines.append(f"[{fmt_num(r['new'], digits)}]{{.ours}}")
            pct = fmt_pct(r["change_pct"], bold=None)
            lines.append(f"[was {fmt_num(r['old'], digits)}, {pct} %]{{.ci}}")
            cells[QUANTITY_LABELS[q]] = MyST("\\\n".join(lines))
        rows[name] = cells
    out = pd.DataFrame.from_dict(rows, orient="index")
    out.index.name = "filter"
    return out


def agreement_grid_display(grid: pd.DataFrame, value: str) -> pd.DataFrame:
    """A pivot of :meth:`enrs.study.sensitivity.INSAgreement.grid`: misalignment rows, compliance columns."""
    p = grid.pivot(index="misalignment_arcsec", columns="compliance_arcsec_per_g", values=value)
    out = pd.DataFrame({f"{fmt_num(c, 2, keep_zeros=False)} arcsec/g": [fmt_num(v, 2) for v in p[c]]
                        for c in p.columns},
                       index=[f"{fmt_num(m, 2, keep_zeros=False)} arcsec" for m in p.index])
    out.index.name = "gyro misalignment"
    return out


def agreement_limits_display(limits: pd.DataFrame) -> pd.DataFrame:
    """:meth:`enrs.study.sensitivity.INSAgreement.limits` for a reader ("never": not within the limit)."""
    measure = {("peak", "max"): "gap / peak, over the flight", ("peak", "end"): "gap / peak, at the end",
               ("ratio", "max"): "1 - ratio, over the flight", ("ratio", "end"): "1 - ratio, at the end"}
    rows = []
    for _, r in limits.iterrows():
        ok = r["scale"] == r["scale"]
        rows.append({"direction": r["direction"], "measure": measure[(r["metric"], r["over"])],
                     "scale of the stand-ins": fmt_num(r["scale"], 3) if ok else "never",
                     "gyro misalignment (arcsec)": fmt_num(r["misalignment_arcsec"], 3) if ok else "",
                     "compliance (arcsec/g)": fmt_num(r["compliance_arcsec_per_g"], 3) if ok else ""})
    return pd.DataFrame(rows)
