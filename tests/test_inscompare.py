"""Appendix C comparison (enrs.study.inscompare): 93 vs 41 states, MC vs exact covariance.

Short spans (300 s of the fighter profile) and few runs keep this file under ~30 s.
"""

from __future__ import annotations

import matplotlib
import numpy as np
import pytest

from enrs.scenario import earth
from enrs.study import inscompare as ic

matplotlib.use("Agg")

SPAN = 300.0
RUNS = 20


@pytest.fixture(scope="module")
def traj():
    from enrs.scenario.profiles import build_profile

    return build_profile("fighter")


@pytest.fixture(scope="module")
def exact(traj):
    """Exact sigma histories of every (states, variant) over SPAN, unaligned start."""
    out = {}
    for variant in ic.VARIANTS:
        for n in (93, 41):
            out[(n, variant)] = ic.exact_sigma(ic.free_model(n, "none", variant), traj, duration=SPAN)
    return out


def test_unaligned_start_overrides_only_attitude_and_velocity():
    base = ic.free_model(93, "ground")
    m = ic.free_model(93, "none", start=ic.UnalignedStart(tilt_arcsec=60.0, azimuth_arcsec=1800.0,
                                                           velocity_fps=0.5))
    st = m.states
    d0, d1 = np.diag(base.P0()), np.diag(m.P0())
    want = {"phi_x": 60.0 / earth.ARCSEC_PER_RAD, "phi_y": 60.0 / earth.ARCSEC_PER_RAD,
            "phi_z": 1800.0 / earth.ARCSEC_PER_RAD, "dV_x": 0.5, "dV_y": 0.5, "dV_z": 0.5}
    for n, s in want.items():
        assert d1[st.index(n)] == pytest.approx(s**2, rel=1e-12)
    others = [i for i, n in enumerate(st.names) if n not in want]
    np.testing.assert_array_equal(d1[others], d0[others])
    # P0 does not enter Phi/Qd: the discretization cache is shared with the base model.
    assert m.cache_key() == base.cache_key() == m.base.cache_key()


def test_negligible_states_are_gyro_misalignment_and_compliance():
    from enrs.models.ln93 import INS41, INS93

    names = ic.negligible_states(INS93)
    assert len(names) == 6 + 18
    assert {"chi_1", "nu_3", "F_xyx", "F_zyz"} <= set(names)
    assert not {"mu_1", "sigma_3", "b_x"} & set(names)  # accelerometer misalignments and biases stay
    assert ic.negligible_states(INS41) == ()  # the 41-state model has none of them
    m = ic.free_model(93, "none", "negligible")
    P = m.P0()
    idx = INS93.indices(list(names))
    assert not P[idx].any() and not P[:, idx].any()


def test_93_covers_41_with_the_baseline(exact):
    """The dropped states are independent sources feeding the kept ones one way: sigma_93 >= sigma_41."""
    t, s93, _ = exact[(93, "baseline")]
    _, s41, _ = exact[(41, "baseline")]
    assert np.all(s93 >= s41 * (1 - 1e-9) - 1e-9 * s93.max(axis=0))


def test_41_follows_93_when_misalignment_and_compliance_are_zero(exact):
    """With the dominant dropped states at zero the remaining difference is small (< 1 %)."""
    t, s93, x93 = exact[(93, "negligible")]
    _, s41, x41 = exact[(41, "negligible")]
    tab = ic.comparison_table(t, s93, s41, t_from=60.0)
    assert tab["max |diff|/peak %"].max() < 1.0, tab
    assert tab["ratio end"].between(0.99, 1.0 + 1e-9).all(), tab
    # with the baseline parameters the 41-state sigma can only be smaller (dropped sources)
    _, b93, _ = exact[(93, "baseline")]
    _, b41, _ = exact[(41, "baseline")]
    assert np.nanmax(ic.sigma_ratio(b41, b93)) <= 1 + 1e-9


def test_mc_sigma_within_chi_square_band_of_exact(traj, exact):
    """The engine's 20-run sigma_true lies in the 99 % chi-square band of the exact sigma."""
    m = ic.free_model(41, "none")
    t_ex, s_ex, _ = ic.exact_sigma(m, traj, dt_step=2.0, duration=SPAN)
    mc = ic.run_free_mc(m, RUNS, seed=7, traj=traj, duration=SPAN, dt=2.0)
    np.testing.assert_allclose(mc.times - mc.times[0], t_ex)
    s_mc = ic.mc_sigma(mc)
    # no measurements, filter = truth: the error is -x_true, the filter sigma the propagated one
    np.testing.assert_array_equal(mc.arrays["error"], -mc.arrays["truth"])
    # the engine's own propagated P (filter = truth) is the exact covariance (same Phi, Qd)
    np.testing.assert_allclose(mc.q_sigma_filter[0], s_ex, rtol=1e-7)
    frac = ic.fraction_inside(s_mc[1:], s_ex[1:], RUNS, level=0.99)
    assert frac.mean() >= 0.9, frac
    # negative control: a model with twice the initial sigma falls outside the band
    frac_bad = ic.fraction_inside(s_mc[1:], 2.0 * s_ex[1:], RUNS, level=0.99)
    assert frac_bad.mean() < 0.5, frac_bad


