"""The scenario: trajectory + GPS selection history + transponders (one cached build per profile).

``build_scenario("fighter")`` gives everything the measurement models need at trajectory
sample k: the aircraft state (``scenario.traj``), the ECEF state of the SV on each of the 4
channels (``sv_state``), which slot a channel tracks (``slot``), the SV-change events, and
the transponder positions and visibility.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from enrs.scenario.constellation import SelectionHistory, SVEvent, load_constellation, select
from enrs.scenario.profiles import Trajectory, build_profile
from enrs.scenario.transponders import Transponders, load_transponders

__all__ = ["Scenario", "build_scenario"]


@dataclass(frozen=True, eq=False)
class Scenario:
    """Trajectory, SV selection and transponders of one profile.

    ``transponder_visible`` (n, 6) bool: site j sees the aircraft at sample k.
    """

    name: str
    traj: Trajectory
    selection: SelectionHistory
    transponders: Transponders
    transponder_visible: np.ndarray

    def __post_init__(self) -> None:
        self.transponder_visible.setflags(write=False)

    def _check(self, k: int, channel: int | None = None) -> int:
        k = int(k)
        if not 0 <= k < len(self.traj):
            raise IndexError(f"sample {k} is outside scenario {self.name!r} (0..{len(self.traj) - 1})")
        if channel is not None and not 0 <= int(channel) < self.selection.slots.shape[1]:
            n_ch = self.selection.slots.shape[1]
            raise IndexError(f"SV channel {channel!r} does not exist (0..{n_ch - 1})")
        return k

    def sv_state(self, k: int, channel: int) -> tuple[np.ndarray, np.ndarray]:
        """ECEF position (ft) and velocity (ft/s) of the SV on ``channel`` at sample ``k``."""
        k = self._check(k, channel)
        return self.selection.r_sv[k, channel], self.selection.v_sv[k, channel]

    def slot(self, k: int, channel: int) -> str:
        """Name of the GPS slot tracked by ``channel`` at sample ``k``."""
        return self.selection.slot_name(self._check(k, channel), channel)

    @property
    def sv_events(self) -> tuple[SVEvent, ...]:
        """SV changes after the initial assignment (time, sample, channel, old slot, new slot)."""
        return self.selection.changes

    def sv_changed(self, k: int, channel: int) -> bool:
        """True when ``channel`` took a new SV at sample ``k`` (its SV states must restart)."""
        k = self._check(k, channel)
        return k > 0 and self.selection.slots[k, channel] != self.selection.slots[k - 1, channel]

    @property
    def transponder_positions(self) -> np.ndarray:
        """(6, 3) ECEF site positions, ft."""
        return self.transponders.r_ecef

    def visible_transponders(self, k: int) -> tuple[int, ...]:
        """Indices (0..5) of the transponders that see the aircraft at sample ``k``."""
        return tuple(int(j) for j in np.flatnonzero(self.transponder_visible[self._check(k)]))


def build_scenario(profile_name: str, dt: float = 0.1) -> Scenario:
    """The scenario of profile ``profile_name`` sampled every ``dt`` s (cached on name, dt)."""
    return _build_scenario_cached(str(profile_name), float(dt))


@functools.lru_cache(maxsize=8)
def _build_scenario_cached(profile_name: str, dt: float) -> Scenario:
    traj = build_profile(profile_name, dt)
    sel = select(traj, load_constellation())
    tp = load_transponders()
    return Scenario(profile_name, traj, sel, tp, tp.visible(traj.r_ecef))
