"""From a validated configuration to an engine :class:`~enrs.engine.problem.Problem`.

The registry of :data:`enrs.study.config.MODEL_BLOCKS` names the model factories; this module
builds the truth and filter models (tuning applied), the measurement slots, the SV-change events
and the output-quantity map, and hands them to the generic engine.

It also applies the configuration's model readings (:data:`enrs.study.config.READINGS`), each in
one place and touching only what it names:

* ``rrs_atmosphere``: the range measurement's ``atmosphere`` option (coefficient 1 in ft or
  |d| for a fraction of range) and, for ``fraction``, the filter Q of the ``rrs_T{i}_atm``
  states replaced by their truth value;
* ``ins41_accel_misalignment``: the initial sigma of ``sigma_1``, ``sigma_2`` in every 41-state
  INS block (``table_a8``: that of ``sigma_3``; ``litton_frame``: the parameter file's 0);
* ``ins_gyro_misalignment``: ``negligible`` zeroes the initial sigma of the gyro misalignment and
  compliance states of the 72/93-state INS blocks;
* ``nrs_bias_q``: ``sec_5_2_1`` sets the filter Q of the RRS range bias, transponder position,
  GPS SV clock and SV position states to 1e-3 ft^2/s;
* ``nrs128_pr_variance``: ``sec_5_6`` gives the GPS pseudorange its own R (9 ft^2) in truth and
  filter instead of the file's 2 ft^2.

And the measurement option ``receiver_noise: state`` (DGPS pseudorange, delta-range; the
velocity-aiding study, :mod:`enrs.study.anomaly`): the truth model gets the receiver-noise states
of :func:`enrs.models.dgps.receiver_noise_model` (variance: the pseudorange's truth R), and the
engine's own noise of those measurements becomes :data:`STATE_NOISE_FLOOR` (the noise is in the
states); likewise ``range_noise: state`` (RRS range, range-rate) with the range-noise states of
:func:`enrs.models.rrs.range_noise_model` (variance: the range's truth R). The filter, its R and
its H are unchanged. The delta-range option ``filter_model: delayed_state`` (or
``stored_estimate``) adds the delayed copies ``prev_*`` of the states the filter's pseudorange
reads (:func:`enrs.models.dgps.delayed_copy_model`) to truth and filter, and the engine's copy
after each delta-range epoch (:class:`enrs.engine.problem.StateCopy`).
"""

from __future__ import annotations

import importlib
import re
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from enrs.engine import MeasurementSlot, Problem, TunedModel, discretize
from enrs.models import errormap
from enrs.models.base import CompositeModel
from enrs.models.measurements import build_measurement
from enrs.scenario.build import build_scenario, cache_dir
from enrs.study.config import _CHANNEL_KIND, MEASUREMENTS, MODEL_BLOCKS, BlockSpec, Config
from enrs.study.version import MODEL_VERSION

#: Filter Q of the bias states of reading ``nrs_bias_q = sec_5_2_1`` (sec. 5.2.1), ft^2/s.
SEC_5_2_1_BIAS_Q = 1.0e-3
_SEC_5_2_1_STATES = re.compile(r"rrs_br|rrs_T\d+_[xyz]|gps_sv\d+_(clk|[xyz])")
_ATM_STATE = re.compile(r"rrs_T\d+_atm")
_LEVEL_ACCEL_MISALIGNMENT = ("sigma_1", "sigma_2")
#: Engine noise variance of a measurement whose receiver noise is a truth state (``receiver_noise:
#: state``): the engine requires R > 0; 1e-12 ft^2 is 1e-6 ft rms, nothing beside the 9 ft^2.
STATE_NOISE_FLOOR = 1.0e-12
_PR_DEFAULT_R = 9.0  # DGPS pseudorange truth R, ft^2 (eqs. 4.8-4.9), when the file gives none
_RANGE_DEFAULT_R = 4.0  # RRS range truth R, ft^2 (eq. 3.18), when the file gives none


def _receiver_noise_block(cfg: Config):
    """The truth block of the receiver-noise states, or None (no measurement reads them)."""
    if not any(dict(ms.options).get("receiver_noise") == "state" for ms in cfg.measurements):
        return None
    from enrs.models import dgps

    pr = [ms for ms in cfg.measurements if ms.name == "dgps_pr"]
    var = float(pr[0].R_truth) if pr and pr[0].R_truth is not None else _PR_DEFAULT_R
    return TunedModel(dgps.receiver_noise_model(var), channel_fn=dgps.receiver_noise_channel_states,
                      channel_kind="sv")


