"""Filter configurations as data: ``configs/<NAME>.yaml``, validated into frozen dataclasses.

One file per filter of the thesis (Chapters III-V, Tables 5.1-5.8). A file names the truth
model and the filter model as lists of blocks, the measurements with their noise variances,
the profile, the Monte Carlo size, the seed and the numerics::

    name: 22-DGPS-P
    truth: [INS41, DGPS22]
    filter:
      - {block: INS20, tuning: filter}     # Table 5.9
      - {block: DGPS2, tuning: filter}     # Table 5.12 (clock rows)
    measurements:
      - {name: dgps_pr, R_filter: 30.0}    # Table 5.13
    profile: fighter
    runs: 10

Every key is checked on load; a bad value raises a one-line :class:`ValueError` naming it.
Block and measurement names map to constructors in :data:`MODEL_BLOCKS` and
:data:`MEASUREMENTS`; the model modules are imported only by :func:`build_problem`.

Tuning
------
A block's ``tuning`` selects which noise strengths its model is built with: ``truth`` (the
truth-model values) or ``filter`` (the thesis' "Filter Value" columns of Tables 5.9-5.12,
held by the model's own data file, so each value lives in one place). ``Q_filter`` replaces
further diagonal entries of the filter's Qc by state name; ``clock_variance_scale`` scales
the initial variances of the receiver-clock states of truth and filter (section 5.1.1).

Readings
--------
Where the printed thesis is unclear or contradicts itself, the configurations follow the
printed text wherever it is self-consistent (the *baseline*), and every other reading is a
named option, :data:`READINGS`, set per file under ``readings:``::

    readings:
      rrs_atmosphere: fraction      # the atmospheric state as a fraction of range

A reading has a baseline value (the one a file without the key gets), the alternatives, the
configurations it can act on, and its scope: ``"model"`` readings change the truth or filter
model or a measurement (so the results-cache key), ``"statistics"`` readings only how a table
entry is reduced from the stored result (:meth:`Config.statistics`; not in the key). A baseline
value written out is dropped, so it hashes as the file without it. :mod:`enrs.study.problem`
applies the model readings; :mod:`enrs.study.sensitivity` toggles each alone and measures it.
"""

from __future__ import annotations

import hashlib
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import yaml

from enrs.study.version import MODEL_VERSION

__all__ = [
    "CONFIG_DIR",
    "MODEL_BLOCKS",
    "MEASUREMENTS",
    "PROFILES",
    "READINGS",
    "Reading",
    "BlockSpec",
    "MeasurementSpec",
    "Config",
    "available_profiles",
    "plain_name",
    "canonical_numbers",
    "list_configs",
    "load_configs",
    "load_config",
    "parse_config",
    "config_summary",
]

#: Directory of the thesis' configurations.
CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs"

#: Model-block names -> (module, factory, keyword arguments). INS blocks are subsets of the
#: LN-93 model (Tables A.1-A.4, A.7-A.8); aiding blocks the RRS/GPS/DGPS models (Tables A.5,
#: A.6, A.9) and their reduced forms (sections 3.6, 4.4, 6.2.4).
MODEL_BLOCKS: dict[str, tuple[str, str, dict]] = {
    "INS93": ("enrs.models.ln93", "LN93Model", {"states": "INS93"}),
    # INS93 plus the two Table A.8 misalignments sigma_1, sigma_2 (initial sigma 0, no noise: zero
    # by the Litton frame definition), so a 41-state INS filter maps into the 93-state truth (6.2.2).
    "INS95": ("enrs.models.ln93", "LN93Model", {"states": "MASTER"}),
    "INS72": ("enrs.models.ln93", "LN93Model", {"states": "INS72"}),
    "INS41": ("enrs.models.ln93", "LN93Model", {"states": "INS41"}),
    "INS20": ("enrs.models.ln93", "LN93Model", {"states": "INS20"}),
    "RRS26": ("enrs.models.rrs", "model", {}),
    "RRS2": ("enrs.models.rrs", "bias_model", {}),
    "GPS30": ("enrs.models.gps", "model", {}),
    "GPS2": ("enrs.models.gps", "clock_model", {}),
    "DGPS22": ("enrs.models.dgps", "model", {}),
    "DGPS2": ("enrs.models.dgps", "clock_model", {}),
}
#: Blocks whose states are per channel, and of which kind of channel (for SV-change events).
_CHANNEL_KIND = {"RRS26": "transponder", "GPS30": "sv", "DGPS22": "sv", "GPS2": "sv", "DGPS2": "sv",
                 "RRS2": "transponder"}

