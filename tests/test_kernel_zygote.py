"""The test suite's kernel server (scripts/kernel_zygote.py): a forked kernel is a fresh kernel.

The book tests execute every notebook in kernels forked from one pre-imported process. These
tests run the same probe notebook in a fresh ipykernel and in a forked one and compare the
outputs, and check the server's other promises: a launcher whose environment differs gets a fresh
kernel (but not for make's bookkeeping or what only a process' start reads), the kernel manager's
interrupt reaches the forked kernel, killing the launcher (the manager's last resort) kills the
kernel, a launcher with no server starts a fresh kernel, and ``run`` serves a command's kernels.
"""

from __future__ import annotations

import importlib.util
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import nbformat
import pytest

REPO = Path(__file__).resolve().parent.parent
SCRIPT = REPO / "scripts" / "kernel_zygote.py"

_spec = importlib.util.spec_from_file_location("kernel_zygote", SCRIPT)
zygote = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(zygote)

#: Each line prints what a kernel takes from its launcher or from ipykernel's start-up.
PROBE = [
    "import os, sys, signal\nprint('pyplot before:', 'matplotlib.pyplot' in sys.modules)",
    "print('cwd:', os.getcwd())\nprint('path0:', sys.path[0])",
    "print('argv0:', os.path.basename(sys.argv[0]))",
    "print('probe:', os.environ.get('ZYGOTE_PROBE'))",
    "print('jpy parent:', os.environ.get('JPY_PARENT_PID') is not None)",
    "print('sigint:', signal.getsignal(signal.SIGINT) is signal.default_int_handler)",
    "import matplotlib\nprint('backend:', matplotlib.get_backend())",
    # a figure left open: shown by the inline backend's flush after the cell
    "import matplotlib.pyplot as plt\nplt.figure(figsize=(2, 1), dpi=50)\nplt.plot([1, 2]);",
    "get_ipython().__class__.__name__",
]


def _papermill(nb_in: Path, nb_out: Path, env: dict, cwd: Path) -> subprocess.CompletedProcess:
    cmd = [str(Path(sys.executable).parent / "papermill"), "--log-level", "ERROR", "--no-progress-bar",
           "-k", "python3", "--cwd", str(cwd), str(nb_in), str(nb_out)]
    return subprocess.run(cmd, env=env, capture_output=True, text=True, check=False, timeout=120)


def _outputs(path: Path) -> list:
    """A notebook's outputs, a cell's consecutive stream messages joined (ipykernel splits a
    print over messages as its flush timer falls, in any kernel)."""
    nb = nbformat.read(path, as_version=4)
    out = []
    for cell in nb.cells:
        for o in cell.get("outputs", []):
            o = dict(o)
            o.pop("execution_count", None)
            last = out[-1] if out and out[-1].get("cell") == id(cell) else None
            if last and o["output_type"] == last["output_type"] == "stream" and o["name"] == last["name"]:
                last["text"] += o["text"]
            else:
                out.append(dict(o, cell=id(cell)))
    return [{k: v for k, v in o.items() if k != "cell"} for o in out]


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    """A kernel server preloading numpy and matplotlib, with its environment and log."""
    work = tmp_path_factory.mktemp("zygote")
    sock = Path("/tmp") / f"enrs-zygote-test-{os.getpid()}.sock"  # short: AF_UNIX allows 107 bytes
    env = dict(os.environ, ZYGOTE_PROBE="served", JUPYTER_PATH=str(work / "jupyter"))
    zygote.write_kernel_spec(work / "jupyter", sock)
    log = work / "kernels.log"
    cmd = [sys.executable, str(SCRIPT), "serve", str(sock), "--preload", "numpy", "matplotlib",
           "--log", str(log)]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "listening"
    assert proc.stdout.readline().strip() == "ready"
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(src) for src in PROBE])
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    probe = work / "probe.ipynb"
    nbformat.write(nb, probe)
    yield {"env": env, "log": log, "work": work, "probe": probe}
    proc.terminate()
    assert proc.wait(timeout=30) == 0
    proc.stdout.close()
    assert not sock.exists()