def test_comparison_table_and_band_properties():
    t = np.arange(0.0, 1000.0, 10.0)
    s93 = np.ones((len(t), len(ic.QUANTITIES))) * (1 + t[:, None] / 100)
    s41 = 0.98 * s93
    tab = ic.comparison_table(t, s93, s41, t_from=0.0)
    assert np.allclose(tab["ratio end"], 0.98) and np.allclose(tab["max |1-ratio| %"], 2.0)
    assert np.allclose(tab["max sigma 93"], s93[-1])
    lo, hi = ic.chi2_band(np.ones(3), 10, 0.95)
    assert np.all(lo < 1) and np.all(hi > 1)
    lo2, hi2 = ic.chi2_band(np.ones(3), 100, 0.95)
    assert np.all(lo2 > lo) and np.all(hi2 < hi)  # more runs, tighter band


def test_plot_figure_has_the_thesis_panels():
    t = np.arange(0.0, 100.0, 10.0)
    s = np.ones((len(t), len(ic.QUANTITIES)))
    fig = ic.plot_figure("C.4", {("93", "mc"): (t, s), ("41", "exact"): (t, 0.9 * s)}, runs=10)
    axes = fig.get_axes()
    assert len(axes) == 3
    assert "azimuth" in axes[2].get_ylabel() and "tilt" in axes[0].get_ylabel()
    import matplotlib.pyplot as plt

    plt.close(fig)


@pytest.mark.parametrize("call, match", [
    (lambda: ic.free_model(72), "93 or 41"),
    (lambda: ic.free_model(93, alignment="partial"), "partial"),
    (lambda: ic.free_model(93, variant="tuned"), "tuned"),
    (lambda: ic.free_model(93, start="coarse"), "UnalignedStart"),
    (lambda: ic.UnalignedStart(tilt_arcsec=-1.0), "tilt_arcsec"),
    (lambda: ic.UnalignedStart(azimuth_arcsec=float("nan")), "azimuth_arcsec"),
    (lambda: ic.run_free_mc(ic.free_model(41), 1), "runs"),
    (lambda: ic.chi2_band(np.ones(2), 1), "runs"),
    (lambda: ic.chi2_band(np.ones(2), 5, level=1.5), "level"),
    (lambda: ic.comparison_table(np.arange(3.0), np.ones((3, 9)), np.ones((3, 8))), "9"),
    (lambda: ic.comparison_table(np.arange(3.0), np.ones((3, 9)), np.ones((3, 9)), t_from=10.0), "t_from"),
    (lambda: ic.sigma_ratio(np.ones(2), np.ones(3)), "shape"),
    (lambda: ic.plot_figure("C.9", {}), "C.9"),
    (lambda: ic.plot_figure("C.2", {("72", "mc"): (np.zeros(1), np.zeros((1, 9)))}), "72"),
    (lambda: ic.StartModel(ic.free_model(41).base, np.eye(3)), "shape"),
])
def test_bad_inputs_are_named(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_free_problem_and_exact_sigma_keep_their_discretizations_on_disk(traj, tmp_path, monkeypatch):
    """Appendix C and 05b propagate the same free-inertial models in different kernels: free_problem
    and exact_sigma switch the study's disk cache on (unless the caller chose), so the second
    notebook reads the first's stacks."""
    from enrs.engine import discretize as D
    from enrs.study.version import MODEL_VERSION

    monkeypatch.setenv("ENRS_CACHE_DIR", str(tmp_path))
    D.clear_cache()
    here = tmp_path / "discretization" / MODEL_VERSION
    for use in (lambda m: ic.free_problem(m, traj, duration=120.0),  # Appendix C's Monte Carlo
                lambda m: ic.exact_sigma(m, traj, dt_step=10.0, duration=120.0)):
        monkeypatch.setattr(D, "_DISK", {"chosen": False, "dir": None, "salt": None})
        use(ic.free_model(41, "none"))
        assert D.disk_cache()[0] == here
    assert any(here.rglob("disc.done"))


def test_exact_sigma_bad_steps(traj):
    m = ic.free_model(41)
    with pytest.raises(ValueError, match="output_interval"):
        ic.exact_sigma(m, traj, dt_step=10.0, output_interval=15.0)
    with pytest.raises(ValueError, match="duration"):
        ic.exact_sigma(m, traj, duration=1e6)


def test_head_cuts_the_trajectory(traj):
    h = ic.head(traj, 100.0)
    assert h.t[-1] >= 100.0 and len(h.t) < len(traj.t) and h.name != traj.name
    np.testing.assert_array_equal(h.C_bt, traj.C_bt[: len(h.t)])
    assert ic.head(traj, None) is traj


def test_a_named_profile_is_the_cached_scenarios_trajectory_bitwise(traj):
    """Appendix C's default trajectory comes from the scenario cache (no profile integration in a
    fresh process) and is the integrated profile itself, every per-sample array bit for bit."""
    import dataclasses

    cached = ic._trajectory(None)
    assert cached.name == traj.name == "fighter"
    for f in dataclasses.fields(traj):
        a, b = getattr(traj, f.name), getattr(cached, f.name)
        assert np.array_equal(a, b) if isinstance(a, np.ndarray) else a == b, f.name
