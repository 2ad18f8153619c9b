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


def claim_verdicts(ours: pd.DataFrame, seconds=None, thesis_seconds=None,
                   exact: pd.DataFrame | None = None) -> pd.DataFrame:
    """Every Chapter VI claim tested on our table, on the exact values and on the thesis' own table.

    Parameters
    ----------
    ours : DataFrame
        :func:`our_table` (its ``seconds`` column is used for ``faster_than`` unless given).
    seconds, thesis_seconds : mapping filter -> float, optional
        Wall times behind our rows and the thesis' (section 5.2.1: 8 days for 128-NRS ...).
    exact : DataFrame, optional
        The exact (covariance-analysis) table, :func:`enrs.report.budget.exact_table`. Claims on
        the tables are then judged on it (no sampling noise); the speed claim keeps the Monte
        Carlo wall times.

    Returns
    -------
    DataFrame
        Indexed by claim id: section, claim, check, filters, reference, quantities, threshold,
        ``ours`` and ``ours_holds`` (the
        Monte Carlo table), ``exact`` and ``exact_holds`` (NaN / None without ``exact``),
        ``thesis`` and ``thesis_holds`` (the thesis' own numbers), ``mc_verdict`` (on ours) and
        ``verdict``: on the exact values where they give one, else on ours; "reproduced" / "not
        reproduced" for computed checks, "" for judgment claims (written in the notebook from
        the evidence).
    """
    if seconds is None and "seconds" in ours.columns:
        seconds = ours["seconds"].to_dict()
    thesis = load_thesis_table()[list(QUANTITIES)].astype(float)
    exact_q = None if exact is None else exact[list(QUANTITIES)].astype(float)
    rows = []
    for cid, c in load_claims().iterrows():
        v, h = evaluate_claim(c, ours, seconds)
        tv, th = evaluate_claim(c, thesis, thesis_seconds)
        ev, eh = (float("nan"), None) if exact_q is None else evaluate_claim(c, exact_q)
        mc = "" if h is None else ("reproduced" if h else "not reproduced")
        final = mc if eh is None else ("reproduced" if eh else "not reproduced")
        rows.append({"claim_id": cid, "section": c["section"], "claim": c["claim"], "check": c["check"],
                     "filters": c["filters"], "reference": c["reference"], "quantities": c["quantities"],
                     "threshold": c["threshold"], "ours": v, "ours_holds": h, "exact": ev, "exact_holds": eh,
                     "thesis": tv, "thesis_holds": th, "mc_verdict": mc, "verdict": final})
    return pd.DataFrame(rows).set_index("claim_id")


def binding_entry(claim, table: pd.DataFrame) -> dict | None:
    """The table entry that decides a computed claim: where its statistic is attained.

    ``better_than``: the (filter, reference, quantity) of the smallest ratio reference / filter;
    ``alike``: the pair and quantity of the largest relative difference; ``best``: the runner-up
    and quantity of the smallest margin. Returns a dict with ``filter`` (the claim's filter whose
    entry is judged), ``other`` (the filter or CIRIS it is compared with), ``quantity`` and
    ``value`` (the statistic, as :func:`evaluate_claim` gives it); None for judgment and speed
    claims or when a row is missing.
    """
    check = claim["check"]
    if check not in ("better_than", "alike", "best"):
        return None
    table = with_ciris(table)
    f, r = _split(claim["filters"]), _split(claim["reference"])
    if any(n not in table.index for n in f + r):
        return None
    q = list(QUANTITY_GROUPS[claim["quantities"]])
    best = None
    if check == "best":
        others = [n for n in table.index if n != f[0] and n != "CIRIS"]
        x = table.loc[f[0], q].astype(float)
        for o in others:
            for col in q:
                val = float(table.loc[o, col]) / float(x[col])
                if best is None or val < best["value"]:
                    best = {"filter": f[0], "other": o, "quantity": col, "value": val}
        return best
    for a in f:
        for b in r:
            for col in q:
                ta, tb = float(table.loc[a, col]), float(table.loc[b, col])
                if check == "better_than":
                    val = tb / ta
                    better = best is None or val < best["value"]
                else:
                    val = abs(ta / tb - 1.0)
                    better = best is None or val > best["value"]
                if better:
                    best = {"filter": a, "other": b, "quantity": col, "value": val}
    return best


