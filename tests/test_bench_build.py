"""The build benchmark's verdicts on target 5 (benchmarks/bench_build.py; the benchmark itself runs
make on fresh clones, minutes, and is not run here)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_build.py"
_spec = importlib.util.spec_from_file_location("bench_build", _PATH)
bench_build = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench_build)


def test_each_part_is_judged_against_its_own_limit():
    verdicts = bench_build.judge({"test": 181.0, "book": 300.0, "rebuild": 25.0})
    assert [(part, ok) for part, _, ok in verdicts] == [("book", True), ("rebuild", True), ("test", False)]
    assert "5:00.0 min" in verdicts[0][1] and "25 s" in verdicts[1][1] and "3:01.0 min" in verdicts[2][1]
    assert [p for p, _, _ in bench_build.judge({"rebuild": 31.0})] == ["rebuild"]
    assert bench_build.judge({"rebuild": 31.0})[0][2] is False


@pytest.mark.parametrize("bad", [{"docs": 1.0}, {"book": float("nan")}, {"test": -1.0}, {"book": "6 min"}])
def test_a_bad_measurement_is_named(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        bench_build.judge(bad)
