"""The engine's numbers against a stored reference: table rows of real configurations (issue 12).

The rows below were computed by the engine before the speed work of issue 12 (commit fe44f6d:
per-step propagation, scalar Joseph updates over the full state, measurement maps built per
call). The faster engine must give them again up to round-off. How far round-off reaches
depends on the configuration, so each row has the tolerance its own conditioning allows,
measured with the old engine by multiplying P0 by (1 + 2^-52), a one-ulp change:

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

import pytest

from enrs import engine
from enrs.engine import stats
from enrs.study import config, problem, results

RUNS, DURATION = 3, 1800.0  # seed 1991, the files' own
#: The models' readings when the reference was made (issue 14 made other values the baseline).
OLD_READINGS = {"rrs_atmosphere": "fraction", "ins41_accel_misalignment": "litton_frame"}
REFERENCE = {
    "46-CIRIS-1": (1e-9, {
        "latitude_ft": 8.297099422806603, "longitude_ft": 10.112329865415433,
        "altitude_ft": 3.5563903507584733,
        "east_vel_fps": 0.055934702898677455, "north_vel_fps": 0.04198825377118733,
        "up_vel_fps": 0.09635712279050494, "east_tilt_arcsec": 8.758922789439294,
        "north_tilt_arcsec": 2.8967625286232277, "azimuth_arcsec": 40.07072010353134,
    }),
    "22-DGPS-1": (1e-5, {
        "latitude_ft": 2.9016064159754875, "longitude_ft": 2.2401133926133445,
        "altitude_ft": 3.643542228044574,
        "east_vel_fps": 0.0586219740573288, "north_vel_fps": 0.06292165568937731,
        "up_vel_fps": 0.07079513101156934, "east_tilt_arcsec": 7.889554713864199,
        "north_tilt_arcsec": 3.09077177750423, "azimuth_arcsec": 42.382059721439575,
    }),
}


def _row(name: str, seed: int | None = None) -> dict[str, float]:
    cfg = config.load_config(name).with_overrides(runs=RUNS, duration=DURATION)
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