def _range_noise_block(cfg: Config):
    """The truth block of the RRS range-noise states (``range_noise: state``), or None."""
    if not any(dict(ms.options).get("range_noise") == "state" for ms in cfg.measurements):
        return None
    from enrs.models import rrs

    rg = [ms for ms in cfg.measurements if ms.name == "range"]
    var = float(rg[0].R_truth) if rg and rg[0].R_truth is not None else _RANGE_DEFAULT_R
    return TunedModel(rrs.range_noise_model(var))


def _ins_sigma0(states, cfg: Config | None) -> dict[str, float]:
    """Initial-sigma replacements of an LN-93 block by the INS readings (empty for the baseline file)."""
    if cfg is None:
        return {}
    from enrs.models import ln93

    params = ln93.load_parameters()
    out: dict[str, float] = {}
    names = set(states.names)
    gyro_frame = any(ln93.MASTER[n].category == "gyro" and "misalignment" in ln93.MASTER[n].definition
                     for n in states.names)
    if (cfg.reading("ins41_accel_misalignment") == "table_a8" and set(_LEVEL_ACCEL_MISALIGNMENT) <= names
            and not gyro_frame):
        # Table A.8: six physical accelerometer misalignments, sigma_1, sigma_2 as the other four.
        # Only without gyro-misalignment states (the 41-state INS, where the gyro triad is the
        # frame); INS95 = the 93-state model, whose Litton frame has four, plus the two at zero.
        out.update({n: params.sigma0["sigma_3"] for n in _LEVEL_ACCEL_MISALIGNMENT})
    if cfg.reading("ins_gyro_misalignment") == "negligible":
        for n in states.names:
            st = ln93.MASTER[n]
            if st.category == "compliance" or (st.category == "gyro" and "misalignment" in st.definition):
                out[n] = 0.0
    return out


def _delayed_state(cfg: Config, filt_blocks: list):
    """(truth/filter copy block, StateCopy) of a delta-range with ``filter_model: delayed_state``, or None."""
    from enrs.engine import StateCopy
    from enrs.models import dgps
    from enrs.models.measurements import delayed_state_sources

    for slot, ms in enumerate(cfg.measurements):
        opts = dict(ms.options)
        if ms.name != "delta_range" or opts.get("filter_model", "instantaneous") == "instantaneous":
            continue
        states = CompositeModel("filter", tuple(filt_blocks)).states
        names = set(delayed_state_sources(states, opts.get("receiver_noise", "engine")))
        src = [st for st in states.states if st.name in names]
        block = dgps.delayed_copy_model(src, "DELAYED")
        return block, StateCopy(slot, tuple(st.name for st in src), block.states.names)
    return None


def _make_block(spec: BlockSpec, cfg: Config | None = None):
    """The model of one block (and its module); ``cfg`` applies the INS readings."""
    module, factory, kw = MODEL_BLOCKS[spec.block]
    try:
        mod = importlib.import_module(module)
    except ImportError as exc:
        raise ValueError(f"model block {spec.block}: module {module} is not available ({exc})") from None
    fn = getattr(mod, factory, None)
    if fn is None:
        raise ValueError(f"model block {spec.block}: {module}.{factory} does not exist")
    if "states" in kw:  # LN-93 subsets: the model has no tuning table (Table 5.9 is in Q_filter_add)
        if spec.tuning != "truth":
            raise ValueError(f"block {spec.block}: INS blocks take tuning 'truth' "
                             "(Table 5.9 goes in Q_filter_add)")
        states = getattr(mod, kw["states"])
        sigma0 = _ins_sigma0(states, cfg)
        if not sigma0:
            return fn(states), mod
        return fn(states, mod.load_parameters().with_sigma0(sigma0)), mod
    return fn(tuning=spec.tuning, **kw), mod


def _reading_q(cfg: Config, filt_names) -> tuple:
    """Filter Q replacements (state, value) of the model readings, over the filter's state names."""
    out = {}
    if cfg.reading("rrs_atmosphere") == "fraction":
        from enrs.models import rrs

        p = rrs.parameters()
        out.update({n: p.entry(n).q_truth for n in filt_names if _ATM_STATE.fullmatch(n)})
    if cfg.reading("nrs_bias_q") == "sec_5_2_1":
        out.update({n: SEC_5_2_1_BIAS_Q for n in filt_names if _SEC_5_2_1_STATES.fullmatch(n)})
    return tuple(sorted(out.items()))


