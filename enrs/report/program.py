"""The thesis program: the twelve configurations of Chapter V, run once and cached.

Run or loaded through the hash-keyed cache of :func:`enrs.study.results.load_or_run` (every
notebook asking for the same configuration shares one file), optionally resized (``runs``,
``duration_s``); the table row is :func:`enrs.engine.stats.table_row`, the temporal average
of sigma_true (eq. D.2) over the stored times (sec. 5.2.1).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from enrs.report.quantities import QUANTITIES, load_thesis_table

# ---------------------------------------------------------------------------
# The thesis program: the twelve configurations of Chapter V, run once and cached
# ---------------------------------------------------------------------------
#: The twelve filters of Table 5.8, in its row order (configs/<name>.yaml).
THESIS_FILTERS = (
    "128-NRS",
    "97-NRS",
    "69-NRS",
    "89-ENRS",
    "48-ENRS-P",
    "22-DGPS-P",
    "22-DGPS-1",
    "22-DGPS-2",
    "46-CIRIS-P",
    "46-CIRIS-1",
    "46-CIRIS-2",
    "48-ENRS",
)

#: The Chapter V tables of results (Table 5.k shows every filter whose row first appears in
#: a table up to 5.k, after the CIRIS specification).
RESULT_TABLES = ("5.1", "5.2", "5.3", "5.4", "5.5", "5.6", "5.7", "5.8")


def _check_names(names) -> tuple[str, ...]:
    if names is None:
        return THESIS_FILTERS
    if isinstance(names, str):
        names = (names,)
    names = tuple(names)
    bad = [n for n in names if n not in THESIS_FILTERS]
    if bad:
        raise ValueError(f"unknown thesis filter {bad[0]!r} (known: {', '.join(THESIS_FILTERS)})")
    return names


def thesis_configs(names=None, runs: int | None = None, duration_s: float | None = None) -> dict:
    """The configurations of the thesis program, optionally resized.

    Parameters
    ----------
    names : sequence of str, optional
        Filters of :data:`THESIS_FILTERS` (default all twelve).
    runs : int, optional
        Monte Carlo runs of every configuration; None keeps each file's thesis count
        (10 runs; 25 for 48-ENRS, section 4.7).
    duration_s : float, optional
        Simulated span in seconds; None is the whole 2-hour profile.

    Returns
    -------
    dict
        filter name -> :class:`enrs.study.config.Config`.
    """
    from enrs.study.config import load_config

    if runs is not None and (isinstance(runs, bool) or int(runs) != runs or runs < 2):
        raise ValueError(f"runs must be an integer >= 2 (sigma_true needs two runs), got {runs!r}")
    if duration_s is not None and not (float(duration_s) > 0):
        raise ValueError(f"duration_s must be positive or None, got {duration_s!r}")
    out = {}
    for name in _check_names(names):
        cfg = load_config(name)
        out[name] = cfg.with_overrides(
            runs=None if runs is None else int(runs),
            duration=None if duration_s is None else float(duration_s),
        )
    return out


def thesis_program(names=None, runs: int | None = None, duration_s: float | None = None, workers: int = 1,
                   progress: bool = False, directory=None) -> dict:
    """Run or load (hash-keyed cache, :func:`enrs.study.results.load_or_run`) the thesis' filters.

    Every notebook asking for the same configuration, run count and span shares one result
    file under ``data/results/``; only the first pays for the simulation.

    Parameters
    ----------
    names, runs, duration_s
        As :func:`thesis_configs`.
    workers : int
        Worker processes: the configurations to compute run side by side, one to a process
        (:func:`enrs.study.results.load_or_run_many`); the numbers do not depend on it.
    progress : bool
        tqdm progress bars.
    directory : path, optional
        Results directory (default :data:`enrs.study.results.RESULTS_DIR`).

    Returns
    -------
    dict
        filter name -> xarray.Dataset (schema of :mod:`enrs.study.results`).
    """
    from enrs.study.results import load_or_run_many

    cfgs = thesis_configs(names, runs, duration_s)
    done = load_or_run_many(list(cfgs.values()), workers=workers, progress=progress, directory=directory)
    return {name: ds for name, (ds, _) in zip(cfgs, done, strict=True)}


def _statistics(name: str, configs) -> dict:
    """The table-entry reduction of result ``name``: its configuration's statistics readings.

    From ``configs[name]`` if given, else the thesis file of that name; a result of neither is
    reduced the baseline way. (Not from the stored file: statistics readings are not in the
    results key, so one file serves configurations that differ only in them.)
    """
    if configs is not None and name in configs:
        return configs[name].statistics()
    if name in THESIS_FILTERS:
        from enrs.study.config import load_config

        return load_config(name).statistics()
    return {}


def our_table(datasets=None, *, names=None, runs: int | None = None, duration_s: float | None = None,
              workers: int = 1, directory=None, configs=None) -> pd.DataFrame:
    """Our Chapter V table: temporal average of sigma_true (eq. D.2) per filter and quantity.

    Parameters
    ----------
    datasets : mapping name -> Dataset, optional
        Results to tabulate; default: :func:`thesis_program` with the other arguments.
    names, runs, duration_s, workers, directory
        Passed to :func:`thesis_program` when ``datasets`` is None.
    configs : mapping name -> Config, optional
        The configurations of ``datasets`` whose statistics readings (:meth:`Config.statistics`)
        reduce each result; default the thesis file of each name.

    Returns
    -------
    DataFrame
        Indexed by filter (Table 5.8 order), columns :data:`QUANTITIES` (thesis units, the
        temporal average over every stored time of the run, as section 5.2.1 defines it, or as
        the configuration's statistics readings say; :func:`enrs.engine.stats.table_row`),
        ``runs`` and ``seconds`` (wall time of the Monte Carlo).
    """
    from enrs.engine.stats import table_row

    if datasets is None:
        datasets = thesis_program(names, runs, duration_s, workers=workers, directory=directory)
    rows = {}
    for name, ds in datasets.items():
        row = table_row(ds, **_statistics(name, configs))
        row["runs"] = int(ds.sizes["run"])
        row["seconds"] = float(ds.attrs.get("seconds", np.nan))
        rows[name] = row
    order = [n for n in THESIS_FILTERS if n in rows] + [n for n in rows if n not in THESIS_FILTERS]
    t = pd.DataFrame.from_dict(rows, orient="index").loc[order]
    t.index.name = "filter"
    return t[list(QUANTITIES) + ["runs", "seconds"]]


def table_filters(table: str) -> tuple[str, ...]:
    """The filter rows of thesis Table ``table`` ("5.1" ... "5.8"), CIRIS excluded."""
    if table not in RESULT_TABLES:
        raise ValueError(f"unknown results table {table!r} (known: {', '.join(RESULT_TABLES)})")
    thesis = load_thesis_table()
    first = thesis["first_table"].astype(str)
    keep = [n for n in thesis.index if n != "CIRIS" and float(first[n]) <= float(table)]
    return tuple(keep)
