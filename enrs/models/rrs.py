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
