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
  velocity bias in the 48-state ENRS filter;
* ``f_filter_R_T2`` / ``f_filter_R_T`` / ``f_truth_R_T2``: a units slip in the noise of both rate
  measurements (:func:`_noise_slip`): the filter's R divided by T^2 (0.0016 and 0.0025 ft^2/s^2:
  the printed values read as range-difference variances in ft^2 and divided twice), or by T (the
  printed values read as spectral densities averaged over the interval), or the truth's multiplied
  by T^2 (the slip in the truth generator: the filter over-trusts in the first two, under-trusts in
  the third);
* ``g_rr_from_ranges``: the RRS range-rate formed from consecutive noisy ranges, in the truth only:
  the range noise as truth states read by the range and, as ``-(n_k - n_{k-1}) / T``, by the
  range-rate (option ``range_noise: state``; the DGPS twin of hypothesis a);
* ``h_stored_estimate``: one routine forms truth and prediction: the filter predicts the
  delta-range as ``[g(x_hat_k) - g(x_hat_prev)] / T`` from the estimate stored after the previous
  delta-range epoch (the delayed copies of the fix) but gains with eq. 4.20's instantaneous H
  (``filter_model: stored_estimate``). The covariance analysis takes one H for residual and gain, so
  it cannot represent this filter: :attr:`Hypothesis.exact` is False and the hypothesis runs by
  Monte Carlo only (:func:`monte_carlo_table`).

The fix (:data:`FIX`, :func:`with_fix`): the delta-range modelled as a delayed-state measurement
(``filter_model: delayed_state``; the filter augmented with its states at the previous epoch).
:func:`sampling_ratios` asks whether Monte Carlo sampling alone (10 runs; 25 for 48-ENRS) could give
the thesis' ratios.

