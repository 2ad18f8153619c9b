"""Covariance-analysis benchmark: the speed targets of issue 13 item 1, each printed with its measured value.

Usage::

    .venv/bin/python benchmarks/bench_covariance.py             # the four configurations, 2-hour profiles
    .venv/bin/python benchmarks/bench_covariance.py --quick     # a smoke test: 1,200 s
    .venv/bin/python benchmarks/bench_covariance.py --only 22-DGPS-1 --json cov.json

Targets (measured here, never in a timed test; single process, BLAS on one thread as the
analysis runs; the three timings of a configuration are taken side by side in this process,
so that their *ratios* survive a shared machine, whose load average is printed beside them):

1. The plain covariance analysis (:func:`enrs.engine.run_covariance_analysis`, one propagation of
   the joint covariance) takes no longer than the 10-run Monte Carlo of the same configuration
   (:func:`enrs.engine.run_monte_carlo`, the same ``Prepared``): ratio CA / MC10 <= 1.
2. The error budget (:func:`enrs.study.budget.error_budget`, one joint covariance per error
   source) within about 3x of the plain analysis: ratio budget / CA <= 3.

Each timing is the best of ``--repeat`` (default 1; the budget once), each mode on its own
problem and ``Prepared`` (so that none reuses another's run plan or measurement caches);
``prepare`` (the discretization, from its on-disk cache) is outside the timings.

``--kernels`` times instead the plain analysis and the budget with the analysis' compiled split
transition and stack update (``_split_apply``, ``_joint_update``) against their numpy forms,
alternately in this process, best of ``--repeat`` each, and prints the ratios (the numbers are
the same to the bit: tests/test_covariance_fast.py). ``--supports`` times the error budget with
those kernels on each source's support (the default) against the whole joint stack, alternately
(the same numbers to round-off: tests/test_covariance_fast.py).
"""

from __future__ import annotations

import argparse
import json
import os
import time

CONFIGS = ("128-NRS", "89-ENRS", "22-DGPS-1", "48-ENRS")
TARGETS = {1: "plain covariance analysis <= the 10-run Monte Carlo", 2: "budget <= 3x the plain analysis"}


def _load() -> str:
    return "load average {:.1f} {:.1f} {:.1f}".format(*os.getloadavg())