#: Configuration measurement names -> names in enrs.models.measurements.MEASUREMENTS.
MEASUREMENTS: dict[str, str] = {
    "range": "rrs_range",  # eqs. 3.11-3.18, R = 4 ft^2 every 6 s
    "range_rate": "rrs_range_rate",  # eqs. 4.21-4.30, R = 0.09 ft^2/s^2 every 6 s
    "gps_pr": "gps_pseudorange",  # eqs. 3.26-3.33, R = 9 ft^2 (Stacey: 2 ft^2) every 10 s
    "dgps_pr": "dgps_pseudorange",  # eqs. 4.8-4.9, R = 9 ft^2 every 10 s
    "delta_range": "dgps_delta_range",  # eqs. 4.10-4.20, R = 0.16 ft^2/s^2 every 10 s
}

#: The thesis' flight profiles; any other ``data/profiles/<name>.yaml`` is accepted too
#: (:func:`available_profiles`).
PROFILES = ("fighter", "straight", "racetrack")

#: A plain file name: the configuration's name becomes ``data/results/<name>-<key>.nc``, so it must not
#: carry a path separator, start with a dot or be empty.
_PLAIN_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+-]{0,99}")

PRECISIONS = ("float64", "float32")
TUNINGS = ("truth", "filter")


# ---------------------------------------------------------------------------
# Readings: the baseline is the printed thesis; every other reading a named option
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Reading:
    """One named reading of the thesis: its values, the baseline and where it acts.

    Parameters
    ----------
    name : str
        The key under ``readings:`` in a configuration file.
    baseline : str
        The value a file without the key gets: the thesis as printed where it is self-consistent.
    values : tuple of (str, str)
        Every value (the baseline first) with a one-line meaning.
    scope : {"model", "statistics"}
        ``"model"``: changes the problem (truth, filter, measurement; part of the cache key);
        ``"statistics"``: changes only the reduction of a stored result to a table entry.
    where : str
        Thesis sections, equations and tables concerned.
    reason : str
        Why the baseline is the baseline, and what the alternatives stand for.
    applies_to : str
        In words, the configurations the reading can act on (:meth:`applies` decides).
    """

    name: str
    baseline: str
    values: tuple
    scope: str
    where: str
    reason: str
    applies_to: str

    @property
    def value_names(self) -> tuple[str, ...]:
        """The values, baseline first."""
        return tuple(v for v, _ in self.values)

    @property
    def alternatives(self) -> tuple[str, ...]:
        """The non-baseline values."""
        return tuple(v for v in self.value_names if v != self.baseline)

    def meaning(self, value: str) -> str:
        """The one-line meaning of ``value``."""
        return dict(self.values)[value]

    def applies(self, cfg: Config) -> bool:
        """Whether the reading can change anything in ``cfg`` (see :data:`_APPLIES`)."""
        return _APPLIES[self.name](cfg)


def _blocks_of(cfg) -> set[str]:
    return {b.block for b in cfg.truth} | {b.block for b in cfg.filter}


def _measurement_names(cfg) -> set[str]:
    return {m.name for m in cfg.measurements}


#: Which configurations each reading acts on.
_APPLIES = {
    "rrs_atmosphere": lambda c: "RRS26" in {b.block for b in c.truth} and "range" in _measurement_names(c),
    "average_window": lambda c: True,
    "d2_form": lambda c: True,
    "ins41_accel_misalignment": lambda c: "INS41" in _blocks_of(c),
    "ins_gyro_misalignment": lambda c: bool(_blocks_of(c) & {"INS72", "INS93"}),
    "nrs_bias_q": lambda c: {"RRS26", "GPS30"} <= {b.block for b in c.filter},
    "nrs128_pr_variance": lambda c: ("INS72" in {b.block for b in c.truth}
                                     and "gps_pr" in _measurement_names(c)),
}

