"""Reliability (issue 11, items 2-4): a results store that heals, no nonsense accepted, no tracebacks.

:data:`BAD_INPUTS` lists every bad input these tests cover, each with a fragment of its one-line
message; :func:`test_bad_input_is_one_line` runs each through the command line (``enrs.cli.main``,
the ``enrs`` entry point) in a sandbox (:func:`world`: copies of configs/ and data/profiles with the
broken files added, the results directory under a regular file so nothing is ever written) and
asserts a non-zero exit, exactly one stderr line containing the fragment and no traceback.
The other tests cover what is not an error line: a cached file that is recomputed, the table
printed before a write error, stale temporaries, the cache key, ``--check-psd``, Ctrl-C and sweeps.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import nbformat
import numpy as np
import pytest
import yaml

from enrs import cli
from enrs.scenario import profiles
from enrs.study import config, results, sweep

ROOT = Path(__file__).resolve().parents[1]
_BASE = yaml.safe_load((ROOT / "configs" / "22-DGPS-P.yaml").read_text())


def _config_text(**changes) -> str:
    d = {**_BASE, **changes}
    return yaml.safe_dump(d, sort_keys=False)


_PROFILE = {"name": "short", "description": "ten minutes straight and level", "duration_s": 600,
            "start": {"lat_deg": 32.85, "lon_deg": -106.1, "h_ft": 20000, "heading_deg": 0, "speed_kt": 300},
            "segments": [{"type": "level", "until_s": 600}]}


def _profile_text(**start) -> str:
    return yaml.safe_dump({**_PROFILE, "start": {**_PROFILE["start"], **start}})


def _sweep_text(grid, fixed=None, name="t") -> str:
    doc = {"name": name, "notebook": "notebooks/exp.ipynb", "output_dir": "out", "grid": grid}
    if fixed:
        doc["fixed"] = fixed
    return yaml.safe_dump(doc)


#: Files of the sandbox, relative to its root ({tmp} in BAD_INPUTS). configs/ and profiles/ also
#: get copies of the real ones (fixture :func:`world`).
FILES = {
    "configs/zz-broken.yaml": "name: zz-broken\ntruth: [INS41\n",
    "twice.yaml": _config_text(measurements=[{"name": "dgps_pr", "R_filter": 30.0}, {"name": "dgps_pr"}]),
    "escape.yaml": _config_text(name="../../escape"),
    "empty-name.yaml": _config_text(name=""),
    "slash.yaml": _config_text(name="a/b"),
    "hidden.yaml": _config_text(name=".hidden"),
    "syntax.yaml": "name: x\ntruth: [INS41\nfilter: 3\n",
    "d65.yaml": _config_text(duration=65),
    "bad-profile-path.yaml": _config_text(profile="../../etc/passwd"),
    "profiles/pole.yaml": _profile_text(lat_deg=95),
    "profiles/broken.yaml": "name: broken\nstart: {lat_deg: 30\nsegments: []\n",
    "profiles/toward.yaml": yaml.safe_dump({**_PROFILE, "name": "toward", "segments": [
        {"type": "turn", "bank_deg": 30, "toward": [95.0, 0.0]}, {"type": "level", "until_s": 600}]}),
    "profiles/short.yaml": _profile_text(),
    "sweeps/foo.yaml": _sweep_text({"a": [1, 2], "foo": [1, 2]}),
    "sweeps/dup.yaml": _sweep_text({"a": [1, 2, 2]}),
    "sweeps/dup-float.yaml": _sweep_text({"a": [2, 2.0]}),
    "sweeps/fixed-unknown.yaml": _sweep_text({"a": [1]}, fixed={"bar": 1}),
    "sweeps/result-path.yaml": _sweep_text({"a": [1], "result_path": ["x.nc"]}),
    "sweeps/escape.yaml": _sweep_text({"a": [1]}, name="../x"),
}

#: Every bad input the tests cover: (argv, fragment of the one-line message). {tmp} is the sandbox.
BAD_INPUTS = (
    # item 3: inputs that were accepted or crashed
    (("run", "22-DGPS-P", "--duration", "1"), "duration 1 s is shorter than the step dt = 2 s (zero steps)"),
    (("run", "22-DGPS-P", "--duration", "65"), "duration 65 s is not a multiple of the output interval 10 s"),
    (("run", "22-DGPS-P", "--duration", "5"), "duration 5 s is shorter than the output interval 10 s"),
    (("run", "{tmp}/d65.yaml"), "use 60 or 70"),
    (("run", "{tmp}/twice.yaml"), "measurement 'dgps_pr' is listed 2 times"),
    (("sweep", "{tmp}/sweeps/foo.yaml"), "'foo' is not a parameter of exp.ipynb"),
    (("sweep", "{tmp}/sweeps/fixed-unknown.yaml"), "'bar' is not a parameter of exp.ipynb"),
    (("sweep", "{tmp}/sweeps/dup.yaml"), "grid['a'] repeats the value 2"),
    (("sweep", "{tmp}/sweeps/dup-float.yaml"), "grid['a'] repeats the value 2.0"),
    (("sweep", "{tmp}/sweeps/result-path.yaml"), "'result_path' is set by the sweep"),
    (("run", "22-DGPS-P", "--profile", "pole"), "lat_deg must be a latitude in (-90, 90) deg, got 95"),
    (("run", "22-DGPS-P", "--profile", "toward"), "profile 'toward': segment 0 (turn): toward[0] must be"),
    (("run", "22-DGPS-P", "--profile", "broken"), "broken.yaml': malformed YAML at line"),
    (("run", "22-DGPS-P", "--runs", "100000000", "--duration", "60"), "need about"),
    (("run", "22-DGPS-P", "--runs", "100000000", "--duration", "60", "--no-cache"), "use at most"),
    (("list",), "skipped zz-broken.yaml: malformed YAML"),
    # item 2: names that are not plain file names, a results directory that cannot be written
    (("run", "{tmp}/escape.yaml"), "config name '../../escape' is not a plain file name"),
    (("run", "{tmp}/slash.yaml"), "config name 'a/b' is not a plain file name"),
    (("run", "{tmp}/hidden.yaml"), "config name '.hidden' is not a plain file name"),
    (("run", "{tmp}/empty-name.yaml"), "config name must be a non-empty string, got ''"),
    (("run", "../configs/22-DGPS-P"), "configuration name '../configs/22-DGPS-P' is not a plain file name"),
    (("run", ""), "configuration name must be a non-empty string"),
    (("sweep", "{tmp}/sweeps/escape.yaml"), "name '../x' is not a plain file name"),
    (("run", "22-DGPS-P", "--runs", "2", "--duration", "60"), "result not saved: cannot write"),
    # found on the way
    (("run", "22-DGPS-P", "--duration", "100000"), "outside the trajectory span"),
    (("run", "22-DGPS-P", "--duration", "nan"), "must be > 0, got nan"),
    (("run", "22-DGPS-P", "--duration", "inf"), "duration must be a positive number or null, got inf"),
    (("run", "22-DGPS-P", "--profile", "../profiles/fighter"), "unknown profile '../profiles/fighter'"),
    (("run", "22-DGPS-P", "--profile", "loop"), "(known: broken, fighter, pole, racetrack, short"),
    (("run", "{tmp}/bad-profile-path.yaml"), "unknown profile '../../etc/passwd'"),
    (("run", "{tmp}/syntax.yaml"), "syntax.yaml: malformed YAML at line"),
    (("run", "22-DGPS-P", "--workers", "0"), "must be >= 1, got 0"),
)


def _notebook(path: Path) -> None:
    nb = nbformat.v4.new_notebook()
    params = nbformat.v4.new_code_cell("a = 1\nfail = False\nresult_path = 'r.nc'")
    params.metadata["tags"] = ["parameters"]
    body = nbformat.v4.new_code_cell(
        "import numpy as np, xarray as xr\n"
        "if fail:\n    raise RuntimeError('asked to fail')\n"
        "from enrs.study.results import write_atomic\n"
        "write_atomic(xr.Dataset({'y': ('k', np.arange(3) * float(a))}), result_path)"
    )
    nb.cells = [params, body]
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    path.parent.mkdir(parents=True, exist_ok=True)
    nbformat.write(nb, path)


@pytest.fixture
def world(tmp_path, monkeypatch):
    """A sandbox: configs/ and data/profiles copied with the broken files of FILES added."""
    shutil.copytree(ROOT / "configs", tmp_path / "configs")
    shutil.copytree(ROOT / "data" / "profiles", tmp_path / "profiles")
    for rel, text in FILES.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
    _notebook(tmp_path / "notebooks" / "exp.ipynb")
    monkeypatch.setattr(config, "CONFIG_DIR", tmp_path / "configs")
    monkeypatch.setattr(profiles, "PROFILE_DIR", tmp_path / "profiles")
    (tmp_path / "blocker").write_text("a file where the results directory's parent should be")
    monkeypatch.setattr(results, "RESULTS_DIR", tmp_path / "blocker" / "results")
    return tmp_path


def _main(capfd, argv):
    code = cli.main(list(argv))
    out, err = capfd.readouterr()
    return code, out, err


@pytest.mark.parametrize("argv, fragment", BAD_INPUTS, ids=[" ".join(a) or "empty" for a, _ in BAD_INPUTS])
def test_bad_input_is_one_line(world, capfd, argv, fragment):
    code, out, err = _main(capfd, [a.format(tmp=world) for a in argv])
    assert code != 0, out
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert fragment in lines[0] and lines[0].startswith("enrs: ")
    assert "Traceback" not in err + out


def test_bad_input_in_a_real_process_is_one_line():
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.run([sys.executable, "-m", "enrs.cli", "run", "22-DGPS-P", "--duration", "65"], cwd=ROOT,
                       env=env, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and p.stdout == ""
    assert p.stderr.count("\n") == 1 and "not a multiple of the output interval" in p.stderr


# --- item 2: the results store ---------------------------------------------------------------
def test_a_broken_config_does_not_hide_the_others(world, capfd):
    code, out, err = _main(capfd, ["list"])
    good = len(list((ROOT / "configs").glob("*.yaml")))  # every good one is listed
    assert code == 1 and len(out.strip().splitlines()) == good
    assert "zz-broken.yaml" in err


def test_the_table_is_printed_before_a_write_error(world, capfd):
    code, out, err = _main(capfd, ["run", "22-DGPS-P", "--runs", "2", "--duration", "60", "--json"])
    assert code == 1
    assert json.loads(out)["runs"] == 2  # the finished Monte Carlo was shown
    assert err.count("\n") == 1 and "result not saved" in err and str(world / "blocker") in err


def test_library_callers_get_the_result_and_a_warning(world):
    cfg = config.load_config("22-DGPS-P").with_overrides(runs=2, duration=60)
    with pytest.warns(results.ResultsWarning, match="result not saved"):
        ds, cached = results.load_or_run(cfg)
    assert not cached and ds.sizes["run"] == 2
    with pytest.raises(results.ResultNotSavedError) as info:
        results.load_or_run(cfg, on_write_error="raise")
    np.testing.assert_array_equal(info.value.dataset["q_error"].values, ds["q_error"].values)


@pytest.fixture
def store(world, monkeypatch):
    d = world / "results"
    monkeypatch.setattr(results, "RESULTS_DIR", d)
    return d


_RUN = ["run", "22-DGPS-P", "--runs", "2", "--duration", "60", "--json"]


def test_a_bad_cached_file_is_recomputed_with_one_warning(store, capfd):
    code, out, err = _main(capfd, _RUN)
    assert code == 0 and err == ""
    table = json.loads(out)["table"]
    (path,) = store.glob("*.nc")
    good = path.read_bytes()
    code, _, _ = _main(capfd, [*_RUN, "--seed", "7"])
    foreign = next(p for p in store.glob("*.nc") if p != path).read_bytes()
    for label, data in (("truncated", good[: len(good) // 2]), ("empty", b""), ("text", b"not netCDF\n"),
                        ("foreign", foreign)):
        path.write_bytes(data)
        code, out, err = _main(capfd, _RUN)
        assert code == 0, (label, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("enrs: warning: results file ")
        assert "recomputing" in lines[0]
        assert json.loads(out)["table"] == table, label  # this configuration's numbers, never another's
        cfg = config.load_config("22-DGPS-P").with_overrides(runs=2, duration=60)
        assert results.verify_result(path, cfg)[0] is not None, label  # healed
    code, out, err = _main(capfd, _RUN)
    assert code == 0 and err == ""  # the healed file is loaded without a word


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_stale_temporaries_are_cleaned(tmp_path):
    host = results._host()
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        names = {
            "dead": f".r~{host}~{_dead_pid()}~abc.nc.tmp",
            "live": f".r~{host}~{live.pid}~abc.nc.tmp",
            "mine": f".r~{host}~{os.getpid()}~abc.nc.tmp",
            "other-host": f".r~elsewhere~{_dead_pid()}~abc.nc.tmp",
            "old": "r.nc.tmp",
            "fresh": "s.nc.tmp",
        }
        for n in names.values():
            (tmp_path / n).write_text("x")
        old = time.time() - results.STALE_AGE_S - 60
        os.utime(tmp_path / names["old"], (old, old))
        removed = {p.name for p in results.clean_stale_temporaries(tmp_path)}
    finally:
        live.kill()
        live.wait()
    assert removed == {names["dead"], names["old"]}
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(set(names.values()) - removed)


def test_a_sigkilled_writer_leaves_a_temporary_that_the_store_removes(store):
    code = (
        "import time, sys\n"
        "from enrs.study.results import write_atomic\n"
        "class Slow:\n"
        "    def to_netcdf(self, p):\n"
        "        open(p, 'w').write('half'); print('writing', flush=True); time.sleep(60)\n"
        f"write_atomic(Slow(), {str(store / 'x.nc')!r})\n"
    )
    p = subprocess.Popen([sys.executable, "-c", code], env={**os.environ, "PYTHONPATH": str(ROOT)},
                         stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "writing"
    p.send_signal(signal.SIGKILL)
    p.wait()
    (tmp,) = store.glob("*.tmp")
    assert f"~{p.pid}~" in tmp.name
    cfg = config.load_config("22-DGPS-P").with_overrides(runs=2, duration=60)
    results.load_or_run(cfg)  # the store cleans its directory before it computes
    assert not list(store.glob("*.tmp"))


def test_sweep_scratch_notebooks_of_a_killed_worker_are_cleaned(world):
    (world / "sweeps" / "t.yaml").write_text(_sweep_text({"a": [1]}))
    spec = sweep.load_sweep(world / "sweeps" / "t.yaml")
    folder = sweep.point_folder(spec, sweep.points(spec)[0])
    folder.mkdir(parents=True)
    scratch = folder / f".scratch~{results._host()}~{_dead_pid()}~abc.ipynb"
    result_tmp = folder / f".result~{results._host()}~{_dead_pid()}~abc.nc.tmp"
    legacy = folder / "tmpabc123.ipynb"
    for f in (scratch, result_tmp, legacy):
        f.write_text("{}")
    old = time.time() - results.STALE_AGE_S - 60
    os.utime(legacy, (old, old))
    (folder / "failed.ipynb").write_text("{}")  # kept on purpose: the record of a failure
    sweep._plan([spec])
    assert sorted(p.name for p in folder.iterdir()) == ["failed.ipynb"]


# --- item 3: what is accepted now --------------------------------------------------------------
def test_any_profile_in_data_profiles_is_accepted(world, capfd):
    code, out, err = _main(capfd, ["run", "22-DGPS-P", "--profile", "short", "--runs", "2",
                                   "--duration", "60", "--json", "--no-cache"])
    assert code == 0, err
    assert all(v > 0 for v in json.loads(out)["table"].values())


def test_the_cache_key_does_not_depend_on_how_a_number_is_written(store, capfd, tmp_path):
    base = config.load_config("22-DGPS-P")
    (tmp_path / "d60.yaml").write_text(_config_text(duration=60))
    (tmp_path / "d60e.yaml").write_text(_config_text(duration="6.0e+1", dt=2, output_interval=10))
    keys = {base.with_overrides(duration=60).key(), base.with_overrides(duration=60.0).key(),
            config.load_config(tmp_path / "d60.yaml").key(), config.load_config(tmp_path / "d60e.yaml").key()}
    assert len(keys) == 1
    code, out1, err = _main(capfd, ["run", str(tmp_path / "d60.yaml"), "--runs", "2", "--json"])
    assert code == 0, err
    (path,) = store.glob("*.nc")
    mtime = path.stat().st_mtime_ns
    code, out2, err = _main(capfd, ["run", "22-DGPS-P", "--duration", "60", "--runs", "2", "--json"])
    assert code == 0 and err == ""
    assert list(store.glob("*.nc")) == [path] and path.stat().st_mtime_ns == mtime  # loaded, not recomputed
    assert json.loads(out1)["table"] == json.loads(out2)["table"]


def test_check_psd_records_min_eig(store, capfd):
    code, _, err = _main(capfd, _RUN)
    assert code == 0 and err == ""
    (path,) = store.glob("*.nc")
    assert np.isnan(results.load_result(path)["min_eig"].values).all()
    code, _, err = _main(capfd, [*_RUN, "--check-psd"])  # a file without min_eig does not serve it
    assert code == 0 and "has no min_eig" in err
    ds = results.load_result(path)
    assert np.isfinite(ds["min_eig"].values).all() and ds.attrs["check_psd"] == 1
    assert (ds["min_eig"].values > -1e-9).all()  # P stays PSD (to rounding) in double precision
    code, _, err = _main(capfd, [*_RUN, "--check-psd"])
    assert code == 0 and err == ""


def test_sweep_point_ids_do_not_depend_on_how_a_number_is_written():
    assert sweep.point_id({"a": 25, "b": "x"}) == sweep.point_id({"a": 25.0, "b": "x"})
    assert sweep.point_id({"a": True}) != sweep.point_id({"a": 1})


# --- item 4: tracebacks and chatter --------------------------------------------------------------
#: libzmq's own abort when a process closes a context while its signaler is polled, a known race
#: of libzmq (zeromq/libzmq#1307, #1554): seen once in about 50 runs of this suite, on the process
#: that shuts down after the failing point. It is libzmq's line, not ours, and is ignored here alone;
#: any other extra line still fails the test.
_LIBZMQ_SHUTDOWN_RACE = re.compile(r"^Assertion failed: pfd\.revents & POLLIN \(src/signaler\.cpp:\d+\)$")


def test_a_failing_sweep_point_is_one_line_and_the_kernel_is_quiet(world, capfd):
    (world / "sweeps" / "t.yaml").write_text(_sweep_text({"a": [1], "fail": [False, True]}))
    code, out, err = _main(capfd, ["sweep", str(world / "sweeps" / "t.yaml"), "--workers", "1"])
    assert code == 1
    lines = [line for line in err.strip().splitlines() if not _LIBZMQ_SHUTDOWN_RACE.match(line)]
    assert len(lines) == 1, err  # no Dask "Compute Failed" log, no kernel TCP warning, no heartbeat error
    assert "1 of 2 point(s) failed" in lines[0] and "RuntimeError: asked to fail" in lines[0]
    assert "failed.ipynb" in lines[0] and not lines[0].startswith("enrs: SweepError")
    (world / "sweeps" / "t.yaml").write_text(_sweep_text({"a": [1], "fail": [False]}))
    code, out, err = _main(capfd, ["sweep", str(world / "sweeps" / "t.yaml"), "--workers", "1"])
    assert code == 0 and "1/1 points" in out
    assert "without encryption" not in err and err.strip() == ""


def _cpu_ticks(pid: int) -> int | None:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return int(fields[11]) + int(fields[12])  # utime + stime


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc to see the workers")
def test_ctrl_c_with_two_workers_is_one_line():
    # 3 runs on 2 workers: one worker gets 1 run and then waits for work; Ctrl-C (SIGINT to the
    # process group, as a terminal sends it) then used to print that idle worker's traceback.
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.Popen([sys.executable, "-m", "enrs.cli", "run", "97-NRS", "--runs", "3",
                          "--workers", "2", "--no-cache"], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, start_new_session=True)
    try:
        deadline = time.time() + 180
        idle = False
        last: dict[int, int] = {}
        still: dict[int, int] = {}
        while time.time() < deadline and p.poll() is None and not idle:
            time.sleep(0.25)
            kids = subprocess.run(["pgrep", "-P", str(p.pid)], capture_output=True, text=True).stdout.split()
            ticks = {int(k): _cpu_ticks(int(k)) for k in kids}
            if len(ticks) < 2 or None in ticks.values():
                continue
            for k, t in ticks.items():
                still[k] = still.get(k, 0) + 1 if last.get(k) == t else 0
            busy = [k for k in ticks if still[k] == 0]
            idle = any(n >= 2 for n in still.values()) and bool(busy)  # one waits, one computes
            last = ticks
        if not idle:
            pytest.skip("no moment with one idle and one busy worker was seen")
        os.killpg(p.pid, signal.SIGINT)
        out, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    assert p.returncode == 130, err
    assert err.decode().strip() == "enrs: interrupted"
