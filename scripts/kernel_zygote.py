"""A Jupyter kernel server that forks pre-imported Python kernels (for executing many notebooks).

A fresh ipykernel spends about 3 CPU-s on imports (ipykernel, IPython, matplotlib, pandas,
xarray with dask, numba, the package) and on loading compiled kernels before a notebook's first
cell runs. Executing 27 notebooks, that is about 80 CPU-s of the test suite. This server imports
those modules once and forks one child per kernel; the child starts ``IPKernelApp`` exactly as
``python -m ipykernel_launcher`` would, in the launching process's working directory and
environment, with its standard streams.

Three commands:

``serve SOCKET [--preload MODULE ...] [--call MODULE:FUNCTION ...] [--log FILE]``
    Listen on the Unix socket (``fd:N``: the listening socket of descriptor N; print
    ``listening``), import the modules (``PACKAGE.*``: every
    module of the package), call the functions (warm-ups), print ``ready`` and serve until SIGTERM
    (then every child is killed); a launcher that connects during the imports waits for them.
    Each spawn appends one line to ``--log``, ``fork PID`` or ``exec PID KEY,...`` (below), and
    each exit ``exit PID CPU_SECONDS``.
``launch SOCKET -f CONNECTION_FILE``
    The kernel spec's command, started by jupyter_client (stdlib only, ``python -I -S``: about
    20 ms). It hands its standard streams, working directory and environment to the server,
    forwards the signals it receives (the kernel manager's interrupt is SIGINT to this process'
    group) to the child and exits with the child's status. When the launcher dies (the manager's
    SIGKILL), the server kills the child. With no server to reach (it failed, or is gone) it
    starts the fresh kernel itself and says so in one line.
``run [--log FILE] [--preload ...] [--call ...] -- COMMAND ...``
    Serve while ``COMMAND`` runs, with the server's kernel spec first on its ``JUPYTER_PATH``
    (``python3``: every notebook kernel the command starts is forked), and exit with its status.
    ``make book`` runs its notebooks and sweeps so. The server starts with the first kernel,
    imports the code as it is then, and lives only as long as the command. Without ``--preload`` and
    ``--call``, :data:`PRELOAD` and :data:`CALLS`.

The child's environment is the launcher's. A module imported by the server may have read a
variable at import, so when the launcher's environment differs from the server's in anything
but jupyter_client's own variables (:data:`_IGNORED`), the child does not run pre-imported: it replaces
itself by ``python -m ipykernel_launcher`` (slower, never different) and logs the keys.

Not preloaded on purpose: ``matplotlib.pyplot`` and ``matplotlib_inline``. pyplot installs its
IPython hooks at import and the inline backend its figure flushing, both only when a shell
exists; imported before the kernel's shell they would leave the child without them. The server
sets ``MPLBACKEND`` as ipykernel does before matplotlib reads it.
"""

from __future__ import annotations

import json
import os
import select
import signal
import socket
import struct
import sys

INLINE_BACKEND = "module://matplotlib_inline.backend_inline"
#: What this project's kernel server imports and calls before it forks (``run``'s defaults, and
#: the test suite's): the notebooks' common imports (not matplotlib.pyplot: see above) and every
#: module of the package, then the compiled kernels (read from numba's cache, or compiled once
#: for all the kernels on a fresh clone). ``distributed``: xarray imports it at every netCDF write
#: (to ask whether a Dask client holds the file), 0.2-0.5 CPU-s in each kernel that writes a result.
PRELOAD = ("numpy", "scipy.linalg", "scipy.stats", "pandas", "xarray", "dask.array", "distributed",
           "matplotlib", "matplotlib.figure", "IPython", "yaml", "netCDF4", "enrs", "enrs.*")
CALLS = ("enrs.study.results:warm_workers", "enrs.engine.covariance_analysis:warm_compiled",
         "enrs.engine.smoother:warm_compiled")
