"""Engine benchmark: the five speed targets of issue 12, each printed with its measured value.

Usage::

    .venv/bin/python benchmarks/bench_engine.py              # everything (about 10 min on 2 cores)
    .venv/bin/python benchmarks/bench_engine.py --quick      # a smoke test: short spans, few runs
    .venv/bin/python benchmarks/bench_engine.py --only 3 4   # the filterpy ratio and the propagation rate
    .venv/bin/python benchmarks/bench_engine.py --json bench.json
    .venv/bin/python benchmarks/bench_engine.py --only --smoother   # the smoother beside the forward filter
    .venv/bin/python benchmarks/bench_engine.py --only --draws      # several seeds' draws as one Monte Carlo

Targets (each measured here, never in a timed test; the machine's load average is printed
beside them, since absolute times on a shared machine are only as good as its idleness):

1. The whole thesis program: the twelve configurations at the thesis' run counts over their
   2-hour profiles, plus Appendix C (10 free-inertial runs each of the 93- and the 41-state
   INS), two worker processes, in a fresh process: *cold* (scenario and discretization caches
   off, numba's empty) <= 30 s, *warm* (caches filled by the cold pass) <= 15 s. Every Monte
   Carlo is computed (the results store is not used); a table row is formed for each. The
   fourteen Monte Carlos run side by side, one to a worker, the longest first
   (:func:`enrs.engine.parallel.fork_imap`), as the book's thesis program does
   (:func:`enrs.study.results.load_or_run_many`): a 10-run set is one block of runs, whose cost is
   mostly per step, so it is not split over the workers.
2. A 1,000-run Monte Carlo of 48-ENRS over the 2-hour profile on two workers <= 60 s, peak
   memory < 4 GB (this process plus its workers' peaks).
3. Per run >= 20 times faster than a loop on filterpy's ``ExtendedKalmanFilter`` (same Phi, Qd,
   measurement objects, truth simulated alongside) on 48-ENRS, the engine simulating the
   thesis' 25 runs as one batch; both timed in this process, alternately, best of three. The
   engine is also timed on its numpy path (``ENRS_COMPILED=0``: numpy scalar update, NEES and
   measurement evaluation instead of the compiled (numba) kernels), so the kernels' share is a
   ratio measured on the same data at the same load.
4. Covariance propagation within 2x of the dense matmul rate for its block sizes: the
   propagation over the whole run (the engine's composite transitions in its dense-first state
   order, :class:`enrs.engine.kalman.PropagationPlan`) timed alone, its work counted as the
   dense block products of the per-step form (4 nb^2 n per non-diagonal block of size nb, per
   step) and set beside the rate np.matmul reaches on stacks of those very products.
5. Rebuild costs the caches remove (``make book`` and ``make test`` themselves are run and
   judged by ``benchmarks/bench_build.py``, on fresh clones): a scenario built vs loaded from its
   on-disk cache, a configuration's discretization computed vs loaded, in fresh processes.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
TARGETS = {
    1: "thesis program cold <= 30 s, warm <= 15 s (2 cores)",
    2: "1,000 runs of 48-ENRS <= 60 s, peak memory < 4 GB (2 cores)",
    3: "per run >= 20x faster than the filterpy EKF loop (48-ENRS)",
    4: "covariance propagation within 2x of the dense matmul rate",
    # The issue's target 5 is `make book` <= 5 min and `make test` <= 3 min on a fresh clone: those
    # are timed by running make on fresh clones (benchmarks/bench_build.py), not here; this prints
    # only the rebuild the caches remove.
    5: "make book <= 5 min, make test <= 3 min (benchmarks/bench_build.py; here only the cached rebuild)",
}


def _load() -> str:
    return "load average {:.1f} {:.1f} {:.1f}".format(*os.getloadavg())


def _cpu_seconds() -> float:
    me, ch = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + ch.ru_utime + ch.ru_stime


def _subprocess(phase: str, cache_dir: Path | None, *extra: str) -> dict:
    """Run one phase of this script in a fresh interpreter; its last stdout line is JSON."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    env["ENRS_CACHE_DIR"] = str(cache_dir) if cache_dir is not None else "off"
    if cache_dir is not None:  # numba's machine code is a cache too: cold compiles it, warm loads it
        env["NUMBA_CACHE_DIR"] = str(cache_dir / "numba")
    cmd = [sys.executable, str(Path(__file__).resolve()), "--phase", phase, *extra]
    t = time.perf_counter()
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t
    if res.returncode != 0:
        raise RuntimeError(f"phase {phase} failed:\n{res.stdout[-3000:]}\n{res.stderr[-3000:]}")
    out = json.loads(res.stdout.strip().splitlines()[-1])
    out["process_wall_s"] = wall
    return out


