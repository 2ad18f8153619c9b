"""Table-driven aiding error models: the machinery shared by the RRS, GPS and DGPS models.

The thesis models every aiding error source as an uncoupled random constant (bias) or
first-order Gauss-Markov state, except the receiver clock, whose bias integrates its drift
(eqs. 3.19, 4.1). All values live in one data file, ``data/aiding_parameters.csv``, one row
per state kind; rows marked ``per=channel`` repeat for each transponder or SV channel. From
it this module builds the :class:`~enrs.models.states.StateSet` (Tables A.5, A.6, A.9 via
``StateSet.table()``), the continuous ``F``, ``Q`` and ``P0`` (eqs. 3.3-3.10, 3.19-3.25,
4.1-4.7) as a :class:`~enrs.models.base.ConstantModel`, reduced forms (subsets by name), and
the thesis' filter tuning values (Tables 5.10-5.12).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path

import numpy as np

from enrs.models.base import ConstantModel
from enrs.models.states import State, StateSet

__all__ = [
    "PARAMETERS_CSV",
    "KINDS",
    "AidingState",
    "AidingParameters",
    "AidingModel",
    "load_aiding_parameters",
    "AidingSubsystem",
]

#: The data file holding every aiding-model value (with its thesis source).
PARAMETERS_CSV = Path(__file__).resolve().parents[2] / "data" / "aiding_parameters.csv"

#: Dynamics kinds a row may declare.
KINDS = ("bias", "markov", "clock_bias", "clock_drift")

_COLUMNS = (
    "model", "per", "name", "symbol", "unit", "definition", "kind", "integrates",
    "tau_s", "P0", "Q_truth", "Q_filter", "source", "notes",
)  # fmt: skip

#: Which values the model's Q is built from.
TUNINGS = ("truth", "filter")


@dataclass(frozen=True)
class AidingModel(ConstantModel):
    """A :class:`~enrs.models.base.ConstantModel` that knows which of its states belong to a channel.

    The engine redraws a channel's truth states (and resets the filter's) when the scenario
    swaps the SV on that channel; it finds them by name through :meth:`channel_state_names`.

    Parameters
    ----------
    channel_kind : str
        ``"transponder"`` (RRS) or ``"sv"`` (GPS, DGPS): the kind of channel event that
        concerns this model.
    parameters : AidingParameters
        The full model the states were taken from.
    """

    channel_kind: str = ""
    parameters: AidingParameters | None = field(default=None, repr=False, compare=False)

    def channel_state_names(self, channel: int) -> list[str]:
        """Names of this model's states owned by ``channel`` (zero-based); [] for a clock-only model."""
        if self.parameters is None:
            return []
        return [n for n in self.parameters.channel_state_names(channel) if n in self.states]

    def common_state_names(self) -> list[str]:
        """Names of this model's states shared by all channels."""
        if self.parameters is None:
            return []
        return [n for n in self.parameters.common_state_names() if n in self.states]


@dataclass(frozen=True)
class AidingState:
    """One aiding error state with its dynamics and statistics.

    Parameters
    ----------
    state : State
        Name, symbol, unit, definition and source.
    kind : str
        One of :data:`KINDS`.
    tau_s : float
        Markov correlation time (s); ``nan`` for other kinds.
    p0, q_truth, q_filter : float
        Initial variance, truth white-noise strength and the thesis' filter tuning strength.
    integrates : str
        Name of the state this one integrates (clock bias <- drift), else ``""``.
    channel : int or None
        Zero-based transponder / SV channel, or ``None`` for states common to all channels.
    notes : str
        Free text from the data file.
    """

    state: State
    kind: str
    tau_s: float
    p0: float
    q_truth: float
    q_filter: float
    integrates: str = ""
    channel: int | None = None
    notes: str = ""

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"state {self.state.name}: unknown kind {self.kind!r} (expected one of {KINDS})")
        if self.kind == "markov" and not (self.tau_s > 0):
            raise ValueError(f"state {self.state.name}: Markov state needs tau_s > 0, got {self.tau_s!r}")
        for label in ("p0", "q_truth", "q_filter"):
            v = getattr(self, label)
            if not (v >= 0 and math.isfinite(v)):
                raise ValueError(f"state {self.state.name}: {label} must be finite and >= 0, got {v!r}")
        if self.kind == "clock_bias" and not self.integrates:
            raise ValueError(f"state {self.state.name}: clock_bias needs the name of the drift it integrates")

    @property
    def name(self) -> str:
        return self.state.name


