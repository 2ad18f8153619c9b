# Recommendation 6.2.2: the thesis' 89-ENRS filter, unchanged, against a truth model with the full
# 93-state LN-93 INS (Tables A.1-A.4) in place of the 41-state one (143 truth states).
# INS95 = INS93 + the two Table A.8 accelerometer misalignments sigma_1, sigma_2 that the 41-state
# filter carries and Table A.3 lacks; they have initial sigma 0 and no noise (zero by the Litton
# frame definition, docs/notes/ins.md), so this truth is the 93-state one, its two extra
# states identically zero (docs/notes/beyond.md).
name: 89-ENRS-T93
description: Full-order ENRS filter, 41-state INS + 26-state RRS + 22-state DGPS; against the 143-state truth with the 93-state INS
source: thesis sec. 6.2.2 (recommendation); filter of 89-ENRS (thesis sec. 4.3 and 5.3.1; Table 5.4; Appendix G)
truth: [INS95, RRS26, DGPS22]
filter:
  - {block: INS41, tuning: truth}
  - {block: RRS26, tuning: filter}   # Table 5.10
  - {block: DGPS22, tuning: filter}  # Table 5.12
measurements:
  - {name: range}
  - {name: dgps_pr}   # 9 ft^2 every 10 s (sec. 4.2.2.1)
profile: fighter
runs: 10
seed: 1991
precision: float64
clock_variance_scale: 1.0e-4   # sec. 5.1.1 / 5.3.1
dt: 2.0
output_interval: 10.0
notes:
  - The thesis ran this filter in single precision; use --precision float32 for that experiment.
