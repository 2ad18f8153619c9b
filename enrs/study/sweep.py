"""Papermill parameter sweeps: a grid in a YAML file, one notebook execution per point.

A sweep file names an experiment notebook, a grid of parameters (the Cartesian product of the
listed values) and fixed parameters::

    name: r_tuning
    notebook: notebooks/experiment.ipynb
    output_dir: data/sweeps/r_tuning        # relative to the sweep file's repository root
    fixed: {runs: 10, seed: 1991}
    grid:
      config: [48-ENRS-P, 69-NRS]
      pr_variance_ft2: [25, 50, 100, 200, 300]

Each point is executed by papermill with its parameters plus ``result_path``, the netCDF file
the notebook must write (atomically, with :func:`enrs.study.results.write_atomic` or equivalent).
The executed copy is kept beside it: ``<output_dir>/<point_id>/executed.ipynb`` and
``result.nc``. A point whose result file exists is finished and is not run again, so an
interrupted sweep resumes where it stopped. ``point_id`` is derived from the parameters and
the digest of the models and the notebook alone, so the numbers do not depend on the order in
which points run or on the number of workers, and a point made by older code is never reused.

Points run on a Dask cluster: the scheduler at ``address`` when given, else a
``LocalCluster`` of ``workers`` single-threaded processes.

Validation: every ``grid`` and ``fixed`` key must be a parameter of the notebook (an assignment
in its ``parameters`` cell; ``result_path`` is set by the sweep), and a grid list must not repeat
a value (2 and 2.0 are the same value), so no two points compute the same thing.

Quiet by design: a failing point is reported in one line at the end (its executed notebook is
kept as ``<point>/failed.ipynb``); the local cluster's worker logs are silenced below CRITICAL
and the kernel's "running over TCP without encryption" warning (ipykernel, one per point) and its
"KeyboardInterrupt caught" line (the SIGINT jupyter_client sends at every shutdown) are dropped
from the kernel's standard error; everything else it writes is kept. A scratch notebook
or temporary left by a killed worker is removed when the sweep next runs
(:func:`enrs.study.results.clean_stale_temporaries`).

From the command line (``enrs sweep FILE... [--address A] [--workers N]``, or
``python -m enrs.study.sweep`` with the same arguments) every file is run and then collected into
``<output_dir>/collected.nc``, written atomically (:func:`sweep_files`, :func:`main`).
"""

from __future__ import annotations

import argparse
import ast
import hashlib
import itertools
import json
import logging
import math
import os
import re
import sys
import tempfile
import threading
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import yaml

__all__ = [
    "SweepSpec",
    "load_sweep",
    "points",
    "point_id",
    "point_folder",
    "status",
    "shrink",
    "run_sweep",
    "run_sweeps",
    "collect",
    "collected_path",
    "write_collected",
    "sweep_files",
    "notebook_parameters",
    "SweepError",
    "KERNEL_START_ATTEMPTS",
    "kernel_died_at_start",
    "restarting_dead_kernels",
    "main",
]


class SweepError(RuntimeError):
    """Points of a sweep failed (one-line message; finished points are kept)."""

