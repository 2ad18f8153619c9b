"""Error budgets: which error sources make up each filter's sigma_true (issue 13, item 3).

By linearity (the gains fixed by the filter's own covariance), the covariance analysis of
:mod:`enrs.engine.covariance_analysis` splits sigma_true^2 of every output quantity exactly
into the contributions of independent error sources (Maybeck vol. 1, sec. 6.8; Gelb, *Applied
Optimal Estimation*, sec. 7.3). This module names the sources the thesis' way, from the truth
models' state names (Tables A.1-A.9; :mod:`enrs.models.ln93`, :mod:`enrs.models.aiding`):

* **P0 sources**, the initial uncertainty of a family of truth states (and, for the GPS/DGPS
  channel states, their redraw when an SV changes);
* **Q sources**, the process noise driving a family of truth states;
* **R sources**, each measurement's truth noise.

Families (:data:`FAMILIES`, matched on the state name in order; every LN-93, RRS, GPS and DGPS
state belongs to exactly one):

==========================  =====================================================  ============
family                      states                                                 thesis
==========================  =====================================================  ============
INS position                dtheta_x,y,z, dh, dh_L, dS3, dS4                       A.1 #1-3, 10-13
INS tilt                    phi_x,y,z                                              A.1 #4-6
INS velocity                dV_x,y,z                                               A.1 #7-9
gyro drift                  b_x,y,z and their correlated, trend, thermal parts     A.1 #14-16, A.2
gyro scale factor           Sg, SQb, D_iii                                         A.2
gyro misalignment           chi_i, nu_i                                            A.2
gyro g-sensitivity          F_ijk (compliance)                                     A.4
accelerometer bias          grad_b, grad_c (correlated), grad_t, grad_q            A.1 #17-19, A.3
accelerometer scale factor  SA, SQA, f_ij                                          A.3
accelerometer misalignment  mu_i, sigma_i                                          A.3, A.8
gravity                     dg_x,y,z                                               A.1 #20-22
baro altimeter              dh_B                                                   A.1 #23
RRS interrogator bias       rrs_br, rrs_bv                                         A.5
RRS transponder survey      rrs_Ti_x,y,z                                           A.5
RRS atmosphere              rrs_Ti_atm                                             A.5
receiver clock              gps_clk_b,d, dgps_clk_b,d                              A.6, A.9
SV ephemeris                gps_svi_x,y,z, dgps_svi_x,y,z                          A.6, A.9
SV clock                    gps_svi_clk                                            A.6
troposphere/ionosphere      gps_svi_trop,ion, dgps_svi_trop,ion                    A.6, A.9
code tracking loop          gps_svi_cl                                             A.6
==========================  =====================================================  ============

The process noise of the tilt and velocity states is the gyro and accelerometer white noise
(Table B.9: eta_b, eta_A enter rows 4-9), so their Q sources are named **gyro noise** and
**accelerometer noise**; every other family's Q source is the noise of its own Markov states
(Q of the INS position family is zero in every model). Sources whose states a truth model lacks
are not listed; those with zero P0 or Qc contribute exactly zero.

Budget values: the additive share of each source in the *temporal average* of sigma_true that
the Chapter V tables report (:meth:`~enrs.engine.covariance_analysis.CovarianceResult.budget_average`):
``c_s = mean_t [var_s(t) / sigma(t)]``, so that the shares of a quantity add up to its table
entry exactly (the test checks the parts against the total).
"""

from __future__ import annotations

import re
from collections.abc import Sequence

import numpy as np

from enrs.engine.covariance_analysis import CovarianceResult, Source, run_covariance_analysis
from enrs.engine.stats import TABLE_KEYS

__all__ = [
    "FAMILIES",
    "family",
    "thesis_sources",
    "error_budget",
    "budget_table",
    "budget_json",
    "covariance_table_row",
    "covariance_dataset",
    "run_config_covariance",
]

#: (family, regular expression on the state name), matched in order.
FAMILIES: tuple[tuple[str, str], ...] = (
    ("INS position", r"dtheta_[xyz]|dh|dh_L|dS3|dS4"),
    ("INS tilt", r"phi_[xyz]"),
    ("INS velocity", r"dV_[xyz]"),
    ("gyro drift", r"b_[xyz][ctq]?"),
    ("gyro scale factor", r"Sg_[xyz]|SQb_[xyz]|D_(xxx|yyy|zzz)"),
    ("gyro misalignment", r"(chi|nu)_[123]"),
    ("gyro g-sensitivity", r"F_[xyz]{3}"),
    ("accelerometer bias", r"grad_(b[xyz]|[xyz][ctq])"),
    ("accelerometer scale factor", r"SA_[xyz]|SQA_[xyz]|f_[xyz]{2}"),
    ("accelerometer misalignment", r"(mu|sigma)_[123]"),
    ("gravity", r"dg_[xyz]"),
    ("baro altimeter", r"dh_B"),
    ("RRS interrogator bias", r"rrs_b[rv]"),
    ("RRS transponder survey", r"rrs_T\d+_[xyz]"),
    ("RRS atmosphere", r"rrs_T\d+_atm"),
    ("receiver clock", r"d?gps_clk_[bd]"),
    ("SV ephemeris", r"d?gps_sv\d+_[xyz]"),
    ("SV clock", r"gps_sv\d+_clk"),
    ("troposphere/ionosphere", r"d?gps_sv\d+_(trop|ion)"),
    ("code tracking loop", r"gps_sv\d+_cl"),
)
_COMPILED = tuple((f, re.compile(rx)) for f, rx in FAMILIES)

#: Q sources named after the white noise that drives the state, where that is not its own family.
_Q_NAMES = {"INS tilt": "gyro noise", "INS velocity": "accelerometer noise"}


