"""The chapter "The velocity-aiding anomaly": its tables, figure and the rewritten Chapter VI texts.

Everything computed lives in :mod:`enrs.study.anomaly`; the functions here arrange an
:class:`~enrs.study.anomaly.AnomalyResult` for the reader (:mod:`enrs.report.display` conventions)
and write, from the same result, the verdict of claim C14 and the recommendation 6.2.1 that the
conclusions chapter shows (:func:`c14_verdict`, :func:`recommendation_621`).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from enrs.study import anomaly as A

__all__ = [
    "CHAPTER",
    "chapter_link",
    "hypotheses_table",
    "pattern_display",
    "fix_display",
    "sampling_display",
    "signature_display",
    "monte_carlo_display",
    "closest_text",
    "ratio_figure",
    "c14_verdict",
    "recommendation_621",
]

#: The chapter's page in the book (for links from other pages).
CHAPTER = "executed/08_anomaly"

_FAMILY = {"DGPS": "22-DGPS-1 / -P", "CIRIS": "46-CIRIS-1 / -P", "ENRS": "48-ENRS / -P"}
_AIDED = {"DGPS": "22-DGPS-1", "CIRIS": "46-CIRIS-1", "ENRS": "48-ENRS"}
_QTY = {"latitude": "Latitude", "longitude": "Longitude", "altitude": "Altitude",
        "east_velocity": "East vel.", "north_velocity": "North vel.", "up_velocity": "Up vel."}


def chapter_link(text: str = "The velocity-aiding anomaly") -> str:
    """A MyST link to the chapter."""
    return f"{{doc}}`{text} </{CHAPTER}>`"


def _ratio(x: float) -> str:
    """A ratio with three significant figures, or its order of magnitude when the filter diverged."""
    from enrs.report.display import fmt_num

    if not np.isfinite(x):
        return ""
    if x >= 100:
        return f"{x:.0e}".replace("e+0", "e").replace("e+", "e") + " (diverges)"
    return fmt_num(x, 3)


def hypotheses_table() -> pd.DataFrame:
    """The hypotheses: the issue's item, a title and what each changes (truth or filter)."""
    rows = {h.key: {"Item": h.letter or "-", "Hypothesis": h.title, "What it changes": h.changes,
                    "Analysis": "exact" if h.exact else "Monte Carlo"}
            for h in A.HYPOTHESES.values()}
    t = pd.DataFrame(rows).T
    t.index.name = "Key"
    return t


def pattern_display(result: A.AnomalyResult) -> pd.DataFrame:
    """Velocity-aided / position-only ratios per hypothesis (thesis first) and the verdict on the pattern."""
    p = result.pattern
    rows = {}
    for h in p.index:
        r = p.loc[h]
        row = {f"{fam} position": _ratio(r[f"{fam}_position"]) for fam in A.PAIRS}
        row.update({f"{fam} velocity": _ratio(r[f"{fam}_velocity"]) for fam in A.PAIRS})
        row["Reproduces"] = "yes" if bool(r["reproduces"]) else "no"
        sg = result.signature
        if sg is not None and h in sg.index:
            row["Signature E"] = _score(sg.loc[h, "explained"])
            row["Signature"] = "yes" if bool(sg.loc[h, "reproduces"]) else "no"
        rows[h] = row
    t = pd.DataFrame(rows).T
    t.index.name = "Hypothesis"
    return t


def _score(x: float) -> str:
    """A signature score with two decimals; '< -99' for a diverged or far-off hypothesis."""
    if not np.isfinite(x) or x < -99:
        return "< -99"
    return f"{x:.2f}"


def signature_display(signature: pd.DataFrame) -> pd.DataFrame:
    """:func:`enrs.study.anomaly.signature_table` for the reader (E, cosine, rms log distance per family)."""
    rows = {}
    for h, r in signature.iterrows():
        row = {"E (explained)": _score(r["explained"]),
               "Cosine": "" if not np.isfinite(r["cosine"]) else f"{r['cosine']:.2f}",
               "rms log distance": "" if not np.isfinite(r["rms_log"]) else f"{r['rms_log']:.2f}"}
        row.update({f"{fam} rms": "" if not np.isfinite(r[f"{fam}_rms"]) else f"{r[f'{fam}_rms']:.2f}"
                    for fam in A.PAIRS})
        row["Reproduces"] = "yes" if bool(r["reproduces"]) else "no"
        rows[h] = row
    t = pd.DataFrame(rows).T
    t.index.name = "Hypothesis"
    return t