_KEYS = {"name", "notebook", "output_dir", "fixed", "grid"}


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep: notebook, output folder, fixed parameters and the grid.

    Parameters
    ----------
    name : str
    notebook : Path
        The experiment notebook (must have a ``parameters`` cell accepting ``result_path``).
    output_dir : Path
    fixed : tuple of (str, value)
    grid : tuple of (str, tuple of values)
    salt : str
        Digest of the experiment notebook and :data:`enrs.study.config.MODEL_VERSION`, part of every
        point's folder name: after a change of the models or the notebook, old points are not
        reused (they stay on disk, unused) and the sweep recomputes.
    """

    name: str
    notebook: Path
    output_dir: Path
    fixed: tuple
    grid: tuple
    salt: str = ""


def _scalar(value: Any, where: str) -> Any:
    if isinstance(value, bool) or isinstance(value, (int, float, str)) or value is None:
        return value
    raise ValueError(f"sweep {where}: value {value!r} is not a scalar (int, float, str, bool)")


def notebook_parameters(notebook: str | os.PathLike) -> set[str]:
    """Names assigned in the notebook's ``parameters`` cell (the ones papermill can set).

    Raises
    ------
    ValueError
        The notebook cannot be read or has no cell tagged ``parameters``.
    """
    import nbformat

    try:
        nb = nbformat.read(str(notebook), as_version=4)
    except Exception as exc:  # noqa: BLE001 - any unreadable notebook is one line
        raise ValueError(f"notebook {str(notebook)!r} cannot be read ({type(exc).__name__})") from None
    for cell in nb.cells:
        if cell.cell_type == "code" and "parameters" in cell.get("metadata", {}).get("tags", []):
            try:
                body = ast.parse(cell.source).body
            except SyntaxError:  # IPython syntax in the cell: the plain "name = ..." lines still count
                return set(re.findall(r"^([A-Za-z_]\w*)\s*(?::[^=]*)?=", cell.source, flags=re.M))
            names = set()
            for node in body:
                targets = node.targets if isinstance(node, ast.Assign) else (
                    [node.target] if isinstance(node, ast.AnnAssign) else [])
                names.update(t.id for t in targets if isinstance(t, ast.Name))
            return names
    raise ValueError(f"notebook {str(notebook)!r} has no cell tagged 'parameters'")


def _check_values(name: str, key: str, values: tuple) -> None:
    seen = []
    for v in values:
        # 2 and 2.0 are one point; True and 1 are not
        k = (isinstance(v, bool), v)
        if k in seen:
            raise ValueError(f"sweep {name!r}: grid[{key!r}] repeats the value {v!r} (each point once)")
        seen.append(k)


def _check_keys(name: str, notebook: Path, keys) -> None:
    params = notebook_parameters(notebook)
    if "result_path" not in params:
        raise ValueError(f"sweep {name!r}: notebook {notebook.name} has no parameter 'result_path'")
    for k in keys:
        if k == "result_path":
            raise ValueError(f"sweep {name!r}: 'result_path' is set by the sweep, not by the grid or fixed")
        if k not in params:
            known = ", ".join(sorted(params - {"result_path"}))
            raise ValueError(f"sweep {name!r}: {k!r} is not a parameter of {notebook.name} (it has {known})")


def load_sweep(path: str | os.PathLike, root: str | os.PathLike | None = None) -> SweepSpec:
    """Read and validate a sweep file.

    Parameters
    ----------
    path : path-like
        The YAML file.
    root : path-like, optional
        Folder against which ``notebook`` and ``output_dir`` are resolved; default the parent of
        the folder holding the sweep file (sweeps live in ``<repo>/sweeps/``).

    Raises
    ------
    ValueError
        With a one-line message naming the bad key or value.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"sweep file {str(path)!r} does not exist")
    try:
        raw = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise ValueError(f"sweep file {str(path)!r} is not valid YAML: {str(exc).splitlines()[0]}") from None
    if not isinstance(raw, dict):
        raise ValueError(f"sweep file {str(path)!r} must hold a mapping, got {type(raw).__name__}")
    unknown = set(raw) - _KEYS
    if unknown:
        raise ValueError(f"sweep file {str(path)!r}: unknown key(s) {sorted(unknown)}")
    missing = {"name", "notebook", "grid"} - set(raw)
    if missing:
        raise ValueError(f"sweep file {str(path)!r}: missing key(s) {sorted(missing)}")
    from enrs.study.config import plain_name

    plain_name(str(raw["name"]) if raw["name"] is not None else "", f"sweep file {str(path)!r}: name")
    root = Path(root) if root is not None else path.resolve().parent.parent
    notebook = (root / raw["notebook"]).resolve()
    if not notebook.is_file():
        raise ValueError(f"sweep {raw['name']!r}: notebook {raw['notebook']!r} does not exist")
    grid = raw["grid"]
    if not isinstance(grid, dict) or not grid:
        raise ValueError(f"sweep {raw['name']!r}: grid must be a non-empty mapping, got {grid!r}")
    grid_items = []
    for key, values in grid.items():
        if not isinstance(values, list) or not values:
            raise ValueError(f"sweep {raw['name']!r}: grid[{key!r}] must be a non-empty list, got {values!r}")
        vals = tuple(_scalar(v, f"grid[{key!r}]") for v in values)
        _check_values(str(raw["name"]), str(key), vals)
        grid_items.append((str(key), vals))
    fixed = raw.get("fixed") or {}
    if not isinstance(fixed, dict):
        raise ValueError(f"sweep {raw['name']!r}: fixed must be a mapping, got {fixed!r}")
    clash = set(fixed) & set(grid)
    if clash:
        raise ValueError(f"sweep {raw['name']!r}: parameter(s) {sorted(clash)} both fixed and in the grid")
    fixed_items = tuple((str(k), _scalar(v, f"fixed[{k!r}]")) for k, v in sorted(fixed.items()))
    _check_keys(str(raw["name"]), notebook, [k for k, _ in grid_items] + [k for k, _ in fixed_items])
    out = root / raw.get("output_dir", f"data/sweeps/{raw['name']}")
    from enrs.study.version import MODEL_VERSION

    salt = hashlib.sha256(notebook.read_bytes() + MODEL_VERSION.encode()).hexdigest()[:12]
    return SweepSpec(str(raw["name"]), notebook, out, fixed_items, tuple(grid_items), salt)


