"""Command line: ``enrs list``, ``enrs run NAME``, ``enrs sweep FILE``.

``enrs run`` prints the configuration's Chapter V table row (temporal averages of sigma_true
of the nine output quantities); with ``--json`` one JSON object with keys ``config``,
``runs``, ``seed``, ``seconds``, ``table``. Bad input prints one line on stderr and exits
with status 2 (usage) or 1 (a failure while running); no traceback.

* A result that cannot be written to ``data/results`` is not lost: the table (or JSON) is printed
  first, then one error line, exit status 1.
* A cached result file that does not verify is recomputed; its warning is one line
  (``enrs: warning: ...``), as is every warning while a command runs.
* ``enrs list`` lists every configuration that loads and reports each broken file in one line
  (exit status 1 when one is broken).
* Ctrl-C prints ``enrs: interrupted`` (status 130): the forked Monte Carlo workers leave quietly,
  without tracebacks (the SIGINT handler installed by :func:`main` is inherited through fork).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import time
import warnings

__all__ = ["main"]

_UNITS = {
    "latitude_ft": "ft", "longitude_ft": "ft", "altitude_ft": "ft",
    "east_vel_fps": "ft/s", "north_vel_fps": "ft/s", "up_vel_fps": "ft/s",
    "east_tilt_arcsec": "arcsec", "north_tilt_arcsec": "arcsec", "azimuth_arcsec": "arcsec",
}  # fmt: skip


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse prints usage + message otherwise)
        raise _UsageError(message)


class _UsageError(Exception):
    pass


def _bounded(convert, what: str, ok, bound: str):
    """An argparse ``type``: ``convert`` the text, then check ``ok``; errors name the bad text."""

    def parse(text: str):
        try:
            v = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not {what}: {text!r}") from None
        if not ok(v):
            raise argparse.ArgumentTypeError(f"must be {bound}, got {v}")
        return v

    return parse


_positive_int = _bounded(int, "an integer", lambda v: v >= 1, ">= 1")
_nonneg_int = _bounded(int, "an integer", lambda v: v >= 0, ">= 0")
_positive_float = _bounded(float, "a number", lambda v: v > 0, "> 0")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="enrs", description="Negast (1991) ENRS replication: run the thesis' filters.")
    sub = p.add_subparsers(dest="command", parser_class=_Parser)
    sub.add_parser("list", help="list the configurations")
    r = sub.add_parser("run", help="run one configuration and print its table row")
    r.add_argument("name", help="configuration name (see `enrs list`) or a YAML path")
    r.add_argument("--runs", type=_positive_int, help="Monte Carlo runs (default: the configuration's)")
    r.add_argument("--seed", type=_nonneg_int, help="root seed (default: the configuration's)")
    r.add_argument("--profile", help="flight profile: any data/profiles/NAME.yaml (the thesis: fighter, "
                   "straight, racetrack)")
    r.add_argument("--precision", choices=("float32", "float64"), help="filter arithmetic")
    r.add_argument("--duration", type=_positive_float,
                   help="simulate only the first DURATION seconds (a multiple of the output interval, 10 s)")
    r.add_argument("--workers", type=_positive_int, default=1, help="worker processes (default 1)")
    r.add_argument("--json", action="store_true", help="print one JSON object")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.add_argument("--no-cache", action="store_true", help="neither load nor write data/results")
    r.add_argument("--mode", choices=("monte_carlo", "covariance"), default="monte_carlo",
                   help="monte_carlo (default) or covariance: exact sigma_true by covariance analysis")
    r.add_argument("--budget", action="store_true",
                   help="with --mode covariance: the error budget (each source's share of the table row)")
    r.add_argument("--smooth", action="store_true",
                   help="smoothed statistics (fixed-interval RTS smoother over each run's forward filter)")
    r.add_argument("--check-psd", action="store_true",
                   help="record min_eig, the smallest eigenvalue of the normalized P (eigvalsh per output)")
    s = sub.add_parser("sweep", help="run papermill sweeps (enrs.study.sweep) and collect each")
    s.add_argument("files", nargs="+", help="sweep YAML file(s)")
    s.add_argument("--address", help="Dask scheduler address (default: a local cluster)")
    s.add_argument("--workers", type=_positive_int, default=2, help="local worker processes (default 2)")
    return p


def _cmd_list(out) -> int:
    from enrs.study.config import config_summary, load_configs

    cfgs, errors = load_configs()
    for e in errors:  # one broken file does not hide the others
        print(f"enrs: skipped {e}", file=sys.stderr)
    rows = [config_summary(c) for c in cfgs]
    if not rows:
        print("no configurations found", file=out)
        return 1 if errors else 0
    w = max(len(r["name"]) for r in rows)
    for r in rows:
        print(f"{r['name']:<{w}}  runs={r['runs']:<3} profile={r['profile']:<9} truth={r['truth']:<20} "
              f"filter={r['filter']:<20} measurements={r['measurements']}", file=out)
    return 1 if errors else 0


def _cmd_run(args, out) -> int:
    from enrs.engine import stats
    from enrs.study import results
    from enrs.study.config import load_config

    cfg = load_config(args.name)
    cfg = cfg.with_overrides(runs=args.runs, seed=args.seed, profile=args.profile, precision=args.precision,
                             duration=args.duration)
    if args.budget and args.mode != "covariance":
        raise ValueError("--budget needs --mode covariance (the budget is a covariance analysis)")
    if args.mode == "covariance":
        if args.smooth:
            raise ValueError("--smooth needs --mode monte_carlo (the smoother runs over sampled runs)")
        return _cmd_run_covariance(args, cfg, out)
    if cfg.runs < 2:
        raise ValueError(f"--runs must be >= 2 to estimate sigma_true (eq. D.2), got {cfg.runs}")
    t0 = time.perf_counter()
    progress = not (args.no_progress or args.json) and sys.stderr.isatty()
    not_saved = None
    if args.smooth:
        from enrs.study import beyond

        ds = beyond.smoothed_run(cfg, workers=args.workers, progress=progress, cache=not args.no_cache)
    elif args.no_cache:
        from enrs import engine
        from enrs.study.problem import build_problem

        prob = build_problem(cfg, check_psd=args.check_psd)
        results.check_memory(prob, cfg.runs, args.workers)  # refuse before allocating
        mc = engine.run_monte_carlo(prob, cfg.runs, cfg.seed, workers=args.workers, progress=progress)
        ds = results.to_dataset(mc, cfg)
    else:
        try:
            ds, _ = results.load_or_run(cfg, workers=args.workers, progress=progress,
                                        check_psd=args.check_psd, on_write_error="raise")
        except results.ResultNotSavedError as exc:  # the Monte Carlo finished: show it, then fail
            ds, not_saved = exc.dataset, exc
    seconds = time.perf_counter() - t0
    row = stats.table_row(ds, **cfg.statistics())
    if args.json:
        obj = {"config": cfg.name, "runs": cfg.runs, "seed": cfg.seed, "smoothed": bool(args.smooth),
               "seconds": round(seconds, 3), "table": row}
        print(json.dumps(obj), file=out)
    else:
        print(f"{cfg.name}: {cfg.runs} runs, seed {cfg.seed}, {seconds:.1f} s "
              f"(temporal average of {'smoothed ' if args.smooth else ''}sigma_true)", file=out)
        for k, v in row.items():
            print(f"  {k:<18} {v:12.4g} {_UNITS.get(k, '')}", file=out)
    if not_saved is not None:
        out.flush()
        print(f"enrs: {not_saved}", file=sys.stderr)
        return 1
    return 0


def _cmd_run_covariance(args, cfg, out) -> int:
    """``enrs run NAME --mode covariance [--budget]``: the same table keys, exact (no sampling)."""
    from enrs.study import budget, results

    t0 = time.perf_counter()
    not_saved = None
    if args.no_cache:
        res = budget.run_config_covariance(cfg, budget=args.budget)
    else:
        try:
            res, _ = results.load_or_run_covariance(cfg, budget=args.budget, on_write_error="raise")
        except results.ResultNotSavedError as exc:
            res, not_saved = exc.dataset, exc
    seconds = time.perf_counter() - t0
    row = budget.covariance_table_row(res, t_start=cfg.statistics()["t_start"])
    if args.json:
        obj = {"config": cfg.name, "mode": "covariance", "seconds": round(seconds, 3), "table": row}
        if args.budget:
            obj["budget"] = budget.budget_json(res)
        print(json.dumps(obj), file=out)
    else:
        print(f"{cfg.name}: covariance analysis, {seconds:.1f} s (temporal average of sigma_true)", file=out)
        for k, v in row.items():
            print(f"  {k:<18} {v:12.4g} {_UNITS.get(k, '')}", file=out)
        if args.budget:
            for q, entry in budget.budget_json(res, top=3).items():
                parts = ", ".join(f"{s} {v:.3g}" for s, v in entry["sources"].items())
                print(f"  {q:<18} largest sources: {parts}", file=out)
    if not_saved is not None:
        out.flush()
        print(f"enrs: {not_saved}", file=sys.stderr)
        return 1
    return 0


def _cmd_sweep(args, out) -> int:
    from enrs.study import sweep

    sweep.sweep_files(args.files, address=args.address, workers=args.workers, out=out)
    return 0


def _one_line_warning(message, category, filename, lineno, file=None, line=None):
    text = str(message).strip()
    print(f"enrs: warning: {text.splitlines()[0] if text else category.__name__}", file=sys.stderr)


def _sigint_handler(parent: int):
    """A SIGINT handler: KeyboardInterrupt in ``parent``, a quiet exit in a forked worker.

    Monte Carlo workers are forked and inherit the handler; without it, a worker idle between
    tasks printed its own KeyboardInterrupt traceback on Ctrl-C.
    """

    def handler(signum, frame):
        if os.getpid() != parent:
            raise SystemExit(128 + signum)
        raise KeyboardInterrupt

    return handler


def main(argv=None) -> int:
    """Entry point of the ``enrs`` command; returns the exit status."""
    out = sys.stdout
    try:
        args = _parser().parse_args(argv)
    except _UsageError as exc:
        print(f"enrs: {exc}", file=sys.stderr)
        return 2
    if args.command is None:
        print("enrs: give a command: list, run or sweep (enrs --help)", file=sys.stderr)
        return 2
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, _sigint_handler(os.getpid())) if main_thread else None
    try:
        with warnings.catch_warnings():
            warnings.showwarning = _one_line_warning
            return _dispatch(args, out)
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)


def _dispatch(args, out) -> int:
    from enrs.study.sweep import SweepError

    try:
        if args.command == "list":
            return _cmd_list(out)
        if args.command == "run":
            return _cmd_run(args, out)
        return _cmd_sweep(args, out)
    except (ValueError, KeyError, FileNotFoundError, NotImplementedError, SweepError) as exc:
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        print(f"enrs: {msg.strip(chr(39)) if isinstance(exc, KeyError) else msg}", file=sys.stderr)
        return 2 if isinstance(exc, (ValueError, KeyError)) else 1
    except KeyboardInterrupt:
        print("enrs: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - one line, no traceback, for any failure
        print(f"enrs: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
