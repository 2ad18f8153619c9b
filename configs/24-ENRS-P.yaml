# Recommendation 6.2.4: 48-ENRS-P with the filter's 26-state RRS reduced to its two bias states:
# 20-state INS + RRS range and velocity bias + DGPS clock = 24 states, against the 89-state ENRS
# truth, position aiding only (range and DGPS pseudorange).
name: 24-ENRS-P
description: 20-state INS + 2-state RRS (range and velocity bias) + DGPS clock (2); range and DGPS PR
source: thesis sec. 6.2.4 (recommendation); filter of 48-ENRS-P (sec. 4.4); Tables 5.9, 5.10, 5.12, 5.13
truth: [INS41, RRS26, DGPS22]
filter:
  - {block: INS20, tuning: truth}
  - {block: RRS2, tuning: filter}    # Table 5.10, bias rows
  - {block: DGPS2, tuning: filter}   # Table 5.12, clock rows
measurements:
  # The range R raised to cover the dropped transponder survey (25 ft per axis) and atmosphere
  # states: chosen by the papermill sweep sweeps/range_r_tuning.yaml (docs/notes/beyond.md).
  - {name: range, R_filter: 320.0}  # the sweep's choice (10 runs, 2 h; grid 4-4000 ft^2)
  - {name: dgps_pr, R_filter: 30.0}  # Table 5.13
profile: fighter
runs: 10
seed: 1991
precision: float64
clock_variance_scale: 1.0
dt: 2.0
output_interval: 10.0
Q_filter_add:                 # Table 5.9: white noise ADDED to the 20-state INS filter (as 48-ENRS-P)
  dtheta_x: 1.0e-16           # #1, rad^2/s (sec. 4.4: compensates the 21 eliminated INS states)
  dtheta_y: 1.0e-16           # #2, rad^2/s
  dS3: 1.0e-8                 # #12, printed "ft^2/sec^3"; the state is ft/s^2, so (ft/s^2)^2/s
  dS4: 1.0e-5                 # #13, printed "ft^2/sec"; the state is ft/s, so (ft/s)^2/s
  grad_xc: 1.0e-18            # #14, printed "rad^2/sec"; value taken in (ft/s^2)^2/s (state unit)
  grad_yc: 1.0e-18            # #15
  grad_zc: 1.0e-18            # #16
  dg_x: 1.0352e-21            # #17, 1e-12 ug^2/s = 1e-12 (1e-6 x 32.174 ft/s^2)^2 / s
  dg_y: 1.0352e-21            # #18
  dg_z: 1.0352e-21            # #19