def family(name: str, kind: str = "P0") -> str:
    """The error-source family of truth state ``name`` for a P0 or Q source.

    Raises KeyError for a state no family claims (a new model state must be grouped here).
    """
    for fam, rx in _COMPILED:
        if rx.fullmatch(name):
            return _Q_NAMES.get(fam, fam) if kind == "Q" else fam
    raise KeyError(f"state {name!r} belongs to no error-source family of enrs.study.budget.FAMILIES")


def thesis_sources(problem) -> tuple[Source, ...]:
    """The budget's sources for ``problem`` (an engine Problem or Prepared): P0, Q, R families.

    P0 and Q sources cover every truth state (by :func:`family`), one R source per measurement.
    Sources without any input (zero P0 or zero Qc) cost nothing and come out as exact zeros,
    which :func:`budget_table` drops.
    """
    p = getattr(problem, "problem", problem)
    names = p.truth.states.names
    out: list[Source] = []
    for kind in ("P0", "Q"):
        groups: dict[str, list[str]] = {}
        for n in names:
            groups.setdefault(family(n, kind), []).append(n)
        out.extend(Source(f"{kind} {fam}", kind, tuple(members)) for fam, members in groups.items())
    for slot in p.measurements:
        out.append(Source(f"R {slot.meas.name}", "R", (slot.meas.name,)))
    return tuple(out)


def error_budget(problem, sources: Sequence[Source] | None = None, **kw) -> CovarianceResult:
    """Covariance analysis of ``problem`` carrying one covariance per thesis source (or ``sources``)."""
    if sources is None:
        sources = thesis_sources(problem)
    return run_covariance_analysis(problem, sources=sources, **kw)


def _result(result) -> CovarianceResult:
    """A CovarianceResult, or the Dataset of one (:func:`covariance_dataset`, a store file)."""
    return result if isinstance(result, CovarianceResult) else CovarianceResult.from_dataset(result)


def budget_table(result, t_start: float | None = None, fraction: bool = False, drop_zero: bool = True):
    """The budget as a pandas DataFrame: output quantity (table key) x source, plus ``total``.

    Parameters
    ----------
    result : CovarianceResult or xarray.Dataset
        From :func:`error_budget` (or its :func:`covariance_dataset`).
    t_start : float, optional
        Average from this time on (default: every stored time, as the thesis' tables).
    fraction : bool
        Divide each row by its total (shares of the table entry, summing to 1).
    drop_zero : bool
        Leave out sources that contribute exactly nothing to any quantity.

    Returns
    -------
    pandas.DataFrame
        Index: :data:`enrs.engine.stats.TABLE_KEYS` values (latitude_ft, ..., azimuth_arcsec);
        columns: source names and ``total`` (= the covariance table row). Values in the
        quantity's unit (ft, ft/s, arcsec), or fractions.
    """
    import pandas as pd

    result = _result(result)
    shares = result.budget_average(t_start)  # (source, quantity)
    index = [TABLE_KEYS.get(q, q) for q in result.output_names]
    df = pd.DataFrame(shares.T, index=index, columns=list(result.source_names))
    if drop_zero:
        df = df.loc[:, (df != 0).any(axis=0)]
    total = shares.sum(axis=0)
    if fraction:
        df = df.div(np.where(total > 0, total, 1.0), axis=0)
        df["total"] = np.where(total > 0, 1.0, 0.0)
    else:
        df["total"] = total
    df.index.name = "quantity"
    df.columns.name = "source"
    return df


def budget_json(result, t_start: float | None = None, top: int | None = None) -> dict:
    """The budget for JSON output: ``{table key: {"total": x, "sources": {source: share}}}``.

    Shares in the quantity's unit, largest first (the ``top`` largest if given).
    """
    df = budget_table(result, t_start)
    out = {}
    for key, row in df.iterrows():
        parts = row.drop("total").sort_values(ascending=False)
        if top is not None:
            parts = parts.iloc[:top]
        out[str(key)] = {"total": float(row["total"]),
                         "sources": {str(k): float(v) for k, v in parts.items()}}
    return out


def covariance_table_row(result, t_start: float | None = None) -> dict[str, float]:
    """The Chapter V table row of a covariance analysis (the keys of :func:`enrs.engine.stats.table_row`).

    ``result``: a CovarianceResult or its Dataset (:func:`covariance_dataset`, a store file).
    """
    return _result(result).table_row(t_start)


def covariance_dataset(result: CovarianceResult, cfg=None):
    """The xarray Dataset to store: :meth:`CovarianceResult.to_dataset` plus the attributes of a result file.

    Adds ``enrs_version``, ``model_version`` and, with ``cfg``, ``config`` (YAML) and
    ``config_key`` (the configuration's hash; the store adds the mode to the file key).
    """
    import enrs
    from enrs.study.version import MODEL_VERSION

    ds = result.to_dataset()
    ds.attrs.update(enrs_version=enrs.__version__, model_version=MODEL_VERSION)
    if cfg is not None:
        ds.attrs.update(config=cfg.to_yaml(), config_key=cfg.key(), precision=cfg.precision)
    return ds


def run_config_covariance(cfg, budget: bool = False, problem=None) -> CovarianceResult:
    """Covariance analysis (with ``budget``, the thesis error budget) of a configuration.

    Parameters
    ----------
    cfg : enrs.study.config.Config
    budget : bool
        Carry one covariance per source of :func:`thesis_sources` (slower by about the number of
        sources, ~20).
    problem : enrs.engine.Problem, optional
        A pre-built problem for ``cfg``.
    """
    from enrs.study.problem import build_problem

    p = build_problem(cfg) if problem is None else problem
    return error_budget(p) if budget else run_covariance_analysis(p)