def point_id(params: dict, salt: str = "") -> str:
    """A short, order-independent identifier of a parameter point (and of ``salt``).

    Numbers are taken in one spelling (25 and 25.0 are the same point).
    """
    from enrs.study.config import canonical_numbers

    text = json.dumps(canonical_numbers(params), sort_keys=True, separators=(",", ":")) + salt
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def point_folder(spec: SweepSpec, params: dict) -> Path:
    """The folder of one point: ``<output_dir>/<point_id(params, spec.salt)>``."""
    return spec.output_dir / point_id(params, spec.salt)


def points(spec: SweepSpec) -> list[dict]:
    """Every point of the grid (fixed parameters included), in a stable order."""
    keys = [k for k, _ in spec.grid]
    out = []
    for combo in itertools.product(*[v for _, v in spec.grid]):
        p = dict(spec.fixed)
        p.update(zip(keys, combo, strict=False))
        out.append(p)
    return out


#: Kernel chatter dropped from a point's standard error: the warning ipykernel logs at every start
#: when it listens on TCP (papermill's default), and the error it logs when jupyter_client's own
#: shutdown sends it SIGINT (always, before the shutdown request) while it is still handling a message.
_KERNEL_CHATTER = (b"Kernel is running over TCP without encryption", b"KeyboardInterrupt caught in kernel")


class _DropStderrLines:
    """Pass file descriptor 2 (inherited by the kernel papermill starts) through a filter thread.

    Lines containing one of ``needles`` are dropped; everything else reaches the original standard error.
    """

    def __init__(self, needles: tuple[bytes, ...]):
        self.needles = needles

    def __enter__(self):
        sys.stderr.flush()
        self._saved = os.dup(2)
        r, w = os.pipe()
        os.dup2(w, 2)
        os.close(w)
        self._thread = threading.Thread(target=self._pump, args=(r,), daemon=True)
        self._thread.start()
        return self

    def _pump(self, r: int) -> None:
        with os.fdopen(r, "rb") as f:
            for line in f:
                if not any(n in line for n in self.needles):
                    os.write(self._saved, line)

    def __exit__(self, *exc):
        sys.stderr.flush()
        os.dup2(self._saved, 2)  # closes our write end; the pump ends when the kernel's copy closes too
        self._thread.join(timeout=10.0)
        if not self._thread.is_alive():
            os.close(self._saved)


#: Attempts at starting a point's kernel. jupyter_client picks the kernel's TCP ports free in the
#: launching process and the kernel binds them a moment later, so another kernel starting at the
#: same moment can take one first: the kernel dies with "Address already in use" before its first
#: reply (seen once in a test run with a book build beside it). None of the point's cells has run
#: then, so the point is started again; any other error is the point's own and is not retried.
KERNEL_START_ATTEMPTS = 3


def kernel_died_at_start(exc: BaseException) -> bool:
    """Whether ``exc`` is jupyter_client's "kernel died before replying to kernel_info"."""
    return isinstance(exc, RuntimeError) and "Kernel died before replying to kernel_info" in str(exc)


