# 97-state NRS, full order (thesis sec. 3.5, 5.2.2, Table 5.2, Appendix E).
name: 97-NRS
description: Full-order NRS filter, 41-state INS + 26-state RRS + 30-state GPS
source: thesis sec. 3.5 and 5.2.2; Table 5.2; Appendix E
truth: [INS41, RRS26, GPS30]
filter:
  - {block: INS41, tuning: truth}   # full order: no INS tuning (sec. 5.2.2)
  - {block: RRS26, tuning: filter}  # Table 5.10
  - {block: GPS30, tuning: filter}  # Table 5.11
measurements:
  - {name: range}    # 4 ft^2 every 6 s
  - {name: gps_pr}   # 9 ft^2 every 10 s (sec. 3.3.3.3, Table 5.13 note)
profile: fighter
runs: 10
seed: 1991
precision: float64
clock_variance_scale: 1.0e-4   # sec. 5.1.1 / 5.2.2
dt: 2.0
output_interval: 10.0
notes:
  - The thesis ran this filter in single precision; use --precision float32 for that experiment.
  - Sec. 5.2.2 gives its bias states 'increased dynamics equation noise similar to the 128-state filter';
    Tables 5.10-5.11 are the baseline, the 1e-3 ft^2/s of sec. 5.2.1 the reading nrs_bias_q = sec_5_2_1.
