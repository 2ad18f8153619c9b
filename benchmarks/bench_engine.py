"""Engine benchmark: seconds per configuration, and the speed ratio against filterpy.

Usage::

    .venv/bin/python benchmarks/bench_engine.py                     # all twelve, thesis run counts
    .venv/bin/python benchmarks/bench_engine.py --runs 2 --configs 22-DGPS-P 48-ENRS
    .venv/bin/python benchmarks/bench_engine.py --workers 2 --json bench.json

For each configuration: scenario build (cached per profile and process), problem build,
preparation (discretization of the truth and filter models along the profile, schedule),
and the Monte Carlo itself. Then the Appendix C comparison (10 free-inertial runs of the
93- and of the 41-state INS), and, in the same process, one run of the 48-state filter
(48-ENRS) through a loop built on filterpy's ``ExtendedKalmanFilter`` (same Phi, Qd, the
same measurement objects, truth simulated alongside) against the engine's per-run time
on the same problem: the ratio, not the absolute speed, is the portable number.
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np

from enrs import engine
from enrs.engine import stats
from enrs.study import config, problem, results


def bench_config(name: str, runs: int | None, duration: float | None, workers: int) -> dict:
    from enrs.scenario.build import build_scenario

    cfg = config.load_config(name).with_overrides(runs=runs, duration=duration)
    t0 = time.perf_counter()
    sc = build_scenario(cfg.profile)
    t1 = time.perf_counter()
    prob = problem.build_problem(cfg, scenario=sc)
    prep = engine.prepare(prob)
    t2 = time.perf_counter()
    mc = engine.run_monte_carlo(prep, runs=cfg.runs, seed=cfg.seed, workers=workers)
    t3 = time.perf_counter()
    row = stats.table_row(results.to_dataset(mc, cfg)) if cfg.runs > 1 else {}
    return {
        "config": name, "n_truth": prep.n_t, "n_filter": prep.n_f, "runs": cfg.runs,
        "updates_per_run": prep.n_updates, "scenario_s": t1 - t0, "prepare_s": t2 - t1,
        "run_s": t3 - t2, "per_run_s": (t3 - t2) / cfg.runs, "table": row,
    }


def filterpy_loop(prep: engine.Prepared, seed: int = 0) -> float:
    """One run of the same problem with filterpy's ExtendedKalmanFilter; returns seconds."""
    from filterpy.kalman import ExtendedKalmanFilter

    p = prep.problem
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()

    ekf = ExtendedKalmanFilter(dim_x=prep.n_f, dim_z=1)
    ekf.x = np.zeros((prep.n_f, 1))
    ekf.P = prep.P0_filt.astype(float).copy()
    x_true = prep.sqrtP0_truth @ rng.standard_normal(prep.n_t)
    prev_t = [None] * len(p.measurements)
    prev_f = [None] * len(p.measurements)
    for j in range(1, prep.n_steps + 1):
        Phi_t, S_t = engine.assemble_step(prep.truth_disc, j - 1, prep.n_t)
        x_true = Phi_t @ x_true + S_t @ rng.standard_normal(prep.n_t)
        ekf.F, ekf.Q = engine.assemble_step(prep.filt_disc, j - 1, prep.n_f)
        ekf.predict()
        for ep in prep.schedule.get(j, ()):
            slot = p.measurements[ep.slot]
            for ch in ep.channels:
                if getattr(slot.meas, "needs_previous", False) and prev_t[ep.slot] is None:
                    continue
                z = slot.meas.synthesize(ep.k, ch, x_true[None, :], prev_t[ep.slot])[0]
                z += math.sqrt(slot.R_truth) * rng.standard_normal()
                z_hat, H = slot.meas.predict(ep.k, ch, ekf.x.T, prev_f[ep.slot])
                ekf.update(np.array([[z]]), HJacobian=lambda x, H=H: H,
                           Hx=lambda x, zh=z_hat: zh.reshape(1, 1), R=np.array([[slot.R_filter]]))
        for ep in prep.schedule.get(j, ()):
            prev_t[ep.slot] = x_true[None, :].copy()
            prev_f[ep.slot] = ekf.x.T.copy()
    return time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--configs", nargs="*", default=None, help="configurations (default: all twelve)")
    ap.add_argument("--runs", type=int, default=None, help="runs per configuration (default: the thesis')")
    ap.add_argument("--duration", type=float, default=None, help="simulated seconds (default: whole profile)")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--skip-filterpy", action="store_true")
    ap.add_argument("--skip-appendix-c", action="store_true", help="leave out the 93/41 free-inertial runs")
    ap.add_argument("--filterpy-runs", type=int, default=None,
                    help="engine batch for the ratio (default: the thesis' 25 runs of 48-ENRS)")
    ap.add_argument("--json", default=None, help="also write the results to this JSON file")
    a = ap.parse_args(argv)
    names = a.configs or config.list_configs()
    rows = []
    t_all = time.perf_counter()
    print(f"{'config':<11} {'n_t':>4} {'n_f':>4} {'runs':>4} {'upd/run':>8} {'scen s':>7} {'prep s':>7} "
          f"{'run s':>7} {'s/run':>6}")
    for n in names:
        r = bench_config(n, a.runs, a.duration, a.workers)
        rows.append(r)
        print(f"{n:<11} {r['n_truth']:>4} {r['n_filter']:>4} {r['runs']:>4} {r['updates_per_run']:>8} "
              f"{r['scenario_s']:>7.1f} {r['prepare_s']:>7.1f} {r['run_s']:>7.1f} {r['per_run_s']:>6.2f}",
              flush=True)
    if not a.skip_appendix_c:
        from enrs.study import inscompare

        runs_c = a.runs or 10  # Appendix C: a 10-run Monte Carlo of each model
        for n_states in (93, 41):
            t = time.perf_counter()
            inscompare.run_free_mc(inscompare.free_model(n_states), runs=runs_c, duration=a.duration,
                                   workers=a.workers)
            r = {"config": f"C-{n_states}-free", "runs": runs_c, "run_s": time.perf_counter() - t}
            rows.append(r)
            print(f"{r['config']:<11} {'':>4} {'':>4} {runs_c:>4} {'':>8} {'':>7} {'':>7} {r['run_s']:>7.1f}",
                  flush=True)
    total = time.perf_counter() - t_all
    print(f"total {total:.1f} s for {len(rows)} runs sets ({a.workers} worker(s))")
    out = {"configs": rows, "total_s": total, "workers": a.workers}
    if not a.skip_filterpy:
        cfg = config.load_config("48-ENRS").with_overrides(duration=a.duration)
        prep = engine.prepare(problem.build_problem(cfg))
        batch = a.filterpy_runs or cfg.runs
        t = time.perf_counter()
        engine.run_monte_carlo(prep, runs=batch, seed=0)
        ours = (time.perf_counter() - t) / batch
        theirs = filterpy_loop(prep)
        out["filterpy"] = {"config": "48-ENRS", "engine_per_run_s": ours, "filterpy_per_run_s": theirs,
                           "ratio": theirs / ours, "engine_batch": batch}
        print(f"48-ENRS per run: engine {ours:.2f} s (batch of {batch}), filterpy EKF loop "
              f"{theirs:.2f} s, ratio {theirs / ours:.1f}x")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