def monte_carlo_display(mc: pd.DataFrame, signature: pd.DataFrame | None = None) -> pd.DataFrame:
    """The Monte Carlo ratios and intervals (:func:`enrs.study.anomaly.monte_carlo_table`), thesis first.

    Each cell: the ratio and its interval; a star where the thesis' ratio lies outside the interval.
    """
    rows = {"thesis": {f"{fam} {w}": _ratio(A.THESIS_RATIOS[fam][i]) for fam in A.PAIRS
                       for i, w in enumerate(("position", "velocity"))}}
    for h, r in mc.iterrows():
        row = {}
        for fam in A.PAIRS:
            for i, w in enumerate(("position", "velocity")):
                lo, hi = r[f"{fam}_{w}_low"], r[f"{fam}_{w}_high"]
                out = "" if lo <= A.THESIS_RATIOS[fam][i] <= hi else " *"
                row[f"{fam} {w}"] = f"{_ratio(r[f'{fam}_{w}'])} ({_ratio(lo)}-{_ratio(hi)}){out}"
        if signature is not None and h in signature.index:
            row["Signature E"] = _score(signature.loc[h, "explained"])
        rows[h] = row
    t = pd.DataFrame(rows).T
    t.index.name = "Hypothesis"
    return t


def _why_not(h: str, pos: dict, sig_e: float | None) -> str:
    """Why the hypothesis ``h`` with position ratios ``pos`` {family: ratio} misses the thesis' pattern."""
    miss = []
    for fam, (lo, hi) in A.PATTERN.items():
        r = pos[fam]
        if not np.isfinite(r) or not lo <= r <= hi:
            side = "above" if np.isfinite(r) and r > hi else "below"
            miss.append(f"{fam} {r:.3f} {side} [{lo:.2f}, {hi:.2f}]" if np.isfinite(r) else f"{fam} diverges")
    if np.isfinite(pos["ENRS"]) and np.isfinite(pos["DGPS"]) and pos["ENRS"] <= pos["DGPS"]:
        miss.append(f"DGPS ({_ratio(pos['DGPS'])}) hurt at least as much as ENRS ({_ratio(pos['ENRS'])})")
    txt = "; ".join(miss) if miss else "its position ratios follow the pattern"
    if sig_e is not None:
        txt += f"; signature E = {_score(sig_e)}"
    return txt


def closest_text(result: A.AnomalyResult, mc: pd.DataFrame | None = None, n: int = 3) -> str:
    """The hypotheses nearest the thesis, each with why it fails (MyST: a headline and bullets, computed).

    Two rankings over the exact analyses and the Monte Carlo-only hypotheses (from ``mc``, the
    :func:`enrs.study.anomaly.monte_carlo_table` ratios): the ``n`` nearest the thesis' signature
    (largest E) and the ``n`` nearest its 48-ENRS position ratio (the anomaly proper), the second
    list without those of the first.
    """
    cand = {}
    sg = result.signature
    if sg is not None:
        for h in sg.index:
            if h in ("thesis", "baseline"):
                continue
            cand[h] = (float(sg.loc[h, "explained"]), {f: float(result.pattern.loc[h, f"{f}_position"])
                                                       for f in A.PAIRS}, "exact")
    if mc is not None:
        msig = A.signature_table(_mc_sigma(mc))
        for h in mc.index:
            if h in cand or h == "baseline":
                continue
            pos = {f: float(mc.loc[h, f"{f}_position"]) for f in A.PAIRS}
            cand[h] = (float(msig.loc[h, "explained"]), pos, "Monte Carlo")
    by_sig = sorted(cand, key=lambda h: -cand[h][0] if np.isfinite(cand[h][0]) else np.inf)[:n]
    enrs = A.THESIS_RATIOS["ENRS"][0]

    def enrs_gap(h):
        r = cand[h][1]["ENRS"]
        return abs(np.log(r / enrs)) if np.isfinite(r) and r > 0 else np.inf

    by_enrs = [h for h in sorted(cand, key=enrs_gap) if h not in by_sig][:n]
    both = [h for h, (e, pos, _) in cand.items() if e >= A.SIGNATURE_MIN_EXPLAINED and A.judge_pattern(pos)]
    lines = [("**" + ", ".join(both) + " reproduce" + ("s" if len(both) == 1 else "")
              + " the thesis' pattern and its signature.**") if both else
             f"**No hypothesis of the {len(cand)} tried reproduces the thesis' pattern or its "
             "signature.**", ""]

    def bullet(h):
        e, pos, how = cand[h]
        ok = e >= A.SIGNATURE_MIN_EXPLAINED and A.judge_pattern(pos)
        ratios = ", ".join(f"{f} {_ratio(pos[f])}" for f in A.PAIRS)
        return (f"* **{h}** ({A.HYPOTHESES[h].title}; {how}): position ratios {ratios}; "
                + ("reproduces the thesis' pattern and signature." if ok
                   else "fails: " + _why_not(h, pos, e) + "."))

    lines.append("Nearest the thesis' signature (largest E):")
    lines += [""] + [bullet(h) for h in by_sig]
    if by_enrs:
        lines += ["", f"Nearest the thesis' 48-ENRS position ratio ({enrs:.2f}):", ""]
        lines += [bullet(h) for h in by_enrs]
    return "\n".join(lines)