def _configure_caches() -> None:
    """Disk caches as the book would use them: under $ENRS_CACHE_DIR, keyed by the code digest."""
    from enrs.engine import discretize
    from enrs.study.version import MODEL_VERSION

    d = os.environ.get("ENRS_CACHE_DIR", "off")
    discretize.set_disk_cache(None if d == "off" else Path(d) / "discretization", MODEL_VERSION)


# ---------------------------------------------------------------------------
# Phases (each in its own process)
# ---------------------------------------------------------------------------
#: The program's jobs, longest first (measured), so that the last job to start is a short one.
_PROGRAM_ORDER = ("128-NRS", "48-ENRS", "C-93-free", "97-NRS", "89-ENRS", "46-CIRIS-2", "46-CIRIS-1",
                  "69-NRS", "48-ENRS-P", "46-CIRIS-P", "C-41-free", "22-DGPS-2", "22-DGPS-1", "22-DGPS-P")


def _program_job(name: str, runs: int | None, duration: float | None) -> dict:
    """One configuration of the program (or an Appendix C model, ``C-<n>-free``), timed."""
    from enrs import engine
    from enrs.engine import stats
    from enrs.scenario.build import build_scenario
    from enrs.study import config, inscompare, problem, results

    t0 = time.perf_counter()
    start = time.time()  # wall clock, comparable across the workers (the timeline of the program)
    if name.startswith("C-"):  # Appendix C: a 10-run Monte Carlo of each free-inertial model
        runs_c = runs or 10
        mc = inscompare.run_free_mc(inscompare.free_model(int(name.split("-")[1])), runs=runs_c,
                                    duration=duration, workers=1)
        return {"config": name, "runs": runs_c, "run_s": time.perf_counter() - t0,
                "prepare_s": mc.info["prepare_seconds"], "pid": os.getpid(), "start": start}
    cfg = config.load_config(name).with_overrides(runs=runs, duration=duration)
    sc = build_scenario(cfg.profile)
    t1 = time.perf_counter()
    prep = engine.prepare(problem.build_problem(cfg, scenario=sc))
    _ = prep.plan
    t2 = time.perf_counter()
    mc = engine.run_monte_carlo(prep, runs=cfg.runs, seed=cfg.seed, workers=1)
    row = stats.table_row(results.to_dataset(mc, cfg))
    return {"config": name, "n_truth": prep.n_t, "n_filter": prep.n_f, "runs": cfg.runs,
            "updates_per_run": prep.n_updates, "scenario_s": t1 - t0, "prepare_s": t2 - t1,
            "run_s": time.perf_counter() - t2, "table": row, "pid": os.getpid(), "start": start}


def phase_program(runs: int | None, duration: float | None, workers: int) -> dict:
    """Target 1: the twelve configurations and Appendix C, side by side over ``workers`` processes.

    As the book's thesis program does (:func:`enrs.study.results.load_or_run_many`): the
    missing scenarios built side by side, the compiled kernels and xarray loaded once before
    forking (:func:`enrs.study.results.warm_workers`), then one Monte Carlo to a worker
    (:func:`enrs.engine.parallel.fork_imap`), the longest first.
    """
    t_all = time.perf_counter()
    cpu0 = _cpu_seconds()
    _configure_caches()
    from enrs.engine.parallel import fork_imap
    from enrs.report.program import THESIS_FILTERS
    from enrs.study import config
    from enrs.study.results import warm_workers

    t_warm = time.perf_counter()
    if workers > 1:  # Appendix C flies the fighter profile
        warm_workers([config.load_config(n) for n in THESIS_FILTERS], workers=workers, profiles=["fighter"])
    t_warm = time.perf_counter() - t_warm

    names = [n for n in _PROGRAM_ORDER if n.startswith("C-") or n in THESIS_FILTERS]
    assert sorted(n for n in names if not n.startswith("C-")) == sorted(THESIS_FILTERS), "program changed"
    rows: list = [None] * len(names)
    for i, row in fork_imap(_program_job, [(n, runs, duration) for n in names], workers):
        rows[i] = row
    order = [*THESIS_FILTERS, "C-93-free", "C-41-free"]
    rows.sort(key=lambda r: order.index(r["config"]))
    return {
        "rows": rows,
        "warm_s": t_warm,
        "total_s": time.perf_counter() - t_all,
        "cpu_s": _cpu_seconds() - cpu0,
        "load": _load(),
    }