def restarting_dead_kernels(run):
    """``run()`` (a notebook's execution), run again when its kernel dies before its first reply
    (:func:`kernel_died_at_start`), up to :data:`KERNEL_START_ATTEMPTS` times in all; any other
    error is raised at once. Returns what ``run()`` returns."""
    for attempt in range(1, KERNEL_START_ATTEMPTS + 1):
        try:
            return run()
        except RuntimeError as exc:
            if attempt == KERNEL_START_ATTEMPTS or not kernel_died_at_start(exc):
                raise


def _execute_point(notebook: str, folder: str, params: dict, kernel: str) -> str:
    """Execute one point (in a worker); returns the result path. Atomic per file.

    A kernel that dies before its first reply is started again (:func:`restarting_dead_kernels`).
    """
    import papermill as pm

    from enrs.study.results import temporary_prefix

    folder_p = Path(folder)
    folder_p.mkdir(parents=True, exist_ok=True)
    result = folder_p / "result.nc"
    if result.exists():
        return str(result)
    # the scratch name carries host and pid, so one left by a killed worker is recognised as stale
    fd, tmp = tempfile.mkstemp(prefix=temporary_prefix("scratch"), suffix=".ipynb", dir=folder_p)
    os.close(fd)
    try:
        with _DropStderrLines(_KERNEL_CHATTER):
            restarting_dead_kernels(lambda: pm.execute_notebook(
                notebook,
                tmp,
                parameters={**params, "result_path": str(result)},
                kernel_name=kernel,
                progress_bar=False,
                cwd=str(Path(notebook).parent),
            ))
        os.replace(tmp, folder_p / "executed.ipynb")
    finally:
        if os.path.exists(tmp):
            os.replace(tmp, folder_p / "failed.ipynb")
        for name in ("executed.ipynb", "failed.ipynb"):  # mkstemp made it 0600; ordinary permissions
            f = folder_p / name
            if f.exists() and (f.stat().st_mode & 0o777) == 0o600:
                umask = os.umask(0)
                os.umask(umask)
                os.chmod(f, 0o666 & ~umask)
    if not result.exists():
        raise RuntimeError(f"point {folder_p.name}: notebook finished without writing {result}")
    (folder_p / "params.json").write_text(json.dumps(params, sort_keys=True, indent=1))
    return str(result)


def run_sweep(
    spec: SweepSpec,
    address: str | None = None,
    workers: int = 2,
    kernel: str = "python3",
) -> list[Path]:
    """Run every unfinished point of ``spec``; return the result files of all points.

    Parameters
    ----------
    spec : SweepSpec
    address : str, optional
        A Dask scheduler address; default: a LocalCluster of ``workers`` processes.
    workers : int
        Local worker processes (ignored with ``address``); must be >= 1.
    kernel : str
        Jupyter kernel for papermill.
    """
    return run_sweeps([spec], address=address, workers=workers, kernel=kernel)[0]


class _StderrTo:
    """Send file descriptor 2 (inherited by the cluster's worker and kernel processes) to a file."""

    def __init__(self, path):
        self.path = path

    def __enter__(self):
        if self.path is None:
            return self
        sys.stderr.flush()
        self._saved = os.dup(2)
        Path(self.path).parent.mkdir(parents=True, exist_ok=True)
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        os.dup2(self._fd, 2)
        return self

    def __exit__(self, *exc):
        if self.path is not None:
            sys.stderr.flush()
            os.dup2(self._saved, 2)
            os.close(self._saved)
            os.close(self._fd)


