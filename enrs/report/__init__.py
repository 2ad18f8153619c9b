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
* **Display** (:mod:`enrs.report.display`): one number style, MyST tables with captions and
  labels, glued figures with captions and alt text (what the book's pages show); the book's
  layouts of Tables 5.1-5.13 (:func:`results_table`, :func:`summary_table`, ...).
"""


from enrs.report import beyond, display
from enrs.report.claims import (
    CHECKS,
    QUANTITY_GROUPS,
    VERDICTS,
    accuracy_factor,
    best_margin,
    claim_evidence,
    claim_verdicts,
    describe_claim,
    evaluate_claim,
    evidence_link,
    final_verdicts,
    findings_html,
    load_claims,
    max_relative_difference,
    verdict_text,
    with_ciris,
)
from enrs.report.figures import (
    APPENDIX_FIGURES,
    PANEL_STYLE,
    SWEEP_UNITS,
    appendix_figure_set,
    appendix_figures,
    appendix_items,
    clock_bias_figure,
    clock_sigma_figure,
    consistency_display,
    consistency_table,
    figure_plan,
    ground_track_figure,
    load_factor_figure,
    model_blocks_figure,
    panel_series,
    plot_panel,
    profile_figure,
    profile_figure_item,
    profiles_figure,
    ratio_figure,
    reduction_figure,
    sky_figure,
    sweep_r_figure,
    sweep_runs_figure,
)
from enrs.report.program import (
    RESULT_TABLES,
    THESIS_FILTERS,
    our_table,
    table_filters,
    thesis_configs,
    thesis_program,
)
from enrs.report.quantities import QUANTITIES, QUANTITY_LABELS, QUANTITY_NAMES, QUANTITY_UNITS
from enrs.report.tables import (
    OUTSIDE_MARK,
    aiding_tuning_display,
    comparison_table,
    format_sig,
    ins_tuning_display,
    load_thesis_table,
    new_filters,
    outside_count,
    r_tuning_display,
    ranking_table,
    results_caption,
    results_table,
    runs_text,
    span_text,
    style_comparison,
    summary_table,
    wide_comparison,
)
from enrs.report.tuning import aiding_tuning_table, ins_tuning_table, r_tuning_table

__all__ = [
    "beyond",
    "display",
    "OUTSIDE_MARK",
    "QUANTITY_NAMES",
    "QUANTITY_UNITS",
    "ratio_figure",
    "model_blocks_figure",
    "reduction_figure",
    "profiles_figure",
    "ground_track_figure",
    "load_factor_figure",
    "sky_figure",
    "clock_bias_figure",
    "clock_sigma_figure",
    "claim_evidence",
    "evidence_link",
    "final_verdicts",
    "findings_html",
    "verdict_text",
    "appendix_figure_set",
    "appendix_items",
    "profile_figure_item",
    "consistency_display",
    "sweep_r_figure",
    "SWEEP_UNITS",
    "sweep_runs_figure",
    "new_filters",
    "results_table",
    "summary_table",
    "results_caption",
    "outside_count",
    "runs_text",
    "span_text",
    "ranking_table",
    "ins_tuning_display",
    "aiding_tuning_display",
    "r_tuning_display",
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