def phase_thousand(runs: int, duration: float | None, workers: int) -> dict:
    """Target 2: one big Monte Carlo of 48-ENRS (caches warm: the time is the Monte Carlo's)."""
    _configure_caches()
    from enrs import engine
    from enrs.study import config, problem

    cfg = config.load_config("48-ENRS").with_overrides(duration=duration)
    prep = engine.prepare(problem.build_problem(cfg), workers=workers)
    _ = prep.plan
    cpu0 = _cpu_seconds()
    t = time.perf_counter()
    mc = engine.run_monte_carlo(prep, runs=runs, seed=cfg.seed, workers=workers)
    wall = time.perf_counter() - t
    me = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6  # GB (Linux: kB)
    ch = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1e6
    return {
        "runs": runs,
        "wall_s": wall,
        "cpu_s": _cpu_seconds() - cpu0,
        "peak_self_gb": me,
        "peak_child_gb": ch,
        "peak_gb": me + workers * ch,
        "result_gb": sum(a.nbytes for a in mc.arrays.values()) / 1e9,
        "load": _load(),
    }


def phase_rebuild() -> dict:
    """Target 5 (one fresh process): build or load the three scenarios, prepare every configuration."""
    t = time.perf_counter()
    _configure_caches()
    from enrs import engine
    from enrs.scenario.build import build_scenario
    from enrs.study import config, problem

    scen = {}
    for name in ("fighter", "straight", "racetrack"):
        t0 = time.perf_counter()
        build_scenario(name)
        scen[name] = time.perf_counter() - t0
    prep = {}
    for name in config.list_configs():
        cfg = config.load_config(name)
        t0 = time.perf_counter()
        engine.prepare(problem.build_problem(cfg))
        prep[name] = time.perf_counter() - t0
    return {"scenario_s": scen, "prepare_s": prep, "total_s": time.perf_counter() - t, "load": _load()}


# ---------------------------------------------------------------------------
# In-process measurements
# ---------------------------------------------------------------------------
def filterpy_loop(prep, seed: int = 0) -> float:
    """One run of the same problem with filterpy's ExtendedKalmanFilter; returns seconds."""
    from filterpy.kalman import ExtendedKalmanFilter

    from enrs import engine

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
                ekf.update(
                    np.array([[z]]),
                    HJacobian=lambda x, H=H: H,
                    Hx=lambda x, zh=z_hat: zh.reshape(1, 1),
                    R=np.array([[slot.R_filter]]),
                )
        for ep in prep.schedule.get(j, ()):
            prev_t[ep.slot] = x_true[None, :].copy()
            prev_f[ep.slot] = ekf.x.T.copy()
    return time.perf_counter() - t0


