"""Build benchmark: issue 12's target 5, timed by running make on fresh clones.

Usage (about 12 minutes on 2 cores; nothing else should run meanwhile)::

    .venv/bin/python benchmarks/bench_build.py                 # book, rebuild and test
    .venv/bin/python benchmarks/bench_build.py --skip-test     # only the two book builds
    .venv/bin/python benchmarks/bench_build.py --json out.json

Target 5 of the issue, each part timed here as a user meets it:

* ``make -j2 book`` on a fresh clone (``git clone`` of this repository's HEAD into a temporary
  folder: the venv created and installed, the sweeps the pages read run, every notebook executed,
  the HTML built) <= 5 min;
* a second ``make -j2 book`` in that clone after a change in one notebook (its file touched:
  make re-executes it and Sphinx rebuilds the pages that changed) <= 30 s;
* ``make test`` on another fresh clone (its own venv; the README's test command, as CI runs it)
  <= 3 min.

Wall time by ``time.perf_counter`` around each command, CPU time as the user + system time of
the command's waited-for descendants (``os.wait4``). Only committed work is measured (a clone
of HEAD): the script warns when the working tree has changes. The download caches (pip's, uv's)
are the machine's: a new machine adds its downloads. The machine's speed varies from hour to
hour (README): compare builds run one after the other, and read one run as one sample.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: The parts of target 5 and their limits, seconds.
LIMITS = {"book": 300.0, "rebuild": 30.0, "test": 180.0}
LABELS = {
    "book": "fresh-clone make -j2 book",
    "rebuild": "second make -j2 book after a change in one notebook",
    "test": "fresh-clone make test",
}
#: The notebook whose change the rebuild measures (the README's example).
TOUCHED = "notebooks/01_introduction.ipynb"


def judge(measured: dict[str, float]) -> list[tuple[str, str, bool]]:
    """(part, line, met) for each measured part of target 5, in the order of :data:`LIMITS`.

    ``measured``: part -> wall seconds (a subset of :data:`LIMITS`'s keys). Raises ValueError on
    an unknown part or a time that is not a finite non-negative number.
    """
    unknown = set(measured) - set(LIMITS)
    if unknown:
        raise ValueError(f"unknown part(s) of target 5: {sorted(unknown)}")
    out = []
    for part, limit in LIMITS.items():
        if part not in measured:
            continue
        s = measured[part]
        if not isinstance(s, (int, float)) or not s >= 0 or s == float("inf"):
            raise ValueError(f"{part}: wall time must be a finite number of seconds >= 0, got {s!r}")
        ok = s <= limit
        out.append((part, f"{LABELS[part]}: {_clock(s)} (limit {_clock(limit)})", ok))
    return out


def _clock(s: float) -> str:
    return f"{s:.0f} s" if s < 100 else f"{int(s // 60)}:{s % 60:04.1f} min"


def _timed(cmd: list[str], cwd: Path, log: Path) -> dict:
    """Run ``cmd`` in ``cwd`` with its output to ``log``; wall and CPU seconds and the exit status."""
    t = time.perf_counter()
    with open(log, "w") as out:
        proc = subprocess.Popen(cmd, cwd=cwd, stdout=out, stderr=subprocess.STDOUT)
        _, status, usage = os.wait4(proc.pid, 0)  # the command's own rusage, its descendants included
    wall = time.perf_counter() - t
    return {"cmd": " ".join(cmd), "wall_s": wall, "cpu_s": usage.ru_utime + usage.ru_stime,
            "returncode": os.waitstatus_to_exitcode(status), "log": str(log), "load": os.getloadavg()}


def _clone(where: Path) -> Path:
    subprocess.run(["git", "clone", "-q", str(ROOT), str(where)], check=True)
    return where


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--skip-book", action="store_true", help="do not time the two book builds")
    ap.add_argument("--skip-test", action="store_true", help="do not time make test")
    ap.add_argument("--jobs", type=int, default=2, help="make -j for the book (default 2, the README's)")
    ap.add_argument("--keep", action="store_true", help="keep the clones (printed) instead of removing them")
    ap.add_argument("--json", help="write the measurements to this file")
    a = ap.parse_args(argv)
    if a.jobs < 1:
        ap.error(f"--jobs must be >= 1, got {a.jobs}")
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT,
                           capture_output=True, text=True, check=True).stdout.strip()
    if dirty:
        print("warning: the working tree has uncommitted changes; only HEAD is measured", file=sys.stderr)
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                          check=True).stdout.strip()
    work = Path(tempfile.mkdtemp(prefix="enrs-bench-build-"))
    print(f"enrs build benchmark of {head} in {work} (load average {os.getloadavg()[0]:.1f})", flush=True)
    runs: dict[str, dict] = {}
    failed: dict[str, dict] = {}
    try:
        if not a.skip_book:
            book = _clone(work / "book")
            runs["book"] = _timed(["make", f"-j{a.jobs}", "book"], book, work / "book.log")
            if runs["book"]["returncode"] == 0:
                os.utime(book / TOUCHED)
                runs["rebuild"] = _timed(["make", f"-j{a.jobs}", "book"], book, work / "rebuild.log")
        if not a.skip_test:
            test = _clone(work / "test")
            runs["test"] = _timed(["make", "test"], test, work / "test.log")
        failed = {k: r for k, r in runs.items() if r["returncode"] != 0}
        for part, r in failed.items():
            print(f"error: {r['cmd']} ({part}) exited {r['returncode']}; see {r['log']}", file=sys.stderr)
        verdicts = judge({k: r["wall_s"] for k, r in runs.items() if k not in failed})
        print("\n[5] make book <= 5 min, a second make book <= 30 s, make test <= 3 min (fresh clones)")
        for part, line, ok in verdicts:
            r = runs[part]
            print(f"  {line}, {r['cpu_s'] / 60:.1f} CPU-min -> {'met' if ok else 'NOT met'} "
                  f"(load average at the end {r['load'][0]:.1f})")
        if a.json:
            with open(a.json, "w") as f:
                json.dump({"head": head, "runs": runs, "limits_s": LIMITS,
                           "met": {p: ok for p, _, ok in verdicts}}, f, indent=1)
        return 1 if failed else 0
    finally:
        if a.keep or failed:  # a failed command's log stays readable
            print(f"kept: {work}")
        else:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    raise SystemExit(main())
