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

from __future__ import annotations

import importlib

#: Where each public name lives: the package imports a module only when one of its names is first
#: used (a sweep point's kernel that shows one table needs display, not the figures and their
#: matplotlib), so ``from enrs.report import thesis_program`` costs what program.py costs.
_EXPORTS: dict[str, str] = {
    "budget_colours": "budget", "budget_figure": "budget", "budget_figure_item": "budget",
    "budget_fractions": "budget", "budget_values": "budget", "dominant_display": "budget",
    "dominant_table": "budget", "exact_table": "budget", "source_label": "budget",
    "thesis_covariance": "budget",
    "CHECKS": "claims", "QUANTITY_GROUPS": "claims", "VERDICTS": "claims", "accuracy_factor": "claims",
    "best_margin": "claims", "binding_entry": "claims", "claim_evidence": "claims",
    "claim_explanation": "claims", "claim_verdicts": "claims", "claims_table": "claims",
    "describe_claim": "claims", "evaluate_claim": "claims", "evidence_link": "claims",
    "exact_flips_text": "claims", "final_verdicts": "claims", "findings_counts": "claims",
    "findings_html": "claims", "load_claims": "claims", "max_relative_difference": "claims",
    "verdict_text": "claims", "with_ciris": "claims", "with_study_verdict": "claims",
    "APPENDIX_FIGURES": "figures", "PANEL_STYLE": "figures", "SWEEP_UNITS": "figures",
    "appendix_figure_set": "figures", "appendix_figures": "figures", "appendix_items": "figures",
    "clock_bias_figure": "figures", "clock_sigma_figure": "figures", "consistency_display": "figures",
    "consistency_table": "figures", "figure_plan": "figures", "ground_track_figure": "figures",
    "load_factor_figure": "figures", "model_blocks_figure": "figures", "panel_series": "figures",
    "plot_panel": "figures", "profile_figure": "figures", "profile_figure_item": "figures",
    "profiles_figure": "figures", "ratio_figure": "figures", "reduction_figure": "figures",
    "sky_figure": "figures", "sweep_r_figure": "figures", "sweep_runs_figure": "figures",
    "RESULT_TABLES": "program", "THESIS_FILTERS": "program", "our_table": "program",
    "table_filters": "program", "thesis_configs": "program", "thesis_program": "program",
    "QUANTITIES": "quantities", "QUANTITY_LABELS": "quantities", "QUANTITY_NAMES": "quantities",
    "QUANTITY_UNITS": "quantities",
    "FAR_FACTOR": "tables", "FAR_MARK": "tables", "OUTSIDE_MARK": "tables",
    "aiding_tuning_display": "tables", "comparison_table": "tables", "far_count": "tables",
    "far_from_exact": "tables", "format_sig": "tables", "ins_tuning_display": "tables",
    "load_thesis_table": "tables", "new_filters": "tables", "outside_count": "tables",
    "r_tuning_display": "tables", "ranking_table": "tables", "results_caption": "tables",
    "results_table": "tables", "runs_text": "tables", "span_text": "tables", "style_comparison": "tables",
    "summary_table": "tables", "wide_comparison": "tables",
    "aiding_tuning_table": "tuning", "ins_tuning_table": "tuning", "r_tuning_table": "tuning",
}
#: Modules that are attributes of the package (``report.beyond``, ...).
_SUBMODULES = ("beyond", "budget", "display")

__all__ = [*_SUBMODULES, *_EXPORTS]  # every public name, from the two tables above


def __getattr__(name: str):
    """Import the module of ``name`` on first use (PEP 562)."""
    if name in _EXPORTS:
        value = getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
        globals()[name] = value  # once: later lookups are plain attribute reads
        return value
    if name in _SUBMODULES:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
