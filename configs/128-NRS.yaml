# Stacey's 128-state NRS, full order (thesis sec. 3.3, 5.2.1, Table 5.1, Appendix D).
name: 128-NRS
description: Stacey's full-order NRS filter, 72-state INS + 26-state RRS + 30-state GPS
source: thesis sec. 3.3 and 5.2.1; Table 5.1; Appendix D
truth: [INS72, RRS26, GPS30]
filter:
  - {block: INS72, tuning: truth}   # full order: no INS tuning (sec. 5.2.1)
  - {block: RRS26, tuning: filter}  # Table 5.10
  - {block: GPS30, tuning: filter}  # Table 5.11
measurements:
  - {name: range}                              # 4 ft^2 every 6 s (sec. 3.3.2.3)
  - {name: gps_pr, R_truth: 2.0, R_filter: 2.0}  # Stacey's 2 ft^2 every 10 s (sec. 3.3.3.3)
profile: fighter
runs: 10
seed: 1991
precision: float64
clock_variance_scale: 1.0e-4   # sec. 5.1.1: clock P0 reduced four orders of magnitude (truth and filter)
dt: 2.0
output_interval: 10.0
notes:
  - The thesis ran this filter in single precision; use --precision float32 for that experiment.
  - Sec. 5.2.1 describes an added Q of about 1e-3 ft^2/s on the RRS and GPS bias states; the final
    values of Tables 5.10-5.11 (the aiding models' filter tuning) are the baseline, the text's
    value the reading nrs_bias_q = sec_5_2_1 (docs/notes/readings.md).
  - The pseudorange R is Stacey's 2 ft^2 (sec. 3.3.3.3); sec. 5.6's 9 ft^2 for every full-order filter
    is the reading nrs128_pr_variance = sec_5_6.
