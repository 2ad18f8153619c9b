"""The 22-state differential GPS (DGPS) error model and its 2-state clock-only reduction.

States (Table A.9, eqs. 4.1-4.7): the airborne receiver (ABR) clock bias and drift
(as in GPS, eq. 4.1), and for each of four SV channels the residual tropospheric
(tau = 500 s) and ionospheric (tau = 1500 s) delay errors (Markov) and the residual SV
ECEF x, y, z position errors (random constants) left after the differential corrections.
The SV clock and code-loop states of the GPS model are absent (section 4.2.1).
Table A.9 prints its last state as S_INS + S_RRS + 32; the 22nd state is + 22.

Values live in ``data/aiding_parameters.csv``.
"""

from __future__ import annotations

from enrs.models.aiding import AidingSubsystem

__all__ = [
    "DGPS",
    "CHANNEL_KIND",
    "N_CHANNELS",
    "CLOCK_STATE_NAMES",
    "parameters",
    "states",
    "model",
    "clock_model",
    "channel_state_names",
    "table",
    "tuning_table",
]

#: SV channels modelled (four SVs, Table A.9).
N_CHANNELS = 4
#: The two ABR clock states kept by the reduced-order filters (section 4.4).
CLOCK_STATE_NAMES = ("dgps_clk_b", "dgps_clk_d")
#: Kind of channel event (``event.kind``) that redraws this model's channel states.
CHANNEL_KIND = "sv"

#: The DGPS subsystem (eqs. 4.1-4.7): 22 states, reduced to the clock pair ``DGPS2``.
DGPS = AidingSubsystem("dgps", "DGPS22", N_CHANNELS, CHANNEL_KIND, CLOCK_STATE_NAMES, "DGPS2")

parameters = DGPS.parameters
states = DGPS.states
model = DGPS.model
clock_model = DGPS.reduced_model
channel_state_names = DGPS.channel_state_names
table = DGPS.table
tuning_table = DGPS.tuning_table


# ---------------------------------------------------------------------------
# Receiver noise as truth states (the velocity-aiding anomaly, hypothesis "a")
# ---------------------------------------------------------------------------
#: Correlation time of the receiver-noise states (s): exp(-dt / tau) = exp(-20) over the 2-s step,
#: so each epoch's noise is independent of the last one (white at the measurement rate) while the
#: pseudorange and the delta-range of one epoch read the same value.
RECEIVER_NOISE_TAU_S = 0.1


def receiver_noise_states(n_channels: int = N_CHANNELS):
    """The per-channel pseudorange-noise states ``dgps_sv{i}_prn`` (ft) of :func:`receiver_noise_model`."""
    from enrs.models.states import State, StateSet

    return StateSet("DGPSN", [
        State(f"dgps_sv{i}_prn", rf"\delta PR_{{n,{i}}}", "ft",
              f"receiver pseudorange noise of SV channel {i} (white at the measurement rate)",
              "this replication (anomaly study, hypothesis a)", "receiver noise")
        for i in range(1, n_channels + 1)])


def receiver_noise_model(variance_ft2: float = 9.0, tau_s: float = RECEIVER_NOISE_TAU_S,
                         n_channels: int = N_CHANNELS):
    """Truth model of the receiver's pseudorange noise, one first-order Markov state per channel.

    The thesis adds the pseudorange noise (R = 9 ft^2) and the delta-range noise (0.16 ft^2/s^2)
    independently. A receiver forming the delta-range from consecutive pseudoranges (sec. 4.5)
    carries the same noise in both: ``PR_k = g_k + n_k``, ``DR_k = (PR_k - PR_{k-1}) / T``, so the
    delta-range noise is ``(n_k - n_{k-1}) / T`` (variance 2 R / T^2 = 0.18 ft^2/s^2 at R = 9 ft^2,
    T = 10 s), correlated with both pseudoranges and -0.5 with the next delta-range. Holding n as
    a truth state lets both measurements read it; its correlation time ``tau_s`` is short beside
    the 10-s epoch spacing, so it is white at the measurement rate.

    Parameters
    ----------
    variance_ft2 : float
        Stationary variance of each channel's noise (the pseudorange's truth R), ft^2.
    tau_s : float
        Correlation time, s.
    n_channels : int

    Returns
    -------
    ConstantModel
        States :func:`receiver_noise_states`; F = -I / tau, Qc = 2 variance / tau I, P0 = variance I.
    """
    from enrs.models.base import markov_noise_model

    return markov_noise_model(receiver_noise_states(n_channels), variance_ft2, tau_s, "receiver noise model",
                              "variance_ft2")


def receiver_noise_channel_states(channel: int) -> list[str]:
    """The receiver-noise state of SV channel ``channel`` (zero-based), redrawn at an SV change."""
    return [f"dgps_sv{int(channel) + 1}_prn"]


# ---------------------------------------------------------------------------
# Delayed states (the delta-range as a delayed-state measurement, Brown and Hwang)
# ---------------------------------------------------------------------------
#: Prefix of a delayed copy's name: ``prev_dV_x`` holds dV_x at the delta-range's previous epoch.
DELAYED_PREFIX = "prev_"


def delayed_name(name: str) -> str:
    """The delayed copy's name of state ``name``."""
    return DELAYED_PREFIX + name


def delayed_copy_model(states, label: str = "DELAYED"):
    """A block of delayed copies of ``states`` (a StateSet or State sequence): no dynamics, no noise.

    F = 0 and Q = 0 (so Phi = I between copies) and P0 = 0: the block only holds what the engine's
    :class:`~enrs.engine.problem.StateCopy` puts into it at each epoch of the delta-range, so the
    measurement can read x_k and x_{k-1} together (Brown and Hwang, "delayed-state" Kalman filter).
    Used in the truth as well as the filter (filter states must be truth states by name).
    """
    import numpy as np

    from enrs.models.base import ConstantModel
    from enrs.models.states import State, StateSet

    src = list(getattr(states, "states", states))
    copies = [State(delayed_name(s.name), s.symbol + "^-", s.unit,
                    f"{s.name} at the previous delta-range epoch",
                    "this replication (delayed-state delta-range)", "delayed") for s in src]
    z = np.zeros((len(copies), len(copies)))
    return ConstantModel(StateSet(label, copies), z, z, z)