@dataclass(frozen=True)
class AidingParameters:
    """All states and values of one aiding model (``"rrs"``, ``"gps"`` or ``"dgps"``).

    Parameters
    ----------
    model : str
    label : str
        Label of the full state set (``"RRS26"``).
    n_channels : int
        Transponders (RRS) or SV channels (GPS, DGPS).
    entries : tuple of AidingState
        In the thesis' order: common states, then each channel's states.
    """

    model: str
    label: str
    n_channels: int
    entries: tuple[AidingState, ...]
    channel_kind: str = ""
    states: StateSet = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "entries", tuple(self.entries))
        object.__setattr__(self, "states", StateSet(self.label, tuple(e.state for e in self.entries)))
        for e in self.entries:
            if e.integrates and e.integrates not in self.states:
                raise ValueError(f"state {e.name} integrates unknown state {e.integrates!r}")

    def entry(self, name: str) -> AidingState:
        """The :class:`AidingState` called ``name``."""
        return self.entries[self.states.index(name)]

    # --- channels -------------------------------------------------------
    def _check_channel(self, channel) -> int:
        if isinstance(channel, bool) or not isinstance(channel, (int, np.integer)):
            raise TypeError(f"{self.model}: channel must be an int, got {channel!r}")
        if not 0 <= int(channel) < self.n_channels:
            raise ValueError(f"{self.model}: channel {channel!r} outside 0..{self.n_channels - 1}")
        return int(channel)

    def channel_state_names(self, channel: int) -> list[str]:
        """Names of the states owned by ``channel`` (zero-based), in state order."""
        ch = self._check_channel(channel)
        return [e.name for e in self.entries if e.channel == ch]

    def common_state_names(self) -> list[str]:
        """Names of the states shared by all channels (interrogator biases, receiver clock)."""
        return [e.name for e in self.entries if e.channel is None]

    # --- model construction --------------------------------------------
    def model_for(
        self,
        names: Sequence[str] | None = None,
        label: str | None = None,
        tuning: str = "truth",
        q_overrides: Mapping[str, float] | None = None,
        p0_overrides: Mapping[str, float] | None = None,
    ) -> AidingModel:
        """The continuous model over ``names`` (default: all states).

        Parameters
        ----------
        names : sequence of str, optional
            A subset by name (the reduced forms). A clock bias needs its drift.
        label : str, optional
            Label of the state set (default: the full label, or ``<label>-<n>`` for subsets).
        tuning : {"truth", "filter"}
            Build ``Q`` from the truth values or from the thesis' filter tuning (Tables 5.10-5.12).
        q_overrides, p0_overrides : mapping of str to float, optional
            Per-state replacements of the Q diagonal / P0 diagonal (engine tuning).

        Returns
        -------
        AidingModel
        """
        if tuning not in TUNINGS:
            raise ValueError(f"tuning must be one of {TUNINGS}, got {tuning!r}")
        names = list(self.states.names if names is None else names)
        if label is None:
            label = self.label if len(names) == len(self.states) else f"{self.model.upper()}{len(names)}"
        subset = self.states.subset(names, label)
        idx = {n: i for i, n in enumerate(names)}
        n = len(names)
        F = np.zeros((n, n))
        q = np.zeros(n)
        p0 = np.zeros(n)
        for i, name in enumerate(names):
            e = self.entry(name)
            if e.kind == "markov":
                F[i, i] = -1.0 / e.tau_s  # eqs. 3.6, 3.22, 4.4: first-order Markov
            if e.kind == "clock_bias":  # eqs. 3.19, 4.1: d(bias)/dt = drift
                if e.integrates not in idx:
                    raise ValueError(f"reduced {self.model} model keeps {name} but drops {e.integrates}")
                F[i, idx[e.integrates]] = 1.0
            q[i] = e.q_truth if tuning == "truth" else e.q_filter
            p0[i] = e.p0
        for overrides, target, what in ((q_overrides, q, "Q"), (p0_overrides, p0, "P0")):
            for key, value in (overrides or {}).items():
                if key not in idx:
                    raise KeyError(f"{what} override for {key!r}, which is not a state of {label}")
                value = float(value)
                if not (value >= 0 and math.isfinite(value)):
                    raise ValueError(f"{what} override for {key} must be finite and >= 0, got {value!r}")
                target[idx[key]] = value
        return AidingModel(
            subset, F, np.diag(q), np.diag(p0), channel_kind=self.channel_kind, parameters=self
        )

    # --- tables -----------------------------------------------------------
    def parameter_table(self):
        """Every state with kind, tau, P0, truth Q and filter Q (pandas DataFrame, numbered from 1)."""
        import pandas as pd

        return pd.DataFrame(
            {
                "number": np.arange(1, len(self.entries) + 1),
                "name": [e.name for e in self.entries],
                "symbol": [e.state.symbol for e in self.entries],
                "unit": [e.state.unit for e in self.entries],
                "kind": [e.kind for e in self.entries],
                "tau_s": [e.tau_s for e in self.entries],
                "P0": [e.p0 for e in self.entries],
                "Q_truth": [e.q_truth for e in self.entries],
                "Q_filter": [e.q_filter for e in self.entries],
                "source": [e.state.source for e in self.entries],
            }
        )

    def tuning_table(self):
        """The thesis' Table 5.10 / 5.11 / 5.12 layout: one row per state kind.

        Columns ``numbers`` (the thesis' state numbers of that kind, 1-based, comma-joined),
        ``symbol`` (channel number shown as ``i``), ``Q_truth`` and ``Q_filter``.
        """
        import pandas as pd

        rows: dict[tuple, dict] = {}
        for number, e in enumerate(self.entries, start=1):
            key = (e.kind, e.name if e.channel is None else _channel_template(e.name, e.channel))
            symbol = (
                e.state.symbol if e.channel is None else _channel_template(e.state.symbol, e.channel, "i")
            )
            row = rows.setdefault(
                key, {"numbers": [], "symbol": symbol, "Q_truth": e.q_truth, "Q_filter": e.q_filter}
            )
            row["numbers"].append(number)
        out = pd.DataFrame(list(rows.values()))
        out["numbers"] = [",".join(str(i) for i in v) for v in out["numbers"]]
        return out


