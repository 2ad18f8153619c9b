"""What the book shows: the thesis program, our numbers beside the thesis', the appendix figures.

* **Program** (:func:`thesis_program`, :func:`our_table`): the twelve configurations of
  Chapter V, run or loaded through the hash-keyed cache of :func:`enrs.study.results.load_or_run`
  (every notebook asking for the same configuration shares one file), optionally resized
  (``runs``, ``duration_s``); the table row is :func:`enrs.engine.stats.table_row`, the temporal
  average of sigma_true (eq. D.2) over the stored times (sec. 5.2.1).
* **Tables 5.1-5.8** (:func:`comparison_table`, :func:`wide_comparison`,
  :func:`style_comparison`): ours beside the thesis' rows with the ratio and a 95 % interval.
  For N runs, (N - 1) s^2 / sigma^2 is chi-square with N - 1 degrees of freedom at one time
  (:func:`enrs.engine.stats.sigma_true_ci`); applied to the temporal average it is conservative,
  because within a run the errors are strongly correlated in time.
* **Tables 5.9-5.13** (:func:`ins_tuning_table`, :func:`aiding_tuning_table`,
  :func:`r_tuning_table`): generated from configs/*.yaml and the aiding models' data, beside
  the printed values.
* **Appendices D-K** (:func:`appendix_figures`, :func:`profile_figure`): the thesis' figure set
  of a filter, built from the states its result has; each panel shows the mean error (D.1),
  the mean error +/- sigma_true (D.2) and 0 +/- sigma_filter (:func:`plot_panel`).
* **Chapter VI** (:func:`claim_verdicts`): the claims of sections 6.1.x
  (data/thesis/chapter6_claims.csv) tested on our table and on the thesis' own.
* **Beyond the thesis** (:mod:`enrs.report.beyond`, as ``report.beyond``): the tables and figures
  of recommendations 6.2.2 and 6.2.4 and of the smoothed reference (:mod:`enrs.study.beyond`).
"""


from enrs.report import beyond
from enrs.report.claims import (
    CHECKS,
    QUANTITY_GROUPS,
    VERDICTS,
    accuracy_factor,
    best_margin,
    claim_verdicts,
    describe_claim,
    evaluate_claim,
    load_claims,
    max_relative_difference,
    with_ciris,
)
from enrs.report.figures import (
    APPENDIX_FIGURES,
    PANEL_STYLE,
    appendix_figures,
    consistency_table,
    figure_plan,
    panel_series,
    plot_panel,
    profile_figure,
)
from enrs.report.program import (
    RESULT_TABLES,
    THESIS_FILTERS,
    our_table,
    table_filters,
    thesis_configs,
    thesis_program,
)
from enrs.report.quantities import QUANTITIES, QUANTITY_LABELS
from enrs.report.tables import (
    comparison_table,
    format_sig,
    load_thesis_table,
    style_comparison,
    wide_comparison,
)
from enrs.report.tuning import aiding_tuning_table, ins_tuning_table, r_tuning_table

__all__ = [
    "beyond",
    "CHECKS",
    "VERDICTS",
    "QUANTITIES",
    "QUANTITY_LABELS",
    "PANEL_STYLE",
    "THESIS_FILTERS",
    "RESULT_TABLES",
    "APPENDIX_FIGURES",
    "QUANTITY_GROUPS",
    "load_thesis_table",
    "comparison_table",
    "plot_panel",
    "thesis_configs",
    "thesis_program",
    "our_table",
    "table_filters",
    "wide_comparison",
    "format_sig",
    "style_comparison",
    "figure_plan",
    "panel_series",
    "appendix_figures",
    "profile_figure",
    "consistency_table",
    "load_claims",
    "accuracy_factor",
    "max_relative_difference",
    "best_margin",
    "with_ciris",
    "evaluate_claim",
    "claim_verdicts",
    "describe_claim",
    "ins_tuning_table",
    "aiding_tuning_table",
    "r_tuning_table",
]
