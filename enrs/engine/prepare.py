"""Preparation, once per configuration: discretization, schedule, events, output matrices.

:func:`prepare` turns a :class:`~enrs.engine.problem.Problem` into a :class:`Prepared`, shared
by every run (and inherited by forked workers): Phi_k, Qd_k block by block along the profile
(the filter's from its own F and tuned Qc), the measurement epochs, the SV-change resets and
the output-quantity matrices.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from enrs.engine.discretize import discretize, discretize_along, sqrt_along, step_indices
from enrs.engine.kalman import PropagationPlan
from enrs.engine.problem import Problem, _check_psd, is_diagonal, psd_sqrt
from enrs.engine.threads import blas_threads


@dataclass
class _BlockDisc:
    """Discretization of one diagonal block: Phi and Qd (or its square root)."""

    sl: slice
    phi: np.ndarray  # (nb, nb) if constant else (n_steps, nb, nb)
    q: np.ndarray  # Qd (filter) or sqrt(Qd) (truth), same shapes
    varying: bool
    diag: bool  # Phi and Qd diagonal at every step: elementwise propagation

    def at(self, j: int) -> tuple[np.ndarray, np.ndarray]:
        if self.varying:
            return self.phi[j], self.q[j]
        return self.phi, self.q


def assemble_step(disc: Sequence[_BlockDisc], j: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The full (n, n) Phi and Qd (or sqrt(Qd) for the truth) of step ``j`` from the blocks.

    The engine itself propagates block by block; this assembled form serves comparisons with
    other filter implementations (tests, the filterpy benchmark).
    """
    Phi = np.zeros((n, n))
    Q = np.zeros((n, n))
    for b in disc:
        phi, q = b.at(j)
        Phi[b.sl, b.sl] = phi
        Q[b.sl, b.sl] = q
    return Phi, Q


def _blocks(model) -> list[tuple[slice, Any]]:
    if hasattr(model, "blocks") and hasattr(model, "block_slices"):
        return list(zip(model.block_slices(), model.blocks, strict=True))
    return [(slice(0, len(model.states)), model)]


def _discretize_model(model, traj, ks: np.ndarray, dt: float, sqrt_q: bool, dtype,
                      workers: int = 1) -> list[_BlockDisc]:
    """Phi and Qd (or sqrt Qd) of each diagonal block of ``model`` over the propagation grid.

    Time-invariant blocks are discretized once; time-varying ones (the INS) for every step
    by :func:`enrs.engine.discretize.discretize_along` (exact for F and Qc held over the step at
    their mean over the trajectory samples it spans; cached per model, profile and step).
    """
    out = []
    k0 = int(ks[0])
    for sl, block in _blocks(model):
        # A tuning override replaces a diagonal entry; refuse one that breaks PSD.
        _check_psd(np.asarray(block.Qc(traj, k0), float), f"Qc of {block.states.label}")
        if block.time_invariant:
            F0 = np.asarray(block.F(traj, k0), float)
            phi, qd = discretize(F0, np.asarray(block.Qc(traj, k0), float), dt)
        else:
            # cached per model, profile and step (and on disk after discretize.set_disk_cache)
            first = int(np.searchsorted(step_indices(traj, dt), k0))
            Phi_all, Qd_all = discretize_along(block, traj, dt, workers=workers, steps=first + len(ks))
            if first + len(ks) > len(Phi_all):
                raise ValueError(f"{block.states.label}: the trajectory is too short for {len(ks)} steps "
                                 f"of {dt} s")
            phi, qd = Phi_all[first:first + len(ks)], Qd_all[first:first + len(ks)]
            if sqrt_q:
                q = sqrt_along(Qd_all, first, len(ks), workers)
        if not (sqrt_q and not block.time_invariant):
            q = psd_sqrt(qd) if sqrt_q else qd
        diag = is_diagonal(phi) and is_diagonal(q)
        out.append(_BlockDisc(sl, np.asarray(phi, dtype=dtype), np.asarray(q, dtype=dtype),
                              not block.time_invariant, diag))
    return out


def _event_fields(ev) -> tuple[float, int, str | None]:
    if isinstance(ev, (tuple, list)):
        return float(ev[0]), int(ev[1]), (str(ev[2]) if len(ev) > 2 else None)
    t = getattr(ev, "time", getattr(ev, "t", None))
    if t is None or not hasattr(ev, "channel"):
        raise ValueError(f"event {ev!r} has no time/channel")
    return float(t), int(ev.channel), getattr(ev, "kind", None)