def _mc_sigma(mc: pd.DataFrame) -> pd.DataFrame:
    """A sigma frame with the Monte Carlo table's per-quantity ratios (position-only filters at 1)."""
    rows = {}
    for h, r in mc.iterrows():
        for fam, (p, v) in A.PAIRS.items():
            rows[(h, p)] = pd.Series(1.0, index=list(A.QUANTITIES))
            rows[(h, v)] = pd.Series([r[f"{fam}_{q}"] for q in A.QUANTITIES], index=list(A.QUANTITIES))
    df = pd.DataFrame(rows).T
    df.index = pd.MultiIndex.from_tuples(df.index, names=["hypothesis", "filter"])
    return df


def fix_display(result: A.AnomalyResult) -> pd.DataFrame:
    """Ratios per position and velocity quantity, with the thesis' (instantaneous) delta-range and the fix."""
    f = result.fix
    rows = {}
    for (h, fam, model), r in f.iterrows():
        key = f"{_FAMILY[fam]}, {h}, {model}"
        rows[key] = {_QTY[q]: _ratio(r[q]) for q in _QTY}
    t = pd.DataFrame(rows).T
    t.index.name = "Filters, hypothesis, delta-range model"
    return t


def sampling_display(table: pd.DataFrame) -> pd.DataFrame:
    """:func:`enrs.study.anomaly.sampling_table` for the reader."""
    rows = {}
    for fam, r in table.iterrows():
        rows[_FAMILY[fam]] = {"Thesis": _ratio(r["thesis"]), "Exact (ours)": _ratio(r["exact"]),
                              "Monte Carlo 5-95 %": f"{_ratio(r['low'])} - {_ratio(r['high'])}",
                              "Monte Carlo range": f"{_ratio(r['min'])} - {_ratio(r['max'])}",
                              "Thesis inside": "yes" if bool(r["inside"]) else "no"}
    t = pd.DataFrame(rows).T
    t.index.name = "Filters"
    return t


def ratio_figure(result: A.AnomalyResult):
    """Horizontal-position ratio per hypothesis and family (log scale), the thesis' ratios as lines."""
    import matplotlib.pyplot as plt

    p = result.pattern.drop(index="thesis")
    fams = list(A.PAIRS)
    colors = {"DGPS": "tab:blue", "CIRIS": "tab:green", "ENRS": "tab:red"}
    fig, ax = plt.subplots(figsize=(8.0, 3.4))
    x = np.arange(len(p.index))
    w = 0.26
    for i, fam in enumerate(fams):
        v = np.clip(p[f"{fam}_position"].to_numpy(float), 0.5, 20.0)
        ax.bar(x + (i - 1) * w, v, w, color=colors[fam], label=f"{_FAMILY[fam]} (ours)")
        ax.axhline(A.THESIS_RATIOS[fam][0], color=colors[fam], ls="--", lw=1.0)
    ax.plot([], [], color="0.3", ls="--", lw=1.0, label="the thesis' ratio (Tables 5.5-5.8)")
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_yscale("log")
    ax.set_ylim(0.5, 20.0)
    ax.set_xticks(x)
    ax.set_xticklabels(p.index, rotation=30, ha="right", fontsize=8)
    ax.set_ylabel("position ratio (aided / position-only)")
    ax.legend(fontsize=7, loc="upper left")
    ax.grid(True, which="both", axis="y", alpha=0.3)
    fig.tight_layout()
    return fig


