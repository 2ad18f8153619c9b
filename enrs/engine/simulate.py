"""Simulation of a block of runs: truth propagation, EKF, recording (thesis ch. II, eqs 2.14-2.22).

A block is simulated in chunks of steps, each in three phases that give the numbers of the
step-by-step order (the truth never depends on the filter):

1. truth: the truth states are propagated step by step (process noise, event resets) and kept
   at the steps the filter needs (measurement epochs, outputs);
2. measurements: the chunk's truth measurements, in one call per measurement when it offers
   ``synthesize_many`` (else one call per epoch and channel), plus their noise;
3. filter: from one needed step to the next (:class:`~enrs.engine.prepare.RunPlan`) by the
   composite transitions of :class:`~enrs.engine.kalman.PropagationPlan`, the sequential
   scalar updates on the columns each measurement touches (:class:`~enrs.engine.kalman.ScalarUpdater`),
   recording at the output steps.

Until the first scalar update the filter covariance is the same in every run; it is propagated
once (as a batch of one, the same per-run products) and shared.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from enrs.engine.kalman import ScalarUpdater, _truth_step, nees, symmetrize
from enrs.engine.prepare import Prepared
from enrs.engine.seeds import _STREAM_EVENTS, _STREAM_MEAS, _STREAM_PROCESS, _STREAM_X0, run_seed_sequence

#: Process-noise normals are drawn in chunks of this many steps (the stream is
#: sequential, so the chunk size does not change the numbers).
_NOISE_CHUNK = 256
#: Steps simulated per chunk (truth, then measurements, then filter); the numbers do not depend on it.
_STEP_CHUNK = 128


class Recorder:
    """Stores what the statistics (and later a smoother) need at the output steps.

    Extension point for the fixed-interval RTS smoother: a subclass would also
    keep x_hat and P before and after each update and the step's Phi.
    """

    def __init__(self, prep: Prepared, B: int, perm: np.ndarray | None = None):
        n_out = len(prep.out_steps)
        # P arrives in the internal order perm (P_int = P[perm][:, perm]); x in the state order
        self.perm = np.arange(prep.n_f) if perm is None else np.asarray(perm, dtype=np.intp)
        self.iperm = np.argsort(self.perm)
        self.M_f = None if prep.M_f is None else np.take(prep.M_f, self.perm, axis=2)
        self.error = np.empty((B, n_out, prep.n_f))
        self.truth = np.empty((B, n_out, prep.n_f))
        self.sigma = np.empty((B, n_out, prep.n_f))
        self.nees = np.empty((B, n_out))
        self.min_eig = np.full((B, n_out), np.nan)
        self.asym = np.zeros((B, n_out))
        nq = 0 if prep.M_f is None else prep.M_f.shape[1]
        self.q_error = np.empty((B, n_out, nq))
        self.q_sigma = np.empty((B, n_out, nq))
        self.prep = prep

    def record(self, i: int, x_true: np.ndarray, x_hat: np.ndarray, P: np.ndarray) -> None:
        """Store output ``i``; ``P`` is (B, n, n), or (1, n, n) when it is the same in every run.

        ``P`` is in the internal order (``perm``); every quantity recorded is in the state order.
        """
        prep = self.prep
        xt = np.take(x_true, prep.map, axis=1)
        xh = np.asarray(x_hat, dtype=np.float64)
        Pd = np.ascontiguousarray(P, dtype=np.float64)
        e = xh - xt
        self.error[:, i] = e
        self.truth[:, i] = xt
        diag = np.diagonal(Pd, axis1=1, axis2=2)
        self.sigma[:, i] = np.sqrt(np.clip(np.take(diag, self.iperm, axis=1), 0.0, None))
        # A shared P (1, n, n) serves every run (its factor computed once): the same numbers per run.
        self.nees[:, i], self.asym[:, i] = nees(Pd, np.take(e, self.perm, axis=1))
        if prep.problem.check_psd:
            d = np.sqrt(np.where(diag > 0, diag, 1.0))
            C = Pd / d[:, :, None] / d[:, None, :]
            finite = np.isfinite(C).all(axis=(1, 2))  # eigvalsh raises on NaN: a diverged run gets NaN
            me = np.full(C.shape[0], np.nan)
            if finite.all():
                me = np.linalg.eigvalsh(C)[:, 0]
            elif finite.any():
                me[finite] = np.linalg.eigvalsh(C[finite])[:, 0]
            self.min_eig[:, i] = me
        if prep.M_f is not None:
            Mf, Mt, Mfp = prep.M_f[i], prep.M_t[i], self.M_f[i]
            # Stacked per-run products: a run's numbers never depend on the batch it is in.
            self.q_error[:, i] = (np.matmul(Mf, xh[:, :, None]) - np.matmul(Mt, x_true[:, :, None]))[..., 0]
            MPM = np.matmul(np.matmul(Mfp, Pd), Mfp.T)  # (B, q, q) or (1, q, q), per run
            self.q_sigma[:, i] = np.sqrt(np.clip(np.diagonal(MPM, axis1=1, axis2=2), 0.0, None))

    def arrays(self) -> dict[str, np.ndarray]:
        return {
            "error": self.error, "truth": self.truth, "sigma_filter": self.sigma, "nees": self.nees,
            "min_eig": self.min_eig, "asymmetry": self.asym,
            "q_error": self.q_error, "q_sigma_filter": self.q_sigma,
        }


def simulate_block(prep: Prepared, seed: int | Sequence[int], runs: Sequence[int],
                   progress: Callable[[int], None] | None = None,
                   trace: Callable[[dict], None] | None = None,
                   hook=None) -> dict[str, np.ndarray]:
    """Simulate the runs ``runs`` (indices) together; returns the recorded arrays.

    Parameters
    ----------
    prep : Prepared
    seed : int or sequence of int
        Root seed; run i's streams derive from ``SeedSequence(seed, spawn_key=(i, stream))``. A
        sequence gives each run of ``runs`` its own root (the runs of several Monte Carlos in one
        block: each the run of its own Monte Carlo, bit for bit).
    runs : sequence of int
    progress : callable(n_steps_done) or None
        Called after every chunk of steps with the number of steps just done (times the batch size).
    trace : callable(dict) or None
        Called at every scalar update with step, measurement, channel, z, z_hat,
        H and x/P before and after (copies); for tests and debugging.
    hook : object or None
        Forward-pass observer (the smoother's store, :class:`enrs.engine.smoother.ForwardStore`),
        read-only, given everything in the propagation's internal state order
        (``prep.plan.prop``: internal position a holds state ``perm[a]``).
        ``hook.step(j, x_hat, P)`` at j = 0 and at every stored step j, after its propagation,
        resets and updates (P(t_j+), (B, n, n), internal order); ``hook.scalar_update(j, pos, h,
        r, s, k)`` after each scalar update: the internal positions ``pos`` of the columns where
        its H row may be nonzero and H on them ``h`` (B, m), the residual r (B,), its variance
        s = h^T P h + R (B,) and the gain k = P h / s (B, n_f, internal order) that the update
        applied (the update's own numbers, not a recomputation).
    """
    p = prep.problem
    plan = prep.plan
    runs = [int(r) for r in runs]
    B = len(runs)
    roots = [int(seed)] * B if np.ndim(seed) == 0 else [int(s) for s in seed]
    if len(roots) != B:
        raise ValueError(f"seed: {len(roots)} root seeds for {B} runs")
    fdt = prep.fdtype
    n_t, n_f = prep.n_t, prep.n_f
    rng_x0, rng_w, rng_v, rng_e = ([np.random.default_rng(run_seed_sequence(s, r, stream))
                                    for s, r in zip(roots, runs, strict=True)]
                                   for stream in (_STREAM_X0, _STREAM_PROCESS, _STREAM_MEAS, _STREAM_EVENTS))
    # Measurement noise: one standard normal per (epoch, channel id) per measurement,
    # fixed whether or not the channel is visible, so visibility never shifts a stream.
    vnoise = [np.stack([g.standard_normal((ne, max(nc, 1))) for g in rng_v])
              for ne, nc in zip(prep.n_epochs, prep.n_channels, strict=True)]
    x_true = np.stack([prep.sqrtP0_truth @ g.standard_normal(n_t) for g in rng_x0])
    x_hat = np.zeros((B, n_f), dtype=fdt)
    # The covariance is the same in every run until the first update: one (1, n, n) copy till then.
    # C order, run-major: the per-run strides (so BLAS's code path, so the rounding) never depend on B.
    shared = B > 1 and plan.first_update > 1
    prop = plan.prop
    perm, iperm = prop.perm, prop.iperm  # P is kept in the propagation plan's state order
    P = np.empty((1 if shared else B, n_f, n_f), dtype=fdt)
    P[...] = prep.P0_filt[np.ix_(perm, perm)]
    work = np.empty_like(P)
    W = np.empty((P.shape[0], prop.g, n_f), dtype=fdt)
    SS = np.empty((P.shape[0], prop.g, prop.g), dtype=fdt)
    upd = ScalarUpdater(B, n_f, fdt)
    rec = Recorder(prep, B, perm)
    resets = {j: [(rs, np.take(iperm, rs.filt_idx)) for rs in lst] for j, lst in prep.resets.items()}
    rec.record(0, x_true, x_hat, P)
    if hook is not None:
        hook.step(0, x_hat, np.broadcast_to(P, (B, n_f, n_f)))
    slots = p.measurements
    prev_filt: list[np.ndarray | None] = [None] * len(slots)
    sparse = [getattr(s.meas, "predict_sparse", None) for s in slots]
    many = [getattr(s.meas, "synthesize_many", None) for s in slots]
    sd = [math.sqrt(s.R_truth) for s in slots]
    snap: dict[int, np.ndarray] = {}  # step -> truth state (B, n_t) at the steps the filter needs
    want = set(plan.snapshots.tolist())
    last_epoch: dict[int, int] = {}  # measurement -> step of its latest epoch (a delayed one's previous)
    normals = None
    j_done = 0  # last step simulated
    needed = plan.needed
    ni = 0
    asym = False  # P updated since it was last made symmetric
    while j_done < prep.n_steps:
        j1 = min(j_done + _STEP_CHUNK, prep.n_steps)
        # 1. truth
        for j in range(j_done + 1, j1 + 1):
            c = (j - 1) % _NOISE_CHUNK
            if c == 0:
                nchunk = min(_NOISE_CHUNK, prep.n_steps - (j - 1))
                normals = np.stack([g.standard_normal((nchunk, n_t)) for g in rng_w], axis=1)
            x_true = _truth_step(x_true, prep.truth_disc, j - 1, normals[c])
            for rs in prep.resets.get(j, ()):
                z = np.stack([g.standard_normal(len(rs.truth_idx)) for g in rng_e])
                x_true[:, rs.truth_idx] = np.matmul(rs.truth_sqrtP0, z[:, :, None])[..., 0]  # per run
            for cp in prep.copies.get(j, ()):  # delayed-state copies (Problem.copies; none by default)
                cp.apply_truth(x_true)
            if j in want:
                snap[j] = x_true  # _truth_step returns a new array: no copy needed
        # 2. truth measurements of the chunk, with noise
        zs = _measurements(prep, plan, snap, j_done, j1, many, sd, vnoise)
        # 3. filter
        while ni < len(needed) and needed[ni] <= j1:
            j = int(needed[ni])
            if shared and j >= plan.first_update:
                P = np.broadcast_to(P, (B, n_f, n_f)).copy()
                work = np.empty_like(P)
                W = np.empty((B, prop.g, n_f), dtype=fdt)
                SS = np.empty((B, prop.g, prop.g), dtype=fdt)
                shared = False
            prop.propagate(P, x_hat, ni, W, SS)  # exactly symmetric
            for rs, q in resets.get(j, ()):
                if q.size:
                    x_hat[:, rs.filt_idx] = 0
                    P[:, q, :] = 0
                    P[:, :, q] = 0
                    P[:, q[:, None], q[None, :]] = rs.filt_P0
            ups = plan.updates.get(j)
            if ups:
                for u in ups:
                    for ch in u.channels:
                        _update(prep, u, ch, zs[(j, u.ep.slot, ch)], x_hat, P, work, upd, prev_filt,
                                sparse, j, trace, prop, hook)
                if prep.fdtype == np.float32:
                    symmetrize(P, work)  # single precision: symmetric after every epoch, as per step
                else:
                    asym = True
                for cp in prep.copies.get(j, ()):
                    cp.apply_filter(x_hat, P, iperm)
                for u in ups:
                    prev_filt[u.ep.slot] = x_hat.copy()
                    last_epoch[u.ep.slot] = j
            i = prep.out_index.get(j)
            if i is not None:
                if asym:
                    # A rank-2 update is not bitwise symmetric. The next propagation rebuilds the
                    # S rows and columns symmetric from P's rows, so P is made exactly symmetric
                    # only where it is recorded (the asymmetry in between stays at round-off).
                    symmetrize(P, work)
                    asym = False
                rec.record(i, snap[j], x_hat, P)
                if hook is not None:
                    hook.step(j, x_hat, np.broadcast_to(P, (B, n_f, n_f)))
            ni += 1
        keep = set(last_epoch.values())
        snap = {j: x for j, x in snap.items() if j in keep}
        if progress is not None:
            progress((j1 - j_done) * B)
        j_done = j1
    return rec.arrays()


def _measurements(prep, plan, snap, j0, j1, many, sd, vnoise) -> dict:
    """Noisy truth measurements z (B,) of the updates at steps j0 < j <= j1, by (step, slot, channel)."""
    slots = prep.problem.measurements
    per_slot: dict[int, list] = {}
    for j in range(j0 + 1, j1 + 1):
        for u in plan.updates.get(j, ()):
            for ch in u.channels:
                per_slot.setdefault(u.ep.slot, []).append((j, u, ch))
    out = {}
    for m, items in per_slot.items():
        meas = slots[m].meas
        prev = [u.prev_step for _, u, _ in items]
        if many[m] is not None:
            # the truth at each epoch (and previous epoch) once, pairs pointing into it
            steps = sorted({j for j, _, _ in items} | {q for q in prev if q is not None})
            at = {q: i for i, q in enumerate(steps)}
            X = np.stack([snap[q] for q in steps])
            ks = np.array([u.ep.k for _, u, _ in items])
            chs = np.array([ch for _, _, ch in items])
            xi = np.array([at[j] for j, _, _ in items])
            xpi = None if any(q is None for q in prev) else np.array([at[q] for q in prev])
            zt = many[m](ks, chs, X, xi, None if xpi is None else X, xpi)
        else:
            zt = [np.asarray(meas.synthesize(u.ep.k, ch, snap[j], None if q is None else snap[q]), float)
                  for (j, u, ch), q in zip(items, prev, strict=True)]
        for e, (j, u, ch) in enumerate(items):
            out[(j, m, ch)] = np.asarray(zt[e], dtype=np.float64) + sd[m] * vnoise[m][:, u.ep.epoch, ch]
    return out


def _update(prep, u, ch, z, x_hat, P, work, upd, prev_filt, sparse, j, trace, prop, hook=None) -> None:
    """One scalar update of measurement ``u.ep.slot``, channel ``ch`` (see :class:`ScalarUpdater`).

    ``P`` is in the order of ``prop`` (:class:`~enrs.engine.kalman.PropagationPlan`), ``x_hat``
    in the state order. ``hook`` (see :func:`simulate_block`) is given the update's H, residual,
    variance and gain after it.
    """
    m = u.ep.slot
    slot = prep.problem.measurements[m]
    fdt = prep.fdtype
    if sparse[m] is not None:
        z_hat, cols, Hc = sparse[m](u.ep.k, ch, x_hat, prev_filt[m])
        if trace is None:
            # the common path: H on the measurement's own columns, their internal positions cached
            pos = prop.positions.get(id(cols))
            if pos is None or pos[0] is not cols:
                pos = prop.positions[id(cols)] = (cols, np.take(prop.iperm, np.asarray(cols, dtype=np.intp)))
            r = z - z_hat if fdt is np.float64 else (np.asarray(z, fdt) - np.asarray(z_hat, fdt)).astype(fdt)
            Hc = np.asarray(Hc, dtype=fdt)
            if hook is not None:  # update (not update_fast): the same numbers, and it returns s
                s = upd.update(x_hat, P, pos[1], Hc, r, slot.R_filter, work, prop.iperm)
                hook.scalar_update(j, pos[1], Hc, r, s, upd.rows[:, 1])
                return
            upd.update_fast(x_hat, P, pos[1], Hc, r, slot.R_filter, work, prop.iperm)
            return
        groups = [(slice(None), np.asarray(cols, dtype=np.intp), np.asarray(Hc, dtype=fdt))]
    else:
        z_hat, H = slot.meas.predict(u.ep.k, ch, x_hat, prev_filt[m])
        H = np.asarray(H, dtype=fdt)
        nonzero = H != 0
        nz = np.flatnonzero(np.any(nonzero, axis=0))  # H rows are sparse: a few position/aiding states
        if x_hat.shape[0] > 1 and not nonzero[:, nz].all():
            # The runs' H have different zero patterns: each run over its own columns, as alone.
            groups = [(slice(b, b + 1), np.flatnonzero(nonzero[b])) for b in range(x_hat.shape[0])]
            groups = [(sl, c, np.take(H[sl], c, axis=1)) for sl, c in groups]
        else:
            groups = [(slice(None), nz, np.take(H, nz, axis=1))]
    r = (np.asarray(z, dtype=fdt) - np.asarray(z_hat, dtype=fdt)).astype(fdt)
    if trace is not None or hook is not None:
        Hfull = _full_rows(x_hat.shape, groups, fdt)
    if trace is not None:
        info = {"step": j, "slot": m, "name": slot.meas.name, "channel": ch, "z": np.array(z, float),
                "z_hat": np.asarray(z_hat, float).copy(), "H": Hfull, "x_prior": x_hat.copy(),
                "P_prior": prop.to_states(P)}
    groups = [(sl, np.take(prop.iperm, c), h) for sl, c, h in groups]  # columns of the internal P
    if len(groups) == 1:
        s = upd.update(x_hat, P, groups[0][1], groups[0][2], r, slot.R_filter, work, prop.iperm)
    else:
        s = upd.update_runs(x_hat, P, groups, r, slot.R_filter, work, prop.iperm)
    if hook is not None:  # the gain each run's update applied is in the updater's rows
        nz = np.flatnonzero(np.any(Hfull != 0, axis=0))
        hook.scalar_update(j, np.take(prop.iperm, nz), np.take(Hfull, nz, axis=1), r, s, upd.rows[:, 1])
    if trace is not None:
        info.update(x_post=x_hat.copy(), P_post=prop.to_states(P))
        trace(info)


def _full_rows(shape: tuple, groups: list, dtype) -> np.ndarray:
    """The update's H on every state, (B, n_f): each group's (runs, columns, values), zero elsewhere."""
    H = np.zeros(shape, dtype=dtype)
    for sl, c, h in groups:
        H[sl, c] = h
    return H
