# Jupyter Book 1 (Sphinx) configuration for the enrs replication book.
title: "Negast (1991), replicated"
author: enrs contributors
copyright: "2026"
only_build_toc_files: true

# papermill executes the chapter notebooks (Makefile, tests/conftest.py); the book never does.
execute:
  execute_notebooks: "off"

parse:
  myst_enable_extensions:
    - dollarmath
    - amsmath
    - colon_fence
    - deflist
    - substitution
    # [text]{.class} spans: the results tables style thesis value, ours and the interval apart.
    - attrs_inline
  myst_dmath_double_inline: true
  myst_heading_anchors: 3

bibtex_bibfiles:
  - references.bib

html:
  use_issues_button: false
  use_repository_button: false
  use_edit_page_button: false
  use_download_button: false
  use_multitoc_numbering: true
  extra_footer: "Built offline: MathJax, fonts and styles are served from this book's own _static folder."
  home_page_in_navbar: true

launch_buttons:
  notebook_interface: classic
  binderhub_url: ""
  jupyterhub_url: ""
  thebe: false
  colab_url: ""

latex:
  latex_documents:
    targetname: enrs.tex

sphinx:
  local_extensions:
    # Removes sphinx-thebe's (unused) scripts: see the module's docstring.
    enrs_offline: _ext
    # One page per docs/notes/*.md fragment (book/notes/, generated) and their summary on
    # reproduction_notes.md.
    enrs_notes: _ext
    # Numbers figures, tables and equations as the thesis does (Table 5.4, Figure D.8, (2.14)).
    enrs_numbers: _ext
    # Drops papermill's parameter cells (tags parameters, injected-parameters) from the pages.
    enrs_cells: _ext
    # Re-reads the root page on every build: it pastes the findings glued by 06_conclusions.
    enrs_pasted: _ext
    # Resolves {numref} without unpickling the target page once per reference (a third of a build).
    enrs_numref: _ext
  extra_extensions:
    # Bundles MathJax 3 into _static/mathjax and points mathjax_path at it (no CDN).
    - sphinx-mathjax-offline
  config:
    numfig: true
    math_numfig: true
    numfig_secnum_depth: 1
    numfig_format:
      figure: "Figure %s"
      table: "Table %s"
      code-block: "Listing %s"
      section: "Section %s"
    math_eqref_format: "({number})"
    # The thesis' last figure, table and equation number per chapter (its List of Figures, List of
    # Tables and equations): the replication's own objects are numbered after them (enrs_numbers).
    enrs_thesis_last:
      figure: {"3": 1, "4": 1, "5": 1, "C": 4, "D": 10, "E": 10, "F": 8, "G": 10, "H": 8, "I": 12,
               "J": 14, "K": 8}
      table: {"5": 13, "A": 9, "B": 10}
      displaymath: {"2": 22, "3": 33, "4": 30, "D": 2}
    # Markdown outputs of the notebooks (tables, figures, computed prose) are MyST: math, directives
    # and references in them render as in the pages' own text.
    nb_render_markdown_format: myst
    bibtex_reference_style: label
    bibtex_default_style: plain
    nb_merge_streams: true
    html_show_sourcelink: false
    # pydata-sphinx-theme reads the colour mode from the context; unset, its script logs an error.
    html_context:
      default_mode: light
    html_theme_options:
      use_download_button: false
      use_fullscreen_button: true
      search_bar_text: "Search this book..."
      # one search box (the sidebar's), not a second one in the page header
      navbar_persistent: []
    suppress_warnings:
      # myst-nb's notebook-to-document conversion emits this for every mime bundle it cannot show;
      # real problems (broken references, missing files, bad math) still fail the strict build.
      - mystnb.unknown_mime_type
