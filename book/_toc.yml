# Table of contents. Chapter notebooks are referenced through executed/, where `make book`
# (papermill) writes the executed copies of notebooks/*.ipynb; the sources stay output-free.
format: jb-book
root: intro
parts:
  - caption: Chapters
    # Only the chapters keep a number, in Roman as the thesis and the text write it ("Chapter III"):
    # book/_ext/enrs_numbers.py drops Sphinx's numbers of the sub-pages and of the pages' own
    # sections (3.7, 5.12, ... are not the thesis' sections; the headings cite those: "sec. 3.6").
    # (`numbered: 1` would do the first part, but trips sphinx-external-toc's renumbering.)
    numbered: true
    chapters:
      - file: executed/01_introduction
      - file: executed/02_ekf
      - file: executed/03_nrs
        sections:
          - file: executed/03a_scenario
          - file: executed/03b_ins_model
          - file: executed/03c_aiding_models
      - file: executed/04_enrs
      - file: executed/05_results
        sections:
          - file: executed/05a_precision
          - file: executed/05b_sensitivities
          - file: executed/05c_error_budget
          - file: executed/sweep_summary
      - file: executed/06_conclusions
  - caption: Beyond the thesis
    chapters:
      # Recommendations 6.2.2 and 6.2.4 and the smoothed reference (enrs.study.beyond, configs/*-T93,
      # 45-ENRS-P, 24-ENRS-P, sweeps/range_r_tuning.yaml, enrs.engine.smoother).
      - file: executed/07_beyond
      # The velocity-aiding anomaly of sec. 5.4 / 6.2.1: hypotheses, the delayed-state fix (enrs.study.anomaly).
      - file: executed/08_anomaly
  - caption: Appendices
    chapters:
      - file: executed/appendix_a_states
      - file: executed/appendix_b_dynamics
      - file: executed/appendix_c_ins_comparison
      - file: executed/appendix_d_128nrs
      - file: executed/appendix_e_97nrs
      - file: executed/appendix_f_69nrs
      - file: executed/appendix_g_89enrs
      - file: executed/appendix_h_48enrsp
      - file: executed/appendix_i_22dgps
      - file: executed/appendix_j_46ciris
      - file: executed/appendix_k_48enrs
  - caption: About this replication
    chapters:
      - file: reproduction_notes
        sections:
          # One page per docs/notes/*.md fragment, generated and put in order by book/_ext/enrs_notes.py.
          - glob: notes/*
      - file: how_to_rerun
        sections:
          # The notebook every point of a papermill sweep executes (enrs.study.sweep, sweeps/*.yaml).
          - file: executed/experiment
      - file: bibliography