:func:`run_hypotheses` runs every hypothesis on the six filters of :data:`PAIRS` (covariance
analysis by default: the exact sigma_true, no sampling noise; or the Monte Carlo on the
configurations' seeds) through the hash-keyed store; :func:`ratio_table` gives the
velocity-aided over position-only ratios and :func:`pattern_table` judges them against the
thesis' pattern by the rule of :data:`PATTERN` (stated in :func:`pattern_rule`);
:func:`signature_table` compares all nine quantities of the three families with the thesis' by the
rule of :data:`SIGNATURE_MIN_EXPLAINED` (:func:`signature_rule`). :func:`monte_carlo_table` runs the
hypotheses of :data:`MC_HYPOTHESES` by Monte Carlo on the thesis' seeds, with bootstrap intervals
of the ratios.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from functools import lru_cache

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
    "QUANTITIES",
    "SIGNATURE_MIN_EXPLAINED",
    "MC_HYPOTHESES",
    "thesis_quantity_ratios",
    "signature_vector",
    "signature_scores",
    "signature_rule",
    "quantity_ratios",
    "signature_table",
    "monte_carlo_table",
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


def _velocity_frame(frame: str) -> Callable[[Config], Config]:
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


def _noise_slip(side: str, power: int) -> Callable[[Config], Config]:
    """Both rate measurements' R scaled by T^-power (filter) or T^power (truth), the other side as printed.

    ``side="filter"``: R_filter = R / T^power with R the measurement's truth R, the truth untouched;
    ``side="truth"``: R_truth = R T^power, R_filter pinned to the printed R (so the filter is untouched).
    T is each measurement's own interval (10 s delta-range, 6 s range-rate).
    """
    from enrs.models.measurements import DGPSDeltaRange, RRSRangeRate

    cls = {"delta_range": DGPSDeltaRange, "range_rate": RRSRangeRate}

    def f(cfg: Config) -> Config:
        specs = []
        for m in cfg.measurements:
            if m.name in cls:
                R_t = cls[m.name].default_R if m.R_truth is None else float(m.R_truth)
                R_f = R_t if m.R_filter is None else float(m.R_filter)
                T = cls[m.name].interval_s
                if side == "filter":
                    m = replace(m, R_filter=R_f / T**power)
                else:
                    m = replace(m, R_truth=R_t * T**power, R_filter=R_f)
            specs.append(m)
        return replace(cfg, measurements=tuple(specs))
    return f


def _range_noise(cfg: Config) -> Config:
    cfg = with_measurement_options(cfg, "range", range_noise="state")
    return with_measurement_options(cfg, "range_rate", range_noise="state")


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
    exact : bool
        Whether the covariance analysis represents it (False: its residual map differs from its
        gain's H; Monte Carlo only).
    """

    key: str
    letter: str
    title: str
    changes: str
    transform: Callable[[Config], Config]
    exact: bool = True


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
               "filter only: rate measurements' velocity map C_ne instead of C_te",
               _velocity_frame("no_wander")),
    Hypothesis("c_nwu", "c", "true-frame axes read as NWU in the filter",
               "filter only: rate measurements' velocity map C_ne [-v_y, v_x, v_z]", _velocity_frame("nwu")),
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
    Hypothesis("f_filter_R_T2", "f", "filter R of the rate measurements / T^2 (units slip)",
               "filter only: R_filter 0.16/10^2 = 0.0016 (delta-range), 0.09/6^2 = 0.0025 (range-rate)",
               _noise_slip("filter", 2)),
    Hypothesis("f_filter_R_T", "f", "filter R of the rate measurements / T",
               "filter only: R_filter 0.016 (delta-range), 0.015 (range-rate)", _noise_slip("filter", 1)),
    Hypothesis("f_truth_R_T2", "f", "truth R of the rate measurements x T^2",
               "truth only: R_truth 16 (delta-range), 3.24 (range-rate); the filter's R as printed",
               _noise_slip("truth", 2)),
    Hypothesis("g_rr_from_ranges", "g", "RRS range-rate from the same noisy ranges",
               "truth only: range noise as states read by range and range-rate (-(n_k - n_(k-1))/T)",
               _range_noise),
    Hypothesis("h_stored_estimate", "h", "delta-range predicted from the stored estimate, eq. 4.20 H",
               "filter only: z_hat = [g(x_hat_k) - g(x_hat_prev)]/T, gain with the instantaneous H; "
               "Monte Carlo only",
               lambda c: with_measurement_options(c, "delta_range", filter_model="stored_estimate"),
               exact=False),
)}

#: The hypotheses of the Monte Carlo table (:func:`monte_carlo_table`): the replication, the
#: thesis-defense one (a), those that come closest to the thesis' pattern in the exact analyses
#: (the noise slips f), its RRS twin (g) and the one only the Monte Carlo can run (h). The frame and
#: index errors that diverge by orders of magnitude are left to the exact table.
MC_HYPOTHESES = ("baseline", "a_shared_noise", "f_filter_R_T2", "f_filter_R_T", "f_truth_R_T2",
                 "g_rr_from_ranges", "h_stored_estimate")

#: Seed offset of the velocity-aided filter's independent draws in :func:`sampling_ratios`.
SEED_OFFSET = 100_000
#: The hypotheses the fix is shown under (the replication and the thesis-defense hypothesis).
FIX_HYPOTHESES = ("baseline", "a_shared_noise")

#: The fix: the delta-range modelled as a delayed-state measurement (Brown and Hwang).
FIX = "delayed_state"


def with_fix(cfg: Config) -> Config:
    """``cfg`` with its delta-range modelled as a delayed-state measurement (``filter_model``)."""
    return with_measurement_options(cfg, "delta_range", filter_model=FIX)


@lru_cache(maxsize=64)
def _base_config(name: str) -> Config:
    """:func:`load_config` once per name (a Config is frozen; the study asks for each ~16 times)."""
    return load_config(name)


def hypothesis_config(name: str | Config, hypothesis: str, duration_s: float | None = None,
                      runs: int | None = None, fixed: bool = False) -> Config:
    """The configuration ``name`` under ``hypothesis`` (a key of :data:`HYPOTHESES`), resized.

    With ``fixed``, its delta-range is also modelled as a delayed-state measurement
    (:func:`with_fix`). The transformed configuration keeps its name (the store keys it by its
    content hash).
    """
    if hypothesis not in HYPOTHESES:
        raise ValueError(f"unknown hypothesis {hypothesis!r} (known: {', '.join(HYPOTHESES)})")
    cfg = _base_config(name) if isinstance(name, str) else name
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
        Keys of :data:`HYPOTHESES` (default: all that ``mode`` can run; a Monte Carlo-only one,
        ``exact`` False, is refused in covariance mode).
    filters : sequence of str
        Configuration names (default :data:`FILTERS`).
    mode : {"covariance", "monte_carlo"}
        Covariance analysis (exact, :func:`enrs.study.results.load_or_run_covariance`) or the
        Monte Carlo on each configuration's seed (:func:`enrs.study.results.load_or_run`).
    duration_s, runs : optional
        Resize (None: the configuration's own).
    workers : int
        Worker processes: the configurations (Monte Carlos or covariance analyses) run side by
        side, one to a worker.
    directory : path, optional
        Results store (default data/results).
    fixed : bool
        Model the delta-range as a delayed-state measurement (:func:`with_fix`).

    Returns
    -------
    DataFrame
        Index (hypothesis, filter), one column per output quantity.
    """
    if mode not in ("covariance", "monte_carlo"):
        raise ValueError(f"mode must be 'covariance' or 'monte_carlo', got {mode!r}")
    if hypotheses is None:
        keys = [h for h, hyp in HYPOTHESES.items() if hyp.exact or mode == "monte_carlo"]
    else:
        keys = list(hypotheses)
    if mode == "covariance":
        inexact = [h for h in keys if h in HYPOTHESES and not HYPOTHESES[h].exact]
        if inexact:
            raise ValueError(f"hypotheses {inexact} are Monte Carlo only (a residual map the covariance "
                             "analysis does not represent): use mode='monte_carlo'")
    cfgs = {(h, name): hypothesis_config(name, h, duration_s, runs, fixed=fixed)
            for h in keys for name in filters}
    todo = list({c.key(): c for c in cfgs.values()}.values())  # a switch a filter ignores: one file
    if mode == "covariance":
        # one analysis per distinct configuration, side by side (each is exact: no seeds)
        from enrs.study.results import load_or_run_covariance_many

        results = load_or_run_covariance_many(todo, workers=workers, directory=directory)
        done = {c.key(): quantity_row(res) for c, (res, _) in zip(todo, results, strict=True)}
    else:  # side by side, one Monte Carlo to a worker (results.load_or_run_many)
        from enrs.study.results import load_or_run_many

        done = {c.key(): quantity_row(ds) for c, (ds, _) in
                zip(todo, load_or_run_many(todo, workers=workers, directory=directory), strict=True)}
    return _frame({k: done[c.key()] for k, c in cfgs.items()})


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


# ---------------------------------------------------------------------------
# The signature: all nine quantities of the three families
# ---------------------------------------------------------------------------
#: The nine output quantities of the signature (enrs.models.errormap.OUTPUT_NAMES order).
QUANTITIES = ("latitude", "longitude", "altitude", "east_velocity", "north_velocity", "up_velocity",
              "east_tilt", "north_tilt", "azimuth")
_THESIS_COLUMNS = ("latitude_ft", "longitude_ft", "altitude_ft", "east_vel_fps", "north_vel_fps",
                   "up_vel_fps", "east_tilt_arcsec", "north_tilt_arcsec", "azimuth_arcsec")

#: Least share of the thesis' signature a hypothesis must explain to reproduce it (:func:`signature_rule`).
#: Stated before the nine-quantity runs (after the position ratios had been seen): half the squared
#: size of the thesis' log-ratio vector; any hypothesis
#: inside it also points the thesis' way (cosine >= 0.71), and an effect of the right shape but
#: less than ~30 % of the thesis' size (or overshooting it by 70 %) falls outside.
SIGNATURE_MIN_EXPLAINED = 0.5


def thesis_quantity_ratios() -> pd.DataFrame:
    """The thesis' velocity-aided / position-only ratio per family and quantity (Tables 5.5-5.8).

    From ``data/thesis/table_5_8.csv`` (the transcription tests/test_thesis_data.py checks);
    index the families of :data:`PAIRS`, columns :data:`QUANTITIES`.
    """
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "data" / "thesis" / "table_5_8.csv"
    t = pd.read_csv(path, comment="#").set_index("filter")
    rows = {fam: {q: float(t.loc[v, c]) / float(t.loc[p, c]) for q, c in zip(QUANTITIES, _THESIS_COLUMNS,
                                                                            strict=True)}
            for fam, (p, v) in PAIRS.items()}
    return pd.DataFrame(rows).T


def signature_vector(ratios: pd.DataFrame) -> np.ndarray:
    """The log-ratio vector (27,) of a (family x quantity) ratio table, family-major, natural logs."""
    return np.log(ratios.loc[list(PAIRS), list(QUANTITIES)].to_numpy(float)).ravel()


def signature_scores(s: np.ndarray, s_thesis: np.ndarray) -> tuple[float, float, float]:
    """(explained share E, cosine, rms distance) of log-ratio vector ``s`` against the thesis' ``s_thesis``.

    ``E = 1 - |s - s_thesis|^2 / |s_thesis|^2``: 1 for the thesis' own signature, 0 for no effect at
    all (every ratio 1, ``s = 0``), negative for an effect larger than the thesis' or in other
    quantities. A non-finite entry (a diverged filter) gives E = -inf and a NaN cosine.
    """
    s = np.asarray(s, float)
    s_thesis = np.asarray(s_thesis, float)
    if not np.all(np.isfinite(s)):
        return -np.inf, np.nan, np.inf
    d2 = float(np.sum((s - s_thesis) ** 2))
    norm = float(np.linalg.norm(s) * np.linalg.norm(s_thesis))
    cos = float(s @ s_thesis) / norm if norm > 0 else 0.0
    return 1.0 - d2 / float(s_thesis @ s_thesis), cos, float(np.sqrt(d2 / s.size))


def signature_rule() -> str:
    """The rule of :func:`signature_table`, in words (for the book)."""
    return ("the vector of the natural logarithms of the velocity-aided / position-only sigma_true ratios of "
            f"all {len(QUANTITIES)} quantities (position, velocity, tilts, azimuth) of the {len(PAIRS)} "
            "families "
            f"explains at least {SIGNATURE_MIN_EXPLAINED:.0%} of the thesis' vector: "
            "E = 1 - |s - s_thesis|^2 / |s_thesis|^2 >= " + f"{SIGNATURE_MIN_EXPLAINED:g}")


def quantity_ratios(sigma: pd.DataFrame, hypothesis: str) -> pd.DataFrame:
    """Velocity-aided / position-only sigma_true of ``hypothesis``: family (index) x quantity (columns)."""
    return pd.DataFrame({fam: sigma.loc[(hypothesis, v), list(QUANTITIES)] / sigma.loc[(hypothesis, p),
                                                                                       list(QUANTITIES)]
                         for fam, (p, v) in PAIRS.items()}).T


def signature_table(sigma: pd.DataFrame) -> pd.DataFrame:
    """The signature scores of every hypothesis in ``sigma`` (:func:`run_hypotheses`), the thesis first.

    Columns ``explained`` (E of :func:`signature_scores`), ``cosine``, ``rms_log`` (rms distance of
    the log ratios), ``reproduces`` (E >= :data:`SIGNATURE_MIN_EXPLAINED`) and, per family, the
    rms log ratio of its nine quantities over the thesis' (``<family>_rms``, which family misses).
    """
    th = thesis_quantity_ratios()
    s_th = signature_vector(th)
    rows = {"thesis": {"explained": 1.0, "cosine": 1.0, "rms_log": 0.0, "reproduces": True,
                       **{f"{fam}_rms": 0.0 for fam in PAIRS}}}
    for h in dict.fromkeys(sigma.index.get_level_values(0)):
        if not all((h, n) in sigma.index for n in FILTERS):
            continue
        r = quantity_ratios(sigma, h)
        s = signature_vector(r)
        e, cos, rms = signature_scores(s, s_th)
        row = {"explained": e, "cosine": cos, "rms_log": rms,
               "reproduces": bool(e >= SIGNATURE_MIN_EXPLAINED)}
        nq = len(QUANTITIES)
        for i, fam in enumerate(PAIRS):
            part = s[i * nq:(i + 1) * nq] - s_th[i * nq:(i + 1) * nq]
            row[f"{fam}_rms"] = float(np.sqrt(np.mean(part ** 2))) if np.all(np.isfinite(part)) else np.inf
        rows[h] = row
    out = pd.DataFrame(rows).T
    out["reproduces"] = out["reproduces"].astype(bool)
    return out


# ---------------------------------------------------------------------------
# The Monte Carlo table: the thesis' seeds, bootstrap intervals
# ---------------------------------------------------------------------------
def _bootstrap_sigma(e: np.ndarray, n_boot: int, rng: np.random.Generator, chunk: int = 200) -> np.ndarray:
    """Temporal averages of eq. D.2's sigma_true over ``n_boot`` resamplings of the runs of ``e``.

    ``e`` (runs, time, quantity); returns (n_boot, quantity). Each resampling draws the runs with
    replacement (multinomial counts) and reduces as the tables do (unbiased sample variance over
    the runs, square root, mean over the stored times), the variance scaled by N / (N - 1): a
    resample's variance has expectation (N - 1) / N of the sample's, which would bias a ratio of
    filters with different run counts (25 against 10: 3 %).
    """
    N = e.shape[0]
    flat = e.reshape(N, -1)
    sq = flat ** 2
    out = []
    for a in range(0, n_boot, chunk):
        W = rng.multinomial(N, np.full(N, 1.0 / N), size=min(chunk, n_boot - a)).astype(float)
        while True:  # a resample of one run repeated has no spread (likely only with very few runs): redraw
            one = (W > 0).sum(axis=1) < 2
            if not one.any():
                break
            W[one] = rng.multinomial(N, np.full(N, 1.0 / N), size=int(one.sum()))
        M = W @ flat / N
        s2 = (W @ sq - N * M ** 2) / (N - 1) * (N / (N - 1))
        sig = np.sqrt(np.maximum(s2, 0.0)).reshape(W.shape[0], e.shape[1], e.shape[2])
        out.append(sig.mean(axis=1))
    return np.concatenate(out)


def monte_carlo_table(hypotheses: Sequence[str] = MC_HYPOTHESES, duration_s: float | None = None,
                      runs: int | None = None, workers: int = 1, directory=None, n_boot: int = 2000,
                      level: float = 0.95, seed: int = 15) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The hypotheses by Monte Carlo on the thesis' seeds, the ratios with bootstrap intervals.

    Each configuration runs (or loads from the store) the Monte Carlo of :func:`run_hypotheses`
    ``mode="monte_carlo"``: its own seed (1991) and run count (10; 25 for 48-ENRS). The interval of
    each ratio comes from resampling each filter's runs independently (percentile bootstrap,
    ``n_boot`` draws, ``level``): conservative where the two filters' runs share truth draws, and,
    with 10 runs, somewhat narrower than the true sampling spread (the bootstrap's (N-1)/N).

    Returns
    -------
    ratios : DataFrame
        Index hypothesis; per family ``<family>_position`` / ``_velocity`` (as :func:`ratio_table`),
        ``_position_low`` / ``_high`` and ``_velocity_low`` / ``_high`` (the interval), and
        ``<family>_<quantity>`` for every quantity of :data:`QUANTITIES` (for :func:`signature_table`).
    sigma : DataFrame
        sigma_true (temporal averages) by (hypothesis, filter), as :func:`run_hypotheses`.
    """
    from enrs.engine import stats
    from enrs.study.results import load_or_run_many

    rng = np.random.default_rng(seed)
    lo_q, hi_q = (1.0 - level) / 2.0, (1.0 + level) / 2.0
    rows, sig_rows = {}, {}
    boots: dict = {}
    # every Monte Carlo first, side by side (a position-only filter a switch leaves alone is one file)
    todo = list({c.key(): c for c in (hypothesis_config(n, h, duration_s, runs) for h in hypotheses
                                      for pair in PAIRS.values() for n in pair)}.values())
    datasets = {c.key(): ds for c, (ds, _) in
                zip(todo, load_or_run_many(todo, workers=workers, directory=directory), strict=True)}
    for h in hypotheses:
        row = {}
        for fam, pair in PAIRS.items():
            est, bs = {}, {}
            for n in pair:
                cfg = hypothesis_config(n, h, duration_s, runs)
                key = cfg.key()
                if key not in boots:  # bootstrapped once per file, in the order of the table
                    ds = datasets[key]
                    e = np.asarray(ds["q_error"].values, float)
                    names = [str(q) for q in ds["quantity"].values]
                    idx = [names.index(q) for q in QUANTITIES]
                    e = e[:, :, idx]
                    boots[key] = (stats.sigma_true(e).mean(axis=0), _bootstrap_sigma(e, n_boot, rng))
                est[n], bs[n] = boots[key]
                sig_rows[(h, n)] = pd.Series(est[n], index=list(QUANTITIES))
            p, v = pair
            ratio = est[v] / est[p]
            rb = bs[v] / bs[p]
            for q, i in zip(QUANTITIES, range(len(QUANTITIES)), strict=True):
                row[f"{fam}_{q}"] = float(ratio[i])
            for part, qs in (("position", HORIZONTAL), ("velocity", VELOCITY)):
                ii = [QUANTITIES.index(q) for q in qs]
                row[f"{fam}_{part}"] = float(np.mean(ratio[ii]))
                dist = rb[:, ii].mean(axis=1)
                row[f"{fam}_{part}_low"] = float(np.quantile(dist, lo_q))
                row[f"{fam}_{part}_high"] = float(np.quantile(dist, hi_q))
        rows[h] = row
    return pd.DataFrame(rows).T, _frame(sig_rows)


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

    A configuration's draws run as one Monte Carlo, each run on its own draw's root seed
    (:func:`enrs.engine.run_monte_carlo`'s ``run_seeds``): each draw's numbers are those of its
    own Monte Carlo, bit for bit, and the runs share the cost of each step (six 10-run draws of
    22-DGPS-1 over 2 h took half the time of six Monte Carlos). The configurations run side by
    side, the costliest first.

    Returns
    -------
    DataFrame
        Index seed, one column per family (the position ratio).
    """
    from enrs.engine import prepare
    from enrs.engine.kalman import warm_compiled
    from enrs.engine.parallel import fork_imap
    from enrs.study.problem import build_problem

    if int(n_seeds) != n_seeds or n_seeds < 1:
        raise ValueError(f"n_seeds must be a positive integer, got {n_seeds!r}")
    jobs, keys = [], []
    seeds = None
    for fam in families:
        p, v = PAIRS[fam]
        for n in (p, v):
            cfg = _base_config(n).with_overrides(duration=duration_s)
            prep = prepare(build_problem(cfg), workers=workers)
            warm_compiled(prep.fdtype, update=bool(prep.n_updates))  # the workers inherit the kernels
            if n == p:
                seeds = [cfg.seed + i for i in range(int(n_seeds))]
            jobs.append(((cfg, prep), [s if (n == p or common_seed) else s + SEED_OFFSET for s in seeds]))
            keys.append((fam, n))
    # the costliest first (run-steps times the filter's size squared): the others fill the other worker
    order = sorted(range(len(jobs)), key=lambda i: -jobs[i][0][1].n_steps * jobs[i][0][0].runs
                   * jobs[i][0][1].n_f ** 2)
    got = {order[i]: draws for i, draws in fork_imap(_draws, [jobs[k] for k in order], workers)}
    out: dict[str, list] = {}
    for fam in families:
        ip, iv = keys.index((fam, PAIRS[fam][0])), keys.index((fam, PAIRS[fam][1]))
        out[fam] = [float(np.mean([got[iv][i][q] / got[ip][i][q] for q in HORIZONTAL]))
                    for i in range(int(n_seeds))]
    return pd.DataFrame(out, index=pd.Index(seeds, name="seed"))


def _draws(cfg_prep, seeds: Sequence[int]) -> list[dict]:
    """The Monte Carlos of a prepared configuration on each of ``seeds`` (its run count each), as the
    thesis' tables reduce them, run as one Monte Carlo (a root seed per run)."""
    from enrs.engine import run_monte_carlo, stats

    cfg, prep = cfg_prep
    R = int(cfg.runs)
    mc = run_monte_carlo(prep, runs=R * len(seeds), seed=int(seeds[0]), workers=1,
                         run_ids=list(range(R)) * len(seeds), run_seeds=[s for s in seeds for _ in range(R)])
    e = mc.arrays["q_error"]
    return [dict(zip(mc.output_names, stats.sigma_true(e[i * R:(i + 1) * R]).mean(axis=0), strict=True))
            for i in range(len(seeds))]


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
    signature : DataFrame
        :func:`signature_table`: every hypothesis' nine-quantity signature against the thesis'.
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
    signature: pd.DataFrame | None = None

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

    Parameters as :func:`run_hypotheses` (default: every hypothesis ``mode`` can run; the
    Monte Carlo-only ones are in :func:`monte_carlo_table`). With everything in the store
    (data/results) this only loads files.
    """
    sigma = run_hypotheses(hypotheses, mode=mode, duration_s=duration_s, runs=runs, workers=workers,
                           directory=directory)
    fix_h = [h for h in FIX_HYPOTHESES if h in sigma.index.get_level_values(0)]
    fixed = run_hypotheses(fix_h, mode=mode, duration_s=duration_s, runs=runs, workers=workers,
                           directory=directory, fixed=True)
    return AnomalyResult(sigma, fixed, pattern_table(ratio_table(sigma)), fix_table(sigma.loc[fix_h], fixed),
                         duration_s, mode, signature_table(sigma))