def _log_lines(server) -> list[str]:
    return server["log"].read_text().splitlines() if server["log"].exists() else []


def test_a_forked_kernel_gives_a_fresh_kernels_outputs(server):
    work, env = server["work"], server["env"]
    fresh_env = {k: v for k, v in env.items() if k != "JUPYTER_PATH"}  # ipykernel's own spec
    before = len(_log_lines(server))
    notebooks = REPO / "notebooks"
    assert _papermill(server["probe"], work / "fresh.ipynb", fresh_env, cwd=notebooks).returncode == 0
    assert len(_log_lines(server)) == before  # the fresh run did not use the server
    run = _papermill(server["probe"], work / "forked.ipynb", env, cwd=notebooks)
    assert run.returncode == 0 and _log_lines(server)[before:][0].startswith("fork ")
    # ipykernel knows its parent (JPY_PARENT_PID), else it prints this note
    assert "Ctrl-C will not work" not in run.stdout + run.stderr
    fresh, forked = _outputs(work / "fresh.ipynb"), _outputs(work / "forked.ipynb")
    assert forked == fresh
    text = "".join(o.get("text", "") for o in forked)
    assert "pyplot before: False" in text and "probe: served" in text and f"cwd: {notebooks}" in text
    assert "backend: module://matplotlib_inline.backend_inline" in text
    assert any("image/png" in o.get("data", {}) for o in forked)  # the inline backend's flush ran


def test_a_launcher_with_another_environment_gets_a_fresh_kernel(server):
    env = dict(server["env"], ZYGOTE_PROBE="changed")
    before = len(_log_lines(server))
    out = server["work"] / "changed.ipynb"
    assert _papermill(server["probe"], out, env, cwd=REPO).returncode == 0
    line = _log_lines(server)[before:][0]
    assert line.startswith("exec ") and line.split()[2] == "ZYGOTE_PROBE"
    assert "probe: changed" in "".join(o.get("text", "") for o in _outputs(out))


def test_make_and_process_start_variables_do_not_prevent_the_fork(server):
    """A sub-make's recipe (MAKELEVEL, MAKEFLAGS) and a Dask worker (PYTHONHASHSEED,
    MALLOC_TRIM_THRESHOLD_) launch kernels with these set otherwise than the server."""
    env = dict(server["env"], MAKELEVEL="7", MAKEFLAGS=" -j2 --jobserver-auth=3,4", PYTHONHASHSEED="6640",
               MALLOC_TRIM_THRESHOLD_="65536", __DASK_PARENT_PID="1")
    before = len(_log_lines(server))
    assert _papermill(server["probe"], server["work"] / "make.ipynb", env, cwd=REPO).returncode == 0
    assert _log_lines(server)[before:][0].startswith("fork ")


def test_a_kernel_launched_from_a_kernel_forks(server):
    """A sweep point a notebook runs: its kernel inherits what the notebook's kernel set, its
    shell's variables (ipykernel's) and what debugpy sets when the kernel starts."""
    env = dict(server["env"], TERM="xterm-color", CLICOLOR="1", FORCE_COLOR="1", CLICOLOR_FORCE="1",
               PAGER="cat", GIT_PAGER="cat", PYDEVD_USE_FRAME_EVAL="NO")
    before = len(_log_lines(server))
    assert _papermill(server["probe"], server["work"] / "nested.ipynb", env, cwd=REPO).returncode == 0
    assert _log_lines(server)[before:][0].startswith("fork ")
    # another value than the shell's is another environment
    env["PAGER"] = "less"
    assert _papermill(server["probe"], server["work"] / "pager.ipynb", env, cwd=REPO).returncode == 0
    line = _log_lines(server)[before:][2]
    assert line.startswith("exec ") and line.split()[2] == "PAGER"