def _channel_template(name: str, channel: int, placeholder: str = "{i}") -> str:
    """``rrs_T3_x`` -> ``rrs_T{i}_x`` (the state kind shared across channels)."""
    return name.replace(str(channel + 1), placeholder, 1)


def _float(text: str, what: str) -> float:
    if text.strip() == "":
        return float("nan")
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"aiding parameters: {what} is not a number: {text!r}") from None


@cache
def _read_rows(path: str) -> tuple[dict, ...]:
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"aiding parameter file not found: {p}")
    with p.open(newline="") as fh:
        lines = [ln for ln in fh if ln.strip() and not ln.lstrip().startswith("#")]
    reader = csv.DictReader(lines)
    if tuple(reader.fieldnames or ()) != _COLUMNS:
        raise ValueError(f"{p}: columns {reader.fieldnames} differ from the expected {list(_COLUMNS)}")
    rows = tuple(reader)
    for r in rows:
        if None in r or any(v is None for v in r.values()):
            raise ValueError(f"{p}: malformed row for state {r.get('name')!r} (wrong number of fields)")
    return rows


@cache
def load_aiding_parameters(
    model: str, label: str, n_channels: int, channel_kind: str = "", path: str | Path = PARAMETERS_CSV
) -> AidingParameters:
    """Expand the rows of ``model`` in the data file into an :class:`AidingParameters`.

    Parameters
    ----------
    model : str
        ``"rrs"``, ``"gps"`` or ``"dgps"`` (the ``model`` column).
    label : str
        Label of the full state set.
    n_channels : int
        Number of channels the ``per=channel`` rows repeat over.
    channel_kind : str
        Kind of the channels (``"transponder"``, ``"sv"``), passed on to the models.
    path : str or Path
        The data file (default :data:`PARAMETERS_CSV`).
    """
    if isinstance(n_channels, bool) or not isinstance(n_channels, int) or n_channels < 1:
        raise ValueError(f"n_channels must be a positive int, got {n_channels!r}")
    rows = [r for r in _read_rows(str(path)) if r["model"] == model]
    if not rows:
        raise KeyError(f"no rows for aiding model {model!r} in {path}")

    def make(r: dict, channel: int | None) -> AidingState:
        def sub(text: str) -> str:
            return text if channel is None else text.replace("{i}", str(channel + 1))

        if channel is None and "{i}" in r["name"]:
            raise ValueError(f"common state {r['name']!r} has a channel placeholder")
        if channel is not None and "{i}" not in r["name"]:
            raise ValueError(f"channel state {r['name']!r} lacks the {{i}} placeholder")
        state = State(
            name=sub(r["name"]),
            symbol=sub(r["symbol"]),
            unit=r["unit"],
            definition=sub(r["definition"]),
            source=r["source"],
            category=model if channel is None else f"{model} channel {channel + 1}",
        )
        return AidingState(
            state=state,
            kind=r["kind"],
            tau_s=_float(r["tau_s"], f"{r['name']} tau_s"),
            p0=_float(r["P0"], f"{r['name']} P0"),
            q_truth=_float(r["Q_truth"], f"{r['name']} Q_truth"),
            q_filter=_float(r["Q_filter"], f"{r['name']} Q_filter"),
            integrates=r["integrates"],
            channel=channel,
            notes=r["notes"],
        )

    bad = [r["per"] for r in rows if r["per"] not in ("common", "channel")]
    if bad:
        raise ValueError(f"aiding parameters: per must be 'common' or 'channel', got {bad[0]!r}")
    entries = [make(r, None) for r in rows if r["per"] == "common"]
    for ch in range(n_channels):
        entries += [make(r, ch) for r in rows if r["per"] == "channel"]
    return AidingParameters(
        model=model, label=label, n_channels=n_channels, entries=tuple(entries), channel_kind=channel_kind
    )


