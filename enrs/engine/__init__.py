"""The MSOFE-equivalent engine: truth simulation, open-loop error-state EKF, Monte Carlo.

MSOFE (Carlson and Musick, AFWAL-TR-88-1138) propagates a *truth* model and a
Kalman filter side by side; the thesis (Negast 1991, ch. II and V) reports over
N runs the mean error (eq. D.1), the true standard deviation (eq. D.2) and the
filter's own standard deviation. This module is that simulator, batched over runs.

Structure
---------
:class:`Problem`
    Everything one Monte Carlo needs, already resolved: trajectory, truth model,
    filter model (tuning applied, see :class:`TunedModel`), measurement slots
    (measurement object, truth R, filter R), time grid, precision, events and
    the output-quantity map. :func:`build_problem` makes one from a validated
    :class:`enrs.study.config.Config`; tests build small ones by hand.
:func:`prepare`
    Discretizes once per configuration (Phi_k, Qd_k block by block along the
    profile at the propagation step; the filter's from its *own* F and tuned Qc),
    the measurement schedule (visible channels per epoch), the SV-change events
    and the output matrices. The result is shared by all runs (and, with
    ``workers > 1``, inherited by forked worker processes, not pickled).
:func:`simulate_block`
    Runs a block of runs as a leading batch axis: x_true (B, n_t), x_hat (B, n_f),
    P (B, n_f, n_f). Covariance propagation exploits the block-diagonal Phi of a
    :class:`~enrs.models.base.CompositeModel`; measurement updates are sequential
    scalar Joseph-form updates done with rank-1 operations, vectorized over runs.
:func:`run_covariance_analysis`
    Covariance analysis on the same :class:`Prepared` (Maybeck vol. 1 sec. 6.8): the exact
    sigma_true, sigma_filter and mean at every stored time without sampling, from the joint
    covariance of the truth state and the estimation error; with :class:`Source` partitions,
    the exact error budget (:mod:`enrs.engine.covariance_analysis`).
:func:`run_monte_carlo`
    Seeds (run i uses ``SeedSequence(seed, spawn_key=(i,))``, i.e.
    ``SeedSequence(seed).spawn(N)[i]``), splits runs over worker processes,
    gathers a :class:`MonteCarloResult`. Every run's numbers depend only on the
    seed and its index: they are bitwise the same whatever the number of workers,
    the split into blocks, the order of ``run_ids`` or with the run simulated alone
    (``run_ids=[i]``). Each per-run quantity is computed per run: stacks of per-run
    matrix products (``np.matmul`` calls BLAS once per matrix, with strides that do
    not depend on the batch size) and elementwise operations, never a 2-D product
    over the runs, whose BLAS rounding depends on the number of rows (see
    :mod:`enrs.engine.kalman`). Measurement objects must do the same (the
    Measurement contract, docs/architecture.md; :mod:`enrs.models.measurements`
    does). The promise holds on one machine and software stack: another CPU (a
    different BLAS kernel) or NumPy/OpenBLAS version may round differently.
    At the end it checks the filter's health (:func:`filter_health`: definiteness
    of P when ``check_psd``, the NEES band) and raises a :class:`FilterHealthWarning`
    naming the configuration, the time and the number when a check fails.

The filter (thesis eqs 2.14-2.22) is the *open-loop* error-state EKF of the
thesis: it estimates the INS and aiding error states; nothing is fed back to the
INS, so the error-state dynamics are linear (F depends on the trajectory only)
and the nonlinearity lives in the measurements (``Measurement.predict`` returns
the prediction and its Jacobian at the current estimate, re-evaluated before
every scalar update: relinearization, eq. 2.17).

Extension points (not implemented yet; each has one place to go)
-----------------------------------------------------------------
* Fixed-interval RTS smoother: :mod:`enrs.engine.smoother` (implemented). Its
  :class:`~enrs.engine.smoother.ForwardStore` is the ``hook`` of :func:`simulate_block`
  (each scalar update's gain and residual, P at the stored times);
  :func:`run_smoothed_monte_carlo` adds the smoothed arrays to a Monte Carlo's.
* Delta-range as a delayed-state measurement (Brown and Hwang): the engine already
  passes ``x_prev`` (truth and filter at the previous epoch of the same
  measurement); a delayed-state version would augment P with the state at the
  previous epoch in :func:`_update_epoch`, keyed on a measurement attribute.
* Larger truth models: only the memory of the per-step Phi/Qd stacks grows
  (n_steps * n_block^2 for the time-varying INS block); :func:`prepare` is the
  place to switch to on-the-fly discretization.
"""

from enrs.engine.covariance_analysis import CovarianceResult, Source, run_covariance_analysis
from enrs.engine.kalman import joseph_scalar_update
from enrs.engine.montecarlo import FilterHealthWarning, MonteCarloResult, filter_health, run_monte_carlo
from enrs.engine.prepare import Prepared, assemble_step, prepare
from enrs.engine.problem import MeasurementSlot, Problem, StateCopy, TunedModel, psd_sqrt, scale_P0
from enrs.engine.seeds import run_seed_sequence
from enrs.engine.simulate import simulate_block
from enrs.engine.smoother import SMOOTHED_KEYS, ForwardStore, run_smoothed_monte_carlo

__all__ = [
    "MeasurementSlot",
    "Problem",
    "StateCopy",
    "TunedModel",
    "Prepared",
    "MonteCarloResult",
    "FilterHealthWarning",
    "filter_health",
    "CovarianceResult",
    "Source",
    "run_covariance_analysis",
    "prepare",
    "assemble_step",
    "simulate_block",
    "run_smoothed_monte_carlo",
    "ForwardStore",
    "SMOOTHED_KEYS",
    "joseph_scalar_update",
    "run_monte_carlo",
    "run_seed_sequence",
    "psd_sqrt",
    "scale_P0",
]