def claim_explanation(claim, exact: pd.DataFrame, budgets: dict, ours: pd.DataFrame | None = None) -> str:
    """Why a computed claim fails on the exact values, in numbers from the error budget.

    Names the deciding entry (:func:`binding_entry` on ``exact``), its exact value against the
    thesis' and its largest error sources (:func:`enrs.report.budget.budget_cause`); for an
    ``alike`` claim, the source whose part differs most between the two filters. "" when the
    claim holds on the exact values or is not a table claim. A claim that fails on the Monte Carlo
    table (``ours``) but holds on the exact one is said to be a sampling miss.

    Parameters
    ----------
    claim : mapping
        A row of :func:`claim_verdicts` or :func:`load_claims`.
    exact : DataFrame
        :func:`enrs.report.budget.exact_table`.
    budgets : mapping filter -> CovarianceResult
        The covariance analyses with budget (:func:`enrs.report.budget.thesis_covariance`).
    ours : DataFrame, optional
        The Monte Carlo table (for the sampling remark).
    """
    from enrs.report.budget import budget_cause, budget_values, source_label
    from enrs.report.display import fmt_num
    from enrs.report.quantities import QUANTITY_NAMES, QUANTITY_UNITS

    check = claim["check"]
    if check == "faster_than" and ours is not None and "seconds" in ours.columns:
        v, h = evaluate_claim(claim, ours, ours["seconds"].to_dict())
        if h is False:
            f, r = _split(claim["filters"]), _split(claim["reference"])
            times = ", ".join(f"{n} {float(ours.loc[n, 'seconds']):.0f} s" for n in f + r)
            need = float(claim["threshold"])
            return (f"speed-up {v:.3g}\u00d7 (needs \u2265 {need:g}\u00d7): Monte Carlo wall times of this "
                    f"build, {times}; a question of run time, not of an error source")
        return ""
    if check not in ("better_than", "alike", "best"):
        return ""
    ev, eh = evaluate_claim(claim, exact[list(QUANTITIES)].astype(float))
    if eh is None:
        return ""
    thr = float(claim["threshold"])
    if eh:
        if ours is not None:
            _, oh = evaluate_claim(claim, ours)
            if oh is False:
                ov = evaluate_claim(claim, ours)[0]
                return (f"holds on the exact values ({ev:.3g} against {ov:.3g} on the Monte Carlo table): "
                        "the Monte Carlo miss is sampling noise")
        return ""
    b = binding_entry(claim, exact)
    thesis = load_thesis_table()
    a, o, q = b["filter"], b["other"], b["quantity"]
    unit = QUANTITY_UNITS[q]
    ta = float(thesis.loc[a, q])
    cause = budget_cause(budgets[a], a, q, ta) if a in budgets else ""
    ref = "the CIRIS specification" if o == "CIRIS" else o
    ov = float(with_ciris(exact[list(QUANTITIES)].astype(float)).loc[o, q])
    qname = QUANTITY_NAMES[q].lower()
    if check == "better_than":
        head = f"{ref} / {a} in {qname} = {b['value']:.3g} (needs \u2265 {thr:g})"
    elif check == "best":
        head = f"{o} beats it in {qname}: {fmt_num(ov, 3)} {unit}, {b['value']:.3g} times {a}'s"
    else:
        head = f"{a} / {o} differ by {100 * b['value']:.0f} % (needs \u2264 {100 * thr:.0f} %)"
        if a in budgets and o in budgets:
            pa = budget_values(budgets[a]).loc[q].drop("total")
            po = budget_values(budgets[o]).loc[q].drop("total")
            diff = pa.sub(po, fill_value=0.0)
            src = diff.abs().idxmax()
            return (f"{head} in {QUANTITY_NAMES[q].lower()}: the largest difference is {source_label(src)} "
                    f"({fmt_num(pa.get(src, 0.0), 2)} against "
                    f"{fmt_num(po.get(src, 0.0), 2)} {unit}); " + cause)
    return f"{head}; {cause}"