#: Modules that hook into the IPython shell at import (see the module docstring).
_NOT_PRELOADED = ("matplotlib.pyplot", "matplotlib_inline.backend_inline")
_FORWARDED = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT, signal.SIGUSR1, signal.SIGUSR2)


def _send_json(conn: socket.socket, obj) -> None:
    data = json.dumps(obj).encode()
    conn.sendall(struct.pack("!I", len(data)) + data)


def _recv_exact(conn: socket.socket, n: int) -> bytes:
    buf = b""
    while len(buf) < n:
        chunk = conn.recv(n - len(buf))
        if not chunk:
            raise ConnectionError("connection closed")
        buf += chunk
    return buf


def _recv_json(conn: socket.socket):
    (n,) = struct.unpack("!I", _recv_exact(conn, 4))
    return json.loads(_recv_exact(conn, n))


# --- launcher -------------------------------------------------------------------------------
def launch(sock_path: str, kernel_args: list[str]) -> int:
    """Have the server fork a kernel with this process' streams, cwd and environment; wait for it."""
    conn = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        conn.connect(sock_path)
        socket.send_fds(conn, [b"k"], [0, 1, 2])
        _send_json(conn, {"args": kernel_args, "cwd": os.getcwd(), "env": dict(os.environ)})
        pid = _recv_json(conn)["pid"]
    except (OSError, ConnectionError, ValueError) as exc:  # no server: the kernel it would have forked
        print(f"kernel_zygote: no kernel server at {sock_path} ({type(exc).__name__}): starting a fresh "
              "kernel", file=sys.stderr, flush=True)
        conn.close()
        os.execv(sys.executable, [sys.executable, "-m", "ipykernel_launcher", *kernel_args])
    for sig in _FORWARDED:
        signal.signal(sig, lambda signum, _frame: os.kill(pid, signum))
    try:
        return int(_recv_json(conn)["exitcode"])
    except ConnectionError:  # the server went away: the child went with it
        return 1


# --- server ---------------------------------------------------------------------------------
#: Variables that say nothing a module reads at import: the shell's bookkeeping, and what
#: jupyter_client and ipykernel's kernel spec add for the kernel (``JPY_*`` too: of these
#: ipykernel reads JPY_PARENT_PID at import, which :func:`_child` passes as an option instead).
_IGNORED = {"_", "SHLVL", "PWD", "OLDPWD", "PYDEVD_DISABLE_FILE_VALIDATION",
            # make's bookkeeping (a recipe of a sub-make sees other values than the server)
            "MAKEFLAGS", "MFLAGS", "MAKELEVEL", "MAKE_TERMOUT", "MAKE_TERMERR",
            # Dask's process-title bookkeeping in its workers (read when a title is set, not at import)
            "__DASK_PARENT_PID",
            # read when a process starts, by the interpreter and by glibc, never by a module (Dask's
            # workers set both): the child keeps the server's hash secret, as random as a fresh
            # process' (no result of the package depends on it: the results are bitwise the same
            # for every seed of it), and its malloc trimming, which moves memory, not numbers
            "PYTHONHASHSEED", "MALLOC_TRIM_THRESHOLD_"}


#: Variables read only by a module the server does not import (the child imports it after the
#: fork, with the launcher's environment): they differ harmlessly while that module is absent.
#: debugpy (imported when the kernel starts) sets PYDEVD_USE_FRAME_EVAL if unset.
_READ_BY = {"PYDEVD_USE_FRAME_EVAL": "debugpy"}


