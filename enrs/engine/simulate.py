"""Simulation of a block of runs: truth propagation, EKF, recording (thesis ch. II, eqs 2.14-2.22).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from enrs.engine.kalman import _nees, _propagate_cov, _propagate_x, _truth_step, joseph_scalar_update
from enrs.engine.prepare import Prepared
from enrs.engine.seeds import _STREAM_EVENTS, _STREAM_MEAS, _STREAM_PROCESS, _STREAM_X0, run_seed_sequence

#: Process-noise normals are drawn in chunks of this many steps (the stream is
#: sequential, so the chunk size does not change the numbers).
_NOISE_CHUNK = 256


class Recorder:
    """Stores what the statistics (and later a smoother) need at the output steps.

    Extension point for the fixed-interval RTS smoother: a subclass would also
    keep x_hat and P before and after each update and the step's Phi.
    """

    def __init__(self, prep: Prepared, B: int):
        n_out = len(prep.out_steps)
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
        prep = self.prep
        xt = x_true[:, prep.map]
        xh = x_hat.astype(np.float64, order="C")
        Pd = P.astype(np.float64, order="C")
        e = xh - xt
        self.error[:, i] = e
        self.truth[:, i] = xt
        diag = np.diagonal(Pd, axis1=1, axis2=2)
        self.sigma[:, i] = np.sqrt(np.clip(diag, 0.0, None))
        self.asym[:, i] = np.abs(Pd - np.swapaxes(Pd, 1, 2)).max(axis=(1, 2))
        self.nees[:, i] = _nees(Pd, diag, e)
        if prep.problem.check_psd:
            d = np.sqrt(np.where(diag > 0, diag, 1.0))
            C = Pd / d[:, :, None] / d[:, None, :]
            finite = np.isfinite(C).all(axis=(1, 2))  # eigvalsh raises on NaN: a diverged run gets NaN
            if finite.all():
                self.min_eig[:, i] = np.linalg.eigvalsh(C)[:, 0]
            elif finite.any():
                self.min_eig[finite, i] = np.linalg.eigvalsh(C[finite])[:, 0]
        if prep.M_f is not None:
            Mf, Mt = prep.M_f[i], prep.M_t[i]
            # Stacked per-run products: a run's numbers never depend on the batch it is in.
            self.q_error[:, i] = (np.matmul(Mf, xh[:, :, None]) - np.matmul(Mt, x_true[:, :, None]))[..., 0]
            MPM = np.matmul(np.matmul(Mf, Pd), Mf.T)  # (B, q, q), per run
            self.q_sigma[:, i] = np.sqrt(np.clip(np.diagonal(MPM, axis1=1, axis2=2), 0.0, None))

    def arrays(self) -> dict[str, np.ndarray]:
        return {
            "error": self.error, "truth": self.truth, "sigma_filter": self.sigma, "nees": self.nees,
            "min_eig": self.min_eig, "asymmetry": self.asym,
            "q_error": self.q_error, "q_sigma_filter": self.q_sigma,
        }



def simulate_block(prep: Prepared, seed: int, runs: Sequence[int],
                   progress: Callable[[int], None] | None = None,
                   trace: Callable[[dict], None] | None = None,
                   hook=None) -> dict[str, np.ndarray]:
    """Simulate the runs ``runs`` (indices) together; returns the recorded arrays.

    Parameters
    ----------
    prep : Prepared
    seed : int
        Root seed; run i's streams derive from ``SeedSequence(seed, spawn_key=(i, stream))``.
    runs : sequence of int
    progress : callable(n_steps_done) or None
        Called every few steps with the number of steps just done (times the batch size).
    trace : callable(dict) or None
        Called at every scalar update with step, measurement, channel, z, z_hat,
        H and x/P before and after (copies); for tests and debugging.
    hook : object or None
        Forward-pass observer (the smoother's store, :class:`enrs.engine.smoother.ForwardStore`).
        ``hook.step(j, x_hat, P)`` is called at j = 0 and after step j's propagation, resets and
        measurement updates (x_hat(t_j+), P(t_j+), P symmetrized); ``hook.scalar_update(j, H, r,
        R, P)`` before each scalar update, with its H row (B, n_f), residual r (B,), the filter's
        R and the update's prior P. The arrays are the live state: a hook reads, never writes.
    """
    p = prep.problem
    runs = [int(r) for r in runs]
    B = len(runs)
    fdt = prep.fdtype
    n_t, n_f = prep.n_t, prep.n_f
    rng_x0 = [np.random.default_rng(run_seed_sequence(seed, r, _STREAM_X0)) for r in runs]
    rng_w = [np.random.default_rng(run_seed_sequence(seed, r, _STREAM_PROCESS)) for r in runs]
    rng_v = [np.random.default_rng(run_seed_sequence(seed, r, _STREAM_MEAS)) for r in runs]
    rng_e = [np.random.default_rng(run_seed_sequence(seed, r, _STREAM_EVENTS)) for r in runs]
    # Measurement noise: one standard normal per (epoch, channel id) per measurement,
    # fixed whether or not the channel is visible, so visibility never shifts a stream.
    vnoise = [np.stack([g.standard_normal((ne, max(nc, 1))) for g in rng_v])
              for ne, nc in zip(prep.n_epochs, prep.n_channels, strict=True)]
    x_true = np.stack([prep.sqrtP0_truth @ g.standard_normal(n_t) for g in rng_x0])
    x_hat = np.zeros((B, n_f), dtype=fdt)
    # C order, run-major: astype of the broadcast P0 would put the run axis innermost, and the
    # per-run strides (so BLAS's code path, so the rounding) would depend on B.
    P = np.empty((B, n_f, n_f), dtype=fdt)
    P[...] = prep.P0_filt
    work = np.empty_like(P, order="C")
    rec = Recorder(prep, B)
    prev_truth: list[np.ndarray | None] = [None] * len(p.measurements)
    prev_filt: list[np.ndarray | None] = [None] * len(p.measurements)
    prev_chans: list[set] = [set() for _ in p.measurements]
    stale: list[set] = [set() for _ in p.measurements]  # channels reset since their last epoch
    needs_prev = [bool(getattr(s.meas, "needs_previous", False)) for s in p.measurements]
    rec.record(0, x_true, x_hat, P)
    if hook is not None:
        hook.step(0, x_hat, P)
    normals = None
    tick = 0
    for j in range(1, prep.n_steps + 1):
        c = (j - 1) % _NOISE_CHUNK
        if c == 0:
            nchunk = min(_NOISE_CHUNK, prep.n_steps - (j - 1))
            normals = np.stack([g.standard_normal((nchunk, n_t)) for g in rng_w], axis=1)
        x_true = _truth_step(x_true, prep.truth_disc, j - 1, normals[c])
        x_hat = _propagate_x(x_hat, prep.filt_disc, j - 1)
        _propagate_cov(P, prep.filt_disc, j - 1, work)
        for rs in prep.resets.get(j, ()):
            z = np.stack([g.standard_normal(len(rs.truth_idx)) for g in rng_e])
            x_true[:, rs.truth_idx] = np.matmul(rs.truth_sqrtP0, z[:, :, None])[..., 0]  # per run
            if rs.filt_idx.size:
                x_hat[:, rs.filt_idx] = 0
                P[:, rs.filt_idx, :] = 0
                P[:, :, rs.filt_idx] = 0
                P[:, rs.filt_idx[:, None], rs.filt_idx[None, :]] = rs.filt_P0
            for m in range(len(p.measurements)):
                stale[m].add(rs.channel)
        epochs = prep.schedule.get(j)
        if epochs:
            for ep in epochs:
                _update_epoch(prep, ep, x_true, x_hat, P, work, vnoise, prev_truth, prev_filt,
                              prev_chans, stale, needs_prev, j, trace, hook)
            np.add(P, np.swapaxes(P, 1, 2), out=work)  # in place: P keeps its C layout
            np.multiply(work, 0.5, out=P)
            for ep in epochs:
                prev_truth[ep.slot] = x_true.copy()
                prev_filt[ep.slot] = x_hat.copy()
                prev_chans[ep.slot] = set(ep.channels)
                stale[ep.slot] = set()
        i = prep.out_index.get(j)
        if i is not None:
            rec.record(i, x_true, x_hat, P)
        if hook is not None:
            hook.step(j, x_hat, P)
        tick += 1
        if progress is not None and (tick == 25 or j == prep.n_steps):
            progress(tick * B)
            tick = 0
    return rec.arrays()


def _update_epoch(prep, ep, x_true, x_hat, P, work, vnoise, prev_truth, prev_filt, prev_chans, stale,
                  needs_prev, j, trace, hook=None) -> None:
    slot = prep.problem.measurements[ep.slot]
    meas = slot.meas
    fdt = prep.fdtype
    sd = math.sqrt(slot.R_truth)
    for ch in ep.channels:
        if needs_prev[ep.slot] and (prev_truth[ep.slot] is None or ch not in prev_chans[ep.slot]
                                    or ch in stale[ep.slot]):
            continue  # a delayed measurement needs this channel at the previous epoch
        zt = np.asarray(meas.synthesize(ep.k, ch, x_true, prev_truth[ep.slot]), dtype=np.float64)
        z = zt + sd * vnoise[ep.slot][:, ep.epoch, ch]
        z_hat, H = meas.predict(ep.k, ch, x_hat, prev_filt[ep.slot])
        r = (np.asarray(z, dtype=fdt) - np.asarray(z_hat, dtype=fdt)).astype(fdt)
        H = np.asarray(H, dtype=fdt)
        if trace is not None:
            info = {"step": j, "slot": ep.slot, "name": meas.name, "channel": ch, "z": z.copy(),
                    "z_hat": np.asarray(z_hat, float).copy(), "H": H.copy(), "x_prior": x_hat.copy(),
                    "P_prior": P.copy()}
        if hook is not None:
            hook.scalar_update(j, H, r, slot.R_filter, P)
        joseph_scalar_update(x_hat, P, H, r, slot.R_filter, work)
        if trace is not None:
            info.update(x_post=x_hat.copy(), P_post=P.copy())
            trace(info)