def _channel_blocks(model, channel: int, kind: str | None) -> list[tuple[Any, list[str]]]:
    """(block, state names) of every block that owns states of ``channel``.

    Duck typing: a block with ``channel_state_names(channel)`` owns channel
    states; if both the event and the block carry a kind (``event.kind``,
    ``block.channel_kind``) they must match, so an SV change never touches a
    transponder block.
    """
    found = []
    for _, block in _blocks(model):
        fn = getattr(block, "channel_state_names", None)
        if fn is None:
            continue
        bkind = getattr(block, "channel_kind", None)
        if kind is not None and bkind is not None and kind != bkind:
            continue
        names = list(fn(channel))
        if names:
            found.append((block, names))
    return found


@dataclass
class _Epoch:
    slot: int  # index into problem.measurements
    epoch: int  # epoch number of that measurement
    k: int  # trajectory sample
    channels: tuple[int, ...]


@dataclass
class _Reset:
    truth_idx: np.ndarray  # indices into truth states
    truth_sqrtP0: np.ndarray
    filt_idx: np.ndarray  # indices into filter states
    filt_P0: np.ndarray
    channel: int


@dataclass
class _Copy:
    """A :class:`~enrs.engine.problem.StateCopy` resolved to indices (truth and filter pairs)."""

    truth_src: np.ndarray
    truth_dst: np.ndarray
    filt_src: np.ndarray
    filt_dst: np.ndarray

    def apply_truth(self, x: np.ndarray) -> None:
        """x[:, dst] = x[:, src] for the truth states (runs, n_t), in place."""
        if self.truth_dst.size:
            x[:, self.truth_dst] = x[:, self.truth_src]

    def apply_filter(self, x_hat: np.ndarray, P: np.ndarray, iperm: np.ndarray | None = None) -> None:
        """The estimate and covariance of ``dst`` become those of ``src``, in place.

        ``P`` is (B, n, n) (or (n, n)) in the internal order ``iperm`` maps into (state order when
        None); ``x_hat`` (B, n) in the state order. Rows first, then columns: P[dst, dst] becomes
        P[src, src] and P[dst, src] = P[src, src] (full correlation at the copy).
        """
        if not self.filt_dst.size:
            return
        x_hat[..., self.filt_dst] = x_hat[..., self.filt_src]
        qs, qd = ((self.filt_src, self.filt_dst) if iperm is None
                  else (np.take(iperm, self.filt_src), np.take(iperm, self.filt_dst)))
        P[..., qd, :] = P[..., qs, :]
        P[..., :, qd] = P[..., :, qs]


def _resolve_copies(p: Problem, schedule: dict) -> dict[int, list[_Copy]]:
    """step -> the copies due after the updates of that step (every epoch of their measurement)."""
    out: dict[int, list[_Copy]] = {}
    for c in p.copies:
        pairs = list(zip(c.src, c.dst, strict=True))
        t_pairs = [(a, b) for a, b in pairs if a in p.truth.states and b in p.truth.states]
        f_pairs = [(a, b) for a, b in pairs if a in p.filt.states and b in p.filt.states]
        for a, b in zip(c.src, c.dst, strict=True):
            if (b in p.filt.states) and a not in p.filt.states:
                raise ValueError(f"state copy: filter state {b!r} has no source {a!r} in the filter")
        rc = _Copy(p.truth.states.indices([a for a, _ in t_pairs]) if t_pairs else np.zeros(0, int),
                   p.truth.states.indices([b for _, b in t_pairs]) if t_pairs else np.zeros(0, int),
                   p.filt.states.indices([a for a, _ in f_pairs]) if f_pairs else np.zeros(0, int),
                   p.filt.states.indices([b for _, b in f_pairs]) if f_pairs else np.zeros(0, int))
        for j, eps in schedule.items():
            if any(e.slot == c.after for e in eps):
                out.setdefault(j, []).append(rc)
    return out