def run_sweeps(
    specs,
    address: str | None = None,
    workers: int = 2,
    kernel: str = "python3",
    log: str | os.PathLike | None = None,
) -> list[list[Path]]:
    """Run the unfinished points of several sweeps on one cluster (see :func:`run_sweep`).

    Returns the result files of each sweep, in the order of ``specs``. Every point is waited
    for, so one failure does not cancel the others; failures are reported together at the end.
    ``log``: a file that receives the standard error of the local cluster's processes (their
    kernels' chatter) instead of the caller's; failures are still raised here.
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers!r}")
    todo, results = _plan(specs)
    if todo:
        from dask.distributed import Client, LocalCluster, wait

        with _StderrTo(log):
            failed = _run_on_cluster(todo, address, workers, kernel, Client, LocalCluster, wait)
        if failed:
            name, folder, exc = failed[0]
            raise SweepError(
                f"sweep {name!r}: {len(failed)} of {len(todo)} point(s) failed (first: {Path(folder).name}: "
                f"{_last_line(exc)}; see {Path(folder) / 'failed.ipynb'}); finished points are kept, "
                "re-run to resume"
            )
    return results


_ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")


def _last_line(exc: BaseException) -> str:
    """The last line of an exception's text (papermill's error ends with "Name: value"), colourless."""
    text = _ANSI.sub("", str(exc)).strip()
    return text.splitlines()[-1].strip() if text else type(exc).__name__


def _plan(specs) -> tuple[list, list[list[Path]]]:
    """The unfinished points to run, as (sweep, notebook, folder, params), and each sweep's results.

    Sweeps sharing an output folder share their common points: each is queued once.
    """
    from enrs.study.results import clean_stale_temporaries

    todo = []
    results = []
    queued = set()
    for spec in specs:
        res = []
        clean_stale_temporaries(spec.output_dir)  # collected.nc's temporary
        for p in points(spec):
            folder = point_folder(spec, p)
            # scratch notebooks and result temporaries of a killed worker (tmp*.ipynb: older code)
            clean_stale_temporaries(folder, patterns=("*.tmp", ".scratch~*.ipynb", "tmp*.ipynb"))
            res.append(folder / "result.nc")
            if not (folder / "result.nc").exists() and folder.resolve() not in queued:
                queued.add(folder.resolve())
                todo.append((spec.name, str(spec.notebook), str(folder), p))
        results.append(res)
    return todo, results


def _run_on_cluster(todo, address, workers, kernel, Client, LocalCluster, wait) -> list:
    """Submit the points, wait for all; return the failures as (sweep, point id, exception)."""
    if address:
        client = Client(address)
        cluster = None
    else:
        cluster = LocalCluster(
            n_workers=min(workers, len(todo)),
            threads_per_worker=1,
            processes=True,
            dashboard_address=":0",
            # a failing point is reported once, in one line, by run_sweeps; not as worker log tracebacks
            silence_logs=logging.CRITICAL,
        )
        client = Client(cluster)
    try:
        futures = [client.submit(_execute_point, nb, f, p, kernel, pure=False) for _, nb, f, p in todo]
        # wait for every point, so one failure does not cancel the others' work
        wait(futures)
        return [
            (name, f, fut.exception())
            for (name, _, f, _), fut in zip(todo, futures, strict=False)
            if fut.status == "error"
        ]
    finally:
        if cluster is not None:
            cluster.close()  # workers first, so none logs a lost heartbeat to a closed client
        client.close()


def collect(spec: SweepSpec):
    """Concatenate the finished points' results into one xarray Dataset along ``point``.

    Each grid parameter becomes a coordinate on ``point``; unfinished points are left out.
    """
    import xarray as xr

    sets = []
    for p in points(spec):
        f = point_folder(spec, p) / "result.nc"
        if f.exists():
            with xr.open_dataset(f) as ds:
                ds = ds.load()
            coords = {k: ("point", [p[k]]) for k, _ in spec.grid}
            sets.append(ds.expand_dims("point").assign_coords(point=[point_id(p, spec.salt)], **coords))
    if not sets:
        raise ValueError(f"sweep {spec.name!r}: no finished point under {spec.output_dir}")
    return xr.concat(sets, dim="point", combine_attrs="drop_conflicts")


def status(spec: SweepSpec) -> tuple[int, int]:
    """(finished, total) points of ``spec``."""
    pts = points(spec)
    done = sum((point_folder(spec, p) / "result.nc").exists() for p in pts)
    return done, len(pts)


def shrink(
    spec: SweepSpec, output_dir: str | os.PathLike, fixed: dict | None = None, grid: dict | None = None
) -> SweepSpec:
    """A smaller copy of ``spec`` (for tests and the book's small build).

    Parameters
    ----------
    spec : SweepSpec
    output_dir : path-like
        Where the copy's points go (never the real sweep's folder).
    fixed : dict, optional
        Fixed parameters to set or replace.
    grid : dict, optional
        Grid entries (name -> list of values) to replace; other entries are kept.

    Raises
    ------
    ValueError
        If ``grid`` names a parameter the sweep's grid does not have, or a value list is empty.
    """
    g = dict(spec.grid)
    for k, v in (grid or {}).items():
        if k not in g:
            raise ValueError(f"sweep {spec.name!r}: grid has no parameter {k!r} (has {sorted(g)})")
        if not isinstance(v, (list, tuple)) or not v:
            raise ValueError(f"sweep {spec.name!r}: grid[{k!r}] must be a non-empty list, got {v!r}")
        g[k] = tuple(_scalar(x, f"grid[{k!r}]") for x in v)
        _check_values(spec.name, k, g[k])
    f = dict(spec.fixed)
    for k, v in (fixed or {}).items():
        if k in g:
            raise ValueError(f"sweep {spec.name!r}: parameter {k!r} is in the grid, not fixed")
        f[k] = _scalar(v, f"fixed[{k!r}]")
    _check_keys(spec.name, spec.notebook, list(f))
    return replace(
        spec,
        output_dir=Path(output_dir),
        fixed=tuple(sorted(f.items())),
        grid=tuple((k, g[k]) for k, _ in spec.grid),
    )


def collected_path(spec: SweepSpec) -> Path:
    """``<output_dir>/collected.nc``: where :func:`write_collected` puts the collected Dataset."""
    return spec.output_dir / "collected.nc"


def _netcdf_safe(ds):
    """Replace None in object coordinates (a grid value ``null``) so netCDF can store them."""
    for name in list(ds.coords):
        v = ds[name].values
        if v.dtype == object:
            vals = list(v)
            numeric = all(
                x is None or (isinstance(x, (int, float)) and not isinstance(x, bool)) for x in vals
            )
            if numeric:
                new = [math.nan if x is None else float(x) for x in vals]
            else:
                new = ["None" if x is None else str(x) for x in vals]
            ds = ds.assign_coords({name: (ds[name].dims, new)})
    return ds


def write_collected(spec: SweepSpec) -> Path:
    """Collect ``spec``'s finished points and write them atomically to :func:`collected_path`."""
    from enrs.study.results import write_atomic

    return write_atomic(_netcdf_safe(collect(spec)), collected_path(spec))


