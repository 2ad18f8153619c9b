"""The velocity-aiding anomaly (thesis sec. 5.4, 6.2.1): hypotheses, their runs, the pattern test.

Adding the DGPS delta-range and the RRS range-rate to the 48-state ENRS made its position and
velocity worse (Table 5.8 against 5.5: latitude 1.19 against 0.90 ft, longitude 1.80 against
1.32 ft), slightly worse in the 22-state DGPS filter (Table 5.6) and hardly different in the
46-state CIRIS filter (Table 5.7); the thesis leaves the cause "undefined" (6.2.1).

Each hypothesis is a transformation of a configuration (:class:`Hypothesis`, :data:`HYPOTHESES`)
that sets measurement options or swaps model blocks, each changing only what it names (the
options live in :mod:`enrs.models.measurements` and :mod:`enrs.study.problem`):

* ``baseline``: the replication as it stands (delta-range = difference of the two epochs'
  pseudorange functions over T, independent white noise in truth and filter);
* ``a_shared_noise``: the receiver noise as truth states read by the pseudorange and by the
  delta-range formed from consecutive pseudoranges (option ``receiver_noise: state``), the filter
  unchanged (white 0.16 ft^2/s^2, independent of the pseudorange);
* ``b_start``: the filter evaluates the delta-range at the start of the interval (``time_tag:
  start``) while the truth is the average over it; ``b_mixed``: the truth delta-range is the
  INS-computed instantaneous rate at t_k minus the measured average (``delta_range_model: mixed``),
  so the true range no longer cancels;
* ``c_no_wander`` / ``c_nwu``: the filter maps the velocity error of both rate measurements
  into ECEF without the wander angle, or reading the true-frame axes as north-west-up
  (``filter_velocity_frame``), the truth exact; ``c_west_delta_range``: a sign error of the east
  axis in the delta-range only (the DGPS code, not the RRS one);
* ``d_full_ins``: the filter's 20-state INS replaced by the 41-state truth INS (Table 5.9's
  added noise dropped: it stood for the eliminated states), so no INS state is missing;
  ``d_t93``: the truth INS raised to the 93-state LN-93 (recommendation 6.2.2), so more are;
* ``e_drift_index``: an index error only the combined filter can have: the delta-range's clock-drift
  term on state #22, which is the clock drift in the 22-state DGPS filter and the RRS interrogator
  velocity bias in the 48-state ENRS filter.

The fix (:data:`FIX`, :func:`with_fix`): the delta-range modelled as a delayed-state measurement
(``filter_model: delayed_state``; the filter augmented with its states at the previous epoch).
:func:`sampling_ratios` asks whether Monte Carlo sampling alone (10 runs; 25 for 48-ENRS) could give
the thesis' ratios.

:func:`run_hypotheses` runs every hypothesis on the six filters of :data:`PAIRS` (covariance
analysis by default: the exact sigma_true, no sampling noise; or the Monte Carlo on the
configurations' seeds) through the hash-keyed store; :func:`ratio_table` gives the
velocity-aided over position-only ratios and :func:`pattern_table` judges them against the
thesis' pattern by the rule of :data:`PATTERN` (stated in :func:`pattern_rule`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np
import pandas as pd

from enrs.study.config import BlockSpec, Config, load_config

__all__ = [
    "PAIRS",
    "FILTERS",
    "HORIZONTAL",
    "VELOCITY",
    "PATTERN",
    "THESIS_RATIOS",
    "Hypothesis",
    "HYPOTHESES",
    "FIX",
    "FIX_HYPOTHESES",
    "SEED_OFFSET",
    "AnomalyResult",
    "run_study",
    "with_fix",
    "hypothesis_config",
    "fix_table",
    "sampling_ratios",
    "sampling_table",
    "with_measurement_options",
    "run_hypotheses",
    "quantity_row",
    "ratio_table",
    "pattern_rule",
    "judge_pattern",
    "pattern_table",
]

#: (position-only filter, velocity-aided filter) of each family (Tables 5.5-5.8).
PAIRS = {"DGPS": ("22-DGPS-P", "22-DGPS-1"), "CIRIS": ("46-CIRIS-P", "46-CIRIS-1"),
         "ENRS": ("48-ENRS-P", "48-ENRS")}
#: The six configurations, in table order.
FILTERS = tuple(n for pair in PAIRS.values() for n in pair)
#: Output quantities judged (enrs.models.errormap.OUTPUT_NAMES): the horizontal position ...
HORIZONTAL = ("latitude", "longitude")
#: ... and the horizontal velocity.
VELOCITY = ("east_velocity", "north_velocity")

#: The thesis' pattern, as ranges of the horizontal-position ratio (velocity-aided / position-only,
#: the mean of the latitude and longitude ratios): ENRS "worse by about 30 %" (thesis 1.34),
#: DGPS "slightly worse" (1.07) and CIRIS "about equal" (0.92). A hypothesis reproduces the
#: pattern when all three ratios are inside their ranges and the ENRS ratio exceeds the DGPS one.
PATTERN = {"ENRS": (1.15, 1.60), "DGPS": (1.01, 1.25), "CIRIS": (0.85, 1.05)}

#: The thesis' ratios (Tables 5.5-5.8, data/thesis/table_5_8.csv): family -> (position, velocity).
THESIS_RATIOS = {
    "DGPS": ((2.10 / 1.95 + 1.96 / 1.84) / 2, (0.043 / 0.037 + 0.051 / 0.044) / 2),
    "CIRIS": ((2.80 / 3.12 + 6.40 / 6.84) / 2, (0.042 / 0.046 + 0.024 / 0.026) / 2),
    "ENRS": ((1.19 / 0.90 + 1.80 / 1.32) / 2, (0.040 / 0.027 + 0.029 / 0.020) / 2),
}


def with_measurement_options(cfg: Config, name: str, **options) -> Config:
    """A copy of ``cfg`` with ``options`` added to measurement ``name`` (unchanged if it has none)."""
    specs = []
    for m in cfg.measurements:
        if m.name == name:
            opts = dict(m.options)
            opts.update(options)
            m = replace(m, options=tuple(sorted(opts.items())))
        specs.append(m)
    return replace(cfg, measurements=tuple(specs))


def _shared_noise(cfg: Config) -> Config:
    cfg = with_measurement_options(cfg, "dgps_pr", receiver_noise="state")
    return with_measurement_options(cfg, "delta_range", receiver_noise="state")


def _frame(frame: str) -> Callable[[Config], Config]:
    def f(cfg: Config) -> Config:
        cfg = with_measurement_options(cfg, "delta_range", filter_velocity_frame=frame)
        return with_measurement_options(cfg, "range_rate", filter_velocity_frame=frame)
    return f


def _full_ins(cfg: Config) -> Config:
    from enrs.models import ln93

    ins = set(ln93.INS20.names)
    filt = tuple(BlockSpec("INS41", "truth") if b.block == "INS20" else b for b in cfg.filter)
    qa = tuple((n, v) for n, v in cfg.Q_filter_add if n not in ins)  # Table 5.9 stood for the 21 dropped
    return replace(cfg, filter=filt, Q_filter_add=qa)


def _t93(cfg: Config) -> Config:
    ins41_filter = any(b.block == "INS41" for b in cfg.filter)
    block = "INS95" if ins41_filter else "INS93"  # INS95: INS93 + the two Table A.8 states at zero
    truth = tuple(BlockSpec(block, "truth") if b.block == "INS41" else b for b in cfg.truth)
    return replace(cfg, truth=truth)


def _drift_index(cfg: Config) -> Config:
    # Only the combined filter can carry the 22-state filter's index: there #21-22 are the RRS biases.
    if not {"RRS26", "DGPS2"} <= {b.block for b in cfg.filter}:
        return cfg
    return with_measurement_options(cfg, "delta_range", filter_drift_state="rrs_bv")


@dataclass(frozen=True)
class Hypothesis:
    """One candidate mechanism of the anomaly.

    Parameters
    ----------
    key : str
        Short name (``"a_shared_noise"``); the row label of the tables.
    letter : str
        The issue's item (a-e; "" for the baseline).
    title : str
        One line for tables.
    changes : str
        What it changes, and in which of truth and filter.
    transform : callable(Config) -> Config
        Applied to every configuration of :data:`FILTERS` (a configuration the change does not
        concern comes back unchanged).
    """

    key: str
    letter: str
    title: str
    changes: str
    transform: Callable[[Config], Config]


HYPOTHESES: dict[str, Hypothesis] = {h.key: h for h in (
    Hypothesis("baseline", "", "replication as is",
               "truth delta-range = pseudorange-function difference / T, independent white noise",
               lambda c: c),
    Hypothesis("a_shared_noise", "a", "delta-range from the same noisy pseudoranges",
               "truth only: receiver noise as states read by pseudorange and delta-range", _shared_noise),
    Hypothesis("b_start", "b", "filter time tag at the interval's start",
               "filter only: delta-range predicted with the geometry of t_(k-1)",
               lambda c: with_measurement_options(c, "delta_range", time_tag="start")),
    Hypothesis("b_mixed", "b", "INS instantaneous rate minus measured average",
               "truth only: delta-range = INS rate at t_k - measured [PR_k - PR_(k-1)] / T",
               lambda c: with_measurement_options(c, "delta_range", delta_range_model="mixed")),
    Hypothesis("c_no_wander", "c", "wander angle omitted in the filter's LOS",
               "filter only: rate measurements' velocity map C_ne instead of C_te", _frame("no_wander")),
    Hypothesis("c_nwu", "c", "true-frame axes read as NWU in the filter",
               "filter only: rate measurements' velocity map C_ne [-v_y, v_x, v_z]", _frame("nwu")),
    Hypothesis("c_west_delta_range", "c", "east axis read as west in the filter's delta-range",
               "filter only: the delta-range's velocity map with the east component's sign flipped",
               lambda c: with_measurement_options(c, "delta_range", filter_velocity_frame="west")),
    Hypothesis("d_full_ins", "d", "no missing INS states (41-state INS filter)",
               "filter only: INS20 -> INS41, Table 5.9 added noise dropped", _full_ins),
    Hypothesis("d_t93", "d", "more missing INS states (93-state INS truth)",
               "truth only: INS41 -> INS93 (6.2.2)", _t93),
    Hypothesis("e_drift_index", "e", "delta-range clock drift read from state #22 in the 48-state filter",
               "filter only (ENRS): the delta-range's drift term on rrs_bv, state #22 (the 22-state "
               "filter's dgps_clk_d)", _drift_index),
)}

#: Seed offset of the velocity-aided filter's independent draws in :func:`sampling_ratios`.
SEED_OFFSET = 100_000
#: The hypotheses the fix is shown under (the replication and the thesis-defense hypothesis).
FIX_HYPOTHESES = ("baseline", "a_shared_noise")

#: The fix: the delta-range modelled as a delayed-state measurement (Brown and Hwang).
FIX = "delayed_state"


def with_fix(cfg: Config) -> Config:
    """``cfg`` with its delta-range modelled as a delayed-state measurement (``filter_model``)."""
    return with_measurement_options(cfg, "delta_range", filter_model=FIX)


def hypothesis_config(name: str | Config, hypothesis: str, duration_s: float | None = None,
                      runs: int | None = None, fixed: bool = False) -> Config:
    """The configuration ``name`` under ``hypothesis`` (a key of :data:`HYPOTHESES`), resized.

    With ``fixed``, its delta-range is also modelled as a delayed-state measurement
    (:func:`with_fix`). The transformed configuration keeps its name (the store keys it by its
    content hash).
    """
    if hypothesis not in HYPOTHESES:
        raise ValueError(f"unknown hypothesis {hypothesis!r} (known: {', '.join(HYPOTHESES)})")
    cfg = load_config(name) if isinstance(name, str) else name
    cfg = HYPOTHESES[hypothesis].transform(cfg)
    if fixed:
        cfg = with_fix(cfg)
    return cfg.with_overrides(duration=duration_s, runs=runs)


def quantity_row(result) -> pd.Series:
    """Temporal average of sigma_true per output quantity of a covariance result or a stored Dataset."""
    if hasattr(result, "q_sigma_true") and not hasattr(result, "data_vars"):
        names = list(result.output_names)
        return pd.Series(np.asarray(result.q_sigma_true).mean(axis=0), index=names)
    ds = result
    if "q_sigma_true_avg" in ds:
        v = ds["q_sigma_true_avg"]
    else:
        v = ds["q_sigma_true"].mean("time")
    return pd.Series(np.asarray(v.values, float), index=[str(q) for q in v["quantity"].values])


def run_hypotheses(hypotheses: Sequence[str] | None = None, filters: Sequence[str] = FILTERS,
                   mode: str = "covariance", duration_s: float | None = None, runs: int | None = None,
                   workers: int = 1, directory=None, fixed: bool = False) -> pd.DataFrame:
    """sigma_true (temporal averages) of every filter under every hypothesis.

    Parameters
    ----------
    hypotheses : sequence of str, optional
        Keys of :data:`HYPOTHESES` (default all).
    filters : sequence of str
        Configuration names (default :data:`FILTERS`).
    mode : {"covariance", "monte_carlo"}
        Covariance analysis (exact, :func:`enrs.study.results.load_or_run_covariance`) or the
        Monte Carlo on each configuration's seed (:func:`enrs.study.results.load_or_run`).
    duration_s, runs : optional
        Resize (None: the configuration's own).
    workers : int
        Worker processes: of each Monte Carlo, or (covariance) analyses run side by side.
    directory : path, optional
        Results store (default data/results).
    fixed : bool
        Model the delta-range as a delayed-state measurement (:func:`with_fix`).

    Returns
    -------
    DataFrame
        Index (hypothesis, filter), one column per output quantity.
    """
    from enrs.study.results import load_or_run, load_or_run_covariance

    if mode not in ("covariance", "monte_carlo"):
        raise ValueError(f"mode must be 'covariance' or 'monte_carlo', got {mode!r}")
    keys = list(HYPOTHESES) if hypotheses is None else list(hypotheses)
    cfgs = {(h, name): hypothesis_config(name, h, duration_s, runs, fixed=fixed)
            for h in keys for name in filters}
    rows = {}
    if mode == "covariance" and workers > 1:
        # one analysis per distinct configuration, in worker processes (each is exact: no seeds)
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        todo = list({c.key(): c for c in cfgs.values()}.values())
        with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("fork")) as pool:
            done = dict(zip((c.key() for c in todo), pool.map(_covariance_row, todo, [directory] * len(todo)),
                            strict=True))
        return _frame({k: done[c.key()] for k, c in cfgs.items()})
    for k, cfg in cfgs.items():
        if mode == "covariance":
            res, _ = load_or_run_covariance(cfg, directory=directory)
        else:
            res, _ = load_or_run(cfg, workers=workers, directory=directory)
        rows[k] = quantity_row(res)
    return _frame(rows)


def _covariance_row(cfg: Config, directory) -> pd.Series:
    from enrs.engine.threads import blas_threads
    from enrs.study.results import load_or_run_covariance

    with blas_threads(1):
        res, _ = load_or_run_covariance(cfg, directory=directory)
    return quantity_row(res)


def _frame(rows: dict) -> pd.DataFrame:
    df = pd.DataFrame(rows).T
    df.index = pd.MultiIndex.from_tuples(df.index, names=["hypothesis", "filter"])
    return df


def ratio_table(sigma: pd.DataFrame) -> pd.DataFrame:
    """Velocity-aided over position-only ratios per hypothesis and family.

    Columns ``<family>_position`` (mean of the latitude and longitude ratios) and
    ``<family>_velocity`` (mean of the east and north velocity ratios), for the families of
    :data:`PAIRS` present in ``sigma`` (from :func:`run_hypotheses`).
    """
    out = {}
    for h in dict.fromkeys(sigma.index.get_level_values(0)):
        row = {}
        for fam, (p, v) in PAIRS.items():
            if (h, p) not in sigma.index or (h, v) not in sigma.index:
                continue
            a, b = sigma.loc[(h, v)], sigma.loc[(h, p)]
            row[f"{fam}_position"] = float(np.mean([a[q] / b[q] for q in HORIZONTAL]))
            row[f"{fam}_velocity"] = float(np.mean([a[q] / b[q] for q in VELOCITY]))
        out[h] = row
    return pd.DataFrame(out).T


def pattern_rule() -> str:
    """The rule of :func:`judge_pattern`, in words (for the book)."""
    parts = [f"{fam} in [{lo:.2f}, {hi:.2f}]" for fam, (lo, hi) in PATTERN.items()]
    return ("the horizontal-position ratio (velocity-aided / position-only sigma_true, mean of latitude and "
            "longitude) is " + ", ".join(parts) + ", and the ENRS ratio exceeds the DGPS ratio")


def judge_pattern(ratios: Mapping[str, float]) -> bool:
    """Whether position ratios {family: ratio} follow the thesis' pattern (:data:`PATTERN`)."""
    for fam, (lo, hi) in PATTERN.items():
        r = ratios.get(fam)
        if r is None or not np.isfinite(r) or not lo <= r <= hi:
            return False
    return ratios["ENRS"] > ratios["DGPS"]


def pattern_table(ratios: pd.DataFrame) -> pd.DataFrame:
    """:func:`ratio_table` with the thesis' row first and a ``reproduces`` column (:func:`judge_pattern`)."""
    thesis = {f"{fam}_{w}": THESIS_RATIOS[fam][i] for fam in PAIRS
              for i, w in enumerate(("position", "velocity"))}
    df = pd.concat([pd.DataFrame([thesis], index=["thesis"]), ratios])
    df["reproduces"] = [judge_pattern({fam: r[f"{fam}_position"] for fam in PAIRS if f"{fam}_position" in r})
                        for _, r in df.iterrows()]
    return df


def fix_table(before: pd.DataFrame, after: pd.DataFrame) -> pd.DataFrame:
    """Velocity-aided over position-only sigma_true per quantity, without and with the fix.

    Parameters
    ----------
    before, after : DataFrame
        :func:`run_hypotheses` without and with ``fixed`` (the same hypotheses and filters; the
        position-only filters, which have no delta-range, are the same in both).

    Returns
    -------
    DataFrame
        Index (hypothesis, family, "instantaneous" | "delayed state"), columns the six position and
        velocity quantities (ratios; < 1: velocity aiding helps).
    """
    qs = ("latitude", "longitude", "altitude", "east_velocity", "north_velocity", "up_velocity")
    rows = {}
    for h in dict.fromkeys(before.index.get_level_values(0)):
        for fam, (p, v) in PAIRS.items():
            if (h, p) not in before.index or (h, v) not in before.index:
                continue
            for label, df in (("instantaneous", before), ("delayed state", after)):
                rows[(h, fam, label)] = {q: float(df.loc[(h, v), q] / df.loc[(h, p), q]) for q in qs}
    out = pd.DataFrame(rows).T
    out.index = pd.MultiIndex.from_tuples(out.index, names=["hypothesis", "family", "delta-range model"])
    return out


def sampling_ratios(n_seeds: int, duration_s: float | None = None, workers: int = 1,
                    families: Sequence[str] = tuple(PAIRS), common_seed: bool = False) -> pd.DataFrame:
    """The horizontal-position ratio of each family's Monte Carlo on ``n_seeds`` seeds (baseline).

    Each draw runs the two configurations with their own run counts (10; 25 for 48-ENRS, as the
    thesis did) and reduces them as the thesis' tables (eq. D.2 over the runs, temporal average
    over the stored times). The position-only filter runs on seed ``cfg.seed + i``, the
    velocity-aided one on ``cfg.seed + SEED_OFFSET + i`` (independent draws, the case in which
    sampling can do most) or, with ``common_seed``, on the same seed (common truth draws). The
    spread of the ratio over the seeds is what the Monte Carlo alone makes of the two filters.
    Not stored (a summary of many Monte Carlos; each draw is reproducible from its seeds).

    Returns
    -------
    DataFrame
        Index seed, one column per family (the position ratio).
    """
    from enrs.engine import prepare, run_monte_carlo, stats
    from enrs.study.problem import build_problem

    if int(n_seeds) != n_seeds or n_seeds < 1:
        raise ValueError(f"n_seeds must be a positive integer, got {n_seeds!r}")
    out: dict[str, list] = {}
    seeds = None
    for fam in families:
        p, v = PAIRS[fam]
        preps = {}
        for n in (p, v):
            cfg = load_config(n).with_overrides(duration=duration_s)
            preps[n] = (cfg, prepare(build_problem(cfg), workers=workers))
        seeds = [preps[p][0].seed + i for i in range(int(n_seeds))]
        vals = []
        for seed in seeds:
            row = {}
            for n, (cfg, prep) in preps.items():
                sd = seed if (n == p or common_seed) else seed + SEED_OFFSET
                mc = run_monte_carlo(prep, runs=cfg.runs, seed=sd, workers=workers)
                avg = stats.sigma_true(mc.arrays["q_error"]).mean(axis=0)
                row[n] = dict(zip(mc.output_names, avg, strict=True))
            vals.append(float(np.mean([row[v][q] / row[p][q] for q in HORIZONTAL])))
        out[fam] = vals
    return pd.DataFrame(out, index=pd.Index(seeds, name="seed"))


def sampling_table(draws: pd.DataFrame, exact: Mapping[str, float] | None = None) -> pd.DataFrame:
    """The thesis' position ratio against the spread of :func:`sampling_ratios`.

    Columns: ``thesis``, ``exact`` (the covariance-analysis ratio, when given), the 5 % and 95 %
    points and the largest of the draws, and ``inside`` (the thesis' ratio within the draws'
    range: min to max, a loose test with few draws).
    """
    rows = {}
    for fam in draws.columns:
        d = draws[fam].to_numpy(float)
        rows[fam] = {"thesis": THESIS_RATIOS[fam][0],
                     "exact": np.nan if exact is None else exact.get(fam, np.nan),
                     "low": float(np.quantile(d, 0.05)), "high": float(np.quantile(d, 0.95)),
                     "min": float(d.min()), "max": float(d.max()),
                     "inside": bool(d.min() <= THESIS_RATIOS[fam][0] <= d.max())}
    return pd.DataFrame(rows).T


@dataclass(frozen=True)
class AnomalyResult:
    """The study's computed tables (:func:`run_study`).

    Attributes
    ----------
    sigma : DataFrame
        sigma_true (temporal averages) by (hypothesis, filter) and output quantity.
    sigma_fixed : DataFrame
        The same with the delayed-state delta-range, for :data:`FIX_HYPOTHESES`.
    pattern : DataFrame
        :func:`pattern_table`: the ratios per hypothesis (thesis first) and ``reproduces``.
    fix : DataFrame
        :func:`fix_table`: the ratios per quantity without and with the fix.
    duration_s : float or None
        Simulated span (None: the whole 2-hour profile).
    mode : str
        ``"covariance"`` (exact) or ``"monte_carlo"``.
    """

    sigma: pd.DataFrame
    sigma_fixed: pd.DataFrame
    pattern: pd.DataFrame
    fix: pd.DataFrame
    duration_s: float | None
    mode: str

    @property
    def reproducing(self) -> list[str]:
        """The hypotheses that reproduce the thesis' pattern (the thesis' row excluded)."""
        return [h for h in self.pattern.index if h != "thesis" and bool(self.pattern.loc[h, "reproduces"])]

    def fix_helps(self, hypothesis: str = "baseline", tol: float = 0.01) -> dict[str, bool]:
        """Per family: with the fix, is every position and velocity ratio at most ``1 + tol``?"""
        f = self.fix.xs((hypothesis, "delayed state"), level=("hypothesis", "delta-range model"))
        return {fam: bool((f.loc[fam] <= 1.0 + tol).all()) for fam in f.index}


def run_study(duration_s: float | None = None, hypotheses: Sequence[str] | None = None,
              mode: str = "covariance", runs: int | None = None, workers: int = 1,
              directory=None) -> AnomalyResult:
    """Every hypothesis on the six filters, and the fix under :data:`FIX_HYPOTHESES` (stored, keyed).

    Parameters as :func:`run_hypotheses`. With everything in the store (data/results) this only
    loads files.
    """
    sigma = run_hypotheses(hypotheses, mode=mode, duration_s=duration_s, runs=runs, workers=workers,
                           directory=directory)
    fix_h = [h for h in FIX_HYPOTHESES if h in sigma.index.get_level_values(0)]
    fixed = run_hypotheses(fix_h, mode=mode, duration_s=duration_s, runs=runs, workers=workers,
                           directory=directory, fixed=True)
    return AnomalyResult(sigma, fixed, pattern_table(ratio_table(sigma)), fix_table(sigma.loc[fix_h], fixed),
                         duration_s, mode)
