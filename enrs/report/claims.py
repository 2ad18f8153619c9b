"""Chapter VI: the thesis' claims of sections 6.1.x tested on our table and on its own.

The claims are data (data/thesis/chapter6_claims.csv); :func:`claim_verdicts` judges each.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from enrs.report.quantities import QUANTITIES, load_thesis_table

DATA = Path(__file__).resolve().parents[2] / "data"

# ---------------------------------------------------------------------------
# Chapter VI: the thesis' conclusions tested on a table
# ---------------------------------------------------------------------------
#: Named groups of table columns used by the claims (data/thesis/chapter6_claims.csv).
QUANTITY_GROUPS = {
    "position": ("latitude_ft", "longitude_ft", "altitude_ft"),
    "velocity": ("east_vel_fps", "north_vel_fps", "up_vel_fps"),
    "position_velocity": QUANTITIES[:6],
    "attitude": ("east_tilt_arcsec", "north_tilt_arcsec", "azimuth_arcsec"),
    "all": QUANTITIES,
}
CHECKS = ("better_than", "alike", "best", "faster_than", "judgment")
VERDICTS = ("reproduced", "not reproduced", "explained", "not tested")


def load_claims() -> pd.DataFrame:
    """The Chapter VI claims (data/thesis/chapter6_claims.csv), indexed by claim id, validated."""
    c = pd.read_csv(DATA / "thesis" / "chapter6_claims.csv", comment="#", dtype=str).fillna("")
    c = c.set_index("claim_id")
    for cid, row in c.iterrows():
        if row["check"] not in CHECKS:
            raise ValueError(f"claim {cid}: unknown check {row['check']!r}")
        if row["check"] not in ("judgment", "faster_than") and row["quantities"] not in QUANTITY_GROUPS:
            raise ValueError(f"claim {cid}: unknown quantity group {row['quantities']!r}")
    return c


def _split(text: str) -> list[str]:
    return [t.strip() for t in str(text).split(";") if t.strip()]


def _cols(table: pd.DataFrame, names, quantities) -> pd.DataFrame:
    missing = [n for n in names if n not in table.index]
    if missing:
        raise ValueError(f"the table has no row {missing[0]!r}")
    return table.loc[list(names), list(quantities)].astype(float)


def accuracy_factor(table: pd.DataFrame, filters, reference, quantities) -> float:
    """Smallest ratio reference / filter over every pair and quantity (> 1: filters better).

    Parameters
    ----------
    table : DataFrame
        Rows indexed by filter (CIRIS included when it is a reference), columns of quantities.
    filters, reference : sequence of str
    quantities : sequence of str
    """
    f = _cols(table, filters, quantities).to_numpy()
    r = _cols(table, reference, quantities).to_numpy()
    ratios = r[None, :, :] / f[:, None, :]
    return float(np.nanmin(ratios))


def max_relative_difference(table: pd.DataFrame, a: str, b: str, quantities) -> float:
    """Largest |a / b - 1| over ``quantities`` (rows ``a`` and ``b`` of ``table``)."""
    x = _cols(table, [a, b], quantities).to_numpy()
    return float(np.nanmax(np.abs(x[0] / x[1] - 1.0)))


def best_margin(table: pd.DataFrame, name: str, quantities, exclude=("CIRIS",)) -> float:
    """Smallest ratio (best of the other filters) / ``name`` over ``quantities`` (>= 1: best in all)."""
    others = [n for n in table.index if n != name and n not in exclude]
    if not others:
        raise ValueError(f"no other filter to compare {name!r} with")
    x = _cols(table, [name], quantities).to_numpy()[0]
    o = _cols(table, others, quantities).to_numpy()
    return float(np.nanmin(np.nanmin(o, axis=0) / x))


def with_ciris(table: pd.DataFrame) -> pd.DataFrame:
    """``table`` (columns :data:`QUANTITIES`) with the thesis' CIRIS specification row added."""
    if "CIRIS" in table.index:
        return table
    ciris = load_thesis_table().loc[["CIRIS"], list(QUANTITIES)].astype(float)
    return pd.concat([ciris, table[list(QUANTITIES)].astype(float)])