def _differing_keys(env: dict, base: dict, after: dict | None = None) -> list[str]:
    """Keys whose values differ between the launcher's ``env`` and the server's ``base``.

    ``after`` is the server's environment after its imports, with the variables every kernel's
    shell sets (ipykernel's TERM, PAGER, ...): a launcher's value equal to it is what the server's
    modules set when they were imported (netCDF4's HDF5_PLUGIN_PATH, debugpy's
    PYDEVD_USE_FRAME_EVAL, each only if unset), or what the child's shell sets anyway. A kernel
    started from a kernel (a sweep point a notebook runs) inherits those values.
    """
    base, after = dict(base), dict(after if after is not None else base)
    if env.get("MPLBACKEND", INLINE_BACKEND) == INLINE_BACKEND:  # ipykernel would set it so
        base.pop("MPLBACKEND", None)
        after.pop("MPLBACKEND", None)
        env = {k: v for k, v in env.items() if k != "MPLBACKEND"}
    keys = {k for k in set(env) | set(base) if k not in _IGNORED and not k.startswith("JPY_")
            and not (k in _READ_BY and _READ_BY[k] not in sys.modules)}
    return sorted(k for k in keys if env.get(k) != base.get(k) and env.get(k) != after.get(k))


def _child(fds: list[int], request: dict, envs: tuple[dict, dict], log: str | None) -> None:
    """In the forked child: become the kernel the launcher would have started. Never returns."""
    code = 1
    try:
        for sig in (signal.SIGTERM, signal.SIGCHLD):
            signal.signal(sig, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        for target, fd in zip((0, 1, 2), fds, strict=True):
            os.dup2(fd, target)
            os.close(fd)
        os.chdir(request["cwd"])
        env = request["env"]
        differ = _differing_keys(env, *envs)
        _log(log, f"exec {os.getpid()} {','.join(differ)}" if differ else f"fork {os.getpid()}")
        if differ:  # something read at import may differ: a fresh kernel, as without this server
            os.execve(sys.executable, [sys.executable, "-m", "ipykernel_launcher", *request["args"]], env)
        os.environ.clear()
        os.environ.update(env)
        import ipykernel_launcher  # noqa: F401  (imported by serve: only its path is used here)
        from ipykernel import kernelapp

        # ipykernel reads JPY_PARENT_PID when its module is imported (the server's import):
        # the launcher's value is given as the option it sets
        handle = [f"--IPKernelApp.parent_handle={env['JPY_PARENT_PID']}"] if env.get("JPY_PARENT_PID") else []
        sys.argv = [sys.modules["ipykernel_launcher"].__file__, *handle, *request["args"]]
        # the server's script folder; ``python -m ipykernel_launcher`` starts with the working
        # folder there, as '', which ipykernel_launcher removes
        del sys.path[0]
        try:
            kernelapp.launch_new_instance()
            code = 0
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except BaseException:  # noqa: BLE001 - report, then leave without running the server's code
        import traceback

        traceback.print_exc()
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)


def _log(path: str | None, line: str) -> None:
    if path:
        with open(path, "a") as f:
            f.write(line + "\n")


def serve(sock_path: str, preload: list[str], calls: list[str], log: str | None) -> None:
    """Listen, import ``preload``, call ``calls``, then fork a kernel per launcher until SIGTERM."""
    log = os.path.abspath(log) if log else None  # a child logs from its launcher's folder
    if sock_path.startswith("fd:"):  # a listening socket handed over by ``run``
        listener = socket.socket(fileno=int(sock_path[3:]))
        sock_path = listener.getsockname()
    else:
        listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        listener.bind(sock_path)
        listener.listen(64)  # launchers that connect during the imports wait in the backlog
    print("listening", flush=True)
    children: dict[int, socket.socket] = {}
    try:
        envs = _preload(preload, calls)
        stopping = []
        signal.signal(signal.SIGTERM, lambda *_: stopping.append(True))
        print("ready", flush=True)
        while not stopping:
            try:
                readable, _, _ = select.select([listener, *children.values()], [], [], 0.2)
            except InterruptedError:
                continue
            for s in readable:
                if s is listener:
                    _spawn(listener, children, envs, log)
                elif not s.recv(1):  # the launcher is gone (killed): so goes its kernel
                    pid = next(p for p, c in children.items() if c is s)
                    _kill(pid)
            _reap(children, log)
    finally:
        for pid in list(children):
            _kill(pid)
        listener.close()
        try:
            os.unlink(sock_path)
        except FileNotFoundError:
            pass