#: The readings (issue 14): name -> :class:`Reading`. docs/notes/readings.md gives each its reason
#: and measured effect.
READINGS: dict[str, Reading] = {r.name: r for r in (
    Reading(
        "rrs_atmosphere", "range_ft",
        (("range_ft", "eq. 3.18 as printed: the state is a range error in ft entering with coefficient 1; "
                      "P0 1e-10 ft^2, truth Q 6.67e-13 ft^2/s, filter Q 6.66e-6 ft^2/s (Table 5.10)"),
         ("fraction", "a fraction of range (PPM of eq. 3.8): range error = state x |d| (H = -|d|); the "
                      "filter Q of Table 5.10 replaced by the truth value 6.67e-13 1/s"),
         ("fraction_printed_q", "a fraction of range with the printed filter Q 6.66e-6 1/s kept")),
        "model", "eqs. 3.8, 3.10, 3.18; Table 5.10",
        "P0 = 1e-10, H = 1 and the filter Q 6.66e-6 of Table 5.10 are consistent with one another only if "
        "the state is a range error in ft (then it is negligible: 1e-5 ft rms); only the label '(PPM)^2' of "
        "eq. 3.8 says otherwise. Read as a fraction of range (the physically realistic 10 PPM rms, 1.9 ft at "
        "the fighter's median slant range) the printed filter Q would be a 3 % of range stationary error "
        "that voids every range measurement, so that reading needs the filter Q replaced too.",
        "configurations with the 26-state RRS in the truth and range measurements"),
    Reading(
        "average_window", "all",
        (("all", "temporal average over every stored time, t = 0 (the prior) included"),
         ("no_prior", "temporal average from the first stored time after t = 0 (the prior dropped)")),
        "statistics", "sec. 5.2.1; Tables 5.1-5.8",
        "The thesis defines a table entry as 'the average of the ensemble average for the 2-hour "
        "trajectories' and says no more; the baseline averages every stored time. Dropping the t = 0 "
        "sample (the 100 ft prior position sigma) shows how much one sample among 721 weighs.",
        "every configuration"),
    Reading(
        "d2_form", "unbiased",
        (("unbiased", "sigma_true^2 = (sum e^2 - N M^2) / (N - 1), the sample variance about the mean "
                      "(Maybeck vol. 1, eq. 6-80, the thesis' reference 14)"),
         ("printed", "eq. D.2 as printed: sum e^2 / (N - 1) - M^2 / N")),
        "statistics", "eq. D.2 (Appendix D)",
        "Eq. D.2 calls sigma_true the square root of P_e, the true error covariance plotted about the mean "
        "(M +/- sigma_true); the printed M^2 / N term does not remove the mean (for zero-mean errors it "
        "estimates 1.10 sigma^2 at N = 10), so the printed formula contradicts its own definition and its "
        "cited source; the unbiased form is most likely what MSOFE computed. Covariance analysis gives the "
        "expectation of the squared estimator for the configuration's N runs.",
        "every configuration"),
    Reading(
        "ins41_accel_misalignment", "table_a8",
        (("table_a8", "Table A.8 as printed: six accelerometer misalignments, sigma_1 and sigma_2 with the "
                      "initial sigma of the other four (data/ln93_parameters.csv, sigma_3)"),
         ("litton_frame", "sigma_1 = sigma_2 = 0 (the 93-state frame: the X-Y accelerometer plane defines "
                          "level; the parameter file's value)")),
        "model", "Tables A.3, A.8, B.4; sec. 3.4",
        "The 41-state model has no gyro misalignment states, so the gyro triad defines its frame and all six "
        "accelerometer misalignments Table A.8 lists are physical (5 arcsec is 24 ug in 1-g flight, 145 ug "
        "at 6 g). Zeroing two of them makes the 41-state model an exact reduction of the 93-state one, which "
        "the thesis does not say it did.",
        "configurations with the 41-state INS (truth or filter)"),
    Reading(
        "ins_gyro_misalignment", "public",
        (("public", "the public stand-ins of data/ln93_parameters.csv: gyro misalignments 5 arcsec, "
                    "compliance 1 arcsec/g"),
         ("negligible", "gyro misalignment and compliance initial variances zero (what the thesis' 1 % "
                        "agreement of the 41- and 93-state models implies, sec. 6.1.1.1, Appendix C)")),
        "model", "Tables A.2, A.4; sec. 3.4, 6.1.1.1; Appendix C",
        "The Litton values are not public; the stand-ins make gyro misalignment 80-88 % of the 93-state "
        "error, so the 72-state INS of the 128-state NRS carries an error source the 41-state INS lacks "
        "and the 128- vs 97-state comparison measures the stand-ins. The thesis' 41-vs-93 agreement within "
        "1 % implies these values were negligible on its profile.",
        "configurations with the 72- or 93-state INS (the 128-state NRS)"),
    Reading(
        "nrs_bias_q", "tables",
        (("tables", "the filter Q of Tables 5.10-5.11 (the final values, sec. 5.6)"),
         ("sec_5_2_1", "Q = 1e-3 ft^2/s on the RRS range bias, transponder position, GPS SV clock and SV "
                       "position states (sec. 5.2.1: 'a dynamics noise strength Q(t) addition of "
                       "approximately 1e-3 ft^2/sec'), the other states as in the tables")),
        "model", "sec. 5.2.1, 5.2.2, 5.6; Tables 5.10-5.11",
        "Section 5.6 presents Tables 5.10-5.11 as the final tuning values of the filters; sec. 5.2.1 "
        "describes the tuning of the 128-state NRS as 'approximately 1e-3' on the bias states, and 5.2.2 the "
        "97-state NRS' as similar. The tables are exact numbers, the text an approximation: the tables are "
        "the baseline.",
        "the full-order NRS filters (26-state RRS and 30-state GPS in the filter: 128-, 97-NRS)"),
    Reading(
        "nrs128_pr_variance", "stacey",
        (("stacey", "pseudorange R = 2 ft^2 in truth and filter (sec. 3.3.3.3, 3.5: Stacey's value)"),
         ("sec_5_6", "R = 9 ft^2 in truth and filter (sec. 5.6: 'the full-order GPS/DGPS filters "
                     "measurement noise variance is always 9 ft^2')")),
        "model", "sec. 3.3.3.3, 3.5, 5.6; Table 5.13",
        "Section 3.3.3.3 says Stacey used 2 ft^2 and that the 97-state NRS truth 'also has slightly higher "
        "noise' (9 ft^2); sec. 5.6 says every full-order filter used 9 ft^2. The specific statement about "
        "Stacey's filter is the baseline; the general one the alternative.",
        "the 128-state NRS (72-state INS truth with GPS pseudorange)"),
)}
_SCOPES = ("model", "statistics")