def evaluate_claim(claim, table: pd.DataFrame, seconds=None) -> tuple[float, bool | None]:
    """Test one claim (a row of :func:`load_claims`) on a table.

    Parameters
    ----------
    claim : mapping
        ``check``, ``filters``, ``reference``, ``quantities``, ``threshold``.
    table : DataFrame
        Chapter V table (CIRIS added by :func:`with_ciris`).
    seconds : mapping filter -> float, optional
        Monte Carlo wall times, for ``faster_than``.

    Returns
    -------
    value : float
        The measured statistic (NaN when it cannot be computed).
    holds : bool or None
        Whether the claim holds at its threshold; None for judgment claims or missing data.
    """
    check = claim["check"]
    if check == "judgment":
        return float("nan"), None
    if check not in CHECKS:
        raise ValueError(f"unknown check {check!r}")
    thr = float(claim["threshold"])
    f, r = _split(claim["filters"]), _split(claim["reference"])
    if check == "faster_than":
        if seconds is None or any(n not in seconds for n in f + r):
            return float("nan"), None
        value = min(float(seconds[b]) / float(seconds[a]) for a in f for b in r)
        return value, bool(value >= thr)
    table = with_ciris(table)
    if any(n not in table.index for n in f + r):
        return float("nan"), None
    q = QUANTITY_GROUPS[claim["quantities"]]
    if check == "better_than":
        value = accuracy_factor(table, f, r, q)
        return value, bool(value >= thr)
    if check == "alike":
        value = max(max_relative_difference(table, a, b, q) for a in f for b in r)
        return value, bool(value <= thr)
    value = best_margin(table, f[0], q)  # "best"
    return value, bool(value >= thr)


def claim_verdicts(ours: pd.DataFrame, seconds=None, thesis_seconds=None) -> pd.DataFrame:
    """Every Chapter VI claim tested on our table and on the thesis' own table.

    Parameters
    ----------
    ours : DataFrame
        :func:`our_table` (its ``seconds`` column is used for ``faster_than`` unless given).
    seconds, thesis_seconds : mapping filter -> float, optional
        Wall times behind our rows and the thesis' (section 5.2.1: 8 days for 128-NRS ...).

    Returns
    -------
    DataFrame
        Indexed by claim id: section, claim, check, threshold, ``ours`` and ``ours_holds``,
        ``thesis`` and ``thesis_holds`` (the thesis' own numbers), and ``verdict``:
        "reproduced" / "not reproduced" for computed checks, "" for judgment claims (written
        in the notebook from the evidence).
    """
    if seconds is None and "seconds" in ours.columns:
        seconds = ours["seconds"].to_dict()
    thesis = load_thesis_table()[list(QUANTITIES)].astype(float)
    rows = []
    for cid, c in load_claims().iterrows():
        v, h = evaluate_claim(c, ours, seconds)
        tv, th = evaluate_claim(c, thesis, thesis_seconds)
        verdict = "" if h is None else ("reproduced" if h else "not reproduced")
        rows.append({"claim_id": cid, "section": c["section"], "claim": c["claim"], "check": c["check"],
                     "threshold": c["threshold"], "ours": v, "ours_holds": h, "thesis": tv,
                     "thesis_holds": th, "verdict": verdict})
    return pd.DataFrame(rows).set_index("claim_id")


def describe_claim(row) -> str:
    """One line of evidence for a row of :func:`claim_verdicts` (ours and the thesis' own value)."""
    check, thr = row["check"], row["threshold"]
    if check == "judgment":
        return ""
    if not np.isfinite(row["ours"]):
        return "not computable from the results at hand"
    def value(v: float) -> str:
        if check == "alike":
            return f"{100 * v:.0f} %"
        return f"{v:.3g}\u00d7" if check == "faster_than" else f"{v:.3g}"

    what = {
        "better_than": f"smallest accuracy ratio {value(row['ours'])} (needs \u2265 {thr})",
        "alike": f"largest relative difference {value(row['ours'])} (needs \u2264 {100 * float(thr):.0f} %)",
        "best": f"runner-up / this filter, smallest of the quantities {value(row['ours'])} (needs \u2265 1)",
        "faster_than": f"speed-up {value(row['ours'])} (needs \u2265 {thr}\u00d7)",
    }[check]
    th = row["thesis"]
    if np.isfinite(th):
        ok = "holds" if row["thesis_holds"] else "fails"
        what += f"; thesis' own table: {value(th)} ({ok})"
    return what


# ---------------------------------------------------------------------------
# The verdicts for readers: the Chapter VI table and the findings that open the book
# ---------------------------------------------------------------------------
#: Where the evidence of a judgment claim is (page, anchor, link text); computed claims point at
#: the results table in which their filters first all appear (:func:`claim_evidence`).
JUDGMENT_EVIDENCE = {
    "C02": ("executed/appendix_c_ins_comparison", "", "Appendix C"),
    "C04": ("executed/05a_precision", "", "the precision study"),
    "C17": ("executed/05_results", "table-5-8", "Table 5.8"),
}


