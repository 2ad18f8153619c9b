# Recommendation 6.2.2: the thesis' 48-ENRS-P filter, unchanged, against a truth model with the full
# 93-state LN-93 INS (Tables A.1-A.4) in place of the 41-state one (141 truth states).
name: 48-ENRS-P-T93
description: Reduced-order ENRS filter, 20-state INS + 26-state RRS + DGPS clock (2); range and DGPS PR; against the 141-state truth with the 93-state INS
source: thesis sec. 6.2.2 (recommendation); filter of 48-ENRS-P (thesis sec. 4.4 and 5.3.2; Tables 5.5, 5.9, 5.13; Appendix H)
truth: [INS93, RRS26, DGPS22]
filter:
  - {block: INS20, tuning: truth}
  - {block: RRS26, tuning: filter}  # Table 5.10
  - {block: DGPS2, tuning: filter}  # Table 5.12, clock rows
measurements:
  - {name: range}
  - {name: dgps_pr, R_filter: 30.0}   # Table 5.13 (sec. 4.4 first guess 25 ft^2)
profile: fighter
runs: 10
seed: 1991
precision: float64
clock_variance_scale: 1.0
dt: 2.0
output_interval: 10.0
Q_filter_add:                 # Table 5.9: white noise ADDED to the 20-state INS filter (truth values kept)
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