def _measurement_options(cfg: Config, ms) -> dict:
    """Constructor options of one measurement: the file's plus those of the readings."""
    opts = dict(ms.options)
    if ms.name == "range":
        if "atmosphere" in opts:
            raise ValueError(f"config {cfg.name}: set the range atmosphere with 'readings: rrs_atmosphere', "
                             "not as a measurement option")
        opts["atmosphere"] = "ft" if cfg.reading("rrs_atmosphere") == "range_ft" else "fraction"
    return opts


def _annotate(spec: BlockSpec, model, mod, q_override: tuple, clock_scale: float, q_add: tuple = ()):
    """Wrap a block so the engine finds its channels and clock states by duck typing."""

    names = model.states
    chan_fn = getattr(mod, "channel_state_names", None)
    clock = ()
    if clock_scale != 1.0:
        clock = tuple(n for n in getattr(mod, "CLOCK_STATE_NAMES", ()) if n in names)
    q = tuple((n, v) for n, v in q_override if n in names)
    qa = tuple((n, v) for n, v in q_add if n in names)
    return TunedModel(
        model, Q_override=q, Q_add=qa, P0_scale=tuple((n, clock_scale) for n in clock),
        channel_fn=(None if chan_fn is None else _ChannelNames(chan_fn, names.names)),
        channel_kind=_CHANNEL_KIND.get(spec.block),
    )


@dataclass(frozen=True)
class _ChannelNames:
    """channel -> the block's states of that channel (only those the block has)."""

    fn: Any
    names: tuple

    def __call__(self, channel: int) -> list[str]:
        try:
            full = self.fn(channel)
        except (ValueError, TypeError):
            return []
        return [n for n in full if n in self.names]


def _scenario(profile: str):
    """The (cached) scenario of a flight profile."""
    return build_scenario(profile)


def _sv_events(sc) -> tuple:
    """The scenario's SV changes as engine events (time, channel, "sv")."""
    evs = getattr(sc, "sv_events", None)
    if evs is None:
        evs = getattr(sc, "events", ()) or ()
    out = []
    for ev in evs:
        t = getattr(ev, "t", getattr(ev, "time", None))
        if t is None or getattr(ev, "old", "") is None:  # the initial assignment is no change
            continue
        out.append((float(t), int(ev.channel), "sv"))
    return tuple(out)


#: Another code version's discretizations are deleted once none was written for this long (s).
STALE_VERSION_S = 3600.0
_PRUNED: set = set()


def disk_cache_on() -> None:
    """Keep discretizations on disk beside the scenario cache (``data/cache/discretization``).

    Keyed by :data:`enrs.study.version.MODEL_VERSION` (the results store's code digest), in a
    folder of that version, and by the inputs (:func:`enrs.engine.discretize.set_disk_cache`);
    ``ENRS_CACHE_DIR`` moves it with the scenario cache, ``ENRS_CACHE_DIR=off`` turns both off.
    A caller that chose already (its own ``set_disk_cache``) keeps its choice. Once per process,
    other versions' folders unwritten for :data:`STALE_VERSION_S` are deleted: every edit of the
    code makes a new version, and a thesis-size book's discretizations take gigabytes.
    """
    root = cache_dir()
    base = None if root is None else root.parent / "discretization"
    here = None if base is None else base / MODEL_VERSION
    discretize.set_disk_cache(here, MODEL_VERSION, default=True)
    if here is not None and discretize.disk_cache()[0] == here and base not in _PRUNED:
        _PRUNED.add(base)
        _prune_versions(base, MODEL_VERSION, STALE_VERSION_S)


def _prune_versions(base: Path, keep: str, age_s: float) -> None:
    """Delete the folders of ``base`` other than ``keep`` not modified for ``age_s`` seconds.

    A process of an old version still reading one finds its files gone and recomputes them.
    """
    if not base.is_dir():
        return
    now = time.time()
    for d in base.iterdir():
        try:
            if d.is_dir() and d.name != keep and now - d.stat().st_mtime > age_s:
                shutil.rmtree(d, ignore_errors=True)
        except OSError:  # raced with another process's pruning, or read-only: nothing to do
            pass


