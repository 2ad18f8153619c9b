"""The 26-state Range/Range-Rate System (RRS) error model and its 2-state reduction.

States (Table A.5, eqs. 3.3-3.10): the interrogator range and range-rate biases
(random constants), and for each of six transponders its ECEF x, y, z survey error
(random constants, surveyed minus true) and its atmospheric propagation error, a
first-order Markov process with tau = 300 s. As printed, the atmospheric state is a range
error in ft entering the range measurement with coefficient 1 (eq. 3.18; P0 = 1e-10 ft^2,
Q = 2 sigma^2 / tau with sigma^2 = 1e-10 ft^2, filter Q 6.66e-6 ft^2/s of Table 5.10). The
fraction-of-range reading (eq. 3.8's "(PPM)^2": range error = state x range) is the range
measurement's option ``atmosphere="fraction"`` (``enrs.models.measurements.RRSRange``), chosen
by the configuration reading ``rrs_atmosphere`` (``enrs.study.config.READINGS``).

Values live in ``data/aiding_parameters.csv`` (truth values by default, the thesis'
Table 5.10 filter tuning on request).
"""

from __future__ import annotations

from enrs.models.aiding import AidingSubsystem

__all__ = [
    "RRS",
    "CHANNEL_KIND",
    "N_TRANSPONDERS",
    "BIAS_STATE_NAMES",
    "parameters",
    "states",
    "model",
    "bias_model",
    "channel_state_names",
    "table",
    "tuning_table",
]

#: Transponders of the CIRIS range (Table A.5).
N_TRANSPONDERS = 6
#: The two states kept by the reduced RRS of recommendation 6.2.4.
BIAS_STATE_NAMES = ("rrs_br", "rrs_bv")
#: Kind of channel event (``event.kind``) that redraws this model's channel states.
CHANNEL_KIND = "transponder"

#: The RRS subsystem (eqs. 3.3-3.10): 26 states, reduced to the two biases ``RRS2`` (6.2.4).
RRS = AidingSubsystem("rrs", "RRS26", N_TRANSPONDERS, CHANNEL_KIND, BIAS_STATE_NAMES, "RRS2")

parameters = RRS.parameters
states = RRS.states
model = RRS.model
bias_model = RRS.reduced_model
channel_state_names = RRS.channel_state_names
table = RRS.table
tuning_table = RRS.tuning_table


# ---------------------------------------------------------------------------
# Range noise as truth states (the velocity-aiding anomaly, hypothesis "g")
# ---------------------------------------------------------------------------
#: Correlation time of the range-noise states (s): exp(-6 / 0.1) between the 6-s epochs, so the
#: noise is white at the measurement rate while the range and the range-rate of one epoch read one value.
RANGE_NOISE_TAU_S = 0.1


def range_noise_states(n_transponders: int = N_TRANSPONDERS):
    """The per-transponder range-noise states ``rrs_T{i}_rn`` (ft) of :func:`range_noise_model`."""
    from enrs.models.states import State, StateSet

    return StateSet("RRSN", [
        State(f"rrs_T{i}_rn", rf"\delta R_{{n,{i}}}", "ft",
              f"interrogator range noise of transponder {i} (white at the measurement rate)",
              "this replication (anomaly study, hypothesis g)", "range noise")
        for i in range(1, n_transponders + 1)])


def range_noise_model(variance_ft2: float = 4.0, tau_s: float = RANGE_NOISE_TAU_S,
                      n_transponders: int = N_TRANSPONDERS):
    """Truth model of the interrogator's range noise, one first-order Markov state per transponder.

    The thesis adds the range noise (R = 4 ft^2) and the range-rate noise (0.09 ft^2/s^2)
    independently. An interrogator forming its range-rate from consecutive ranges carries the range
    noise into it: ``-(n_k - n_{k-1}) / T``, variance 2 R / T^2 = 0.22 ft^2/s^2 at T = 6 s,
    correlated with both ranges and -0.5 with the next range-rate. Held as truth states (as
    :func:`enrs.models.dgps.receiver_noise_model` holds the DGPS receiver's), both measurements read it.

    Parameters
    ----------
    variance_ft2 : float
        Stationary variance of each transponder's range noise (the range's truth R), ft^2.
    tau_s : float
        Correlation time, s.
    n_transponders : int

    Returns
    -------
    ConstantModel
        States :func:`range_noise_states`; F = -I / tau, Qc = 2 variance / tau I, P0 = variance I.
    """
    from enrs.models.base import markov_noise_model

    return markov_noise_model(range_noise_states(n_transponders), variance_ft2, tau_s, "range noise model",
                              "variance_ft2")