def _family_ratio(result: A.AnomalyResult, hypothesis: str, fam: str, model: str, qs) -> float:
    f = result.fix.loc[(hypothesis, fam, model)]
    return float(np.mean([f[q] for q in qs]))


def c14_verdict(result: A.AnomalyResult) -> tuple[str, str]:
    """Claim C14 ("velocity aiding corrupts the 48-state ENRS") judged from the study.

    Returns
    -------
    verdict : str
        ``"explained"`` when a hypothesis reproduces the thesis' pattern (its mechanism named),
        else ``"not reproduced"`` (one of :data:`enrs.report.claims.VERDICTS`).
    text : str
        MyST text for Chapter VI, with the numbers and a link to the chapter.
    """
    p = result.pattern
    base = p.loc["baseline"]
    thesis = p.loc["thesis"]
    found = result.reproducing
    pos_fix = _family_ratio(result, "baseline", "ENRS", "delayed state", ("latitude", "longitude"))
    vel_fix = _family_ratio(result, "baseline", "ENRS", "delayed state", ("east_velocity", "north_velocity"))
    if found:
        titles = "; ".join(A.HYPOTHESES[h].title for h in found)
        return "explained", (
            f"Our 48-ENRS has {base['ENRS_position']:.2f} times the horizontal position error of 48-ENRS-P "
            f"(the thesis {thesis['ENRS_position']:.2f}); the thesis' pattern is reproduced by: {titles} "
            f"({chapter_link()}). With the delta-range as a delayed-state measurement the ratio is "
            f"{pos_fix:.2f} in position and {vel_fix:.2f} in velocity.")
    sig = _signatures(result)
    near_txt = f" Of the implementation errors tried, {sig}." if sig else ""
    return "not reproduced", (
        f"Our 48-ENRS has {base['ENRS_position']:.2f} times the horizontal position error of 48-ENRS-P "
        f"(the thesis {thesis['ENRS_position']:.2f}, exact covariance analysis), and none of the "
        f"{len(p.index) - 2} mechanisms tested exactly in {chapter_link()} reproduces the thesis' pattern "
        f"(48-ENRS about 30 % worse, 22-DGPS-1 slightly worse, 46-CIRIS-1 about equal)." + near_txt
        + f" With the delta-range modelled as a delayed-state measurement, velocity aiding helps 48-ENRS: "
        f"{pos_fix:.2f} of the position error and {vel_fix:.2f} of the velocity error of 48-ENRS-P.")


def finding_text(result: A.AnomalyResult) -> str:
    """The book's opening finding on the anomaly (MyST, one paragraph, computed, linking the chapter)."""
    p = result.pattern
    base, thesis = p.loc["baseline"], p.loc["thesis"]
    n = len(p.index) - 2
    pos_fix = _family_ratio(result, "baseline", "ENRS", "delayed state", ("latitude", "longitude"))
    helps = result.fix_helps("baseline")
    fams = [f for f, ok in helps.items() if ok]
    found = result.reproducing
    if found:
        head = ("**The velocity-aiding anomaly, explained.** "
                + "; ".join(A.HYPOTHESES[h].title for h in found) + " reproduces the thesis' pattern")
    else:
        head = ("**The velocity-aiding anomaly does not follow from the thesis' models.** None of the "
                f"{n} mechanisms tested reproduces its pattern")
    fix = (f"modelled as a delayed-state measurement, velocity aiding helps or is neutral in every "
           f"position and velocity quantity of {' and '.join(_AIDED[f] for f in fams)}"
           if fams else "the delayed-state model does not remove the degradation")
    return (f"{head}: implemented as printed, velocity aiding multiplies the 48-state ENRS horizontal "
            f"position error by {base['ENRS_position']:.2f} (the thesis: {thesis['ENRS_position']:.2f}); "
            f"{fix} (48-ENRS position {pos_fix:.2f}; {chapter_link()}).")


