# Recommendation 6.2.4: the 26-state RRS model of the filter reduced to its two bias states, which
# frees room for the 21 INS states the 48-state filter dropped: 41-state INS + RRS range and
# velocity bias + DGPS clock = 45 states, against the 89-state ENRS truth (Chapter IV), with
# position aiding only (range and DGPS pseudorange; the thesis' preliminary work, sec. 6.2.4).
name: 45-ENRS-P
description: 41-state INS + 2-state RRS (range and velocity bias) + DGPS clock (2); range and DGPS PR
source: thesis sec. 6.2.4 (recommendation); truth of sec. 4.3 (89-ENRS); Tables 5.10, 5.12, 5.13
truth: [INS41, RRS26, DGPS22]
filter:
  - {block: INS41, tuning: truth}
  - {block: RRS2, tuning: filter}    # Table 5.10, bias rows
  - {block: DGPS2, tuning: filter}   # Table 5.12, clock rows
measurements:
  # The range R raised to cover the dropped transponder survey (25 ft per axis) and atmosphere
  # states: chosen by the papermill sweep sweeps/range_r_tuning.yaml (docs/notes/beyond.md).
  - {name: range, R_filter: 160.0}  # the sweep's choice (10 runs, 2 h; grid 4-4000 ft^2)
  - {name: dgps_pr, R_filter: 30.0}  # Table 5.13, as every filter with the 2-state DGPS clock
profile: fighter
runs: 10
seed: 1991
precision: float64
clock_variance_scale: 1.0   # double precision, as the thesis' reduced-order filters (sec. 5.1.1)
dt: 2.0
output_interval: 10.0