def describe_claim(row) -> str:
    """One line of evidence for a row of :func:`claim_verdicts` (ours, exact, the thesis' own)."""
    check, thr = row["check"], row["threshold"]
    if check == "judgment":
        return ""
    if not np.isfinite(row["ours"]):
        return "not computable from the results at hand"
    def value(v: float) -> str:
        if check == "alike":
            return f"{100 * v:.0f} %"
        return f"{v:.3g}\u00d7" if check == "faster_than" else f"{v:.3g}"

    ex = row.get("exact", float("nan")) if hasattr(row, "get") else float("nan")
    exact = f", exact {value(ex)}" if ex is not None and np.isfinite(ex) else ""
    what = {
        "better_than": f"smallest accuracy ratio {value(row['ours'])}{exact} (needs \u2265 {thr})",
        "alike": (f"largest relative difference {value(row['ours'])}{exact} "
                  f"(needs \u2264 {100 * float(thr):.0f} %)"),
        "best": (f"runner-up / this filter, smallest of the quantities {value(row['ours'])}{exact} "
                 "(needs \u2265 1)"),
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


def findings_counts(verdicts: pd.DataFrame, judged: dict) -> dict:
    """The numbers of the findings summary, all from the final verdicts (so they agree):

    ``claims`` (all), ``computed`` (tested on a table), ``judged`` (judgment claims with a verdict
    of reproduced, not reproduced or explained), ``tested`` (= computed + judged), ``held`` (final
    verdict "reproduced", whether computed or judged) and one count per verdict of :data:`VERDICTS`.
    """
    final = final_verdicts(verdicts, judged)
    computed = [c for c in final.index if verdicts.loc[c, "check"] != "judgment"]
    tested = [c for c in final.index if final[c] != "not tested"]
    out = {"claims": len(final), "computed": len(computed), "judged": len(tested) - len(computed),
           "tested": len(tested), "held": int((final == "reproduced").sum())}
    out.update({v: int((final == v).sum()) for v in VERDICTS})
    return out


def findings_html(verdicts: pd.DataFrame, judged: dict, runs: str, span: str, basis: str = "") -> str:
    """The book's opening summary of the verdicts, as HTML for the root page (links from there).

    Parameters
    ----------
    verdicts : DataFrame
        :func:`claim_verdicts`.
    judged : dict
        Claim id -> verdict of the judgment claims.
    runs, span : str
        The run counts and the simulated span behind the verdicts, in words.
    basis : str
        What the table verdicts are judged on, in words (e.g. "the exact values of covariance
        analysis"); "" for ours.

    Every count is of the final verdicts (:func:`findings_counts`): the "hold" number is the
    number under "Reproduced", judgment claims included.
    """
    from html import escape

    final = final_verdicts(verdicts, judged)
    groups = {v: [c for c in final.index if final[c] == v] for v in VERDICTS}
    n = findings_counts(verdicts, judged)

    def item(cid):
        claim = escape(str(verdicts.loc[cid, "claim"]))
        target = claim_evidence(cid, verdicts.loc[cid])
        link = ""
        if target is not None:
            page, anchor, text = target
            href = f"{page}.html" + (f"#{anchor}" if anchor else "")
            link = f' (<a href="{escape(href)}">{escape(text)}</a>)'
        return f"<li><b>{cid}</b> {claim}{link}</li>"

    on = f"ours: {escape(runs)} over {escape(span)}" + (f", judged on {escape(basis)}" if basis else "")
    parts = [f'<div class="enrs-findings"><p>The thesis draws {n["claims"]} conclusions in Chapter VI. '
             f"{n['tested']} of them get a verdict here: {n['computed']} are tested on a table of results, "
             f"({on}), and {n['judged']} are judged from other evidence. "
             f"<b>{n['held']} of the {n['tested']} hold</b>. "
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


def with_study_verdict(verdicts: pd.DataFrame, cid: str, verdict: str) -> pd.DataFrame:
    """``verdicts`` with table claim ``cid`` judged by a study of its own (e.g. C14, the anomaly study).

    A study can only explain a failure: a table claim that is not reproduced may become
    ``"explained"``; a study's ``"not reproduced"`` leaves the table verdict as it is. Anything else
    (a study that would turn a failing claim into a reproduced one, or overrule a reproduced one) is
    refused, so the verdict never contradicts the table.
    """
    if cid not in verdicts.index:
        raise ValueError(f"unknown claim {cid!r}")
    current = verdicts.loc[cid, "verdict"]
    if verdict not in VERDICTS:
        raise ValueError(f"claim {cid}: unknown verdict {verdict!r} (known: {', '.join(VERDICTS)})")
    if verdict == "not reproduced" or verdict == current:
        return verdicts
    if not (verdict == "explained" and current == "not reproduced"):
        raise ValueError(f"claim {cid}: a study cannot turn the table's {current!r} into {verdict!r}")
    out = verdicts.copy()
    out.loc[cid, "verdict"] = verdict
    return out


def claims_table(verdicts: pd.DataFrame, judged: dict, exact: pd.DataFrame | None = None,
                 budgets: dict | None = None, ours: pd.DataFrame | None = None,
                 judged_evidence: dict | None = None, judged_why: dict | None = None,
                 study_why: dict | None = None) -> pd.DataFrame:
    """The Chapter VI claims table for readers: claim, evidence, verdicts, why not reproduced.

    Parameters
    ----------
    verdicts : DataFrame
        :func:`claim_verdicts` (with ``exact`` given there, the verdict is the exact one).
    judged : dict
        Claim id -> verdict of the judgment claims.
    exact, budgets, ours
        The exact table, the covariance analyses with budget and our Monte Carlo table, for
        :func:`claim_explanation` (no explanation column without ``exact`` and ``budgets``).
    judged_evidence, judged_why : dict, optional
        Claim id -> evidence text / explanation of a judgment claim (default "the evidence above").
    study_why : dict, optional
        Claim id -> MyST explanation of a table claim from a study of its own (C14: the
        velocity-aiding study), shown instead of the error-budget explanation.

    Returns
    -------
    DataFrame of MyST cells indexed by claim: Section, The thesis says, Evidence, Verdict (exact and
    Monte Carlo for the table claims), and "Why not reproduced (error budget)".
    """
    from enrs.report.display import MyST, md_escape

    final = final_verdicts(verdicts, judged)
    judged_evidence, judged_why = dict(judged_evidence or {}), dict(judged_why or {})
    rows = []
    for cid, r in verdicts.iterrows():
        why = ""
        if r["check"] != "judgment":
            evidence = md_escape(describe_claim(r))
            both = exact is not None and r["check"] != "faster_than"
            verdict = (f"exact: {verdict_text(final[cid])}\\\nMonte Carlo: {verdict_text(r['mc_verdict'])}"
                       if both else verdict_text(final[cid]))
            if study_why and cid in study_why:
                why = MyST(study_why[cid])
            elif exact is not None and budgets is not None:
                why = claim_explanation(r, exact, budgets, ours)
        else:
            evidence = "judgment: " + judged_evidence.get(cid, "the evidence above")
            verdict = verdict_text(final[cid])
            if final[cid] == "not reproduced":
                why = judged_why.get(cid, "")
        link = evidence_link(claim_evidence(cid, r))
        row = {"Claim": cid, "Section": r["section"], "The thesis says": r["claim"],
               "Evidence": MyST(evidence + (f" ({link})" if link else "")), "Verdict": MyST(verdict)}
        if exact is not None and budgets is not None:
            row["Why not reproduced (error budget)"] = why if isinstance(why, MyST) else md_escape(why)
        rows.append(row)
    return pd.DataFrame(rows).set_index("Claim")


def exact_flips_text(verdicts: pd.DataFrame) -> str:
    """A sentence on the table claims whose verdict on the exact values differs from the Monte Carlo one."""
    from enrs.report.display import fmt_num

    comp = verdicts[(verdicts["check"] != "judgment") & verdicts["exact_holds"].notna()]
    flips = comp[comp["verdict"] != comp["mc_verdict"]]
    if comp.empty:
        return "No claim was judged on exact values."
    if flips.empty:
        return (f"On the exact values every one of the {len(comp)} table claims gets the verdict of "
                "the Monte Carlo table.")
    parts = [f"{cid} ({r['mc_verdict']} on the Monte Carlo table at {fmt_num(r['ours'], 3)}, {r['verdict']} "
             f"on the exact value {fmt_num(r['exact'], 3)}, threshold {r['threshold']})"
             for cid, r in flips.iterrows()]
    return (f"On the exact values {len(flips)} of the {len(comp)} table claims change verdict: "
            + "; ".join(parts) + ". The Monte Carlo value carries the sampling noise of its runs, the exact "
            "one none, so the exact one decides.")
