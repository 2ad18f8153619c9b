"""Tables 5.9-5.13: the tuning generated from the configuration files, beside the printed values."""

from __future__ import annotations

import numpy as np
import pandas as pd

from enrs.report.program import _check_names

# ---------------------------------------------------------------------------
# Tables 5.9-5.13: tuning generated from the configuration files, beside the thesis
# ---------------------------------------------------------------------------
#: Thesis Table 5.9 as printed: state name -> (state number, printed truth value, printed filter
#: value, filter value in the package's units). The unit of #12-#16 is misprinted (see the
#: comments of configs/48-ENRS.yaml); 1e-12 ug^2/s is 1e-12 (1e-6 g)^2/s with g = 32.174 ft/s^2.
THESIS_TABLE_5_9 = {
    "dtheta_x": (1, "0.0", "1e-16 rad^2/sec", 1.0e-16),
    "dtheta_y": (2, "0.0", "1e-16 rad^2/sec", 1.0e-16),
    "dS3": (12, "0.0", "1e-8 ft^2/sec^3", 1.0e-8),
    "dS4": (13, "0.0", "1e-5 ft^2/sec", 1.0e-5),
    "grad_xc": (14, "0.0", "1e-18 rad^2/sec", 1.0e-18),
    "grad_yc": (15, "0.0", "1e-18 rad^2/sec", 1.0e-18),
    "grad_zc": (16, "0.0", "1e-18 rad^2/sec", 1.0e-18),
    "dg_x": (17, "0.0", "1e-12 ug^2/sec", 1.0e-12 * (1.0e-6 * 32.174) ** 2),
    "dg_y": (18, "0.0", "1e-12 ug^2/sec", 1.0e-12 * (1.0e-6 * 32.174) ** 2),
    "dg_z": (19, "0.0", "1e-12 ug^2/sec", 1.0e-12 * (1.0e-6 * 32.174) ** 2),
}
#: Thesis Tables 5.10-5.12 as printed, row by row (truth value, filter value; ft^2/s unless noted).
THESIS_AIDING_TUNING = {
    "5.10": ("rrs", ((0.0, 1e-5), (0.0, 1e-8), (0.0, 2e-3), (0.0, 2e-3), (0.0, 2e-3), (6.66e-13, 6.66e-6))),
    "5.11": ("gps", ((0.0, 1e-2), (0.0, 1e-6), (0.5, 0.5), (4e-3, 4e-3), (4e-3, 4e-3), (0.0, 1e-8),
                     (0.0, 1e-2), (0.0, 1e-2), (0.0, 1e-2))),
    "5.12": ("dgps", ((0.0, 1e-2), (0.0, 1e-6), (1e-3, 5e-4), (4e-4, 15e-4), (0.0, 1e-4), (0.0, 1e-4),
                      (0.0, 1e-4))),
}
#: Thesis Table 5.13: pseudorange R of the reduced-order filters (truth, filter), ft^2.
THESIS_TABLE_5_13 = {"69-State NRS": (9.0, 300.0), "48-State ENRS": (9.0, 30.0), "22-State DGPS": (9.0, 30.0)}


