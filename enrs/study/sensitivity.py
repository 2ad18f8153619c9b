"""How much each reading matters (issue 14): every reading toggled alone from the baseline.

The baseline configurations (``configs/*.yaml``) follow the printed thesis wherever it is
self-consistent; every other reading is a named option, :data:`enrs.study.config.READINGS`.
This module toggles each alone, over every configuration it acts on, and measures the change of
the nine table quantities by covariance analysis (:mod:`enrs.engine.covariance_analysis`: exact,
no sampling, seconds per configuration), so that a change is the reading's and not the seed's.

* A **case** is a string: ``"baseline"``, ``"<reading>=<value>"`` (one reading toggled alone) or
  ``"old_baseline"`` (the readings the package used before issue 14, :data:`OLD_BASELINE`, all
  at once: the old numbers). :func:`case_config` applies it; a reading that does not act on a
  configuration leaves it unchanged (``affected`` False), so a sweep can run the Cartesian grid
  of configurations x cases (``sweeps/sensitivities.yaml``).
* A **table entry** follows the configuration's statistics readings (:func:`table_row`):
  the averaging window (``average_window``: ``t_start``) and the form of eq. D.2 (``d2_form``:
  for covariance analysis, :func:`enrs.engine.stats.expected_sigma_true` over the
  configuration's N runs).
* :func:`case_tables` gives one Chapter V table (filters x quantities) per case,
  :func:`effect_table` the relative change of every quantity per case and configuration, and
  :func:`verdict_changes` which Chapter VI verdicts a case flips (given the verdict function,
  ``enrs.report.claim_verdicts``, which this layer may not import).
* :func:`ins_agreement` answers item 5: at which gyro misalignment and compliance values the
  41-state INS follows the 93-state one within 1 % (Appendix C's free-inertial comparison), by
  the linearity of the covariance in the initial variances of those random constants.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from enrs.engine import stats
from enrs.study.config import READINGS, Config, load_config

__all__ = [
    "BASELINE",
    "OLD",
    "OLD_BASELINE",
    "THESIS_FILTERS",
    "QUANTITY_KEYS",
    "all_cases",
    "readings_table",
    "parse_case",
    "case_config",
    "cases",
    "table_row",
    "covariance_row",
    "case_tables",
    "effect_table",
    "baseline_change",
    "verdict_changes",
    "INSAgreement",
    "ins_agreement",
]

#: The case of the baseline configurations.
BASELINE = "baseline"
#: The case of the package's readings before issue 14.
OLD = "old_baseline"
#: The readings the package used before issue 14 (applied where they act): the atmospheric state as
#: a fraction of range with the filter Q replaced by the truth value, and the two level accelerometer
#: misalignments of the 41-state INS set to zero. Toggling both gives the old numbers exactly.
OLD_BASELINE: tuple[tuple[str, str], ...] = (
    ("rrs_atmosphere", "fraction"),
    ("ins41_accel_misalignment", "litton_frame"),
)
#: The twelve filters of Table 5.8 (the same order as ``enrs.report.THESIS_FILTERS``).
THESIS_FILTERS = ("128-NRS", "97-NRS", "69-NRS", "89-ENRS", "48-ENRS-P", "22-DGPS-P", "22-DGPS-1",
                  "22-DGPS-2", "46-CIRIS-P", "46-CIRIS-1", "46-CIRIS-2", "48-ENRS")
#: Column keys of a table row (latitude_ft, ..., azimuth_arcsec).
QUANTITY_KEYS: tuple[str, ...] = tuple(stats.TABLE_KEYS.values())


def all_cases(readings: Iterable[str] | None = None) -> tuple[str, ...]:
    """``"<reading>=<value>"`` for every non-baseline value of ``readings`` (default all), in order."""
    names = list(READINGS) if readings is None else list(readings)
    for n in names:
        if n not in READINGS:
            raise ValueError(f"unknown reading {n!r} (known: {', '.join(READINGS)})")
    return tuple(f"{n}={v}" for n in names for v in READINGS[n].alternatives)


def readings_table():
    """The readings as a table: one row per reading, its baseline, alternatives, scope, where, reason.

    Returns
    -------
    DataFrame
        Index reading name; columns ``baseline`` (value: meaning), ``alternatives`` (values:
        meanings, "; "-joined), ``scope``, ``acts on``, ``thesis``, ``reason``.
    """
    import pandas as pd

    rows = []
    for r in READINGS.values():
        rows.append({"reading": r.name, "baseline": f"{r.baseline}: {r.meaning(r.baseline)}",
                     "alternatives": "; ".join(f"{v}: {r.meaning(v)}" for v in r.alternatives),
                     "scope": r.scope, "acts on": r.applies_to, "thesis": r.where, "reason": r.reason})
    return pd.DataFrame(rows).set_index("reading")


def parse_case(case: str | None) -> tuple[tuple[str, str], ...]:
    """The (reading, value) pairs of a case string (``()`` for the baseline).

    Raises
    ------
    ValueError
        Unknown case, reading or value (one line).
    """
    if case is None or case == BASELINE:
        return ()
    if case == OLD:
        return OLD_BASELINE
    if not isinstance(case, str) or "=" not in case:
        raise ValueError(f"case must be {BASELINE!r}, {OLD!r} or 'reading=value', got {case!r}")
    name, value = (s.strip() for s in case.split("=", 1))
    r = READINGS.get(name)
    if r is None:
        raise ValueError(f"case {case!r}: unknown reading {name!r} (known: {', '.join(READINGS)})")
    if value not in r.value_names:
        raise ValueError(f"case {case!r}: unknown value {value!r} (known: {', '.join(r.value_names)})")
    return ((name, value),)


def case_config(cfg: str | Config, case: str | None) -> tuple[Config, bool]:
    """``cfg`` with the case's readings set where they act.

    Returns
    -------
    config : Config
    affected : bool
        Whether any of the case's readings acts on ``cfg`` (else ``config`` is ``cfg``).
    """
    cfg = load_config(cfg) if isinstance(cfg, str) else cfg
    affected = False
    for name, value in parse_case(case):
        if READINGS[name].applies(cfg) and cfg.reading(name) != value:
            cfg = cfg.with_reading(name, value)
            affected = True
    return cfg, affected


def cases(names: Sequence[str] | None = None, readings: Iterable[str] | None = None) -> list[tuple[str, str]]:
    """Every (configuration, case) a reading toggled alone acts on (the sweep's useful points)."""
    out = []
    for case in all_cases(readings):
        for n in names or THESIS_FILTERS:
            if case_config(n, case)[1]:
                out.append((n, case))
    return out


def table_row(result, cfg: Config) -> dict[str, float]:
    """The Chapter V table row of ``result`` reduced as ``cfg``'s statistics readings say.

    Parameters
    ----------
    result : CovarianceResult, its Dataset, or a Monte Carlo Dataset
        Covariance analysis (``mode = "covariance"``) or a Monte Carlo result
        (:func:`enrs.study.results.to_dataset`).
    cfg : Config
        Its readings ``average_window`` (``t_start``) and ``d2_form`` (``printed``) apply; for
        covariance analysis the D.2 form is the root of the expected square of the estimator over
        ``cfg.runs`` runs (:func:`enrs.engine.stats.expected_sigma_true`).
    """
    from enrs.engine import CovarianceResult

    st = cfg.statistics()
    is_cov = isinstance(result, CovarianceResult) or getattr(result, "attrs", {}).get("mode") == "covariance"
    if not is_cov:
        return stats.table_row(result, **st)
    res = result if isinstance(result, CovarianceResult) else CovarianceResult.from_dataset(result)
    s = stats.expected_sigma_true(res.q_sigma_true, res.q_mean_error, cfg.runs, printed=st["printed"])
    avg = stats.temporal_average(s, res.times, st["t_start"])
    return {stats.TABLE_KEYS.get(n, n): float(v) for n, v in zip(res.output_names, avg, strict=True)}


def covariance_row(cfg: Config, directory=None, store: bool = True) -> dict[str, float]:
    """The covariance-analysis table row of ``cfg`` (stored and reused by the results store).

    Statistics readings do not enter the store's key: a case that changes only them reuses
    the baseline's analysis.
    """
    if store:
        from enrs.study.results import load_or_run_covariance

        res, _ = load_or_run_covariance(cfg, directory=directory)
    else:
        from enrs.study.budget import run_config_covariance

        res = run_config_covariance(cfg)
    return table_row(res, cfg)


def case_tables(case_list: Sequence[str] = (BASELINE,), names: Sequence[str] | None = None,
                duration_s: float | None = None, directory=None, store: bool = True,
                workers: int = 1) -> dict:
    """One Chapter V table per case, by covariance analysis.

    Parameters
    ----------
    case_list : sequence of str
        Cases (:func:`parse_case`).
    names : sequence of str, optional
        Configurations (default the twelve of :data:`THESIS_FILTERS`).
    duration_s : float, optional
        Span analysed (s); None = the whole 2-hour profile.
    directory : path, optional
        Results store (default ``data/results``).
    store : bool
        Reuse and keep the analyses in the store (else compute them afresh, nothing written).
    workers : int
        Worker processes: the distinct analyses not yet stored run side by side, one to a
        worker (:func:`enrs.engine.parallel.side_by_side`); the numbers do not depend on it.

    Returns
    -------
    dict
        case -> DataFrame indexed by filter, columns :data:`QUANTITY_KEYS` plus ``affected``
        (bool: the case's readings act on that filter; otherwise its row is the baseline's).
    """
    import pandas as pd

    from enrs.engine.parallel import side_by_side

    names = tuple(names or THESIS_FILTERS)
    entries = []  # (case, filter, configuration, affected)
    for case in case_list:
        for n in names:
            base = load_config(n)
            if duration_s is not None:
                base = base.with_overrides(duration=float(duration_s))
            entries.append((case, n, *case_config(base, case)))
    if store:  # the analyses missing from the store, each once, side by side; then all loaded here
        from enrs.study.results import load_or_run_covariance_many

        done = load_or_run_covariance_many([e[2] for e in entries], workers=workers, directory=directory)
        rows = [table_row(res, cfg) for (res, _), (_, _, cfg, _) in zip(done, entries, strict=True)]
    else:
        rows = side_by_side(lambda cfg, _w: covariance_row(cfg, directory, False), [e[2] for e in entries],
                            workers)
    out = {}
    for case in case_list:
        mine = {n: {**row, "affected": bool(affected)}
                for (c, n, _, affected), row in zip(entries, rows, strict=True) if c == case}
        t = pd.DataFrame.from_dict(mine, orient="index")
        t.index.name = "filter"
        out[case] = t[list(QUANTITY_KEYS) + ["affected"]]
    return out


def effect_table(tables: dict, reference: str = BASELINE, relative: bool = True, affected_only: bool = True):
    """Change of every table quantity per case and filter, against the ``reference`` case.

    Parameters
    ----------
    tables : dict
        From :func:`case_tables` (must hold ``reference``).
    reference : str
        The case changes are measured against.
    relative : bool
        Percent change ``100 (case / reference - 1)``; else the difference in the quantity's unit.
    affected_only : bool
        Keep only the (case, filter) pairs the case acts on.

    Returns
    -------
    DataFrame
        MultiIndex (case, filter), columns :data:`QUANTITY_KEYS`.
    """
    import pandas as pd

    if reference not in tables:
        raise ValueError(f"no table for the reference case {reference!r}")
    ref = tables[reference][list(QUANTITY_KEYS)].astype(float)
    parts = []
    for case, t in tables.items():
        if case == reference:
            continue
        keep = t["affected"].astype(bool) if affected_only else np.ones(len(t), bool)
        x = t.loc[keep, list(QUANTITY_KEYS)].astype(float)
        r = ref.loc[x.index]
        d = 100.0 * (x / r - 1.0) if relative else x - r
        d.index = pd.MultiIndex.from_product([[case], d.index], names=["case", "filter"])
        parts.append(d)
    if not parts:
        return pd.DataFrame(columns=list(QUANTITY_KEYS))
    return pd.concat(parts)


def baseline_change(tables: dict, old: str = OLD, new: str = BASELINE, thesis=None):
    """The table quantities on the old and the new baseline side by side, with the change.

    Parameters
    ----------
    tables : dict
        From :func:`case_tables` (holding ``old`` and ``new``).
    old, new : str
        Cases.
    thesis : DataFrame, optional
        The thesis' table (filters x :data:`QUANTITY_KEYS`); adds a ``thesis`` column.

    Returns
    -------
    DataFrame
        MultiIndex (filter, quantity); columns ``thesis`` (if given), ``old``, ``new``,
        ``change_pct`` (100 (new / old - 1)).
    """
    import pandas as pd

    q = list(QUANTITY_KEYS)
    o = tables[old][q].astype(float).stack()
    n = tables[new][q].astype(float).stack()
    out = pd.DataFrame({"old": o, "new": n})
    out["change_pct"] = 100.0 * (out["new"] / out["old"] - 1.0)
    if thesis is not None:
        th = thesis.reindex(index=tables[new].index, columns=q).astype(float).stack()
        out.insert(0, "thesis", th.reindex(out.index))
    out.index.names = ["filter", "quantity"]
    return out


def verdict_changes(tables: dict, verdicts: Callable, reference: str = BASELINE):
    """Which Chapter VI verdicts each case flips.

    Parameters
    ----------
    tables : dict
        From :func:`case_tables`.
    verdicts : callable
        ``enrs.report.claim_verdicts``: a table (filters x quantities) -> DataFrame indexed by claim
        with columns ``verdict`` and ``ours`` (the measured statistic).
    reference : str
        The case the verdicts are compared with.

    Returns
    -------
    flips : DataFrame
        One row per (case, claim) whose verdict differs from the reference's: ``section``,
        ``claim``, ``reference`` and ``case`` verdicts, ``reference_value``, ``case_value``.
    all_verdicts : DataFrame
        Claims x cases, the verdict of each claim under each case.
    """
    import pandas as pd

    got = {case: verdicts(t[list(QUANTITY_KEYS)]) for case, t in tables.items()}
    ref = got[reference]
    computed = ref["verdict"] != ""
    rows = []
    for case, v in got.items():
        if case == reference:
            continue
        diff = computed & (v["verdict"] != ref["verdict"])
        for cid in ref.index[diff]:
            rows.append({"case": case, "claim_id": cid, "section": ref.at[cid, "section"],
                         "claim": ref.at[cid, "claim"], "reference": ref.at[cid, "verdict"],
                         "verdict": v.at[cid, "verdict"], "reference_value": float(ref.at[cid, "ours"]),
                         "case_value": float(v.at[cid, "ours"])})
    flips = pd.DataFrame(rows, columns=["case", "claim_id", "section", "claim", "reference", "verdict",
                                        "reference_value", "case_value"])
    table = pd.DataFrame({case: v["verdict"] for case, v in got.items()})
    table.insert(0, "section", ref["section"])
    return flips, table


# ---------------------------------------------------------------------------
# Item 5: the gyro misalignment and compliance values the thesis' 1 % agreement implies
# ---------------------------------------------------------------------------
def _group_variances(n_states: int, alignment: str, traj, dt_step: float, duration, accel_misalignment: str):
    """Output variances (time, 9) of the free-inertial model by parts, at the parameter file's values.

    Returns ``t``, ``rest`` (everything but the gyro misalignment and compliance states), ``mis``
    and ``comp`` (their parts at the stand-in values): the variance at misalignment scale
    k_m and compliance scale k_c is ``rest + k_m^2 mis + k_c^2 comp`` exactly (random constants,
    independent, no process noise: the covariance is linear in their initial variances).
    """
    from enrs.study import inscompare as ic

    base = ic.free_model(n_states, alignment, "baseline")
    st = base.states
    P = np.array(base.P0(), dtype=float)
    if n_states == 41 and accel_misalignment == "table_a8":
        from enrs.models.ln93 import load_parameters

        s3 = load_parameters().sigma0["sigma_3"]
        for n in ("sigma_1", "sigma_2"):
            P[st.index(n), st.index(n)] = s3**2
    neg = ic.negligible_states(st)
    mis = [n for n in neg if not n.startswith("F_")]
    comp = [n for n in neg if n.startswith("F_")]

    def var(zero: Sequence[str]):
        Pz = P.copy()
        for n in zero:
            i = st.index(n)
            Pz[i, :] = 0.0
            Pz[:, i] = 0.0
        t, s, _ = ic.exact_sigma(ic.StartModel(base.base, Pz, base.label), traj, dt_step=dt_step,
                                 duration=duration)
        return t, s**2

    t, full = var(())
    if not neg:
        return t, full, np.zeros_like(full), np.zeros_like(full)
    _, no_mis = var(mis)
    _, no_comp = var(comp)
    _, rest = var(neg)
    return t, rest, full - no_mis, full - no_comp


@dataclass(frozen=True)
class INSAgreement:
    """The 93- and 41-state free-inertial output variances of Appendix C by parts (:func:`ins_agreement`).

    ``var93(k_m, k_c) = rest + k_m^2 mis + k_c^2 comp`` exactly, for the gyro misalignment and
    compliance sigmas at ``k_m``, ``k_c`` times the stand-ins ``m0`` (arcsec) and ``c0``
    (arcsec/g) of data/ln93_parameters.csv; ``var41`` does not depend on them.
    """

    t: np.ndarray
    rest: np.ndarray
    mis: np.ndarray
    comp: np.ndarray
    var41: np.ndarray
    m0: float
    c0: float
    t_from: float
    quantities: tuple

    def deviation(self, km: float, kc: float, metric: str = "ratio") -> tuple[float, str, float, str]:
        """Largest disagreement over t >= t_from and at the last time, percent, with its quantities.

        ``metric``: ``"ratio"``, |1 - sigma41 / sigma93|; ``"peak"``, |sigma41 - sigma93| over the
        peak sigma93 of the quantity (how far apart the two curves of a figure are on its scale).
        """
        s93 = np.sqrt(np.clip(self.rest + km**2 * self.mis + kc**2 * self.comp, 0.0, None))
        s41 = np.sqrt(np.clip(self.var41, 0.0, None))
        if metric == "ratio":
            with np.errstate(divide="ignore", invalid="ignore"):
                dev = np.abs(1.0 - np.where(s93 > 0, s41 / np.where(s93 > 0, s93, 1.0), 1.0))
        elif metric == "peak":
            peak = s93.max(axis=0)
            dev = np.abs(s41 - s93) / np.where(peak > 0, peak, 1.0)
        else:
            raise ValueError(f"metric must be 'ratio' or 'peak', got {metric!r}")
        d = dev[self.t >= self.t_from]
        j = int(np.nanargmax(np.nanmax(d, axis=0)))
        je = int(np.nanargmax(dev[-1]))
        q = self.quantities
        return 100.0 * float(np.nanmax(d)), q[j], 100.0 * float(dev[-1, je]), q[je]

    def grid(self, misalignment_scales: Sequence[float], compliance_scales: Sequence[float]):
        """The deviations (both metrics) over a grid of scales: a DataFrame, one row per pair."""
        import pandas as pd

        rows = []
        for km in misalignment_scales:
            for kc in compliance_scales:
                r = {"misalignment_arcsec": km * self.m0, "compliance_arcsec_per_g": kc * self.c0,
                     "misalignment_scale": float(km), "compliance_scale": float(kc)}
                for metric in ("ratio", "peak"):
                    mx, w, end, we = self.deviation(km, kc, metric)
                    r.update({f"max_{metric}_pct": mx, f"worst_{metric}": w, f"end_{metric}_pct": end,
                              f"end_worst_{metric}": we})
                rows.append(r)
        return pd.DataFrame(rows)

    def limit(self, direction: tuple[float, float], limit_pct: float = 1.0, metric: str = "ratio",
              where: str = "max", hi: float = 4.0) -> float:
        """Largest k with the deviation at (k d_m, k d_c) within ``limit_pct`` (bisection; NaN if none).

        ``where``: ``"max"`` (over t >= t_from) or ``"end"`` (at the last time). The deviation
        grows with k along every direction tried here (more of the dropped error sources).
        """
        i = 0 if where == "max" else 2
        dm, dc = direction

        def f(k):
            return self.deviation(k * dm, k * dc, metric)[i] - limit_pct

        if f(0.0) > 0:
            return float("nan")
        if f(hi) <= 0:
            return float("inf")
        lo_k, hi_k = 0.0, hi
        for _ in range(60):
            mid = 0.5 * (lo_k + hi_k)
            lo_k, hi_k = (mid, hi_k) if f(mid) <= 0 else (lo_k, mid)
        return lo_k

    def limits(self, limit_pct: float = 1.0):
        """The stand-in scale k (and the values it means) within ``limit_pct``, per direction and metric.

        Directions: misalignment alone (compliance 0), compliance alone (misalignment 0), both
        scaled together from the stand-ins (5 arcsec, 1 arcsec/g).
        """
        import pandas as pd

        rows = []
        for label, d in (("misalignment alone", (1.0, 0.0)), ("compliance alone", (0.0, 1.0)),
                         ("both, in proportion", (1.0, 1.0))):
            for metric in ("ratio", "peak"):
                for where in ("max", "end"):
                    k = self.limit(d, limit_pct, metric, where)
                    rows.append({"direction": label, "metric": metric, "over": where, "scale": k,
                                 "misalignment_arcsec": k * d[0] * self.m0,
                                 "compliance_arcsec_per_g": k * d[1] * self.c0})
        return pd.DataFrame(rows)


def ins_agreement(alignment: str = "none", accel_misalignment: str = "litton_frame", traj=None,
                  dt_step: float = 10.0, duration: float | None = None,
                  t_from: float = 600.0) -> INSAgreement:
    """The 41- vs 93-state comparison of Appendix C, to be evaluated at any gyro misalignment and compliance.

    Free inertial (:func:`enrs.study.inscompare.free_model`), exact covariance propagation
    (:func:`enrs.study.inscompare.exact_sigma`): four propagations of the 93-state model (all
    states; without the gyro misalignments; without the compliance terms; without both) and one
    of the 41-state model give the variances by parts (random constants, independent, no process
    noise: the covariance is linear in their initial variances), so any pair of values is
    evaluated exactly without propagating again. The 41-state model has none of these states.

    Parameters
    ----------
    alignment : {"none", "ground"}
        The start of :func:`enrs.study.inscompare.free_model` (Appendix C: "none").
    accel_misalignment : {"litton_frame", "table_a8"}
        The 41-state model's sigma_1, sigma_2 (reading ``ins41_accel_misalignment``; the Appendix C
        notebook uses the parameter file's zero, ``litton_frame``).
    traj : Trajectory or str, optional
        Default the fighter profile.
    dt_step : float
        Covariance propagation step (s).
    duration : float, optional
        Span (s); None = the whole profile.
    t_from : float
        Disagreements are taken over t >= t_from (the two share P0, so they are 0 at t = 0).

    Returns
    -------
    INSAgreement
    """
    from enrs.models.ln93 import load_parameters
    from enrs.scenario import earth
    from enrs.study import inscompare as ic

    if accel_misalignment not in READINGS["ins41_accel_misalignment"].value_names:
        raise ValueError(f"unknown accel_misalignment {accel_misalignment!r}")
    traj = ic._trajectory(traj)
    t, rest, mis, comp = _group_variances(93, alignment, traj, dt_step, duration, "litton_frame")
    t41, v41, _, _ = _group_variances(41, alignment, traj, dt_step, duration, accel_misalignment)
    if len(t41) != len(t) or not np.allclose(t41, t):
        raise RuntimeError("the 93- and 41-state analyses were stored at different times")
    if not (t >= t_from).any():
        raise ValueError(f"no time at or after t_from = {t_from!r} s")
    p = load_parameters()
    m0 = p.sigma0["chi_1"] * earth.ARCSEC_PER_RAD
    c0 = p.sigma0["F_xyx"] * earth.ARCSEC_PER_RAD * earth.G0  # s^2/ft -> arcsec/g
    return INSAgreement(t, rest, mis, comp, v41, float(m0), float(c0), float(t_from), tuple(ic.QUANTITIES))