def test_a_launcher_without_a_server_starts_a_fresh_kernel(tmp_path):
    zygote.write_kernel_spec(tmp_path / "jupyter", tmp_path / "no-server.sock")
    env = dict(os.environ, ZYGOTE_PROBE="alone", JUPYTER_PATH=str(tmp_path / "jupyter"))
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(c) for c in (PROBE[0], PROBE[3])])
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nbformat.write(nb, tmp_path / "in.ipynb")
    run = _papermill(tmp_path / "in.ipynb", tmp_path / "out.ipynb", env, cwd=REPO)
    assert run.returncode == 0, run.stderr[-2000:]
    assert "no kernel server at" in run.stderr and "starting a fresh kernel" in run.stderr
    assert "probe: alone" in "".join(o.get("text", "") for o in _outputs(tmp_path / "out.ipynb"))


def test_run_serves_the_commands_kernels_and_returns_its_status(server, tmp_path):
    log = tmp_path / "run.log"
    # the command sees the server's spec first on JUPYTER_PATH: its papermill kernel is forked.
    # One cheap call instead of the default CALLS (the package's kernels and scenarios, several
    # CPU-s on a fresh clone): what is served, not what is preloaded, is under test here.
    cmd = [sys.executable, str(SCRIPT), "run", "--preload", "numpy", "--call", "os:getpid", "--log", str(log),
           "--",
           str(Path(sys.executable).parent / "papermill"), "--log-level", "ERROR", "--no-progress-bar",
           "-k", "python3", str(server["probe"]), str(tmp_path / "out.ipynb")]
    env = dict(os.environ, ZYGOTE_PROBE="run")
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=180, cwd=REPO)
    assert done.returncode == 0, done.stderr[-2000:]
    lines = log.read_text().splitlines()
    assert lines[0].startswith("fork ") and lines[1].startswith("exit ")
    assert "probe: run" in "".join(o.get("text", "") for o in _outputs(tmp_path / "out.ipynb"))
    # a command that launches no kernel starts no server (it would have logged its kernels' lines)
    quiet = tmp_path / "quiet.log"
    status = subprocess.run([sys.executable, str(SCRIPT), "run", "--preload", "numpy", "--log", str(quiet),
                             "--", sys.executable, "-c", "raise SystemExit(3)"], timeout=120)
    assert status.returncode == 3
    assert not quiet.exists()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_interrupt_reaches_the_forked_kernel_and_killing_the_launcher_kills_it(server):
    from jupyter_client.manager import KernelManager

    os_env = dict(os.environ)
    os.environ["JUPYTER_PATH"] = server["env"]["JUPYTER_PATH"]  # where the manager finds the spec
    try:
        km = KernelManager(kernel_name="python3")
        before = len(_log_lines(server))
        km.start_kernel(env=server["env"], cwd=str(REPO))
    finally:
        os.environ.clear()
        os.environ.update(os_env)
    kc = km.client()
    kc.start_channels()
    try:
        kc.wait_for_ready(timeout=60)
        child = int(_log_lines(server)[before].split()[1])
        assert _log_lines(server)[before].startswith("fork ") and _alive(child)
        msg_id = kc.execute("import time\nprint('sleeping', flush=True)\ntime.sleep(60)")
        while True:  # interrupt only once the cell runs (an idle kernel's SIGINT is no test)
            msg = kc.get_iopub_msg(timeout=20)
            if msg["msg_type"] == "stream" and "sleeping" in msg["content"]["text"]:
                break
        km.interrupt_kernel()  # SIGINT to the launcher's process group, forwarded to the child
        reply = kc.get_shell_msg(timeout=20)
        assert reply["parent_header"]["msg_id"] == msg_id
        assert reply["content"]["status"] == "error" and reply["content"]["ename"] == "KeyboardInterrupt"
        os.killpg(km.provisioner.process.pid, signal.SIGKILL)  # the manager's last resort
        deadline = time.monotonic() + 10
        while _alive(child) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not _alive(child), "the forked kernel outlived its launcher"
    finally:
        kc.stop_channels()
        km.cleanup_resources()


def test_the_server_refuses_a_preload_that_hooks_into_the_shell(tmp_path):
    proc = subprocess.run([sys.executable, str(SCRIPT), "serve", str(tmp_path / "s"), "--preload",
                           "matplotlib.pyplot"], capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0
    assert "the preload imported matplotlib.pyplot" in proc.stderr
    assert not (tmp_path / "s").exists()