class Prepared:
    """Everything shared by the runs of one problem (built once, read-only)."""

    def __init__(self, problem: Problem, workers: int = 1):
        p = problem
        self.problem = p
        traj = p.traj
        t = np.asarray(traj.t, dtype=float)
        t0 = float(t[0])
        span = float(t[-1] - t0) if p.duration is None else float(p.duration)
        if span <= 0 or span > float(t[-1] - t0) + 1e-9:
            raise ValueError(f"duration {p.duration!r} s is outside the trajectory span {t[-1] - t0:.6g} s")
        self.n_steps = int(math.floor(span / p.dt + 1e-9))
        self.times = t0 + p.dt * np.arange(self.n_steps + 1)
        self.k_grid = np.array([traj.index_at(tt) for tt in self.times], dtype=int)
        self.fdtype = np.float32 if p.precision == "float32" else np.float64
        # Discretization: truth keeps sqrt(Qd) for sampling; filter keeps Qd (its own F and tuned Qc).
        ks = self.k_grid[:-1] if self.n_steps else self.k_grid[:1]
        self.truth_disc = _discretize_model(p.truth, traj, ks, p.dt, True, np.float64, workers)
        self.filt_disc = _discretize_model(p.filt, traj, ks, p.dt, False, self.fdtype, workers)
        self.n_t = len(p.truth.states)
        self.n_f = len(p.filt.states)
        self.map = p.truth.states.map_to(p.filt.states)
        P0t = np.asarray(p.truth.P0(), float)
        P0f = np.asarray(p.filt.P0(), float)
        _check_psd(P0t, "truth P0")
        _check_psd(P0f, "filter P0")
        self.sqrtP0_truth = psd_sqrt(P0t)
        self.P0_filt = P0f.astype(self.fdtype)
        # Output steps.
        stride = int(round(p.output_interval / p.dt))
        self.out_steps = np.arange(0, self.n_steps + 1, stride)
        self.out_times = self.times[self.out_steps]
        self.out_index = {int(j): i for i, j in enumerate(self.out_steps)}
        # Measurement schedule (visibility is the same in every run).
        self.schedule: dict[int, list[_Epoch]] = {}
        self.n_epochs: list[int] = []
        self.n_channels: list[int] = []
        for m, slot in enumerate(p.measurements):
            stride_m = int(round(float(slot.meas.interval_s) / p.dt))
            e = 0
            cmax = 0
            for j in range(stride_m, self.n_steps + 1, stride_m):
                k = int(self.k_grid[j])
                chans = tuple(int(c) for c in slot.meas.channels(k))
                if any(c < 0 for c in chans):
                    raise ValueError(f"{slot.meas.name}: negative channel id in {chans}")
                self.schedule.setdefault(j, []).append(_Epoch(m, e, k, chans))
                cmax = max([cmax] + [c + 1 for c in chans])
                e += 1
            self.n_epochs.append(e)
            self.n_channels.append(cmax)
        # Delayed-state copies after the updates of their measurement's epochs (Problem.copies).
        self.copies = _resolve_copies(p, self.schedule)
        # Events -> resets at the first grid step at or after the event time.
        self.resets: dict[int, list[_Reset]] = {}
        for ev in p.events:
            te, ch, kind = _event_fields(ev)
            j = int(math.ceil((te - t0) / p.dt - 1e-9))
            if j < 1 or j > self.n_steps:
                continue
            tnames: list[str] = []
            for _block, names in _channel_blocks(p.truth, ch, kind):
                tnames.extend(names)
            if not tnames:
                continue
            tidx = p.truth.states.indices(tnames)
            fnames = [n for n in tnames if n in p.filt.states]
            fidx = p.filt.states.indices(fnames) if fnames else np.zeros(0, int)
            self.resets.setdefault(j, []).append(
                _Reset(tidx, psd_sqrt(P0t[np.ix_(tidx, tidx)]), fidx,
                       P0f[np.ix_(fidx, fidx)].astype(self.fdtype), ch)
            )
        # Output matrices at the stored times (in one call when output_fn has a stacked form).
        self.output_names = tuple(p.output_names)
        if p.output_fn is not None:
            ks = self.k_grid[self.out_steps]
            stacked = getattr(p.output_fn, "stacked", None)
            if stacked is not None:
                self.M_f = np.asarray(stacked(traj, ks, p.filt.states), float)
                self.M_t = np.asarray(stacked(traj, ks, p.truth.states), float)
            else:
                self.M_f = np.stack([np.asarray(p.output_fn(traj, int(k), p.filt.states), float)
                                     for k in ks])
                self.M_t = np.stack([np.asarray(p.output_fn(traj, int(k), p.truth.states), float)
                                     for k in ks])
            if not self.output_names:
                self.output_names = tuple(f"q{i}" for i in range(self.M_f.shape[1]))
        else:
            self.M_f = self.M_t = None
        # Measurement maps of every (sample, channel) of the schedule, built in bulk (optional part
        # of the Measurement contract): the same for all runs and for truth and filter.
        for m, slot in enumerate(p.measurements):
            fn = getattr(slot.meas, "precompute", None)
            if fn is None:
                continue
            pairs = [(e.k, c) for lst in self.schedule.values() for e in lst if e.slot == m
                     for c in e.channels]
            if pairs:
                fn(np.array([k for k, _ in pairs]), np.array([c for _, c in pairs]))
        self._plan: RunPlan | None = None

    @property
    def plan(self) -> RunPlan:
        """The run plan (:class:`RunPlan`), built on first use (before the workers fork)."""
        if self._plan is None:
            with blas_threads(1):
                self._plan = RunPlan(self)
        return self._plan

    @property
    def n_updates(self) -> int:
        return sum(len(e.channels) for lst in self.schedule.values() for e in lst)