def build_problem(cfg: Config, check_psd: bool = False, scenario=None):
    """Resolve ``cfg`` into an :class:`enrs.engine.problem.Problem`.

    Parameters
    ----------
    cfg : Config
    check_psd : bool
        Record the smallest eigenvalue of the normalized P at the stored times (the
        ``min_eig`` array, NaN otherwise); the Monte Carlo then also warns when P loses
        definiteness (:func:`enrs.engine.montecarlo.filter_health`).
    scenario : Scenario, optional
        Use this scenario instead of building the one of ``cfg.profile``.

    Notes
    -----
    Switches the discretization disk cache on (:func:`disk_cache_on`) for the preparation
    that follows.
    """
    disk_cache_on()
    scale = float(cfg.clock_variance_scale)
    truth_blocks = []
    for spec in cfg.truth:
        m, mod = _make_block(spec, cfg)
        truth_blocks.append(_annotate(spec, m, mod, (), scale))
    for noise_block in (_receiver_noise_block(cfg), _range_noise_block(cfg)):
        if noise_block is not None:
            truth_blocks.append(noise_block)
    built = [_make_block(spec, cfg) for spec in cfg.filter]
    # the readings' filter Q first, the file's Q_filter over it (a file entry is explicit)
    qf = tuple({**dict(_reading_q(cfg, [n for m, _ in built for n in m.states.names])),
                **dict(cfg.Q_filter)}.items())
    filt_blocks = []
    for spec, (m, mod) in zip(cfg.filter, built, strict=True):
        filt_blocks.append(_annotate(spec, m, mod, qf, scale, tuple(cfg.Q_filter_add)))
    delayed = _delayed_state(cfg, filt_blocks)
    copies = ()
    if delayed is not None:  # the delayed copies in truth and filter (filter states are truth states)
        truth_blocks.append(delayed[0])
        filt_blocks.append(delayed[0])
        copies = (delayed[1],)
    truth = CompositeModel(f"{cfg.name} truth", tuple(truth_blocks))
    filt = CompositeModel(f"{cfg.name} filter", tuple(filt_blocks))
    for key, pairs in (("Q_filter", cfg.Q_filter), ("Q_filter_add", cfg.Q_filter_add)):
        missing = [n for n, _ in pairs if n not in filt.states]
        if missing:
            raise ValueError(f"config {cfg.name}: {key} names unknown filter state {missing[0]!r}")
    if scale != 1.0 and not any(b.P0_scale for b in filt_blocks):
        raise ValueError(f"config {cfg.name}: clock_variance_scale set but the filter has no clock states")
    sc = scenario if scenario is not None else _scenario(cfg.profile)
    traj = getattr(sc, "trajectory", None) or getattr(sc, "traj", None)
    if traj is None:
        raise ValueError(f"scenario of profile {cfg.profile} has no trajectory")
    slots = []
    for ms in cfg.measurements:
        opts = _measurement_options(cfg, ms)
        try:
            meas = build_measurement(MEASUREMENTS[ms.name], sc, truth.states, filt.states, **opts)
        except TypeError as exc:
            raise ValueError(f"measurement {ms.name}: bad options {dict(ms.options)} ({exc})") from None
        R_t = float(ms.R_truth) if ms.R_truth is not None else float(meas.R)
        R_f = float(ms.R_filter) if ms.R_filter is not None else R_t
        if getattr(meas, "noise_in_state", False):
            R_t = STATE_NOISE_FLOOR  # the receiver noise is the truth state's; the filter keeps its R
        if ms.name == "gps_pr" and cfg.reading("nrs128_pr_variance") == "sec_5_6":
            R_t = R_f = float(meas.R)  # sec. 5.6: the measurement's own 9 ft^2 in truth and filter
        slots.append(MeasurementSlot(meas, R_t, R_f))
    return Problem(
        name=cfg.name, traj=traj, truth=truth, filt=filt, measurements=tuple(slots), dt=float(cfg.dt),
        output_interval=float(cfg.output_interval), duration=cfg.duration, precision=cfg.precision,
        events=_sv_events(sc), output_fn=errormap.output_matrix, output_names=tuple(errormap.OUTPUT_NAMES),
        check_psd=check_psd, copies=copies,
    )