def claim_evidence(cid: str, claim) -> tuple[str, str, str] | None:
    """(page, anchor, link text) of the evidence of a claim (a row of :func:`load_claims` or
    :func:`claim_verdicts`); None when the book has none (C08, untested)."""
    if cid in JUDGMENT_EVIDENCE:
        return JUDGMENT_EVIDENCE[cid]
    if claim["check"] == "judgment":
        return None
    if claim["check"] == "faster_than":
        return ("executed/05_results", "table-results-time", "the run times")
    if claim["check"] == "best":  # against every other filter: the summary table
        return ("executed/05_results", "table-5-8", "Table 5.8")
    first = load_thesis_table(printed=True)["first_table"]
    spec = load_claims().loc[cid] if cid in load_claims().index else claim
    names = [n for n in _split(spec.get("filters", "")) + _split(spec.get("reference", "")) if n != "CIRIS"]
    table = max((first[n] for n in names), key=float) if names else "5.8"
    return ("executed/05_results", f"table-{table.replace('.', '-')}", f"Table {table}")


def verdict_text(verdict: str) -> str:
    """A verdict as a MyST span the book colours: ``[not reproduced]{.verdict-not-reproduced}``."""
    if verdict not in VERDICTS:
        raise ValueError(f"unknown verdict {verdict!r} (known: {', '.join(VERDICTS)})")
    return f"[{verdict}]{{.verdict-{verdict.replace(' ', '-')}}}"


def final_verdicts(verdicts: pd.DataFrame, judged: dict) -> pd.Series:
    """Every claim's verdict: computed ones from ``verdicts``, judgment ones from ``judged``."""
    out = {}
    for cid, r in verdicts.iterrows():
        v = r["verdict"] if r["check"] != "judgment" else judged.get(cid, "")
        if v not in VERDICTS:
            raise ValueError(f"claim {cid}: no verdict (judged claims need one: {', '.join(VERDICTS)})")
        out[cid] = v
    return pd.Series(out, name="verdict")


def evidence_link(target: tuple[str, str, str] | None) -> str:
    """A MyST reference to (page, anchor, text) of :func:`claim_evidence` ("" for None)."""
    if target is None:
        return ""
    page, anchor, text = target
    if anchor and text.startswith(("Table ", "Figure ")):
        return f"{{numref}}`{anchor}`"
    if anchor:
        return f"{{ref}}`{text} <{anchor}>`"
    return f"{{doc}}`{text} </{page}>`"


def findings_html(verdicts: pd.DataFrame, judged: dict, runs: str, span: str) -> str:
    """The book's opening summary of the verdicts, as HTML for the root page (links from there).

    Parameters
    ----------
    verdicts : DataFrame
        :func:`claim_verdicts`.
    judged : dict
        Claim id -> verdict of the judgment claims.
    runs, span : str
        The run counts and the simulated span behind the verdicts, in words.
    """
    from html import escape

    final = final_verdicts(verdicts, judged)
    groups = {v: [c for c in final.index if final[c] == v] for v in VERDICTS}
    computed = [c for c in final.index if verdicts.loc[c, "check"] != "judgment"]
    held = [c for c in computed if final[c] == "reproduced"]

    def item(cid):
        claim = escape(str(verdicts.loc[cid, "claim"]))
        target = claim_evidence(cid, verdicts.loc[cid])
        link = ""
        if target is not None:
            page, anchor, text = target
            href = f"{page}.html" + (f"#{anchor}" if anchor else "")
            link = f' (<a href="{escape(href)}">{escape(text)}</a>)'
        return f"<li><b>{cid}</b> {claim}{link}</li>"

    parts = [f'<div class="enrs-findings"><p>The thesis draws {len(final)} conclusions in Chapter VI. '
             f"{len(computed)} of them can be tested on a table of results; on ours "
             f"({escape(runs)} over {escape(span)}) <b>{len(held)} of the {len(computed)} hold</b>. "
             'Every verdict, with its evidence, is in the <a href="executed/06_conclusions.html'
             '#table-conclusions-claims">claims table of Chapter VI</a>.</p>']
    titles = {"reproduced": "Reproduced", "not reproduced": "Not reproduced",
              "explained": "Not reproduced, and explained", "not tested": "Not tested here"}
    for v in VERDICTS:
        if groups[v]:
            parts.append(f'<p class="enrs-findings-head"><span class="verdict-{v.replace(" ", "-")}">'
                         f"{titles[v]}</span> ({len(groups[v])})</p><ul>"
                         + "".join(item(c) for c in groups[v]) + "</ul>")
    parts.append("</div>")
    return "".join(parts)
