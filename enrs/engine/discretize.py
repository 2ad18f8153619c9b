"""Discretization of continuous error models: Phi and Q_d over a step.

For dx/dt = F x + w, E[w w^T] = Qc delta(t - s), over a step dt with F and Qc
held constant (thesis eq. 2.18-2.19; Maybeck vol. 1, sec. 4.9):

    Phi = expm(F dt),   Qd = int_0^dt Phi(s) Qc Phi(s)^T ds,

computed with van Loan's method (van Loan, IEEE TAC 23(3), 1978). A diagonal
(first-order Markov / random-constant / random-walk) block is discretized in
closed form: Phi = exp(-beta dt), Qd = q (1 - exp(-2 beta dt)) / (2 beta), which
keeps a Markov state's stationary variance q / (2 beta) independent of dt.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import weakref
from collections import OrderedDict
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from scipy.linalg import expm

from enrs.engine.threads import blas_threads as _blas_threads

__all__ = ["van_loan", "discretize_diagonal", "discretize"]


def van_loan(F: np.ndarray, Qc: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Phi and Qd for constant ``F``, ``Qc`` over ``dt`` seconds (van Loan 1978).

    Parameters
    ----------
    F, Qc : ndarray (n, n)
    dt : float
        Step in seconds (must be positive).

    Returns
    -------
    Phi, Qd : ndarray (n, n)
    """
    if not dt > 0:
        raise ValueError(f"discretization step must be positive, got {dt!r}")
    n = F.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -F
    M[:n, n:] = Qc
    M[n:, n:] = F.T
    E = expm(M * dt)
    Phi = E[n:, n:].T
    Qd = Phi @ E[:n, n:]
    return Phi, 0.5 * (Qd + Qd.T)