def measure_filterpy(duration: float | None, batch: int, reps: int = 3) -> dict:
    """Target 3: engine per run (a batch of ``batch``) against the filterpy loop, alternately."""
    from enrs import engine
    from enrs.study import config, problem

    cfg = config.load_config("48-ENRS").with_overrides(duration=duration)
    prep = engine.prepare(problem.build_problem(cfg))
    _ = prep.plan
    from enrs.engine import kalman
    from enrs.models import measurements

    ours, numpy_path, theirs = [], [], []
    default = kalman.USE_COMPILED, measurements.USE_COMPILED
    kalman.warm_compiled(prep.fdtype)  # compile (or load) outside the timings
    try:
        for _ in range(reps):
            for compiled, times in ((True, ours), (False, numpy_path)):
                kalman.USE_COMPILED = measurements.USE_COMPILED = compiled  # as ENRS_COMPILED=0 would
                t = time.perf_counter()
                engine.run_monte_carlo(prep, runs=batch, seed=0)
                times.append((time.perf_counter() - t) / batch)
            theirs.append(filterpy_loop(prep))
    finally:
        kalman.USE_COMPILED, measurements.USE_COMPILED = default
    return {
        "engine_per_run_s": min(ours),
        "engine_numpy_update_per_run_s": min(numpy_path),
        "compiled_kernel": kalman.compiled_kernel() is not None,
        "filterpy_per_run_s": min(theirs),
        "ratio": min(theirs) / min(ours),
        "ratio_numpy_update": min(theirs) / min(numpy_path),
        "engine_batch": batch,
        "all_engine": ours,
        "all_filterpy": theirs,
        "load": _load(),
    }


def measure_propagation(name: str, batch: int, duration: float | None, reps: int = 3) -> dict:
    """Target 4: the covariance propagation of a whole run, alone, against np.matmul's rate."""
    from enrs import engine
    from enrs.engine.threads import blas_threads
    from enrs.study import config, problem

    cfg = config.load_config(name).with_overrides(duration=duration)
    prep = engine.prepare(problem.build_problem(cfg))
    plan = prep.plan.prop
    n = prep.n_f
    rng = np.random.default_rng(0)
    A = rng.standard_normal((n, n))
    P0 = plan.to_internal(np.broadcast_to((A @ A.T / n + np.eye(n))[None], (batch, n, n)).copy())
    x0 = np.zeros((batch, n))
    W = np.empty((batch, plan.g, n))
    SS = np.empty((batch, plan.g, plan.g))
    blocks = [b.sl.stop - b.sl.start for b in prep.filt_disc if not b.diag]
    dense_flops = prep.n_steps * batch * sum(4.0 * nb * nb * n for nb in blocks)
    exec_flops = float(plan.flops.sum()) * batch
    with blas_threads(1):
        times = []
        for _ in range(reps):
            P, x = P0.copy(), x0.copy()
            t = time.perf_counter()
            for i in range(len(plan.needed)):
                plan.propagate(P, x, i, W, SS)
            times.append(time.perf_counter() - t)
        t_prop = min(times)
        # np.matmul on stacks of the per-step products, (nb, nb) @ (nb, n) and back, per block
        mm = []
        for nb in blocks:
            phi = rng.standard_normal((nb, nb))
            Pb = rng.standard_normal((batch, nb, n))
            out = np.empty_like(Pb)
            k = max(3, int(2e8 / (2.0 * nb * nb * n * batch)))
            best = math.inf
            for _ in range(reps):
                t = time.perf_counter()
                for _ in range(k):
                    np.matmul(phi, Pb, out=out)
                best = min(best, (time.perf_counter() - t) / k)
            mm.append((2.0 * nb * nb * n * batch, best))
        rate_mm = sum(f for f, _ in mm) / sum(t for _, t in mm)
    return {
        "config": name,
        "batch": batch,
        "steps": prep.n_steps,
        "intervals": len(plan.needed),
        "blocks": blocks,
        "prop_s": t_prop,
        "dense_equiv_gflops": dense_flops / t_prop / 1e9,
        "executed_gflops": exec_flops / t_prop / 1e9,
        "matmul_gflops": rate_mm / 1e9,
        "dense_time_at_matmul_rate_s": dense_flops / rate_mm,
        "load": _load(),
    }


