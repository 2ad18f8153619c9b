"""What one Monte Carlo needs, resolved: the :class:`Problem` and its parts.

A :class:`Problem` is generic: models are duck-typed (``states``, ``F``, ``Qc``, ``P0``),
measurements are :class:`MeasurementSlot` objects around anything with ``channels``,
``synthesize`` and ``predict``. The study layer builds Problems from configuration files
(:func:`enrs.study.problem.build_problem`); tests build small ones by hand.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class MeasurementSlot:
    """A measurement as the engine uses it.

    Parameters
    ----------
    meas : Measurement
        Object following the Measurement contract (``name``, ``interval_s``,
        ``channels``, ``synthesize``, ``predict``; see docs/architecture.md).
    R_truth : float
        Variance of the noise added to the synthesized truth measurement.
    R_filter : float
        Variance the filter assumes (the tuning value of Table 5.13 if any).
    """

    meas: Any
    R_truth: float
    R_filter: float

    def __post_init__(self) -> None:
        for name in ("R_truth", "R_filter"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                who = getattr(self.meas, "name", "measurement")
                raise ValueError(f"{who}: {name} must be > 0, got {v!r}")


@dataclass(frozen=True)
class StateCopy:
    """Copy states into others after every epoch of one measurement (a delayed-state block).

    Brown and Hwang's delayed-state measurement ``z_k = H_k x_k + J x_{k-1} + v`` needs the state
    at the measurement's previous epoch beside the current one. The model carries a block of
    "delayed" states with no dynamics (F = 0, Q = 0, so Phi = I) and this copy: after the scalar
    updates of each epoch of measurement ``after`` (its slot in ``Problem.measurements``), the
    states ``dst`` take the values of ``src``. In the filter the estimates are copied and the P
    rows and columns of ``dst`` become those of ``src`` (so the delayed block is fully correlated
    with the current states at that instant, and later updates refine both); in the truth the
    values are copied (names absent from one model are skipped there). The measurement's H then
    reads both blocks.

    Parameters
    ----------
    after : int
        Index of the measurement slot whose epochs trigger the copy.
    src, dst : tuple of str
        State names, pairwise (same length, ``dst`` distinct and disjoint from ``src``).
    """

    after: int
    src: tuple
    dst: tuple

    def __post_init__(self) -> None:
        object.__setattr__(self, "src", tuple(str(n) for n in self.src))
        object.__setattr__(self, "dst", tuple(str(n) for n in self.dst))
        if isinstance(self.after, bool) or not isinstance(self.after, (int, np.integer)) or self.after < 0:
            raise ValueError(f"state copy: after must be a measurement slot index, got {self.after!r}")
        if len(self.src) != len(self.dst) or not self.src:
            raise ValueError(f"state copy: src and dst must pair up, got {len(self.src)} and {len(self.dst)}")
        if len(set(self.dst)) != len(self.dst) or set(self.dst) & set(self.src):
            raise ValueError(f"state copy: dst {self.dst!r} repeats a name or overlaps src")


@dataclass(frozen=True)
class TunedModel:
    """A filter block with tuned noise strengths and scaled initial variances.

    ``F`` is the base model's; ``Qc`` has the diagonal entries of the named
    states replaced (the "Filter Value" columns of Tables 5.9-5.12 replace the
    truth value, they are not added to it); ``P0`` has the named diagonal
    entries (and their rows/columns' cross terms) scaled by ``P0_scale`` so the
    matrix stays positive semi-definite.

    It also carries what the engine finds by duck typing: ``channel_state_names``
    (when ``channel_fn`` is given), ``channel_kind`` ("sv", "transponder") for
    SV-change events; other attributes are the base model's.

    Parameters
    ----------
    base : ErrorModel
    Q_override : tuple of (state name, value)
        Replace these diagonal entries of Qc.
    P0_scale : tuple of (state name, factor)
    Q_add : tuple of (state name, value)
        Add to these diagonal entries of Qc (the "added noise" of Table 5.9, sec. 4.4).
    channel_fn : callable(channel) -> list of state names, optional
    channel_kind : str, optional
    """

    base: Any
    Q_override: tuple = ()
    P0_scale: tuple = ()
    Q_add: tuple = ()
    channel_fn: Any = None
    channel_kind: str | None = None

    def __post_init__(self) -> None:
        names = self.base.states
        for n, v in tuple(self.Q_override) + tuple(self.Q_add):
            if n not in names:
                raise ValueError(f"tuning: no state {n!r} in filter block {names.label}")
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"tuning: Q of {n!r} must be >= 0 (PSD), got {v!r}")
        for n, v in self.P0_scale:
            if n not in names:
                raise ValueError(f"P0 scale: no state {n!r} in block {names.label}")
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"P0 scale of {n!r} must be > 0, got {v!r}")
        object.__setattr__(self, "states", self.base.states)
        object.__setattr__(self, "time_invariant", bool(self.base.time_invariant))

    def __getattr__(self, item):  # channel_state_names, ... of the base
        if item.startswith("__") or item in ("base", "Q_override", "P0_scale", "Q_add", "channel_fn",
                                             "channel_kind"):
            raise AttributeError(item)
        if item == "channel_state_names" and self.channel_fn is not None:
            return self.channel_fn
        return getattr(self.base, item)

    def _tune_q(self, q: np.ndarray) -> np.ndarray:
        q = np.array(q, dtype=float, copy=True)
        for n, v in self.Q_override:
            i = self.states.index(n)
            q[i, i] = v
        for n, v in self.Q_add:
            i = self.states.index(n)
            q[i, i] += v
        return q

    def cache_key(self) -> tuple:
        """Identity of F and Qc for discretization caches: the base model's plus the Qc tuning.

        Without a Qc tuning, the base model's own key (the same F and Qc: a block tuned in P0 only,
        or not at all, shares the base's discretization); ``P0_scale`` never enters (P0 only).
        """
        bk = self.base.cache_key() if hasattr(self.base, "cache_key") else ("id", id(self.base))
        if not self.Q_override and not self.Q_add and bk[0] != "id":
            return bk
        return ("TunedModel", bk, tuple(self.Q_override), tuple(self.Q_add))

    def F(self, traj=None, k: int = 0) -> np.ndarray:
        return self.base.F(traj, k)

    def Qc(self, traj=None, k: int = 0) -> np.ndarray:
        return self._tune_q(self.base.Qc(traj, k))

    def P0(self) -> np.ndarray:
        return scale_P0(self.base.P0(), self.states, self.P0_scale)


def scale_P0(P0: np.ndarray, states, scales: Sequence[tuple[str, float]]) -> np.ndarray:
    """Scale the variances of named states by factors (cross terms by sqrt of both)."""
    P = np.array(P0, dtype=float, copy=True)
    if not scales:
        return P
    d = np.ones(len(states))
    for n, f in scales:
        d[states.index(n)] = math.sqrt(f)
    return d[:, None] * P * d[None, :]


@dataclass(frozen=True)
class Problem:
    """One Monte Carlo problem, resolved (models built, tuning applied).

    Parameters
    ----------
    name : str
    traj : Trajectory
        Needs ``t`` (s, uniform) and ``index_at(t)``; models and measurements use the rest.
    truth, filt : ErrorModel
        Truth and filter models; filter states must be truth states by name.
    measurements : tuple of MeasurementSlot
        Processed in this order at a common epoch.
    dt : float
        Propagation step (s); every measurement interval and the output
        interval must be multiples of it.
    output_interval : float
        Spacing of the stored times (s).
    duration : float or None
        Simulated span from ``traj.t[0]`` (s); None = the whole trajectory.
    precision : {"float64", "float32"}
        Arithmetic of the filter (x_hat, P, Phi, Qd, H, residuals). The truth
        simulation is always float64.
    events : tuple
        SV-change events: objects with ``time`` (or ``t``) and ``channel``
        (optionally ``kind``), or tuples ``(time, channel[, kind])``; kind "sv"
        touches only blocks whose ``channel_kind`` is "sv" (or unset).
    output_fn : callable or None
        ``output_fn(traj, k, states) -> (q, n)`` map of an error vector to the
        output quantities (``enrs.models.errormap.output_matrix``); None = no outputs.
    output_names : tuple of str
    check_psd : bool
        Record the smallest eigenvalue of the correlation-normalized P at every
        stored time (``min_eig``; costs an eigvalsh per run and time). A value below
        the round-off tolerance of :func:`enrs.engine.montecarlo.filter_health` makes
        the Monte Carlo warn (:class:`~enrs.engine.montecarlo.FilterHealthWarning`).
    copies : tuple of StateCopy
        Delayed-state copies (:class:`StateCopy`); empty for every thesis configuration.
    """

    name: str
    traj: Any
    truth: Any
    filt: Any
    measurements: tuple = ()
    dt: float = 2.0
    output_interval: float = 10.0
    duration: float | None = None
    precision: str = "float64"
    events: tuple = ()
    output_fn: Callable | None = None
    output_names: tuple = ()
    check_psd: bool = False
    copies: tuple = ()

    def __post_init__(self) -> None:
        if self.precision not in ("float64", "float32"):
            raise ValueError(f"precision must be 'float64' or 'float32', got {self.precision!r}")
        if not (self.dt > 0):
            raise ValueError(f"propagation step must be > 0, got {self.dt!r}")
        _check_multiple(self.output_interval, self.dt, "output_interval")
        for s in self.measurements:
            _check_multiple(float(s.meas.interval_s), self.dt, f"interval_s of {s.meas.name}")
        # Raises KeyError naming a filter state missing from the truth model.
        self.truth.states.map_to(self.filt.states)
        object.__setattr__(self, "measurements", tuple(self.measurements))
        object.__setattr__(self, "events", tuple(self.events))
        object.__setattr__(self, "copies", tuple(self.copies))
        for c in self.copies:
            if not isinstance(c, StateCopy):
                raise ValueError(f"copies must hold StateCopy objects, got {c!r}")
            if c.after >= len(self.measurements):
                raise ValueError(f"state copy after measurement slot {c.after}: there are "
                                 f"{len(self.measurements)} measurements")
            for n in c.src + c.dst:
                if n not in self.truth.states and n not in self.filt.states:
                    raise ValueError(f"state copy: no state {n!r} in the truth or the filter")


def _check_multiple(value: float, dt: float, what: str) -> None:
    r = value / dt
    if not (value > 0) or abs(r - round(r)) > 1e-9 * max(1.0, r):
        raise ValueError(f"{what} = {value!r} s is not a positive multiple of the propagation step {dt!r} s")


def _check_psd(M: np.ndarray, what: str) -> None:
    M = np.asarray(M, dtype=float)
    if not np.allclose(M, M.T, rtol=1e-12, atol=0.0):
        raise ValueError(f"{what} is not symmetric")
    w = np.linalg.eigvalsh(M) if M.size else np.zeros(0)
    if w.size and w.min() < -1e-10 * max(1.0, abs(w).max()):
        raise ValueError(f"{what} is not positive semi-definite (min eigenvalue {w.min():.3g})")


def is_diagonal(M: np.ndarray) -> bool:
    """Whether every nonzero of ``M`` (a matrix or a stack) is on its diagonal: nonzeros counted,
    so no stack-sized mask or difference is built."""
    return np.count_nonzero(M) == np.count_nonzero(np.diagonal(M, axis1=-2, axis2=-1))


def psd_sqrt(M: np.ndarray) -> np.ndarray:
    """A square root S (S S^T = M) of a symmetric PSD matrix or a stack of them.

    Diagonal matrices get sqrt of the diagonal. Others are first scaled to a correlation
    matrix, C = D^-1 M D^-1 with D = sqrt(diag M), then eigen-decomposed: the error
    models mix units (rad^2 ~ 1e-20 beside ft^2 ~ 1), and an unscaled decomposition
    is accurate only relative to the largest eigenvalue, which would swamp the small
    states with round-off noise. Eigen-decomposition rather than Cholesky because Qd
    of noise-free states is singular.

    The root is the symmetric one of C, S = D V sqrt(W) V^T, not D V sqrt(W): the eigenbasis
    LAPACK returns (each vector's sign, the basis of a repeated eigenvalue) depends on its
    kernels, hence on the CPU, while V sqrt(W) V^T is C's alone. So the same seed draws the same
    noise on every machine, up to round-off (with D V sqrt(W), an AMD EPYC without AVX-512 drew
    other Monte Carlo samples than the machines before it), and on any ordering of the states.
    """
    M = np.asarray(M, dtype=float)
    n = M.shape[-1]
    diag = np.einsum("...ii->...i", M)
    if is_diagonal(M):
        return np.sqrt(np.clip(diag, 0.0, None))[..., None] * np.eye(n)
    d = np.sqrt(np.clip(diag, 0.0, None))
    inv = np.where(d > 0, 1.0 / np.where(d > 0, d, 1.0), 0.0)
    # in place, in the order of (M * a) * b and 0.5 * (C + C^T): the same bits as the plain
    # expressions, with fewer stack-sized temporaries
    C = M * inv[..., :, None]
    C *= inv[..., None, :]
    sym = C + np.swapaxes(C, -1, -2)
    del C
    sym *= 0.5
    w, V = np.linalg.eigh(sym)
    del sym
    S = (V * np.sqrt(np.clip(w, 0.0, None))[..., None, :]) @ np.swapaxes(V, -1, -2)
    del V
    S *= d[..., :, None]
    return S
