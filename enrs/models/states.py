"""Named error states and ordered state sets.

Every model names its states once, in one table (a tuple of :class:`State`).
Indices, truth-to-filter maps and the book's Tables A.x are derived from
these tables; no code outside this module needs a hand-typed index.

Conventions
-----------
* A state's ``name`` is a short ASCII identifier unique within a model
  (``"dtheta_x"``, ``"rrs_T3_atm"``). When models are concatenated the
  names must stay unique; aiding models therefore prefix their names
  (``rrs_``, ``gps_``, ``dgps_``).
* ``unit`` is the thesis' unit inside the package (ft, s, rad).
* ``source`` cites the thesis table and state number ("Table A.1 #4").
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

__all__ = ["State", "StateSet"]


@dataclass(frozen=True)
class State:
    """One error state.

    Parameters
    ----------
    name : str
        Unique ASCII identifier (used for all look-ups).
    symbol : str
        LaTeX symbol as the thesis prints it (without ``$``).
    unit : str
        Unit of the state inside the package (thesis units: ft, s, rad).
    definition : str
        One-line definition (the thesis' wording paraphrased).
    source : str
        Thesis table and number, e.g. ``"Table A.1 #4"``.
    category : str
        Grouping used by the book (``"general"``, ``"gyro"``, ...).
    """

    name: str
    symbol: str
    unit: str
    definition: str
    source: str = ""
    category: str = ""

    def __post_init__(self) -> None:
        if not self.name or not self.name.isidentifier():
            raise ValueError(f"state name must be an identifier, got {self.name!r}")


@dataclass(frozen=True)
class StateSet:
    """An ordered, immutable set of uniquely named states.

    Parameters
    ----------
    label : str
        Short label of the set (``"INS41"``, ``"RRS26"``).
    states : tuple of State
    """

    label: str
    states: tuple[State, ...]
    _index: dict = field(init=False, repr=False, compare=False, hash=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "states", tuple(self.states))
        index: dict[str, int] = {}
        for i, s in enumerate(self.states):
            if s.name in index:
                raise ValueError(f"duplicate state name {s.name!r} in {self.label}")
            index[s.name] = i
        object.__setattr__(self, "_index", index)

    # --- basic container protocol -------------------------------------
    def __len__(self) -> int:
        return len(self.states)

    def __iter__(self):
        return iter(self.states)

    def __contains__(self, name: object) -> bool:
        return name in self._index

    def __getitem__(self, name: str) -> State:
        return self.states[self.index(name)]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.states)

    # --- index look-ups -------------------------------------------------
    def index(self, name: str) -> int:
        """Zero-based index of state ``name``; raises ``KeyError`` naming it."""
        try:
            return self._index[name]
        except KeyError:
            raise KeyError(f"no state {name!r} in state set {self.label}") from None

    def indices(self, names: Iterable[str]) -> np.ndarray:
        """Zero-based indices of ``names`` as an int array, in the given order."""
        return np.array([self.index(n) for n in names], dtype=int)

    def slice_of(self, prefix: str) -> np.ndarray:
        """Indices of all states whose name starts with ``prefix``, in order."""
        return np.array([i for i, s in enumerate(self.states) if s.name.startswith(prefix)], dtype=int)

    # --- construction ---------------------------------------------------
    def subset(self, names: Sequence[str], label: str) -> StateSet:
        """The states ``names`` (in that order) as a new set."""
        return StateSet(label, tuple(self[n] for n in names))

    def __add__(self, other: StateSet) -> StateSet:
        return StateSet(f"{self.label}+{other.label}", self.states + other.states)

    @staticmethod
    def concat(label: str, sets: Sequence[StateSet]) -> StateSet:
        """Concatenate several sets under a new label (names must stay unique)."""
        states: tuple[State, ...] = ()
        for s in sets:
            states = states + s.states
        return StateSet(label, states)

    def map_to(self, other: StateSet) -> np.ndarray:
        """Indices into ``self`` of each state of ``other`` (other must be a subset by name).

        ``x_self[..., self.map_to(other)]`` extracts the ``other`` states, which is the
        truth-to-filter map when ``self`` is a truth model and ``other`` a filter.
        """
        missing = [n for n in other.names if n not in self]
        if missing:
            raise KeyError(f"states {missing} of {other.label} are not in {self.label}")
        return self.indices(other.names)

    def table(self):
        """The state table as a pandas DataFrame (number from 1, as the thesis counts)."""
        import pandas as pd

        return pd.DataFrame(
            {
                "number": np.arange(1, len(self) + 1),
                "name": [s.name for s in self.states],
                "symbol": [s.symbol for s in self.states],
                "unit": [s.unit for s in self.states],
                "definition": [s.definition for s in self.states],
                "source": [s.source for s in self.states],
                "category": [s.category for s in self.states],
            }
        )