def _fail(where: str, msg: str) -> None:
    raise ValueError(f"{where}: {msg}")


def available_profiles() -> list[str]:
    """Names of the flight profiles in ``data/profiles`` (every ``<name>.yaml`` there), sorted."""
    from enrs.scenario.profiles import profile_names  # reads PROFILE_DIR at call time

    return profile_names()


def plain_name(name, what: str = "config name") -> str:
    """``name`` if it is a plain file name (letters, digits, ``. _ + -``; no separator, no leading dot).

    Raises
    ------
    ValueError
        One line naming the bad value.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"{what} must be a non-empty string, got {name!r}")
    if not _PLAIN_NAME.fullmatch(name):
        raise ValueError(f"{what} {name!r} is not a plain file name (letters, digits and . _ + -, "
                         "not starting with a dot, no path separators, at most 100 characters)")
    return name


def canonical_numbers(value):
    """Numbers in one spelling for the cache key: 60, 60.0 and 6e1 hash alike (bools stay bools)."""
    if isinstance(value, Mapping):
        return {str(k): canonical_numbers(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [canonical_numbers(v) for v in value]
    if isinstance(value, float) and math.isfinite(value) and value.is_integer():
        return int(value)
    return value


@dataclass(frozen=True)
class BlockSpec:
    """One block of a truth or filter model: a registry name and its tuning."""

    block: str
    tuning: str = "truth"

    def __post_init__(self) -> None:
        if self.block not in MODEL_BLOCKS:
            raise ValueError(f"unknown model block {self.block!r} (known: {', '.join(MODEL_BLOCKS)})")
        if self.tuning not in TUNINGS:
            raise ValueError(f"block {self.block}: unknown tuning {self.tuning!r} (expected truth or filter)")


@dataclass(frozen=True)
class MeasurementSpec:
    """One measurement: registry name, noise variances and constructor options.

    ``R_truth`` None keeps the measurement's own value; ``R_filter`` None means R_truth.
    ``options`` is a tuple of (key, value) pairs (frozen) passed to the constructor.
    """

    name: str
    R_truth: float | None = None
    R_filter: float | None = None
    options: tuple = ()

    def __post_init__(self) -> None:
        if self.name not in MEASUREMENTS:
            raise ValueError(f"unknown measurement {self.name!r} (known: {', '.join(MEASUREMENTS)})")
        for key in ("R_truth", "R_filter"):
            v = getattr(self, key)
            if v is not None and not (isinstance(v, (int, float)) and not isinstance(v, bool)
                                      and math.isfinite(v) and v > 0):
                raise ValueError(f"measurement {self.name}: {key} must be a positive number, got {v!r}")
            if v is not None:
                object.__setattr__(self, key, float(v))


@dataclass(frozen=True)
class Config:
    """A validated filter configuration (see the module docstring for the keys)."""

    name: str
    truth: tuple[BlockSpec, ...]
    filter: tuple[BlockSpec, ...]
    measurements: tuple[MeasurementSpec, ...]
    profile: str = "fighter"
    runs: int = 10
    seed: int = 1991
    precision: str = "float64"
    clock_variance_scale: float = 1.0
    dt: float = 2.0
    output_interval: float = 10.0
    duration: float | None = None
    Q_filter: tuple = ()
    Q_filter_add: tuple = ()
    readings: tuple = ()
    description: str = ""
    source: str = ""
    notes: tuple = field(default=(), compare=True)

    def __post_init__(self) -> None:
        plain_name(self.name)
        w = f"config {self.name!r}"
        if not self.truth:
            _fail(w, "truth model has no blocks")
        if not self.filter:
            _fail(w, "filter model has no blocks")
        known = available_profiles()
        if not isinstance(self.profile, str) or self.profile not in known:
            _fail(w, f"unknown profile {self.profile!r} (known: {', '.join(known)})")
        if not _is_int(self.runs) or self.runs < 1:
            _fail(w, f"runs must be a positive integer, got {self.runs!r}")
        if not _is_int(self.seed) or self.seed < 0:
            _fail(w, f"seed must be a non-negative integer, got {self.seed!r}")
        if self.precision not in PRECISIONS:
            _fail(w, f"precision must be float64 or float32, got {self.precision!r}")
        for key in ("clock_variance_scale", "dt", "output_interval"):
            v = getattr(self, key)
            if not _is_num(v) or not v > 0:
                _fail(w, f"{key} must be a positive number, got {v!r}")
            object.__setattr__(self, key, float(v))  # one type whatever the spelling (60 or 60.0)
        r = self.output_interval / self.dt
        if abs(r - round(r)) > 1e-9 * r:
            _fail(w, f"output_interval {self.output_interval!r} is not a multiple of dt {self.dt!r}")
        if self.duration is not None:
            self._check_duration(w)
        for key in ("Q_filter", "Q_filter_add"):
            for n, v in getattr(self, key):
                if not isinstance(n, str):
                    _fail(w, f"{key} key {n!r} is not a state name")
                if not _is_num(v) or not (v >= 0 and math.isfinite(v)):
                    _fail(w, f"{key}[{n}] = {v!r} is not >= 0 (a diagonal Q must stay PSD)")
            object.__setattr__(self, key, tuple((n, float(v)) for n, v in getattr(self, key)))
        self._check_readings(w)
        for label, specs in (("truth", self.truth), ("filter", self.filter)):
            names = [b.block for b in specs]
            if len(set(names)) != len(names):
                _fail(w, f"{label} model repeats a block: {names}")
        names = [m.name for m in self.measurements]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:  # a copy would be processed twice per epoch, as if two independent sensors measured it
            _fail(w, f"measurement {twice[0]!r} is listed {names.count(twice[0])} times (list it once)")

    def _check_readings(self, w: str) -> None:
        """Known names and values, applicable here; baseline values dropped; sorted (one spelling)."""
        items = self.readings.items() if isinstance(self.readings, Mapping) else self.readings
        out = {}
        for item in items:
            if not (isinstance(item, tuple) and len(item) == 2):
                _fail(w, f"readings must be (name, value) pairs, got {item!r}")
            name, value = item
            r = READINGS.get(name)
            if r is None:
                _fail(w, f"unknown reading {name!r} (known: {', '.join(READINGS)})")
            if value not in r.value_names:
                _fail(w, f"reading {name}: unknown value {value!r} (known: {', '.join(r.value_names)})")
            if name in out:
                _fail(w, f"reading {name} given twice")
            if value != r.baseline and not r.applies(self):
                _fail(w, f"reading {name} does not act on this configuration (it acts on {r.applies_to})")
            out[name] = value
        object.__setattr__(self, "readings",
                           tuple(sorted((n, v) for n, v in out.items() if v != READINGS[n].baseline)))

    def reading(self, name: str) -> str:
        """The value of reading ``name`` (its baseline unless the configuration sets another)."""
        if name not in READINGS:
            raise ValueError(f"unknown reading {name!r} (known: {', '.join(READINGS)})")
        return dict(self.readings).get(name, READINGS[name].baseline)

    def with_reading(self, name: str, value: str) -> Config:
        """A copy with reading ``name`` set to ``value`` (validated; the baseline value removes it)."""
        if name not in READINGS:
            raise ValueError(f"unknown reading {name!r} (known: {', '.join(READINGS)})")
        d = dict(self.readings)
        d[name] = value
        return replace(self, readings=tuple(d.items()))

    def statistics(self) -> dict:
        """How a table entry is reduced from a result, by the statistics readings.

        Returns
        -------
        dict
            ``t_start`` (s; None = every stored time, reading ``average_window``) and ``printed``
            (eq. D.2 as printed, reading ``d2_form``): the keyword arguments of
            :func:`enrs.engine.stats.table_row`.
        """
        t_start = None if self.reading("average_window") == "all" else self.output_interval
        return {"t_start": t_start, "printed": self.reading("d2_form") == "printed"}

    def _check_duration(self, w: str) -> None:
        """A duration must hold at least one step and end on an output time (else it is cut short)."""
        d = self.duration
        if not _is_num(d) or not d > 0:
            _fail(w, f"duration must be a positive number or null, got {d!r}")
        d = float(d)
        object.__setattr__(self, "duration", d)
        if d < self.dt:
            _fail(w, f"duration {d:g} s is shorter than the step dt = {self.dt:g} s (zero steps)")
        n = d / self.output_interval
        if abs(n - round(n)) > 1e-9 * max(n, 1.0):
            oi = self.output_interval
            lo = math.floor(n) * oi
            if lo == 0:
                _fail(w, f"duration {d:g} s is shorter than the output interval {oi:g} s "
                         f"(nothing after t = 0 would be recorded); use {oi:g}")
            _fail(w, f"duration {d:g} s is not a multiple of the output interval {oi:g} s "
                     f"(the record would stop at {lo:g} s); use {lo:g} or {lo + oi:g}")

    # --- derived ----------------------------------------------------------
    def to_dict(self) -> dict:
        """Plain-data form (what the YAML holds), canonical order."""
        d = {
            "name": self.name,
            "description": self.description,
            "source": self.source,
            "truth": [{"block": b.block, "tuning": b.tuning} for b in self.truth],
            "filter": [{"block": b.block, "tuning": b.tuning} for b in self.filter],
            "measurements": [
                {"name": m.name, "R_truth": m.R_truth, "R_filter": m.R_filter, "options": dict(m.options)}
                for m in self.measurements
            ],
            "profile": self.profile,
            "runs": self.runs,
            "seed": self.seed,
            "precision": self.precision,
            "clock_variance_scale": self.clock_variance_scale,
            "dt": self.dt,
            "output_interval": self.output_interval,
            "duration": self.duration,
            "Q_filter": dict(self.Q_filter),
            "Q_filter_add": dict(self.Q_filter_add),
            "readings": dict(self.readings),
            "notes": list(self.notes),
        }
        return d

    def to_yaml(self) -> str:
        """Canonical YAML text of the configuration (round-trips through :func:`parse_config`)."""
        return yaml.safe_dump(self.to_dict(), sort_keys=False, default_flow_style=None, width=110)

    def key(self, model_version: str = MODEL_VERSION) -> str:
        """Hash of everything that changes the numbers (description, source and notes excluded).

        Numbers are hashed in one spelling (``duration: 60`` in a file, ``--duration 60`` and 60.0
        give the same key). Readings of scope ``"statistics"`` are left out (they change only the
        reduction of a stored result, not the result), and a configuration without readings
        hashes without the key, as before readings existed.
        """
        keys = self.__dict__.get("_keys")
        if keys is None:  # memoized per instance (frozen: the fields never change); ~6 ms of YAML each
            keys = {}
            object.__setattr__(self, "_keys", keys)
        if model_version not in keys:
            d = self.to_dict()
            for k in ("description", "source", "notes"):
                d.pop(k)
            model = {n: v for n, v in d.pop("readings").items() if READINGS[n].scope == "model"}
            if model:
                d["readings"] = model
            text = yaml.safe_dump(canonical_numbers(d), sort_keys=True) + "\nMODEL_VERSION=" + model_version
            keys[model_version] = hashlib.sha256(text.encode()).hexdigest()[:16]
        return keys[model_version]

    def with_overrides(self, **kw) -> Config:
        """A copy with some keys replaced (validated again); None values are ignored."""
        kw = {k: v for k, v in kw.items() if v is not None}
        unknown = set(kw) - set(self.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown configuration key {sorted(unknown)[0]!r}")
        return replace(self, **kw)


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


_TOP_KEYS = {
    "name", "description", "source", "truth", "filter", "measurements", "profile", "runs", "seed",
    "precision", "clock_variance_scale", "dt", "output_interval", "duration", "Q_filter", "Q_filter_add",
    "readings", "notes",
}  # fmt: skip
_REQUIRED = ("name", "truth", "filter", "measurements")


def _blocks(value, where: str, default_tuning: str) -> tuple[BlockSpec, ...]:
    if not isinstance(value, list):
        _fail(where, f"must be a list of blocks, got {value!r}")
    out = []
    for item in value:
        if isinstance(item, str):
            out.append(BlockSpec(item, default_tuning))
        elif isinstance(item, Mapping):
            bad = set(item) - {"block", "tuning"}
            if bad:
                _fail(where, f"unknown key {sorted(bad)[0]!r} in block {dict(item)!r}")
            if "block" not in item:
                _fail(where, f"block entry without 'block': {dict(item)!r}")
            out.append(BlockSpec(item["block"], item.get("tuning", default_tuning)))
        else:
            _fail(where, f"bad block entry {item!r}")
    return tuple(out)


def _measurements(value, where: str) -> tuple[MeasurementSpec, ...]:
    if not isinstance(value, list):
        _fail(where, f"must be a list, got {value!r}")
    out = []
    for item in value:
        if isinstance(item, str):
            out.append(MeasurementSpec(item))
            continue
        if not isinstance(item, Mapping) or "name" not in item:
            _fail(where, f"bad measurement entry {item!r}")
        bad = set(item) - {"name", "R_truth", "R_filter", "options"}
        if bad:
            _fail(where, f"unknown key {sorted(bad)[0]!r} in measurement {item['name']!r}")
        opts = item.get("options") or {}
        if not isinstance(opts, Mapping):
            _fail(where, f"options of {item['name']!r} must be a mapping, got {opts!r}")
        out.append(MeasurementSpec(item["name"], item.get("R_truth"), item.get("R_filter"),
                                   tuple(sorted(opts.items()))))
    return tuple(out)


def parse_config(data: Any, where: str = "config") -> Config:
    """Validate plain data (a parsed YAML mapping) into a :class:`Config`.

    Raises
    ------
    ValueError
        One line, naming the file (``where``) and the bad key or value.
    """
    if not isinstance(data, Mapping):
        _fail(where, f"top level must be a mapping, got {type(data).__name__}")
    unknown = set(data) - _TOP_KEYS
    if unknown:
        _fail(where, f"unknown key {sorted(unknown)[0]!r}")
    for k in _REQUIRED:
        if k not in data:
            _fail(where, f"missing key {k!r}")
    q = data.get("Q_filter") or {}
    qa = data.get("Q_filter_add") or {}
    for key, val in (("Q_filter", q), ("Q_filter_add", qa)):
        if not isinstance(val, Mapping):
            _fail(where, f"{key} must be a mapping of state name to value, got {val!r}")
    readings = data.get("readings") or {}
    if not isinstance(readings, Mapping):
        _fail(where, f"readings must be a mapping of reading name to value, got {readings!r}")
    notes = data.get("notes") or []
    if not isinstance(notes, list) or not all(isinstance(n, str) for n in notes):
        _fail(where, "notes must be a list of strings")
    kw = {k: data[k] for k in ("profile", "runs", "seed", "precision", "clock_variance_scale", "dt",
                               "output_interval", "duration") if k in data}
    for k in ("description", "source"):
        if k in data and not isinstance(data[k], (str, type(None))):
            _fail(where, f"{k} must be a string")
    # YAML reads 1e-4 without a dot as a string; accept numeric strings for float keys.
    for k in ("clock_variance_scale", "dt", "output_interval", "duration"):
        if isinstance(kw.get(k), str):
            try:
                kw[k] = float(kw[k])
            except ValueError:
                _fail(where, f"{k} must be a number, got {kw[k]!r}")
    try:
        return Config(
            name=data["name"],
            description=data.get("description") or "",
            source=data.get("source") or "",
            truth=_blocks(data["truth"], f"{where}: truth", "truth"),
            filter=_blocks(data["filter"], f"{where}: filter", "filter"),
            measurements=_measurements(data["measurements"], f"{where}: measurements"),
            Q_filter=tuple(sorted((str(k), _num(v, f"{where}: Q_filter[{k}]")) for k, v in q.items())),
            Q_filter_add=tuple(sorted((str(k), _num(v, f"{where}: Q_filter_add[{k}]"))
                                      for k, v in qa.items())),
            readings=tuple((str(k), v) for k, v in readings.items()),
            notes=tuple(notes),
            **kw,
        )
    except ValueError as exc:
        msg = str(exc)
        raise ValueError(msg if msg.startswith(where) else f"{where}: {msg}") from None


def _num(v, where):
    if isinstance(v, str):
        try:
            return float(v)
        except ValueError:
            _fail(where, f"not a number: {v!r}")
    return v


def list_configs(directory: Path | str | None = None) -> list[str]:
    """Names of the configurations in ``configs/`` (file stems), sorted."""
    d = Path(directory) if directory is not None else CONFIG_DIR
    return sorted(p.stem for p in d.glob("*.yaml"))


def load_config(name_or_path: str | Path, directory: Path | str | None = None) -> Config:
    """Load and validate ``configs/<name>.yaml`` (or a path to a YAML file).

    Raises
    ------
    ValueError
        One line naming the file and the bad key or value (a YAML syntax error included).
    """
    p = Path(name_or_path)
    if p.suffix not in (".yaml", ".yml"):
        d = Path(directory) if directory is not None else CONFIG_DIR
        plain_name(str(name_or_path), "configuration name")  # never a path out of configs/
        p = d / f"{name_or_path}.yaml"
        if not p.is_file():
            known = ", ".join(list_configs(d)) or "none"
            raise ValueError(f"unknown configuration {str(name_or_path)!r} (known: {known})")
    if not p.is_file():
        raise ValueError(f"configuration file {str(p)!r} does not exist")
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        first = str(exc).splitlines()[0] if str(exc) else "YAML error"
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}" if mark is not None else ""
        raise ValueError(f"{p.name}: malformed YAML{at} ({first})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{p.name}: cannot be read ({exc})") from None
    cfg = parse_config(data, p.name)
    if p.stem != cfg.name and p.parent == (Path(directory) if directory else CONFIG_DIR):
        raise ValueError(f"{p.name}: name {cfg.name!r} differs from the file name")
    return cfg


def load_configs(directory: Path | str | None = None) -> tuple[list[Config], list[str]]:
    """Every configuration of ``configs/`` that loads, and a one-line error for each that does not.

    One broken file does not hide the others (``enrs list`` prints the good ones and reports the bad).

    Returns
    -------
    configs : list of Config
        In name order.
    errors : list of str
        One line per file that failed to load (its :class:`ValueError` message).
    """
    good, bad = [], []
    for name in list_configs(directory):
        try:
            good.append(load_config(name, directory))
        except ValueError as exc:
            bad.append(str(exc).splitlines()[0] if str(exc) else f"{name}.yaml: invalid")
    return good, bad


def config_summary(cfg: Config) -> dict:
    """A short dict for listings: name, truth/filter blocks, measurements, profile, runs."""
    return {
        "name": cfg.name,
        "truth": "+".join(b.block for b in cfg.truth),
        "filter": "+".join(b.block for b in cfg.filter),
        "measurements": ",".join(m.name for m in cfg.measurements),
        "profile": cfg.profile,
        "runs": cfg.runs,
    }