def _preload(preload: list[str], calls: list[str]) -> tuple[dict, dict]:
    """Import the modules (``PACKAGE.*``: all of the package's), call the warm-ups.

    Returns the environment before the imports and after them with ipykernel's shell variables
    (see :func:`_differing_keys`).
    """
    import gc
    import importlib
    import pkgutil

    os.environ.setdefault("MPLBACKEND", INLINE_BACKEND)  # what ipykernel sets before user code
    base_env = dict(os.environ)
    for name in ["ipykernel_launcher", "ipykernel.kernelapp", "ipykernel.ipkernel", *preload]:
        if name.endswith(".*"):
            package = importlib.import_module(name[:-2])
            for info in pkgutil.walk_packages(package.__path__, f"{package.__name__}."):
                importlib.import_module(info.name)
        else:
            importlib.import_module(name)
    for spec in calls:
        module, _, func = spec.partition(":")
        getattr(importlib.import_module(module), func)()
    early = [m for m in _NOT_PRELOADED if m in sys.modules]
    if early:
        raise SystemExit(f"kernel_zygote: the preload imported {', '.join(early)}, which must be imported "
                         "after the kernel's shell exists (see the module's docstring)")
    from ipykernel.zmqshell import ZMQInteractiveShell

    saved = dict(os.environ)
    ZMQInteractiveShell.init_environment(None)  # sets os.environ's TERM, PAGER, ... (no shell needed)
    after = dict(os.environ)
    os.environ.clear()
    os.environ.update(saved)
    gc.collect()
    gc.freeze()  # the children's collections then leave the shared pages alone
    return base_env, after


def _spawn(listener: socket.socket, children: dict, envs: tuple[dict, dict], log: str | None) -> None:
    conn, _ = listener.accept()
    try:
        _msg, fds, _flags, _addr = socket.recv_fds(conn, 1, 3)
        request = _recv_json(conn)
    except (ConnectionError, OSError, ValueError):
        conn.close()
        return
    if len(fds) != 3:  # not a launcher
        for fd in fds:
            os.close(fd)
        conn.close()
        return
    pid = os.fork()
    if pid == 0:
        conn.close()
        listener.close()
        for other in children.values():
            other.close()
        _child(fds, request, envs, log)
    for fd in fds:
        os.close(fd)
    children[pid] = conn
    _send_json(conn, {"pid": pid})