def recommendation_621(result: A.AnomalyResult) -> str:
    """Recommendation 6.2.1 rewritten from the study (MyST, with a link to the chapter)."""
    p = result.pattern
    a = p.loc["a_shared_noise"] if "a_shared_noise" in p.index else None
    helps = result.fix_helps("baseline")
    fams = ", ".join(_FAMILY[f] for f, ok in helps.items() if ok)
    up_inst = _family_ratio(result, "baseline", "DGPS", "instantaneous", ("up_velocity",))
    up_fix = _family_ratio(result, "baseline", "DGPS", "delayed state", ("up_velocity",))
    base = p.loc["baseline"]
    ratios = ", ".join(f"{base[f + '_position']:.2f} ({f})" for f in A.PAIRS)
    worse = [f for f in A.PAIRS if base[f"{f}_position"] > 1.01]
    head = ("**6.2.1 Velocity-aiding measurements** (rewritten from "
            f"{chapter_link('the velocity-aiding study')}).")
    if worse:
        head += (f" Implemented as printed, velocity aiding degrades the horizontal position of "
                 f"{', '.join(worse)} (aided / position-only: {ratios}).")
    else:
        head += (" The corruption the thesis saw is not a property of the models it describes: "
                 "implemented as printed, delta-range and range-rate do not degrade the horizontal position "
                 f"of any of the three filters (aided / position-only: {ratios}).")
    parts = [head]
    if a is not None:
        parts.append(
            f"Forming the truth delta-range from the same noisy pseudoranges the filter processes (the "
            f"thesis-defense hypothesis) changes the position ratios to {a['DGPS_position']:.2f} (DGPS), "
            f"{a['CIRIS_position']:.2f} (CIRIS) and {a['ENRS_position']:.2f} (ENRS): as Maybeck said, the "
            "correlation does not explain it.")
    if up_inst > 1.0:
        parts.append(
            "What the thesis' instantaneous delta-range model (eq. 4.19) does cost is vertical: it treats "
            "an average over the 10-s interval as a rate at its end, and 22-DGPS-1's up-velocity error is "
            f"{up_inst:.2f} times 22-DGPS-P's.")
    parts.append(
        "Modelled as a delayed-state measurement (the filter state augmented with the states at the "
        "previous epoch, $H_k x_k + J x_{k-1}$, Brown and Hwang), the 22-DGPS up-velocity ratio is "
        f"{up_fix:.2f}, and velocity aiding hurts no position or velocity quantity (by more than 1 %) of "
        f"{fams or 'no filter'}.")
    sig = _signatures(result)
    if sig:
        parts.append("Of the implementation errors tried, " + sig + ".")
    parts.append(
        "Recommendation: model delta-ranges as delayed-state measurements; delta-ranges formed from the "
        "same code measurements as the pseudoranges add little to them; and look for the thesis' 30 % in "
        "its implementation rather than in its models.")
    return " ".join(parts)


def _signatures(result: A.AnomalyResult) -> str:
    """Which error hypotheses reproduce which part of the pattern (computed, in words)."""
    p = result.pattern.drop(index=["thesis", "baseline"])
    out = []
    for h in p.index:
        ok = [fam for fam, (lo, hi) in A.PATTERN.items() if lo <= p.loc[h, f"{fam}_position"] <= hi]
        if "ENRS" in ok:
            miss = [f for f in A.PAIRS if f not in ok]
            miss_txt = ", ".join(f"{p.loc[h, f + '_position']:.2f}" for f in miss)
            out.append(f"'{A.HYPOTHESES[h].title}' ({h}) gives the thesis' ENRS ratio "
                       f"({p.loc[h, 'ENRS_position']:.2f})"
                       + (f" but not its {' or '.join(miss)} one ({miss_txt})" if miss else ""))
    return "; ".join(out)
