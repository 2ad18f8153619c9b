# How much each reading of the thesis matters (issue 14; enrs.study.config.READINGS,
# docs/notes/readings.md). The baseline configurations follow the printed thesis wherever it is
# self-consistent; every point toggles ONE reading alone from that baseline ("reading=value"), or
# is the baseline itself, or the package's readings before issue 14 all at once ("old_baseline",
# the old numbers). A reading that does not act on a configuration leaves it unchanged (the
# point's attribute `affected` is 0 and its numbers are the baseline's, loaded from the results
# store). Covariance analysis (exact, no sampling; seconds per point), over the whole 2-hour
# profile, each configuration with its own run count (the N of eq. D.2's printed form).
# The book section "How much each reading matters" (notebooks/05b_sensitivities.ipynb) computes the
# same numbers through enrs.study.sensitivity and shares the store with these points.
name: sensitivities
notebook: notebooks/experiment.ipynb
output_dir: data/sweeps/sensitivities
fixed:
  mode: covariance
  runs: null            # each configuration's own (10; 25 for 48-ENRS)
  seed: 1991
  duration_s: null      # the whole 2-hour profile
  pr_variance_ft2: null # the configuration's (Table 5.13)
grid:
  config: [128-NRS, 97-NRS, 69-NRS, 89-ENRS, 48-ENRS-P, 22-DGPS-P, 22-DGPS-1, 22-DGPS-2, 46-CIRIS-P,
           46-CIRIS-1, 46-CIRIS-2, 48-ENRS]
  reading:
    - baseline
    - old_baseline
    - rrs_atmosphere=fraction             # item 1: fraction of range, filter Q = truth Q
    - rrs_atmosphere=fraction_printed_q   # item 1: fraction of range with the printed filter Q
    - average_window=no_prior             # item 2: the t = 0 sample dropped from the average
    - d2_form=printed                     # item 3: eq. D.2 as printed
    - ins41_accel_misalignment=litton_frame  # item 4: sigma_1 = sigma_2 = 0
    - ins_gyro_misalignment=negligible    # item 5: gyro misalignment/compliance zero (128-NRS)
    - nrs_bias_q=sec_5_2_1                # item 6: 1e-3 ft^2/s on the bias states (128-, 97-NRS)
    - nrs128_pr_variance=sec_5_6          # item 6: 9 ft^2 pseudorange R for the 128-NRS