@dataclass
class _Update:
    """The scalar updates of one measurement epoch that are made (channels in order)."""

    ep: _Epoch
    channels: tuple[int, ...]
    prev_step: int | None  # step of this measurement's previous epoch (None: first epoch)


class RunPlan:
    """What every run of a problem does, step by step, decided once (it depends on no run).

    Attributes
    ----------
    updates : dict
        step -> list of :class:`_Update` in processing order: the epochs of the schedule with
        the channels actually updated (a measurement that needs its previous epoch skips a
        channel without one, or reset since, exactly as the per-step logic did).
    max_updates : int
        Largest number of scalar updates at one step.
    needed : ndarray of int
        Steps where the filter's estimate and covariance are looked at: epochs, outputs,
        resets, and the last step.
    snapshots : ndarray of int
        Steps whose truth state the filter phase needs (epochs and outputs).
    prop : PropagationPlan
        Composite Phi and Qd between needed steps.
    first_update : int
        First step with a scalar update (n_steps + 1 if none): until then P is the same in
        every run.
    """

    def __init__(self, prep: Prepared):
        p = prep.problem
        n_meas = len(p.measurements)
        needs_prev = [bool(getattr(s.meas, "needs_previous", False)) for s in p.measurements]
        last_step: list[int | None] = [None] * n_meas
        prev_chans: list[set] = [set() for _ in range(n_meas)]
        stale: list[set] = [set() for _ in range(n_meas)]
        self.updates: dict[int, list[_Update]] = {}
        steps = sorted(set(prep.schedule) | set(prep.resets))
        for j in steps:
            for rs in prep.resets.get(j, ()):
                for m in range(n_meas):
                    stale[m].add(rs.channel)
            epochs = prep.schedule.get(j)
            if not epochs:
                continue
            lst = []
            for ep in epochs:
                m = ep.slot
                chans = tuple(ch for ch in ep.channels if not (
                    needs_prev[m] and (last_step[m] is None or ch not in prev_chans[m] or ch in stale[m])))
                lst.append(_Update(ep, chans, last_step[m]))
            self.updates[j] = lst
            for ep in epochs:
                last_step[ep.slot] = j
                prev_chans[ep.slot] = set(ep.channels)
                stale[ep.slot] = set()
        counts = {j: sum(len(u.channels) for u in lst) for j, lst in self.updates.items()}
        self.max_updates = max(counts.values(), default=0)
        with_updates = [j for j, c in counts.items() if c]
        self.first_update = min(with_updates, default=prep.n_steps + 1)
        n = prep.n_steps
        needed = set(prep.schedule) | set(prep.resets) | {int(j) for j in prep.out_steps} | {n}
        if prep.fdtype == np.float32:
            # Single precision is studied for its round-off (sec. 5.1.1): the filter steps as the
            # thesis' did, one rounded propagation per step, no composite computed in double.
            needed = set(range(1, n + 1))
        self.needed = np.array(sorted(j for j in needed if 1 <= j <= n), dtype=np.intp)
        outs = {int(j) for j in prep.out_steps}
        self.snapshots = np.array(sorted(set(prep.schedule) | outs), dtype=np.intp)
        self.prop = PropagationPlan(prep.filt_disc, prep.n_f, self.needed) if n else None


def prepare(problem: Problem, workers: int = 1) -> Prepared:
    """Discretize and schedule ``problem`` once (see :class:`Prepared`).

    ``workers`` forked processes share the discretization (the numbers do not depend on it).
    """
    with blas_threads(1):
        return Prepared(problem, workers)
