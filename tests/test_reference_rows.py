"""The engine's numbers against a stored reference: table rows of real configurations (issue 12).

The rows were first computed by the engine before the speed work of issue 12 (commit fe44f6d:
per-step propagation, scalar Joseph updates over the full state, measurement maps built per
call), and the faster engine gave them again up to round-off. On 2026-12-25 an AMD EPYC
without AVX-512 drew other Monte Carlo samples from the same seed: the noise's square root
took the eigenbasis LAPACK returned, which depends on the CPU's BLAS kernels. The root is now
the symmetric one (:func:`enrs.engine.psd_sqrt`) and the rows below are its numbers (the
same on OpenBLAS's Katmai, Sandybridge and Haswell kernels to 1e-12 and 5e-10; the old root gave
three different rows there). :func:`test_rows_do_not_depend_on_the_blas_kernels` checks that
promise on another kernel than the machine's. How far round-off reaches depends on the
configuration, so each row has the tolerance its own conditioning allows, measured with the
old engine by multiplying P0 by (1 + 2^-52), a one-ulp change:

* 46-CIRIS-1 (RRS only): the row moved by 7e-15; the new engine differs by 4e-14. Checked
  to 1e-9.
* 22-DGPS-1 (DGPS pseudoranges with the receiver clock's 3e5-ft prior sigma): the one-ulp
  change moved the row by 1e-6 (the first updates cut a 9e10-ft^2 variance to tens of ft^2,
  and the cancellation's round-off stays in the estimate); the new engine differs by 1.1e-6.
  Checked to 1e-5: a tighter check would test the rounding, not the filter.

The reference was made before the printed-thesis baseline of issue 14, so the rows are computed
with the two readings the models had then (:data:`OLD_READINGS`: the atmosphere as a fraction of
range, the 41-state INS's level accelerometer misalignments at zero).
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest

from enrs import engine
from enrs.engine import stats
from enrs.study import config, problem, results

REPO = Path(__file__).resolve().parent.parent
RUNS, DURATION = 3, 1800.0  # seed 1991, the files' own
#: The models' readings when the reference was made (issue 14 made other values the baseline).
OLD_READINGS = {"rrs_atmosphere": "fraction", "ins41_accel_misalignment": "litton_frame"}
REFERENCE = {
    "46-CIRIS-1": (1e-9, {
        "latitude_ft": 8.470741670416292, "longitude_ft": 10.63715854920477,
        "altitude_ft": 5.837009518880416,
        "east_vel_fps": 0.05517011794620478, "north_vel_fps": 0.04059280516992577,
        "up_vel_fps": 0.09514868409622121, "east_tilt_arcsec": 10.634168864715713,
        "north_tilt_arcsec": 3.6444509284830717, "azimuth_arcsec": 44.34842350526369,
    }),
    "22-DGPS-1": (1e-5, {
        "latitude_ft": 2.5998309771217216, "longitude_ft": 2.3366914082182233,
        "altitude_ft": 2.922965485581039,
        "east_vel_fps": 0.06021039046386879, "north_vel_fps": 0.06951797832156681,
        "up_vel_fps": 0.09343393899533467, "east_tilt_arcsec": 9.510544365438612,
        "north_tilt_arcsec": 3.357145037755898, "azimuth_arcsec": 44.62143212643986,
    }),
}


def _row(name: str, seed: int | None = None, duration: float = DURATION) -> dict[str, float]:
    cfg = config.load_config(name).with_overrides(runs=RUNS, duration=duration)
    for reading, value in OLD_READINGS.items():
        if config.READINGS[reading].applies(cfg):
            cfg = cfg.with_reading(reading, value)
    mc = engine.run_monte_carlo(problem.build_problem(cfg), runs=cfg.runs,
                                seed=cfg.seed if seed is None else seed)
    return stats.table_row(results.to_dataset(mc, cfg))


def _max_rel(row: dict, ref: dict) -> float:
    assert set(row) == set(ref)
    return max(abs(row[k] - ref[k]) / abs(ref[k]) for k in ref)


@pytest.mark.parametrize("name", list(REFERENCE))
def test_table_row_is_the_reference_to_round_off(name):
    rtol, ref = REFERENCE[name]
    assert _max_rel(_row(name), ref) <= rtol


def test_the_reference_check_can_fail():
    """Another seed (other noise, the same filter) is far outside both tolerances."""
    assert _max_rel(_row("46-CIRIS-1", seed=1992), REFERENCE["46-CIRIS-1"][1]) > 1e-3


@pytest.mark.skipif(platform.machine() not in ("x86_64", "AMD64"), reason="OpenBLAS's x86 kernels")
def test_rows_do_not_depend_on_the_blas_kernels():
    """The same seed, the same row on another CPU: here OpenBLAS's SSE-only Katmai kernels
    (``OPENBLAS_CORETYPE=Prescott``, which every x86-64 runs) stand in for another machine.
    A short span of 46-CIRIS-1 (its conditioning allows 1e-9; the old root's rows differed by
    tens of percent from one kernel to another)."""
    code = ("import json, sys; sys.path.insert(0, 'tests'); import test_reference_rows as t; "
            "print(json.dumps(t._row('46-CIRIS-1', duration=300.0)))")
    env = dict(os.environ, OPENBLAS_CORETYPE="Prescott", ENRS_CACHE_DIR="off")
    done = subprocess.run([sys.executable, "-c", code], env=env, cwd=REPO, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    other = json.loads(done.stdout.splitlines()[-1])
    assert _max_rel(other, _row("46-CIRIS-1", duration=300.0)) <= REFERENCE["46-CIRIS-1"][0]