def _kill(pid: int) -> None:
    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def _reap(children: dict, log: str | None) -> None:
    while children:
        try:
            pid, status, usage = os.wait4(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return
        # the kernel's CPU time with that of the processes it waited for (its workers)
        _log(log, f"exit {pid} {usage.ru_utime + usage.ru_stime:.2f}")
        conn = children.pop(pid, None)
        if conn is not None:
            try:
                _send_json(conn, {"exitcode": os.waitstatus_to_exitcode(status)})
            except OSError:
                pass
            conn.close()


def write_kernel_spec(directory, sock_path, name: str = "python3") -> None:
    """Write ``directory/kernels/<name>/kernel.json``, a kernel spec whose kernels this server forks.

    With ``directory`` first on ``JUPYTER_PATH``, the spec ``python3`` (papermill's ``-k
    python3``, the notebooks' own) is this one: the executed notebooks keep their kernel name.
    """
    from ipykernel.kernelspec import get_kernel_dict

    spec_dir = os.path.join(os.fspath(directory), "kernels", name)
    os.makedirs(spec_dir, exist_ok=True)
    spec = get_kernel_dict()  # ipykernel's own spec, its command replaced
    spec["argv"] = [sys.executable, "-I", "-S", os.path.abspath(__file__), "launch", os.fspath(sock_path),
                    "-f", "{connection_file}"]
    spec["interrupt_mode"] = "signal"
    with open(os.path.join(spec_dir, "kernel.json"), "w") as f:
        json.dump(spec, f, indent=1)


def run(command: list[str], preload: list[str], calls: list[str], log: str | None) -> int:
    """Serve kernels while ``command`` runs (its ``JUPYTER_PATH`` led by the server's spec).

    Returns the command's exit status. The socket listens from the start, and the server is
    started when the first kernel is launched (a build with nothing to execute pays nothing);
    that kernel waits for the imports. If the server fails, its kernels start fresh (see
    :func:`launch`) and the failure is reported here.
    """
    import shutil
    import subprocess
    import tempfile

    # a short path: AF_UNIX allows 107 bytes, which a deep TMPDIR can exceed
    work = tempfile.mkdtemp(prefix="enrs-kernels-", dir="/tmp" if os.path.isdir("/tmp") else None)
    sock = os.path.join(work, "sock")
    write_kernel_spec(work, sock)
    env = dict(os.environ)
    env["JUPYTER_PATH"] = os.pathsep.join([work, *filter(None, [env.get("JUPYTER_PATH")])])
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)  # not inherited by the command
    listener.bind(sock)
    listener.listen(64)
    err_path = os.path.join(work, "server.err")
    server = None
    # close_fds=False: a sub-make keeps its jobserver's descriptors
    proc = subprocess.Popen(command, env=env, close_fds=False)
    try:
        while proc.poll() is None and server is None:
            if select.select([listener], [], [], 0.2)[0]:  # a launcher is waiting: start the server
                cmd = [sys.executable, os.path.abspath(__file__), "serve", f"fd:{listener.fileno()}",
                       "--preload", *preload, "--call", *calls, *(["--log", log] if log else [])]
                with open(err_path, "w") as err:
                    server = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=err,
                                              pass_fds=(listener.fileno(),))
                listener.close()  # the server's now: when it is gone, launchers find no server
        status = proc.wait()
        if server is not None and server.poll() not in (None, 0):
            with open(err_path) as f:
                print(f"kernel_zygote: the kernel server failed (its kernels started fresh):\n"
                      f"{f.read()[-2000:]}", file=sys.stderr, flush=True)
        return status
    finally:
        if proc.poll() is None:  # interrupted: the command goes first
            proc.terminate()
            proc.wait()
        listener.close()
        if server is not None:
            server.terminate()
            try:
                server.wait(timeout=30)
            except subprocess.TimeoutExpired:
                server.kill()
        shutil.rmtree(work, ignore_errors=True)


def _options(args: list[str], names: tuple[str, ...]) -> dict[str, list[str]]:
    opts: dict[str, list[str]] = {name: [] for name in names}
    key = None
    for arg in args:
        if arg in opts:
            key = arg
        elif key is None:
            raise SystemExit(f"kernel_zygote: unexpected argument {arg!r}")
        else:
            opts[key].append(arg)
    return opts


_USAGE = ("usage: kernel_zygote.py serve SOCKET [--preload M ...] [--call M:F ...] [--log FILE]"
          " | launch SOCKET -f CONNECTION_FILE"
          " | run [--log FILE] [--preload M ...] [--call M:F ...] -- COMMAND ...")


def main(argv: list[str]) -> int:
    """Command line: ``serve SOCKET ...``, ``launch SOCKET -f CONNECTION_FILE`` or ``run ... -- COMMAND``."""
    if len(argv) >= 2 and argv[0] == "launch":
        code = launch(argv[1], argv[2:])
        return 128 - code if code < 0 else code  # killed by signal N: 128 + N, as a shell says
    if len(argv) >= 2 and argv[0] == "serve":
        opts = _options(argv[2:], ("--preload", "--call", "--log"))
        serve(argv[1], opts["--preload"], opts["--call"], (opts["--log"] or [None])[-1])
        return 0
    if argv and argv[0] == "run" and "--" in argv and argv.index("--") < len(argv) - 1:
        cut = argv.index("--")
        opts = _options(argv[1:cut], ("--preload", "--call", "--log"))
        preload = opts["--preload"] or list(PRELOAD)
        calls = opts["--call"] or list(CALLS)
        code = run(argv[cut + 1:], preload, calls, (opts["--log"] or [None])[-1])
        return 128 - code if code < 0 else code
    raise SystemExit(_USAGE)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
