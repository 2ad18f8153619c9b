# Thesis-size papermill parameters for `make book`, one mapping per notebook (file stem under
# notebooks/). A notebook not listed here runs with the small defaults of its own parameters
# cell, which is also what the tests use. Changing one notebook's entry re-executes only that
# notebook (the Makefile writes each entry to its own file and touches it only when it changes).
# runs: null / duration_s: null mean "the thesis' own": each configuration's run count
# (10; 25 for 48-ENRS) over the whole 2-hour profile. The results chapter and the appendices
# share one cached result file per configuration (data/results/, keyed by config and code).
01_introduction:
  figure_dpi: 120
05_results: &thesis_program
  runs: null
  duration_s: null
  workers: 2
05c_error_budget: *thesis_program
06_conclusions:
  <<: *thesis_program
  study_duration_s: null     # the velocity-aiding study over the whole profile, as 08_anomaly
appendix_d_128nrs: *thesis_program
appendix_e_97nrs: *thesis_program
appendix_f_69nrs: *thesis_program
appendix_g_89enrs: *thesis_program
appendix_h_48enrsp: *thesis_program
appendix_i_22dgps: *thesis_program
appendix_j_46ciris: *thesis_program
appendix_k_48enrs: *thesis_program
07_beyond:
  runs: null
  duration_s: null
  workers: 2
  retune_factors: [1.0, 10.0, 100.0, 1000.0, 10000.0]
  sweep_small: false     # reads data/sweeps/range_r_tuning (make sweep)
  memory_runs: 25
05a_precision:
  runs: 10
  duration_s: null
05b_sensitivities:
  duration_s: null
  workers: 2
  ins_traj_dt: 0.1
  ins_dt_step: 2.0
  ins_duration_s: null
appendix_c_ins_comparison:
  runs: 10
  duration_s: null
  traj_dt: 0.1
  exact_dt: 2.0
sweep_summary:
  small: false
08_anomaly:
  duration_s: null           # the whole 2-hour profile (exact covariance analyses, stored)
  n_seeds: 6                 # Monte Carlo draws of the sampling question
  sampling_duration_s: null
  mc_duration_s: null        # the Monte Carlo hypothesis table over the whole profile ...
  mc_runs: null              # ... on the thesis' seeds and runs (10; 25 for 48-ENRS)
  n_boot: 2000               # bootstrap draws of its 95 % intervals
  workers: 2