def _best(fn, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def bench(name: str, duration: float, repeat: int) -> dict:
    """MC10, plain covariance analysis and budget of one configuration, side by side."""
    from enrs import engine
    from enrs.engine.covariance_analysis import run_covariance_analysis
    from enrs.engine.prepare import prepare
    from enrs.study import budget
    from enrs.study.config import load_config
    from enrs.study.problem import build_problem

    cfg = load_config(name).with_overrides(duration=duration)

    def fresh():  # its own problem and Prepared: no run plan or measurement cache of another mode
        return prepare(build_problem(cfg))

    load0 = os.getloadavg()[0]
    p_mc, p_ca, p_bud = fresh(), fresh(), fresh()
    mc = _best(lambda: engine.run_monte_carlo(p_mc, 10, cfg.seed), repeat)
    ca = _best(lambda: run_covariance_analysis(p_ca), repeat)
    bud = _best(lambda: budget.error_budget(p_bud), 1)
    return {"config": name, "duration": duration, "mc10_s": mc, "ca_s": ca, "budget_s": bud,
            "ca_over_mc10": ca / mc, "budget_over_ca": bud / ca,
            "load_before": load0, "load_after": os.getloadavg()[0]}


def _alternate(name: str, duration: float, repeat: int, modes, switch, labels) -> dict:
    """Each of ``modes`` (plain, budget) with ``switch(False)`` (off) and ``switch(True)`` (on) alternately,
    best of ``repeat`` each; ``switch`` returns a function that restores the default."""
    from enrs.engine import covariance_analysis as ca
    from enrs.engine.prepare import prepare
    from enrs.study import budget
    from enrs.study.config import load_config
    from enrs.study.problem import build_problem

    cfg = load_config(name).with_overrides(duration=duration)

    def timed(on: bool, with_budget: bool) -> float:
        restore = switch(on)
        try:
            prep = prepare(build_problem(cfg))
            t = time.perf_counter()
            budget.error_budget(prep) if with_budget else ca.run_covariance_analysis(prep)
            return time.perf_counter() - t
        finally:
            restore()

    load0 = os.getloadavg()[0]
    out = {"config": name, "duration": duration, "labels": list(labels), "modes": list(modes)}
    for mode in modes:
        with_budget = mode == "budget"
        timed(True, with_budget)  # compile or load the kernels, fill the caches
        t = {True: float("inf"), False: float("inf")}
        for _ in range(repeat):
            for on in (False, True):
                t[on] = min(t[on], timed(on, with_budget))
        out[f"{mode}_{labels[0]}_s"], out[f"{mode}_{labels[1]}_s"] = t[False], t[True]
        out[f"{mode}_ratio"] = t[True] / t[False]
    out["load_before"], out["load_after"] = load0, os.getloadavg()[0]
    return out


def bench_kernels(name: str, duration: float, repeat: int) -> dict:
    """Plain analysis and budget, the compiled split transition and stack update on and off, alternately."""
    from enrs.engine import covariance_analysis as ca

    kernels = ca._split_kernel, ca._stack_kernel

    def restore() -> None:
        ca._split_kernel, ca._stack_kernel = kernels

    def switch(on: bool):
        ca._split_kernel, ca._stack_kernel = kernels if on else (lambda: None, lambda: None)
        return restore

    return _alternate(name, duration, repeat, ("plain", "budget"), switch, ("numpy", "compiled"))


def bench_supports(name: str, duration: float, repeat: int) -> dict:
    """The budget with the compiled kernels on each source's support and on the whole stack, alternately."""
    from enrs.engine import covariance_analysis as ca

    default = ca._COMPACT_STACK

    def switch(on: bool):
        ca._COMPACT_STACK = on
        return lambda: setattr(ca, "_COMPACT_STACK", default)

    return _alternate(name, duration, repeat, ("budget",), switch, ("whole", "supports"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="1,200-s profiles instead of 2 hours")
    ap.add_argument("--only", nargs="+", default=list(CONFIGS), help="configurations")
    ap.add_argument("--repeat", type=int, default=1, help="best of this many (MC10 and plain analysis)")
    ap.add_argument("--json", help="write the results here")
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--kernels", action="store_true",
                      help="the compiled split transition and stack update against their numpy forms")
    mode.add_argument("--supports", action="store_true",
                      help="the budget's kernels on each source's support against the whole stack")
    args = ap.parse_args(argv)
    duration = 1200.0 if args.quick else 7200.0
    if args.kernels:
        title, run, line, key = ("compiled kernels of the covariance analysis", bench_kernels, _pairs_line,
                                 "kernels")
    elif args.supports:
        title, run, line, key = ("the budget's kernels on the sources' supports", bench_supports, _pairs_line,
                                 "supports")
    else:
        title, run, line, key = "covariance-analysis benchmark", bench, _targets_line, "results"
    print(f"{title}, {duration:.0f}-s profiles ({_load()})")
    if not (args.kernels or args.supports):
        for k, v in TARGETS.items():
            print(f"  target {k}: {v}")
    rows = []
    for name in args.only:
        r = run(name, duration, args.repeat)
        rows.append(r)
        print(f"{name:>10}: {line(r)} | load {r['load_before']:.1f} -> {r['load_after']:.1f}", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"duration": duration, key: rows}, f, indent=2)
    return 0


def _targets_line(r: dict) -> str:
    ok1 = "met" if r["ca_over_mc10"] <= 1.0 else "NOT met"
    ok2 = "met" if r["budget_over_ca"] <= 3.0 else "NOT met"
    return (f"MC10 {r['mc10_s']:6.2f} s  CA {r['ca_s']:6.2f} s  budget {r['budget_s']:6.2f} s | "
            f"CA/MC10 {r['ca_over_mc10']:.2f} ({ok1})  budget/CA {r['budget_over_ca']:.2f} ({ok2})")


def _pairs_line(r: dict) -> str:
    off, on = r["labels"]
    return " | ".join(f"{mode} {off} {r[f'{mode}_{off}_s']:6.2f} s {on} {r[f'{mode}_{on}_s']:6.2f} s "
                      f"(ratio {r[f'{mode}_ratio']:.2f})" for mode in r["modes"])


if __name__ == "__main__":
    raise SystemExit(main())