def sweep_files(files, address: str | None = None, workers: int = 2, out=None) -> list[Path]:
    """Run each sweep file, then collect it into ``<output_dir>/collected.nc``.

    Parameters
    ----------
    files : sequence of path-like
        Sweep YAML files (all are validated before any point runs).
    address : str, optional
        Dask scheduler address; default a LocalCluster of ``workers`` processes.
    workers : int
    out : file, optional
        Where to print one line per sweep (default stdout).

    Returns
    -------
    list of Path
        The collected files.

    Raises
    ------
    ValueError
        A bad sweep file (named).
    SweepError
        When points failed (one line; finished points are kept).
    """
    out = sys.stdout if out is None else out
    if isinstance(files, (str, os.PathLike)):
        files = [files]
    if not files:
        raise ValueError("no sweep file given")
    specs = [load_sweep(f) for f in files]
    written = []
    for spec in specs:  # one after the other, so a finished sweep is collected before the next runs
        run_sweep(spec, address=address, workers=workers)
        path = write_collected(spec)
        done, total = status(spec)
        print(f"{spec.name}: {done}/{total} points -> {path}", file=out)
        written.append(path)
    return written


def main(argv=None) -> int:
    """``python -m enrs.study.sweep FILE... [--address A] [--workers N]``; returns the exit status."""
    ap = argparse.ArgumentParser(prog="enrs sweep", description="Run papermill sweeps and collect them.")
    ap.add_argument("files", nargs="+", help="sweep YAML file(s), e.g. sweeps/r_tuning.yaml")
    ap.add_argument("--address", help="Dask scheduler address (default: a local cluster)")
    ap.add_argument("--workers", type=int, default=2, help="local worker processes (default 2)")
    args = ap.parse_args(argv)
    try:
        sweep_files(args.files, address=args.address, workers=args.workers)
    except ValueError as exc:
        print(f"enrs sweep: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    except RuntimeError as exc:  # SweepError: points failed
        print(f"enrs sweep: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
