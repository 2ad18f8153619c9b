# Filter range noise variance R of the 2-state-RRS filters of recommendation 6.2.4 (45-ENRS-P,
# 24-ENRS-P). The truth keeps R = 4 ft^2 (sec. 3.3.2); the filter's R is raised to absorb the RRS
# states the filter drops: per transponder the x, y, z survey errors (25 ft per axis, 625 ft^2 along
# the line of sight) and the atmosphere (1e-10 x range^2, about 5 ft^2 at the profile's rms range of
# 230,000 ft). That sum (about 634 ft^2, the sec. 2.4 starting-guess rule) is near the middle of the
# grid. Each point is a 10-run Monte Carlo (the thesis' count) over the 2-hour fighter profile; the
# choice rule is enrs.study.beyond.choose_range_variance (docs/notes/beyond.md).
name: range_r_tuning
notebook: notebooks/experiment.ipynb
output_dir: data/sweeps/range_r_tuning
fixed:
  runs: 10
  seed: 1991
  duration_s: null        # the whole 2-hour profile
  pr_variance_ft2: null   # the configuration's DGPS pseudorange R (Table 5.13: 30 ft^2)
grid:
  config: [45-ENRS-P, 24-ENRS-P]
  range_variance_ft2: [4, 16, 64, 160, 320, 640, 1600, 4000]