def ins_tuning_table(names=None) -> pd.DataFrame:
    """Table 5.9 from the configuration files: the white noise added to the 20-state INS filter.

    The Q_filter_add of every 20-state-INS configuration among ``names`` (default all thesis
    filters) must be the same, as the thesis says ("the same for all the filters"); the truth
    value is the 41-state truth model's own Qc.

    Returns
    -------
    DataFrame
        number, state, symbol, Q_truth (ours), thesis_Q_truth, Q_filter (config),
        thesis_printed, thesis_Q_filter (package units), configs (which files).
    """
    from enrs.models import ln93
    from enrs.study.config import load_config

    adds: dict[tuple, list[str]] = {}
    for name in _check_names(names):
        cfg = load_config(name)
        if any(b.block == "INS20" for b in cfg.filter):
            adds.setdefault(tuple(cfg.Q_filter_add), []).append(name)
    if not adds:
        raise ValueError("no configuration with a 20-state INS filter")
    if len(adds) > 1:
        groups = "; ".join(", ".join(v) for v in adds.values())
        raise ValueError(f"the 20-state INS filters do not share one Q_filter_add: {groups}")
    (qa, used), = adds.items()
    truth = ln93.LN93Model(ln93.INS41)
    q_truth = np.diag(truth.Qc(None, 0))  # Table B.10 strengths do not depend on the trajectory
    rows = []
    for state, value in qa:
        i = list(ln93.INS20.names).index(state)
        num, t_truth, printed, t_filter = THESIS_TABLE_5_9.get(state, (i + 1, "", "", np.nan))
        rows.append({
            "number": i + 1, "state": state, "symbol": ln93.INS20.states[i].symbol,
            "Q_truth": float(q_truth[list(ln93.INS41.names).index(state)]),
            "thesis_Q_truth": float(t_truth or "nan"), "Q_filter": float(value),
            "thesis_printed": printed, "thesis_Q_filter": float(t_filter), "configs": ", ".join(used),
        })
    return pd.DataFrame(rows).sort_values("number").reset_index(drop=True)


def aiding_tuning_table(table: str) -> pd.DataFrame:
    """Table 5.10 (RRS), 5.11 (GPS) or 5.12 (DGPS) from the model data, beside the thesis.

    Returns
    -------
    DataFrame
        The model's ``tuning_table()`` (numbers, symbol, Q_truth, Q_filter) with
        ``thesis_Q_truth``, ``thesis_Q_filter`` and ``filter_ratio`` (ours / thesis).
    """
    import importlib

    if table not in THESIS_AIDING_TUNING:
        raise ValueError(f"unknown tuning table {table!r} (known: {', '.join(THESIS_AIDING_TUNING)})")
    module, printed = THESIS_AIDING_TUNING[table]
    t = importlib.import_module(f"enrs.models.{module}").tuning_table().copy()
    if len(t) != len(printed):
        raise ValueError(f"Table {table}: the model has {len(t)} kinds of state, the thesis {len(printed)}")
    t["thesis_Q_truth"] = [p[0] for p in printed]
    t["thesis_Q_filter"] = [p[1] for p in printed]
    t["filter_ratio"] = t["Q_filter"] / t["thesis_Q_filter"]
    return t


def r_tuning_table(names=None) -> pd.DataFrame:
    """Table 5.13 from the configuration files: pseudorange R of truth and filter per filter.

    Returns
    -------
    DataFrame
        filter, measurement, R_truth, R_filter (None in a file means the measurement's own
        value), and the thesis' printed pair for its filter class when it lists one.
    """
    from enrs.models.measurements import MEASUREMENTS
    from enrs.study.config import MEASUREMENTS as CONFIG_NAMES
    from enrs.study.config import load_config

    # truth R of the measurement classes (sec. 3.3.3.3 / 4.2.2.1: 9 ft^2)
    default_r = {k: float(MEASUREMENTS[CONFIG_NAMES[k]].default_R) for k in ("gps_pr", "dgps_pr")}
    cls = {"69-NRS": "69-State NRS", "48-ENRS-P": "48-State ENRS", "48-ENRS": "48-State ENRS",
           "22-DGPS-P": "22-State DGPS", "22-DGPS-1": "22-State DGPS", "22-DGPS-2": "22-State DGPS"}
    rows = []
    for name in _check_names(names):
        for m in load_config(name).measurements:
            if m.name not in default_r:
                continue
            r_t = default_r[m.name] if m.R_truth is None else float(m.R_truth)
            r_f = r_t if m.R_filter is None else float(m.R_filter)
            th = THESIS_TABLE_5_13.get(cls.get(name, ""), (np.nan, np.nan))
            rows.append({"filter": name, "measurement": m.name, "R_truth": r_t, "R_filter": r_f,
                         "thesis_R_truth": th[0], "thesis_R_filter": th[1]})
    return pd.DataFrame(rows)
