"""Discretization: van Loan against closed forms; Markov variance independent of the step."""

import numpy as np
import pytest

from enrs.engine.discretize import discretize, discretize_diagonal, van_loan


def test_van_loan_matches_closed_form_markov():
    beta, q, dt = 1 / 300.0, 6.66e-13, 6.0
    Phi, Qd = van_loan(np.array([[-beta]]), np.array([[q]]), dt)
    phi, qd = discretize_diagonal(np.array([beta]), np.array([q]), dt)
    np.testing.assert_allclose(Phi[0, 0], phi[0], rtol=1e-12)
    np.testing.assert_allclose(Qd[0, 0], qd[0], rtol=1e-9)


def test_van_loan_clock_bias_drift_pair():
    # dx/dt = [[0,1],[0,0]] x + w, E[w w^T] = diag(q1, q2): Qd in closed form (Brown & Hwang 9.3).
    q1, q2, dt = 1e-2, 1e-6, 10.0
    Phi, Qd = van_loan(np.array([[0.0, 1.0], [0.0, 0.0]]), np.diag([q1, q2]), dt)
    np.testing.assert_allclose(Phi, [[1, dt], [0, 1]], atol=1e-14)
    expected = np.array([[q1 * dt + q2 * dt**3 / 3, q2 * dt**2 / 2], [q2 * dt**2 / 2, q2 * dt]])
    np.testing.assert_allclose(Qd, expected, rtol=1e-10)


@pytest.mark.parametrize("beta", [1 / 300.0, 1 / 3600.0])
def test_markov_stationary_variance_independent_of_step(beta):
    sigma2 = 1e-10
    q = 2 * beta * sigma2
    finals = []
    for dt in (1.0, 10.0, 60.0):
        Phi, Qd = discretize(np.array([[-beta]]), np.array([[q]]), dt)
        p = 0.0
        for _ in range(int(20 / (beta * dt))):
            p = Phi[0, 0] ** 2 * p + Qd[0, 0]
        finals.append(p)
    np.testing.assert_allclose(finals, sigma2, rtol=1e-6)


def test_random_walk_and_bad_step():
    phi, qd = discretize_diagonal(np.array([0.0]), np.array([2.0]), 5.0)
    assert phi[0] == 1.0 and qd[0] == pytest.approx(10.0)
    with pytest.raises(ValueError, match="-1"):
        van_loan(np.zeros((1, 1)), np.zeros((1, 1)), -1)