# ---------------------------------------------------------------------------
def measure_smoother(name: str, duration: float | None, reps: int = 3) -> dict:
    """Not a target: a smoothed Monte Carlo beside the forward one on the same problem (the
    thesis' run count), and its backward updates compiled vs numpy, alternately, best of ``reps``."""
    from enrs import engine
    from enrs.engine import smoother
    from enrs.study.config import load_config
    from enrs.study.problem import build_problem

    cfg = load_config(name).with_overrides(duration=duration)
    prep = engine.prepare(build_problem(cfg))
    kernel = smoother.back_update_kernel()
    engine.run_smoothed_monte_carlo(prep, runs=1, seed=cfg.seed)  # loads the kernels
    best = {"forward": math.inf, "smoothed": math.inf, "smoothed_numpy_update": math.inf}
    block = None
    try:
        for _ in range(reps):
            for key in best:
                smoother._KERNELS["back"] = None if key == "smoothed_numpy_update" else kernel
                t = time.perf_counter()
                if key == "forward":
                    engine.run_monte_carlo(prep, runs=cfg.runs, seed=cfg.seed)
                else:
                    mc = engine.run_smoothed_monte_carlo(prep, runs=cfg.runs, seed=cfg.seed)
                    block = mc.info["smoother"]
                best[key] = min(best[key], time.perf_counter() - t)
    finally:
        smoother._KERNELS["back"] = kernel
    return {"config": name, "runs": cfg.runs, "n_filter": prep.n_f, "block_runs": block["block_runs"],
            **{f"{k}_s": v for k, v in best.items()}, "load": _load()}


def measure_draws(name: str, n_draws: int, duration: float | None, reps: int = 2) -> dict:
    """Not a target: ``n_draws`` Monte Carlos of ``name`` (its run count each, root seeds
    ``seed + i``) one by one against the same runs as one Monte Carlo with a root seed per run
    (``run_seeds``, as ``enrs.study.anomaly.sampling_ratios`` runs its draws), one process and one
    worker, alternately, best of ``reps``; the two give the same arrays (checked here)."""
    from enrs import engine
    from enrs.study.config import load_config
    from enrs.study.problem import build_problem

    cfg = load_config(name).with_overrides(duration=duration)
    prep = engine.prepare(build_problem(cfg))
    R, seeds = cfg.runs, [cfg.seed + i for i in range(n_draws)]
    engine.run_monte_carlo(prep, runs=1, seed=cfg.seed)  # loads the kernels
    best = {"one_by_one": math.inf, "as_one": math.inf}
    for _ in range(reps):
        t = time.perf_counter()
        apart = [engine.run_monte_carlo(prep, runs=R, seed=s).arrays["q_error"] for s in seeds]
        best["one_by_one"] = min(best["one_by_one"], time.perf_counter() - t)
        t = time.perf_counter()
        one = engine.run_monte_carlo(prep, runs=R * n_draws, seed=seeds[0], run_ids=list(range(R)) * n_draws,
                                     run_seeds=[s for s in seeds for _ in range(R)]).arrays["q_error"]
        best["as_one"] = min(best["as_one"], time.perf_counter() - t)
    same = bool(np.array_equal(np.concatenate(apart), one, equal_nan=True))
    return {"config": name, "runs": R, "draws": n_draws, **{f"{k}_s": v for k, v in best.items()},
            "ratio": best["as_one"] / best["one_by_one"], "same": same, "load": _load()}


