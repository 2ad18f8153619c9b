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
    assert set(obj) == {"config", "runs", "seed", "seconds", "table"}
    assert obj["config"] == "22-DGPS-P" and obj["runs"] == 2
    assert set(obj["table"]) == {"latitude_ft", "longitude_ft", "altitude_ft", "east_vel_fps",
                                 "north_vel_fps", "up_vel_fps", "east_tilt_arcsec", "north_tilt_arcsec",
                                 "azimuth_arcsec"}
    assert all(v > 0 for v in obj["table"].values())