def discretize_diagonal(beta: np.ndarray, q: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact Phi and Qd diagonals for uncoupled states dx/dt = -beta x + w, E[w^2] = q.

    ``beta = 0`` gives a random constant (q = 0) or a random walk (Qd = q dt).
    """
    beta = np.asarray(beta, dtype=float)
    q = np.asarray(q, dtype=float)
    phi = np.exp(-beta * dt)
    with np.errstate(divide="ignore", invalid="ignore"):
        qd = np.where(
            beta > 0, q * -np.expm1(-2.0 * beta * dt) / (2.0 * np.where(beta > 0, beta, 1.0)), q * dt
        )
    return phi, qd


def discretize(F: np.ndarray, Qc: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Phi and Qd, in closed form when ``F`` and ``Qc`` are diagonal, else by van Loan."""
    off = F - np.diag(np.diag(F))
    offq = Qc - np.diag(np.diag(Qc))
    if not off.any() and not offq.any():
        phi, qd = discretize_diagonal(-np.diag(F), np.diag(Qc), dt)
        return np.diag(phi), np.diag(qd)
    return van_loan(F, Qc, dt)


# ---------------------------------------------------------------------------
# Along a trajectory: Phi_k, Qd_k for every propagation step (added for the LN-93 model)
# ---------------------------------------------------------------------------

__all__ += ["van_loan_batch", "step_indices", "discretize_along", "clear_cache", "set_disk_cache",
            "disk_cache", "cached_array", "cached_prefix"]

#: In-memory cache: key -> (model, Phi, Qd), least recently used first, within a byte budget
#: ((Phi, Qd) of the 41-state INS over 2 h at 2 s is 97 MB, of the 93-state 500 MB).
_CACHE: OrderedDict = OrderedDict()
_CACHE_BYTES = 2_000_000_000
_DISK: dict = {"dir": None, "salt": None, "chosen": False}
_TRAJ_DIGEST: dict = {}


def set_disk_cache(directory, salt: str | None, *, default: bool = False) -> None:
    """Keep discretizations on disk under ``directory``, keyed by ``salt`` and their inputs.

    ``salt`` must change whenever the code or data that computes a model's F and Qc changes
    (the study layer passes the digest of the result-computing code,
    ``enrs.study.version.MODEL_VERSION``); the rest of the key comes from the inputs
    themselves: the model's ``cache_key()``, the trajectory's arrays, the step, the hold and
    this module's source. ``directory=None`` turns the disk cache off (the default). Files are
    written atomically, read memory-mapped (read-only, shared by forked workers).

    ``default=True`` sets it only if no call without it has chosen already: the study layer
    switches the cache on that way (``enrs.study.problem.build_problem``), so a caller's own
    choice (a benchmark's directory, or off) is never overridden.
    """
    if default and _DISK["chosen"]:
        return
    _DISK["chosen"] = _DISK["chosen"] or not default
    _DISK["dir"] = None if directory is None else Path(directory)
    _DISK["salt"] = None if directory is None else str(salt)


def disk_cache() -> tuple[Path | None, str | None]:
    """The disk cache directory and salt of :func:`set_disk_cache` (None, None when off)."""
    return _DISK["dir"], _DISK["salt"]


def _traj_digest(traj) -> str:
    """Digest of every array of a trajectory (computed once per object)."""
    hit = _TRAJ_DIGEST.get(id(traj))
    if hit is not None and hit[0]() is traj:
        return hit[1]
    h = hashlib.sha256()
    fields = vars(traj) if hasattr(traj, "__dict__") else {}
    for name in sorted(fields):
        v = fields[name]
        if isinstance(v, np.ndarray):
            h.update(name.encode())
            h.update(str(v.dtype).encode() + str(v.shape).encode())
            h.update(np.ascontiguousarray(v).tobytes())
        elif isinstance(v, (str, int, float)):
            h.update(f"{name}={v!r}".encode())
    digest = h.hexdigest()
    try:
        _TRAJ_DIGEST[id(traj)] = (weakref.ref(traj), digest)
    except TypeError:  # not weak-referenceable: no memo
        pass
    return digest


def _disk_key(key) -> str | None:
    """The file-name key of an in-memory key (None when the disk cache is off)."""
    directory, salt = _DISK["dir"], _DISK["salt"]
    if directory is None or key[0][0] == "id":
        return None
    h = hashlib.sha256()
    h.update(salt.encode())
    h.update(Path(__file__).read_bytes())
    h.update(repr(key).encode())
    return h.hexdigest()[:32]


@contextlib.contextmanager
def _computing(base: Path, name: str):
    """Hold an exclusive advisory lock (fcntl) on ``<base>/.<name>.lock`` while the block runs.

    Processes side by side (the book's notebooks and sweep points, their workers) often need the
    same stack at the same moment: the first computes it, the others wait and then read its
    files instead of computing it again (a fresh book build computed 35 s of its 132 s of
    discretizations twice or four times). Without fcntl, or where the lock file cannot be made
    (a read-only cache), the block runs unlocked: the lock only saves work, the files are written
    atomically either way. No computation under such a lock takes another (each computes its arrays
    from the model and the trajectory), so waiting processes cannot deadlock.
    """
    try:
        import fcntl

        base.mkdir(parents=True, exist_ok=True)
        fh = open(base / f".{name}.lock", "a")
    except (ImportError, OSError):
        yield
        return
    try:
        fcntl.flock(fh, fcntl.LOCK_EX)
        yield
    finally:
        with contextlib.suppress(OSError):
            fcntl.flock(fh, fcntl.LOCK_UN)  # released even if a forked worker still holds the file
        fh.close()


def cached_array(name: str, key: str | None, compute, parts: Sequence[str] = ("phi", "qd", "sqrt")):
    """``compute()`` (a dict of arrays), kept on disk as ``<dir>/<key>/<name>.<part>.npy`` when ``key``.

    ``parts``: the names the dict's arrays may have. Returns the dict with read-only arrays
    (memory-mapped when read from disk). A process that finds another computing the same
    arrays waits for it and reads them (:func:`_computing`).
    """
    directory = _DISK["dir"]
    if key is None or directory is None:
        return compute()
    base = directory / key
    files = {n: base / f"{name}.{n}.npy" for n in parts}
    done = base / f"{name}.done"

    def stored():
        if done.exists():
            try:
                return {n: np.load(f, mmap_mode="r") for n, f in files.items() if f.exists()}
            except (OSError, ValueError):
                pass  # unreadable: recompute
        return None

    return _load_or_compute(base, name, files, stored, compute)


def cached_prefix(name: str, key: str | None, need: int, compute, have=None):
    """A stack of steps whose first ``need`` are wanted, kept on disk (as :func:`cached_array`)
    with as many leading steps as were ever computed.

    ``compute(prefix)`` returns the arrays of steps [0, need) given ``prefix`` (arrays of a
    computed leading part, or None). ``have``: such a prefix already in memory. A stored prefix
    shorter than ``need`` is extended and replaced (atomically); a longer one is returned whole.
    """
    directory = _DISK["dir"]
    if key is None or directory is None:
        return compute(have)
    base = directory / key
    files = {n: base / f"{name}.{n}.npy" for n in ("phi", "qd")}
    done = base / f"{name}.done"

    def stored():
        """The stored stack if it covers ``need`` (else None, ``have`` the longest prefix known)."""
        nonlocal have
        if done.exists():
            try:
                st = {n: np.load(f, mmap_mode="r") for n, f in files.items()}
                if len(st["phi"]) != len(st["qd"]):  # read between another writer's two files
                    raise ValueError("phi and qd of different lengths")
                if len(st["phi"]) >= need:
                    return st
                if have is None or len(st["phi"]) > len(have["phi"]):
                    have = st
            except (OSError, ValueError):
                pass  # unreadable: recompute
        return None

    return _load_or_compute(base, name, files, stored, lambda: compute(have))


def _load_or_compute(base: Path, name: str, files: dict, stored, compute):
    """``stored()``, or else ``compute()`` written to ``files``: under :func:`_computing`'s lock,
    after a second look (another process may have written the files while this one waited)."""
    out = stored()
    if out is not None:
        return out
    with _computing(base, name):
        out = stored()
        if out is not None:
            return out
        out = compute()
        _store(base, name, files, out)
    return out


def _store(base: Path, name: str, files: dict, out: dict) -> None:
    """Write ``out``'s arrays to ``files`` (each atomically), then mark ``name`` done."""
    try:
        base.mkdir(parents=True, exist_ok=True)
        for n, a in out.items():
            tmp = base / f".{name}.{n}.{os.getpid()}.tmp.npy"
            np.save(tmp, np.asarray(a))
            os.replace(tmp, files[n])
        (base / f"{name}.done").touch()
    except OSError:
        pass  # a read-only or full disk only costs the cache


def van_loan_batch(F: np.ndarray, Qc: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`van_loan` for a stack of (F, Qc) pairs, shape (K, n, n) each."""
    if not dt > 0:
        raise ValueError(f"discretization step must be positive, got {dt!r}")
    K, n, _ = F.shape
    M = np.zeros((K, 2 * n, 2 * n))
    M[:, :n, :n] = -F * dt
    M[:, :n, n:] = Qc * dt
    M[:, n:, n:] = np.swapaxes(F, 1, 2) * dt
    E = expm(M)
    Phi = np.swapaxes(E[:, n:, n:], 1, 2)
    Qd = Phi @ E[:, :n, n:]
    return Phi, 0.5 * (Qd + np.swapaxes(Qd, 1, 2))


def step_indices(traj, dt_step: float) -> np.ndarray:
    """Trajectory samples at the start of each propagation step of ``dt_step`` seconds.

    ``dt_step`` must be a positive multiple of the trajectory step ``traj.dt``; step j
    runs from ``traj.t[ks[j]]`` to ``traj.t[ks[j]] + dt_step`` with F and Qc held at
    their values at ``ks[j]`` (zero-order hold, thesis eq. 2.18).
    """
    t = np.asarray(traj.t, dtype=float)
    dt = float(getattr(traj, "dt", t[1] - t[0]))
    ratio = dt_step / dt
    stride = int(round(ratio))
    if not dt_step > 0 or stride < 1 or abs(ratio - stride) > 1e-9 * max(1.0, ratio):
        raise ValueError(f"propagation step {dt_step!r} s is not a positive multiple of the trajectory "
                         f"step {dt!r} s")
    return np.arange(0, len(t) - stride, stride, dtype=int)


def _histories(model, traj, ks):
    if hasattr(model, "blocks") and hasattr(model, "block_slices") and not hasattr(model, "F_history"):
        # block-diagonal composite: assemble each block's (vectorized) history
        n = len(model.states)
        F = np.zeros((len(ks), n, n))
        Q = np.zeros((len(ks), n, n))
        for blk, sl in zip(model.blocks, model.block_slices(), strict=True):
            Fb, Qb = _histories(blk, traj, ks)
            F[:, sl, sl] = Fb
            Q[:, sl, sl] = Qb
        return F, Q
    if hasattr(model, "F_history"):
        F = np.asarray(model.F_history(traj, ks), dtype=float)
    else:
        F = np.stack([np.asarray(model.F(traj, int(k)), dtype=float) for k in ks])
    if getattr(model, "time_invariant", False) or not hasattr(model, "Qc_history"):
        Q0 = np.asarray(model.Qc(traj, int(ks[0])), dtype=float)
        same = getattr(model, "time_invariant", False) or all(
            np.array_equal(np.asarray(model.Qc(traj, int(k))), Q0) for k in ks[:: max(1, len(ks) // 8)])
        Q = np.broadcast_to(Q0, F.shape) if same else np.stack(
            [np.asarray(model.Qc(traj, int(k)), dtype=float) for k in ks])
    else:
        Q = np.asarray(model.Qc_history(traj, ks), dtype=float)
    return F, Q


def _discretize_chunk(F: np.ndarray, Q: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact Phi, Qd for a stack of (F, Qc), exploiting uncoupled (diagonal) states.

    A state is *diagonal* when its F row has only the diagonal entry (constant over the
    stack) and its noise is uncorrelated with every other state: dx/dt = -beta x + w.
    Such states are discretized in closed form; the remaining *core* states G see them
    only as inputs, so Phi_GD comes from one small augmented exponential per distinct
    beta, and Qd is van Loan's integral on the core plus the noisy diagonal states
    (noise-free diagonal states receive no noise and have zero rows in Qd).
    """
    K, n, _ = F.shape
    eye = np.eye(n, dtype=bool)
    offF = np.any(F[:, ~eye].reshape(K, n, n - 1) != 0, axis=(0, 2))  # row has off-diagonal terms
    diag = np.diagonal(F, axis1=1, axis2=2)
    const = np.all(diag == diag[:1], axis=0)
    qoff = np.any(np.where(eye, 0.0, Q) != 0, axis=(0, 2)) | np.any(np.where(eye, 0.0, Q) != 0, axis=(0, 1))
    d_mask = ~offF & const & ~qoff
    D = np.flatnonzero(d_mask)
    G = np.flatnonzero(~d_mask)
    if len(D) == 0:
        return van_loan_batch(F, np.ascontiguousarray(Q), dt)
    Phi = np.zeros((K, n, n))
    Qd = np.zeros((K, n, n))
    beta = -diag[0, D]
    qD = np.diagonal(Q, axis1=1, axis2=2)[:, D]
    phi_d, qd_d = discretize_diagonal(beta[None, :], qD, dt)
    Phi[:, D, D] = np.broadcast_to(phi_d, (K, len(D)))
    Qd[:, D, D] = qd_d
    if len(G) == 0:
        return Phi, Qd
    g = len(G)
    A = F[:, G[:, None], G[None, :]]
    B = F[:, G[:, None], D[None, :]]
    for b in np.unique(beta):
        cols = np.flatnonzero(beta == b)
        if not np.any(B[:, :, cols]):
            continue
        M = np.zeros((K, 2 * g, 2 * g))
        M[:, :g, :g] = A * dt
        M[:, :g, g:] = np.eye(g) * dt
        M[:, g:, g:] = -b * dt * np.eye(g)
        E = expm(M)
        # top-right block: int_0^dt exp(A (dt - s)) exp(-b s) ds
        Phi[:, G[:, None], D[cols][None, :]] = E[:, :g, g:] @ B[:, :, cols]
    # the core and the noisy diagonal states: van Loan (gives Phi_GG too)
    noisy = D[np.any(qD != 0, axis=0)]
    S = np.concatenate([G, noisy])
    QS = np.ascontiguousarray(Q[:, S[:, None], S[None, :]])
    Phi_S, Qd_S = van_loan_batch(F[:, S[:, None], S[None, :]], QS, dt)
    gi = np.arange(g)
    Phi[:, G[:, None], G[None, :]] = Phi_S[:, gi[:, None], gi[None, :]]
    if len(noisy):
        ni = np.arange(g, len(S))
        Phi[:, G[:, None], noisy[None, :]] = Phi_S[:, gi[:, None], ni[None, :]]
    Qd[:, S[:, None], S[None, :]] = Qd_S
    return Phi, Qd


def _step_means(model, traj, ks, stride):
    """F and Qc averaged over each step (trapezoid over the trajectory samples it spans)."""
    if stride == 1:
        F0, Q0 = _histories(model, traj, ks)
        F1, Q1 = _histories(model, traj, ks + 1)
        return 0.5 * (F0 + F1), 0.5 * (Q0 + Q1)
    samples = (ks[:, None] + np.arange(stride + 1)[None, :]).ravel()
    F, Q = _histories(model, traj, samples)
    w = np.ones(stride + 1)
    w[[0, -1]] = 0.5
    w /= w.sum()
    n = F.shape[-1]
    Fm = np.einsum("s,ksij->kij", w, F.reshape(len(ks), stride + 1, n, n))
    Qm = np.einsum("s,ksij->kij", w, np.broadcast_to(Q, F.shape).reshape(len(ks), stride + 1, n, n))
    return Fm, Qm


def discretize_along(model, traj, dt_step: float, *, cache: bool = True, chunk: int = 512,
                     hold: str = "mean", blas_threads: int | None = 1, workers: int = 1,
                     steps: int | None = None):
    """Phi and Qd of ``model`` for every ``dt_step`` propagation step along ``traj``.

    Computed once per (model, trajectory, step) and cached (read-only arrays), so every
    Monte Carlo run reuses them. Exact for constant F, Qc over each step: closed form for
    uncoupled Markov/bias/random-walk states, van Loan (1978) for the coupled block.
    Over a step F is held at its trapezoidal mean over the trajectory samples the step
    spans (``hold="mean"``, the first Magnus term: a manoeuvre shorter than the step is
    neither missed nor stretched over the whole step) or at its value at the start
    (``hold="start"``).

    Parameters
    ----------
    model : ErrorModel
        Uses ``F_history(traj, ks)`` when the model has it (else ``F(traj, k)`` per step),
        ``Qc`` and, for the cache key, ``cache_key()`` when available.
    traj : Trajectory
        Needs ``t`` (uniform, step ``dt``) and whatever the model reads.
    dt_step : float
        Propagation step, s; a multiple of ``traj.dt`` (see :func:`step_indices`).
    cache : bool
        Reuse/keep the result in a small module cache.
    chunk : int
        Steps processed at once (bounds the working memory).
    hold : {"mean", "start"}
        How F and Qc are held constant over a step (see above).
    blas_threads : int or None
        OpenBLAS threads while computing (restored afterwards); ``None`` leaves them alone.
    workers : int
        Forked processes sharing the chunks (the numbers do not depend on it).
    steps : int, optional
        Only the first ``steps`` steps are needed (None: all). The leading chunks that hold them
        are computed, and the cache keeps that prefix: a later call that needs more computes only
        the chunks after it. A chunk's numbers are its own, so a prefix extended is the
        whole computed at once, to the bit; a 10-minute run no longer pays for 2 hours.

    Notes
    -----
    Cached in memory (least recently used dropped beyond 2 GB) and, after
    :func:`set_disk_cache`, on disk.

    Returns
    -------
    Phi, Qd : ndarray (L, n, n)
        Transition and discrete noise of step j, from ``traj.t[ks[j]]`` over ``dt_step``,
        with ``ks = step_indices(traj, dt_step)``: every step (L = K = len(ks)), or with
        ``steps`` at least the first ``steps`` (L a multiple of the chunk, or K).
    """
    if hold not in ("mean", "start"):
        raise ValueError(f"hold must be 'mean' or 'start', got {hold!r}")
    ks = step_indices(traj, dt_step)
    stride = int(round(dt_step / float(getattr(traj, "dt", traj.t[1] - traj.t[0]))))
    if steps is not None and (isinstance(steps, bool) or int(steps) != steps or steps < 0):
        raise ValueError(f"steps must be a non-negative integer or None, got {steps!r}")
    if hold == "mean":  # bound the samples held at once to about 4 * chunk
        chunk = max(1, min(chunk, (4 * chunk) // (stride + 1)))
    K = len(ks)
    need = K if steps is None else min(K, -(-int(steps) // chunk) * chunk)  # whole chunks
    mkey = model.cache_key() if hasattr(model, "cache_key") else ("id", id(model))
    t = np.asarray(traj.t)
    # the chunk is in the key: a prefix extends only along the same chunk boundaries
    key = (mkey, getattr(traj, "name", ""), len(t), float(t[0]), float(t[-1]), float(dt_step), hold, chunk)
    have = None
    if cache and key in _CACHE and (mkey[0] != "id" or _CACHE[key][0] is model):
        _CACHE.move_to_end(key)
        if len(_CACHE[key][1]) >= need:
            return _CACHE[key][1:]
        have = {"phi": _CACHE[key][1], "qd": _CACHE[key][2]}

    def compute(prefix):
        """The steps [0, need): ``prefix`` (a computed leading part, or None) and the chunks after it."""
        n = len(model.states)
        s_from = 0 if prefix is None else len(prefix["phi"])
        Phi = np.empty((need, n, n))
        Qd = np.empty((need, n, n))
        if s_from:
            Phi[:s_from], Qd[:s_from] = prefix["phi"], prefix["qd"]
        starts = list(range(s_from, need, chunk))
        with _blas_threads(blas_threads):
            for s0, (ph, qd) in zip(starts, _map_chunks(model, traj, ks[:need], stride, chunk, hold, dt_step,
                                                        starts, workers), strict=True):
                Phi[s0:s0 + len(ph)], Qd[s0:s0 + len(ph)] = ph, qd
        return {"phi": Phi, "qd": Qd}

    dkey = _disk_key(key + (_traj_digest(traj),)) if cache else None
    out = cached_prefix("disc", dkey, need, compute, have)
    Phi, Qd = out["phi"], out["qd"]
    Phi.setflags(write=False)
    Qd.setflags(write=False)
    _DKEYS[id(Qd)] = (weakref.ref(Qd) if Qd.base is None else (lambda q=Qd: q), dkey)
    if cache:
        # the model itself is kept so that an id()-keyed entry can never match a new object
        _CACHE[key] = (model, Phi, Qd)
        _CACHE.move_to_end(key)
        while len(_CACHE) > 1 and sum(a.nbytes for _, *arrs in _CACHE.values() for a in arrs) > _CACHE_BYTES:
            _CACHE.popitem(last=False)
    return Phi, Qd


def _chunk(model, traj, ks, stride, chunk, hold, dt_step, s0):
    sl = slice(s0, min(len(ks), s0 + chunk))
    if hold == "start":
        F, Q = _histories(model, traj, ks[sl])
    else:
        F, Q = _step_means(model, traj, ks[sl], stride)
    return _discretize_chunk(F, Q, dt_step)


def _spare_cores(workers: int) -> int:
    """``workers``, or 1 when the machine is already busy: forked chunks only pay on idle cores
    (measured on a shared 2-core machine at a load average of 5: 40 % slower than one process)."""
    if workers <= 1:
        return 1
    try:
        busy = os.getloadavg()[0] >= (os.cpu_count() or 1)
    except OSError:
        busy = False
    return 1 if busy else int(workers)
_DKEYS: dict = {}  # id(Qd) -> (reference, disk key) of the stacks discretize_along returned
_SQRT: OrderedDict = OrderedDict()


def sqrt_along(Qd: np.ndarray, first: int, count: int, workers: int = 1) -> np.ndarray:
    """``psd_sqrt(Qd[first:first + count])`` of a stack from :func:`discretize_along`, cached.

    In memory (a few entries) and, with the disk cache on, beside the discretization. The
    square root draws the truth's process noise, so it is always the same computation:
    :func:`enrs.engine.problem.psd_sqrt` matrix by matrix (an eigendecomposition each), split
    over ``workers`` forked processes without changing a number.
    """
    from enrs.engine.problem import psd_sqrt

    ref = _DKEYS.get(id(Qd))
    dkey = ref[1] if ref is not None and ref[0]() is Qd else None
    mkey = (id(Qd), int(first), int(count))
    hit = _SQRT.get(mkey)
    if hit is not None and hit[0] is Qd:
        _SQRT.move_to_end(mkey)
        return hit[1]
    part = Qd[first:first + count]

    def compute():
        w = _spare_cores(workers)
        if w <= 1 or count < 2:
            with _blas_threads(1):
                return {"sqrt": psd_sqrt(part)}
        from enrs.engine.parallel import fork_imap

        bounds = np.linspace(0, count, w + 1).astype(int)
        jobs = [(part, a, b) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
        pieces = dict(fork_imap(_sqrt_worker, jobs, w))
        return {"sqrt": np.concatenate([pieces[i] for i in range(len(jobs))])}

    S = cached_array(f"sqrt-{first}-{count}", dkey, compute)["sqrt"]
    S.setflags(write=False)
    _SQRT[mkey] = (Qd, S)
    while len(_SQRT) > 3:
        _SQRT.popitem(last=False)
    return S


def _sqrt_worker(stack, a, b):
    from enrs.engine.problem import psd_sqrt

    with _blas_threads(1):
        return psd_sqrt(stack[a:b])


def _chunk_worker(args, starts):
    with _blas_threads(1):
        return [_chunk(*args, s0) for s0 in starts]


def _map_chunks(model, traj, ks, stride, chunk, hold, dt_step, starts, workers):
    """The chunks' (Phi, Qd), in order; over ``workers`` forked processes when > 1.

    Every matrix is computed alone (per-matrix exponentials), so the split changes no number.
    """
    args = (model, traj, ks, stride, chunk, hold, dt_step)
    workers = _spare_cores(workers or 1)
    if workers <= 1 or len(starts) < 2:
        for s0 in starts:
            yield _chunk(*args, s0)
        return
    from enrs.engine.parallel import fork_imap

    parts = [starts[i::workers] for i in range(workers)]
    results = dict(fork_imap(_chunk_worker, [(args, part) for part in parts], len(parts)))
    by_start = {s0: r for i, part in enumerate(parts) for s0, r in zip(part, results[i], strict=True)}
    for s0 in starts:
        yield by_start[s0]


def clear_cache() -> None:
    """Drop every (Phi, Qd) cached in memory (the disk cache stays)."""
    _CACHE.clear()
    _SQRT.clear()
