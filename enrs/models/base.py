"""The error-model contract and block-diagonal composition.

A model is named states plus functions of the trajectory: ``F(traj, k)`` the
continuous-time dynamics matrix at trajectory sample ``k``, ``Qc(traj, k)`` the
continuous-time process-noise strength (thesis eq. 2.1: E[w w^T] = Q delta(t-s)),
and ``P0()`` the initial covariance. Models compose block-diagonally: the thesis
couples the INS and the aiding subsystems only through the measurements.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from enrs.models.states import StateSet

__all__ = ["ErrorModel", "ConstantModel", "CompositeModel"]


@runtime_checkable
class ErrorModel(Protocol):
    """What every error model provides."""

    states: StateSet
    #: True when F and Qc do not depend on the trajectory (one Phi serves every step).
    time_invariant: bool

    def F(self, traj, k: int) -> np.ndarray:  # pragma: no cover - protocol
        """Continuous dynamics matrix (n, n) at trajectory sample ``k``."""

    def Qc(self, traj, k: int) -> np.ndarray:  # pragma: no cover - protocol
        """Continuous process-noise strength (n, n) at sample ``k``."""

    def P0(self) -> np.ndarray:  # pragma: no cover - protocol
        """Initial covariance (n, n)."""


@dataclass(frozen=True)
class ConstantModel:
    """A time-invariant model given by constant matrices (aiding subsystems).

    Parameters
    ----------
    states : StateSet
    F_matrix, Q_matrix, P0_matrix : ndarray (n, n)
    """

    states: StateSet
    F_matrix: np.ndarray
    Q_matrix: np.ndarray
    P0_matrix: np.ndarray
    time_invariant: bool = True

    def __post_init__(self) -> None:
        n = len(self.states)
        for name in ("F_matrix", "Q_matrix", "P0_matrix"):
            a = np.asarray(getattr(self, name), dtype=float)
            if a.shape != (n, n):
                raise ValueError(f"{self.states.label}: {name} has shape {a.shape}, expected {(n, n)}")
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    def F(self, traj=None, k: int = 0) -> np.ndarray:
        return self.F_matrix

    def Qc(self, traj=None, k: int = 0) -> np.ndarray:
        return self.Q_matrix

    def P0(self) -> np.ndarray:
        return self.P0_matrix


@dataclass(frozen=True)
class CompositeModel:
    """Block-diagonal composition of models (truth model or filter model).

    Parameters
    ----------
    label : str
        Name of the composite (``"89-ENRS truth"``).
    blocks : tuple of ErrorModel
    """

    label: str
    blocks: tuple

    def __post_init__(self) -> None:
        object.__setattr__(self, "blocks", tuple(self.blocks))
        object.__setattr__(self, "states", StateSet.concat(self.label, [b.states for b in self.blocks]))
        edges = np.cumsum([0] + [len(b.states) for b in self.blocks])
        object.__setattr__(self, "_edges", edges)
        object.__setattr__(self, "time_invariant", all(b.time_invariant for b in self.blocks))

    def block_slices(self) -> list[slice]:
        """Slice of each block inside the composite state vector."""
        e = self._edges
        return [slice(int(e[i]), int(e[i + 1])) for i in range(len(self.blocks))]

    def _assemble(self, mats: Sequence[np.ndarray]) -> np.ndarray:
        n = len(self.states)
        out = np.zeros((n, n))
        for sl, m in zip(self.block_slices(), mats, strict=False):
            out[sl, sl] = m
        return out

    def F(self, traj=None, k: int = 0) -> np.ndarray:
        return self._assemble([b.F(traj, k) for b in self.blocks])

    def Qc(self, traj=None, k: int = 0) -> np.ndarray:
        return self._assemble([b.Qc(traj, k) for b in self.blocks])

    def P0(self) -> np.ndarray:
        return self._assemble([b.P0() for b in self.blocks])


def markov_noise_model(states: StateSet, variance: float, tau_s: float, what: str,
                       variance_name: str = "variance") -> ConstantModel:
    """Independent first-order Markov states of one variance and correlation time (a noise block).

    The anomaly study holds measurement noise as truth states this way (the DGPS receiver's
    pseudorange noise, the RRS interrogator's range noise), so that two measurements read the same
    draw. F = -I / tau, Qc = 2 variance / tau I, P0 = variance I (stationary from the start).

    Parameters
    ----------
    states : StateSet
        The block's states, one per channel.
    variance : float
        Stationary variance of each state (in the states' unit squared).
    tau_s : float
        Correlation time, s.
    what, variance_name : str
        Name of the model and of the caller's variance parameter, for the error message.
    """
    for name, v in ((variance_name, variance), ("tau_s", tau_s)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (v > 0 and np.isfinite(v)):
            raise ValueError(f"{what}: {name} must be a positive number, got {v!r}")
    eye = np.eye(len(states))
    return ConstantModel(states, -eye / tau_s, 2.0 * variance / tau_s * eye, variance * eye)

