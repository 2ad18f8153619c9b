"""From a validated configuration to an engine :class:`~enrs.engine.problem.Problem`.

The registry of :data:`enrs.study.config.MODEL_BLOCKS` names the model factories; this module
builds the truth and filter models (tuning applied), the measurement slots, the SV-change events
and the output-quantity map, and hands them to the generic engine.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

from enrs.engine import MeasurementSlot, Problem, TunedModel
from enrs.models import errormap
from enrs.models.base import CompositeModel
from enrs.models.measurements import build_measurement
from enrs.scenario.build import build_scenario
from enrs.study.config import _CHANNEL_KIND, MEASUREMENTS, MODEL_BLOCKS, BlockSpec, Config


def _make_block(spec: BlockSpec):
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
        return fn(getattr(mod, kw["states"])), mod
    return fn(tuning=spec.tuning, **kw), mod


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
    """
    scale = float(cfg.clock_variance_scale)
    qf = tuple(cfg.Q_filter)
    truth_blocks = []
    for spec in cfg.truth:
        m, mod = _make_block(spec)
        truth_blocks.append(_annotate(spec, m, mod, (), scale))
    filt_blocks = []
    for spec in cfg.filter:
        m, mod = _make_block(spec)
        filt_blocks.append(_annotate(spec, m, mod, qf, scale, tuple(cfg.Q_filter_add)))
    truth = CompositeModel(f"{cfg.name} truth", tuple(truth_blocks))
    filt = CompositeModel(f"{cfg.name} filter", tuple(filt_blocks))
    for key, pairs in (("Q_filter", qf), ("Q_filter_add", cfg.Q_filter_add)):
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
        try:
            meas = build_measurement(MEASUREMENTS[ms.name], sc, truth.states, filt.states,
                                              **dict(ms.options))
        except TypeError as exc:
            raise ValueError(f"measurement {ms.name}: bad options {dict(ms.options)} ({exc})") from None
        R_t = float(ms.R_truth) if ms.R_truth is not None else float(meas.R)
        R_f = float(ms.R_filter) if ms.R_filter is not None else R_t
        slots.append(MeasurementSlot(meas, R_t, R_f))
    return Problem(
        name=cfg.name, traj=traj, truth=truth, filt=filt, measurements=tuple(slots), dt=float(cfg.dt),
        output_interval=float(cfg.output_interval), duration=cfg.duration, precision=cfg.precision,
        events=_sv_events(sc), output_fn=errormap.output_matrix, output_names=tuple(errormap.OUTPUT_NAMES),
        check_psd=check_psd,
    )