def _status(ok: bool) -> str:
    return "met" if ok else "NOT met"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", type=int, default=None, help="targets to measure (1-5)")
    ap.add_argument("--quick", action="store_true", help="smoke test: 10-minute spans, few runs")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", default=None, help="also write the results to this JSON file")
    ap.add_argument("--smoother", action="store_true",
                    help="also time the smoothed Monte Carlo beside the forward one (not a target)")
    ap.add_argument("--draws", action="store_true",
                    help="also time six seeds' Monte Carlos one by one and as one (run_seeds; not a target)")
    ap.add_argument("--phase", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--runs", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--duration", type=float, default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.phase == "program":
        print(json.dumps(phase_program(a.runs, a.duration, a.workers)))
        return 0
    if a.phase == "thousand":
        print(json.dumps(phase_thousand(a.runs, a.duration, a.workers)))
        return 0
    if a.phase == "rebuild":
        print(json.dumps(phase_rebuild()))
        return 0

    only = set(TARGETS if a.only is None else a.only)  # --only with no number: none
    dur = 600.0 if a.quick else None
    small = ["--runs", "2", "--duration", "600"] if a.quick else []
    out: dict = {"quick": a.quick, "workers": a.workers, "load_start": _load(), "targets": {}}
    print(
        f"enrs engine benchmark ({'quick smoke test, not the targets' if a.quick else 'full'}); "
        f"{os.cpu_count()} CPUs, {_load()}",
        flush=True,
    )
    summary = []
    with tempfile.TemporaryDirectory(prefix="enrs-bench-cache-") as tmp:
        cache = Path(tmp)
        if 1 in only or 5 in only:
            cold = _subprocess("program", cache, "--workers", str(a.workers), *small)
            warm = _subprocess("program", cache, "--workers", str(a.workers), *small)
            out["program"] = {"cold": cold, "warm": warm}
            print(f"\n[1] thesis program, {a.workers} workers (seconds; cold | warm)")
            print(
                f"{'config':<11} {'n_t':>4} {'n_f':>4} {'runs':>4} {'upd/run':>8} {'scen':>11} {'prep':>11} "
                f"{'MC+row':>11}"
            )
            for rc, rw in zip(cold["rows"], warm["rows"], strict=True):
                print(
                    f"{rc['config']:<11} {rc.get('n_truth', ''):>4} {rc.get('n_filter', ''):>4} "
                    f"{rc['runs']:>4} "
                    f"{rc.get('updates_per_run', ''):>8} "
                    f"{rc.get('scenario_s', 0):5.1f} |{rw.get('scenario_s', 0):4.1f} "
                    f"{rc['prepare_s']:5.1f} |{rw['prepare_s']:4.1f} {rc['run_s']:5.1f} |{rw['run_s']:4.1f}"
                )
            print(
                f"total: cold {cold['total_s']:.1f} s ({cold['cpu_s']:.0f} CPU-s, {cold['load']}), "
                f"warm {warm['total_s']:.1f} s ({warm['cpu_s']:.0f} CPU-s, {warm['load']}); "
                f"interpreter start and imports add {cold['process_wall_s'] - cold['total_s']:.1f} s; "
                f"kernels loaded before the fork: cold {cold['warm_s']:.1f} s, warm {warm['warm_s']:.1f} s"
            )
            ok = cold["total_s"] <= 30 and warm["total_s"] <= 15
            summary.append((1, f"cold {cold['total_s']:.1f} s, warm {warm['total_s']:.1f} s", _status(ok)))
        if 5 in only:
            empty = Path(tempfile.mkdtemp(prefix="enrs-bench-empty-"))
            r_cold = _subprocess("rebuild", empty)
            r_warm = _subprocess("rebuild", empty)
            out["rebuild"] = {"cold": r_cold, "warm": r_warm}
            print("\n[5] rebuild in a fresh process (seconds; no cache | cached)")
            for name in r_cold["scenario_s"]:
                print(
                    f"  scenario {name:<10} {r_cold['scenario_s'][name]:5.2f} | "
                    f"{r_warm['scenario_s'][name]:5.2f}"
                )
            for name in r_cold["prepare_s"]:
                print(
                    f"  prepare  {name:<10} {r_cold['prepare_s'][name]:5.2f} | "
                    f"{r_warm['prepare_s'][name]:5.2f}"
                )
            print(
                f"  total    {'':<10} {r_cold['total_s']:5.1f} | {r_warm['total_s']:5.1f}  ({r_warm['load']})"
            )
            ratio = r_cold["total_s"] / r_warm["total_s"]
            summary.append(
                (
                    5,
                    f"kernel rebuild (3 scenarios + 12 preparations) {r_cold['total_s']:.1f} s -> "
                    f"{r_warm['total_s']:.1f} s cached ({ratio:.0f}x)",
                    "not judged here (make book / make test: benchmarks/bench_build.py)",
                )
            )
        if 2 in only:
            runs = 40 if a.quick else 1000
            th = _subprocess(
                "thousand",
                cache,
                "--runs",
                str(runs),
                "--workers",
                str(a.workers),
                *(["--duration", "600"] if a.quick else []),
            )
            out["thousand"] = th
            print(
                f"\n[2] {runs} runs of 48-ENRS, {a.workers} workers: {th['wall_s']:.1f} s "
                f"({th['cpu_s']:.0f} CPU-s, {th['load']}), peak memory {th['peak_gb']:.2f} GB "
                f"(parent {th['peak_self_gb']:.2f} + {a.workers} x worker {th['peak_child_gb']:.2f}); "
                f"result arrays {th['result_gb']:.2f} GB"
            )
            ok = th["wall_s"] <= 60 and th["peak_gb"] < 4
            summary.append((2, f"{th['wall_s']:.1f} s, peak {th['peak_gb']:.2f} GB", _status(ok)))
    if 3 in only:
        fp = measure_filterpy(dur, 25)
        out["filterpy"] = fp
        print(
            f"\n[3] 48-ENRS per run: engine {fp['engine_per_run_s'] * 1e3:.0f} ms (batch of 25), "
            f"filterpy EKF loop {fp['filterpy_per_run_s'] * 1e3:.0f} ms; ratio {fp['ratio']:.1f}x "
            f"(best of 3 each, {fp['load']}); on the numpy path (ENRS_COMPILED=0) instead of the compiled "
            f"kernels {fp['engine_numpy_update_per_run_s'] * 1e3:.0f} ms, {fp['ratio_numpy_update']:.1f}x"
            + ("" if fp["compiled_kernel"] else " (numba unavailable: both are the numpy path)")
        )
        summary.append((3, f"{fp['ratio']:.1f}x", _status(fp["ratio"] >= 20)))
    if 4 in only:
        props = [measure_propagation("48-ENRS", 25, dur), measure_propagation("128-NRS", 10, dur)]
        out["propagation"] = props
        print(
            "\n[4] covariance propagation of a whole run, alone "
            "(Gflop/s of the per-step dense block products)"
        )
        for pr in props:
            print(
                f"  {pr['config']:<8} batch {pr['batch']:>3}, blocks {pr['blocks']}, {pr['steps']} steps in "
                f"{pr['intervals']} intervals: {pr['prop_s']:.3f} s = {pr['dense_equiv_gflops']:.1f} Gflop/s "
                f"dense-equivalent ({pr['executed_gflops']:.1f} executed) vs np.matmul "
                f"{pr['matmul_gflops']:.1f} Gflop/s on those products "
                f"({pr['dense_time_at_matmul_rate_s']:.3f} s)"
            )
        worst = min(pr["dense_equiv_gflops"] / pr["matmul_gflops"] for pr in props)
        summary.append(
            (
                4,
                ", ".join(
                    f"{pr['config']} {pr['dense_equiv_gflops']:.1f} vs {pr['matmul_gflops']:.1f} Gflop/s"
                    for pr in props
                ),
                _status(worst >= 0.5),
            )
        )
    if a.smoother:
        sm = [measure_smoother("48-ENRS", dur), measure_smoother("128-NRS", dur)]
        out["smoother"] = sm
        print("\n[smoother, not a target] smoothed Monte Carlo beside the forward one (one process, "
              "best of 3)")
        for r in sm:
            print(f"  {r['config']:<8} {r['runs']} runs in blocks of {r['block_runs']}: forward "
                  f"{r['forward_s']:.2f} s, smoothed {r['smoothed_s']:.2f} s "
                  f"({r['smoothed_s'] / r['forward_s']:.1f}x the forward), with numpy backward updates "
                  f"{r['smoothed_numpy_update_s']:.2f} s ({r['load']})")
    if a.draws:
        dr = [measure_draws(n, 6, dur) for n in ("22-DGPS-1", "48-ENRS-P", "48-ENRS")]
        out["draws"] = dr
        print("\n[draws, not a target] six Monte Carlos of the thesis' run count on seeds s + i, one by one "
              "and as one (run_seeds; one process, one worker, best of 2)")
        for r in dr:
            print(f"  {r['config']:<9} 6 x {r['runs']} runs: one by one {r['one_by_one_s']:.2f} s, as one "
                  f"{r['as_one_s']:.2f} s ({r['ratio']:.2f} of the time; the same arrays: {r['same']}; "
                  f"{r['load']})")
    print(f"\nSummary ({_load()}):")
    for k, value, status in sorted(summary):
        print(f"  {k}. {TARGETS[k]}: {value} -> {status}")
        out["targets"][k] = {"target": TARGETS[k], "measured": value, "status": status}
    if a.quick:
        print("  (--quick: shortened spans and run counts; the statuses do not apply to the targets)")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1, default=float)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
