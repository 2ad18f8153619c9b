"""Command line: ``enrs list``, ``enrs run NAME``, ``enrs sweep FILE``.

``enrs run`` prints the configuration's Chapter V table row (temporal averages of sigma_true
of the nine output quantities); with ``--json`` one JSON object with keys ``config``,
``runs``, ``seed``, ``seconds``, ``table``. Bad input prints one line on stderr and exits
with status 2 (usage) or 1 (a failure while running); no traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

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
    r.add_argument("--profile", help="flight profile (fighter, straight, racetrack)")
    r.add_argument("--precision", choices=("float32", "float64"), help="filter arithmetic")
    r.add_argument("--duration", type=_positive_float, help="simulate only the first DURATION seconds")
    r.add_argument("--workers", type=_positive_int, default=1, help="worker processes (default 1)")
    r.add_argument("--json", action="store_true", help="print one JSON object")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.add_argument("--no-cache", action="store_true", help="neither load nor write data/results")
    s = sub.add_parser("sweep", help="run papermill sweeps (enrs.study.sweep) and collect each")
    s.add_argument("files", nargs="+", help="sweep YAML file(s)")
    s.add_argument("--address", help="Dask scheduler address (default: a local cluster)")
    s.add_argument("--workers", type=_positive_int, default=2, help="local worker processes (default 2)")
    return p


def _cmd_list(out) -> int:
    from enrs.study.config import config_summary, list_configs, load_config

    rows = [config_summary(load_config(n)) for n in list_configs()]
    if not rows:
        print("no configurations found", file=out)
        return 0
    w = max(len(r["name"]) for r in rows)
    for r in rows:
        print(f"{r['name']:<{w}}  runs={r['runs']:<3} profile={r['profile']:<9} truth={r['truth']:<20} "
              f"filter={r['filter']:<20} measurements={r['measurements']}", file=out)
    return 0


def _cmd_run(args, out) -> int:
    from enrs.engine import stats
    from enrs.study import results
    from enrs.study.config import load_config

    cfg = load_config(args.name)
    cfg = cfg.with_overrides(runs=args.runs, seed=args.seed, profile=args.profile, precision=args.precision,
                             duration=args.duration)
    if cfg.runs < 2:
        raise ValueError(f"--runs must be >= 2 to estimate sigma_true (eq. D.2), got {cfg.runs}")
    t0 = time.perf_counter()
    progress = not (args.no_progress or args.json) and sys.stderr.isatty()
    if args.no_cache:
        from enrs import engine
        from enrs.study.problem import build_problem

        mc = engine.run_monte_carlo(build_problem(cfg), cfg.runs, cfg.seed, workers=args.workers,
                                    progress=progress)
        ds = results.to_dataset(mc, cfg)
    else:
        ds, _ = results.load_or_run(cfg, workers=args.workers, progress=progress)
    seconds = time.perf_counter() - t0
    row = stats.table_row(ds)
    if args.json:
        print(json.dumps({"config": cfg.name, "runs": cfg.runs, "seed": cfg.seed,
                          "seconds": round(seconds, 3), "table": row}), file=out)
    else:
        print(f"{cfg.name}: {cfg.runs} runs, seed {cfg.seed}, {seconds:.1f} s "
              "(temporal average of sigma_true)", file=out)
        for k, v in row.items():
            print(f"  {k:<18} {v:12.4g} {_UNITS.get(k, '')}", file=out)
    return 0


def _cmd_sweep(args, out) -> int:
    from enrs.study import sweep

    sweep.sweep_files(args.files, address=args.address, workers=args.workers, out=out)
    return 0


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
    try:
        if args.command == "list":
            return _cmd_list(out)
        if args.command == "run":
            return _cmd_run(args, out)
        return _cmd_sweep(args, out)
    except (ValueError, KeyError, FileNotFoundError, NotImplementedError) as exc:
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
