"""The `enrs` command line: list, run (table row, --json), sweep, one-line errors."""

from __future__ import annotations

import importlib.util
import json

import pytest

from enrs import cli
from enrs.study.config import list_configs


def _run(capsys, *argv):
    code = cli.main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_list_shows_the_twelve(capsys):
    code, out, err = _run(capsys, "list")
    assert code == 0 and err == ""
    lines = out.strip().splitlines()
    from enrs.study.beyond import BEYOND_CONFIGS

    assert len(lines) == len(list_configs()) == 12 + len(BEYOND_CONFIGS)
    assert any(line.startswith("48-ENRS ") and "runs=25" in line for line in lines)


@pytest.mark.parametrize(
    "argv, match",
    [
        ((), "give a command"),
        (("frobnicate",), "invalid choice"),
        (("run", "NOPE"), "unknown configuration 'NOPE'"),
        (("run", "22-DGPS-P", "--runs", "0"), "must be >= 1"),
        (("run", "22-DGPS-P", "--runs", "ten"), "not an integer"),
        (("run", "22-DGPS-P", "--seed", "-2"), "must be >= 0"),
        (("run", "22-DGPS-P", "--precision", "half"), "invalid choice"),
        (("run", "22-DGPS-P", "--profile", "loop"), "unknown profile 'loop'"),
        (("run", "22-DGPS-P", "--duration", "-1"), "must be > 0"),
        (("run", "22-DGPS-P", "--runs", "1", "--no-cache"), ">= 2 to estimate sigma_true"),
    ],
)
def test_bad_input_gives_one_line_and_nonzero_exit(capsys, argv, match):
    code, out, err = _run(capsys, *argv)
    assert code != 0
    assert match in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_sweep_reports_a_missing_file_in_one_line(capsys, tmp_path):
    code, out, err = _run(capsys, "sweep", str(tmp_path / "none.yaml"))
    assert code != 0 and len(err.strip().splitlines()) == 1


_SCENARIO = importlib.util.find_spec("enrs.scenario") is not None


@pytest.mark.skipif(not _SCENARIO, reason="enrs.scenario is not available yet")
def test_run_prints_one_json_object(capsys):
    code, out, err = _run(capsys, "run", "22-DGPS-P", "--runs", "2", "--duration", "600", "--json",
                          "--no-cache")
    assert code == 0, err
    obj = json.loads(out)
    assert set(obj) == {"config", "runs", "seed", "smoothed", "seconds", "table"} and obj["smoothed"] is False
    assert obj["config"] == "22-DGPS-P" and obj["runs"] == 2
    assert set(obj["table"]) == {"latitude_ft", "longitude_ft", "altitude_ft", "east_vel_fps",
                                 "north_vel_fps", "up_vel_fps", "east_tilt_arcsec", "north_tilt_arcsec",
                                 "azimuth_arcsec"}
    assert all(v > 0 for v in obj["table"].values())


def test_run_covariance_mode_gives_the_monte_carlo_keys_and_is_stored(capsys, tmp_path, monkeypatch):
    from enrs.study import results

    monkeypatch.setattr(results, "RESULTS_DIR", tmp_path)
    base = ("run", "22-DGPS-P", "--duration", "300", "--json")
    code, out, err = _run(capsys, *base, "--runs", "2", "--no-progress")
    assert code == 0, err
    mc = json.loads(out)
    code, out, err = _run(capsys, *base, "--mode", "covariance", "--budget")
    assert code == 0, err
    cov = json.loads(out)
    assert cov["mode"] == "covariance" and set(cov["table"]) == set(mc["table"])
    assert set(cov["budget"]) == set(cov["table"])
    for key, entry in cov["budget"].items():  # the shares add up to the table value
        assert sum(entry["sources"].values()) == pytest.approx(cov["table"][key], rel=1e-6)
        assert entry["total"] == pytest.approx(cov["table"][key], rel=1e-9)
    files = sorted(f.name for f in tmp_path.glob("*.nc"))
    assert len(files) == 2 and any("-covariance-budget-" in f for f in files)
    code, out2, err = _run(capsys, *base, "--mode", "covariance", "--budget")  # from the store
    assert code == 0 and json.loads(out2)["table"] == cov["table"]
    code, out, err = _run(capsys, "run", "22-DGPS-P", "--budget")
    assert code == 2 and err.strip() == ("enrs: --budget needs --mode covariance "
                                         "(the budget is a covariance analysis)")


def test_run_smooth_reports_the_smoothed_row(capsys, tmp_path, monkeypatch):
    from enrs.study import results

    monkeypatch.setattr(results, "RESULTS_DIR", tmp_path)
    base = ("run", "22-DGPS-P", "--duration", "300", "--runs", "3", "--json", "--no-progress")
    code, out, err = _run(capsys, *base)
    assert code == 0, err
    fwd = json.loads(out)
    code, out, err = _run(capsys, *base, "--smooth")
    assert code == 0, err
    smo = json.loads(out)
    assert smo["smoothed"] is True and set(smo["table"]) == set(fwd["table"])
    assert smo["table"] != fwd["table"]
    code, out, err = _run(capsys, "run", "22-DGPS-P", "--smooth", "--mode", "covariance")
    assert code == 2 and "--smooth needs --mode monte_carlo" in err