@dataclass(frozen=True)
class AidingSubsystem:
    """One aiding subsystem (RRS, GPS or DGPS): its rows of the data file and its reduced form.

    The modules :mod:`enrs.models.rrs`, :mod:`enrs.models.gps` and :mod:`enrs.models.dgps`
    each define one instance and expose its methods as their module functions.

    Parameters
    ----------
    key : str
        The ``model`` column of ``data/aiding_parameters.csv`` (``"rrs"``, ``"gps"``, ``"dgps"``).
    label : str
        Label of the full model (``"GPS30"``).
    n_channels : int
        Transponders (RRS) or SV channels (GPS, DGPS).
    channel_kind : str
        Kind of channel event that redraws a channel's states (``"transponder"``, ``"sv"``).
    reduced_names : tuple of str
        States of the reduced form (the two biases of the RRS, the two clock states of GPS/DGPS).
    reduced_label : str
        Label of the reduced form (``"RRS2"``, ``"GPS2"``, ``"DGPS2"``).
    """

    key: str
    label: str
    n_channels: int
    channel_kind: str
    reduced_names: tuple[str, ...]
    reduced_label: str

    def parameters(self) -> AidingParameters:
        """All states of the subsystem and their values (cached)."""
        return load_aiding_parameters(self.key, self.label, self.n_channels, self.channel_kind)

    def states(self) -> StateSet:
        """The full state set (Table A.5, A.6 or A.9)."""
        return self.parameters().states

    def model(
        self,
        tuning: str = "truth",
        q_overrides: Mapping[str, float] | None = None,
        p0_overrides: Mapping[str, float] | None = None,
        names: Sequence[str] | None = None,
        label: str | None = None,
    ) -> AidingModel:
        """The error model, all states unless ``names`` selects a subset.

        See :meth:`AidingParameters.model_for` for the parameters.
        """
        return self.parameters().model_for(names, label, tuning, q_overrides, p0_overrides)

    def reduced_model(
        self,
        tuning: str = "truth",
        q_overrides: Mapping[str, float] | None = None,
        p0_overrides: Mapping[str, float] | None = None,
    ) -> AidingModel:
        """The reduced form the filters use (``reduced_names``, label ``reduced_label``)."""
        return self.parameters().model_for(
            self.reduced_names, self.reduced_label, tuning, q_overrides, p0_overrides
        )

    def channel_state_names(self, channel: int) -> list[str]:
        """The states of channel ``channel`` (zero-based), redrawn when the channel changes."""
        return self.parameters().channel_state_names(channel)

    def table(self):
        """The state table (Table A.5, A.6 or A.9) generated from the registry."""
        return self.states().table()

    def tuning_table(self):
        """Table 5.10, 5.11 or 5.12: truth and filter Q per state kind."""
        return self.parameters().tuning_table()
