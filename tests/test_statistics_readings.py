"""Statistics readings of a config file reach every table row: the CLI's and the book's."""

from __future__ import annotations

import json

import numpy as np

from enrs import cli, report
from enrs.engine import stats
from enrs.study.config import load_config
from enrs.study.results import load_or_run


def _cfg(tmp_path, window: str):
    cfg = load_config("22-DGPS-P").with_overrides(runs=2, duration=300.0)
    return cfg.with_reading("average_window", window)


def test_our_table_reduces_each_result_by_its_own_readings(tmp_path):
    base = _cfg(tmp_path, "all")
    drop = _cfg(tmp_path, "no_prior")
    ds_base, _ = load_or_run(base, directory=tmp_path)
    ds_drop, _ = load_or_run(drop, directory=tmp_path)
    t = report.our_table({"base": ds_base, "drop": ds_drop}, configs={"base": base, "drop": drop})
    q = list(report.QUANTITIES)
    # same Monte Carlo (a statistics reading is not in the key), two reductions
    np.testing.assert_array_equal(ds_base["q_error"].values, ds_drop["q_error"].values)
    want = stats.table_row(ds_drop, t_start=drop.output_interval)
    np.testing.assert_allclose(t.loc["drop", q].to_numpy(float), [want[k] for k in q], rtol=1e-12)
    # the prior (100 ft position sigma at t = 0) weighs in the baseline average only
    assert t.loc["drop", "latitude_ft"] < t.loc["base", "latitude_ft"]


def test_cli_run_uses_the_config_files_statistics_reading(tmp_path, capsys):
    path = tmp_path / "22-DGPS-P-noprior.yaml"
    cfg = _cfg(tmp_path, "no_prior").with_overrides()
    path.write_text(cfg.to_yaml())
    rows = {}
    for label, arg in (("drop", str(path)), ("base", "22-DGPS-P")):
        code = cli.main(["run", arg, "--runs", "2", "--duration", "300", "--json", "--no-cache"])
        out, err = capsys.readouterr()
        assert code == 0, err
        rows[label] = json.loads(out)["table"]
    assert rows["drop"]["latitude_ft"] < rows["base"]["latitude_ft"]
