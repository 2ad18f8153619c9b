"""GPS constellation: orbits, visibility, best-GDOP selection and channel continuity."""

import itertools

import numpy as np
import pytest

from enrs.scenario import constellation as gc
from enrs.scenario import earth, profiles
from enrs.scenario.build import build_scenario

CON = gc.load_constellation()
HOLLOMAN = earth.geodetic_to_ecef(np.radians(32.8525), np.radians(-106.10639), 4093.0)


@pytest.fixture(scope="module")
def history():
    """Selection along the straight profile at 1-s samples (fast; the rule is per sample)."""
    return gc.select(profiles.build_profile("straight").subsample(1.0))


def test_orbit_period_radius_speed():
    assert CON.period / 3600.0 == pytest.approx(11.9658, abs=1e-3)  # half a sidereal day
    t = np.linspace(0.0, 86400.0, 97)
    r, v = CON.state(t)
    np.testing.assert_allclose(np.linalg.norm(r, axis=-1), gc.A_GPS, rtol=1e-13)
    # inertial speed sqrt(GM/a) = 3.874 km/s; ECEF velocity + Omega x r is the inertial velocity
    v_i = v + np.cross([0.0, 0.0, earth.OMEGA_E], r)
    np.testing.assert_allclose(np.linalg.norm(v_i, axis=-1) * earth.M_PER_FT, 3873.8, atol=0.5)
    np.testing.assert_allclose(np.abs(r[..., 2]).max() / gc.A_GPS, np.sin(np.radians(55.0)), atol=1e-3)


def test_velocity_is_derivative_of_position():
    t = np.array([100.0, 5000.0])
    d = 0.01
    r1, _ = CON.state(t - d)
    r2, _ = CON.state(t + d)
    _, v = CON.state(t)
    np.testing.assert_allclose((r2 - r1) / (2 * d), v, atol=1e-4)


def test_state_indexing_shapes():
    r_all, _ = CON.state(np.arange(5.0))
    r_sel, _ = CON.state(np.arange(5.0), idx=np.tile([3, 7, 11, 20], (5, 1)))
    assert r_all.shape == (5, 24, 3) and r_sel.shape == (5, 4, 3)
    np.testing.assert_array_equal(r_sel[:, 1], r_all[:, 7])
    with pytest.raises(KeyError, match="Z9"):
        CON.index("Z9")


def test_slot_table_is_the_sps_geometry():
    raan = sorted({round(np.degrees(s.raan), 3) for s in CON.slots})
    assert np.allclose(np.diff(raan), 60.0)  # six planes 60 deg apart
    assert all(sum(s.plane == p for s in CON.slots) == 4 for p in "ABCDEF")


def test_visible_count_over_a_day():
    t = np.arange(0.0, 86400.0, 900.0)
    r, _ = CON.state(t)
    el, _ = gc.elevation_azimuth(np.broadcast_to(HOLLOMAN, (t.size, 3)), r)
    n = (el > np.radians(gc.MASK_DEG)).sum(axis=1)
    assert n.min() >= 5 and n.max() <= 12 and 6.5 < n.mean() < 10.5


def test_elevation_of_zenith_and_gdop_of_known_geometry():
    up = earth.C_ne(np.radians(32.8525), np.radians(-106.10639))[:, 2]
    el, _ = gc.elevation_azimuth(HOLLOMAN, (HOLLOMAN + 1e7 * up)[None])
    assert el[0] == pytest.approx(np.pi / 2)
    # zenith + three at 0 deg elevation 120 deg apart: the textbook GDOP = sqrt(trace((G^T G)^-1))
    C = earth.C_ne(np.radians(32.8525), np.radians(-106.10639))
    los = [[0, 0, 1]] + [[np.sin(a), np.cos(a), 0.0] for a in np.radians([0, 120, 240])]
    svs = HOLLOMAN + 1e8 * np.array(los) @ C.T
    G = np.hstack([-np.array(los), np.ones((4, 1))])
    assert gc.gdop(HOLLOMAN, svs) == pytest.approx(np.sqrt(np.trace(np.linalg.inv(G.T @ G))), rel=1e-6)


def test_selected_set_is_brute_force_best_at_selection_times(history):
    h = history
    r_user = profiles.build_profile("straight").subsample(1.0).r_ecef
    ks = sorted({e.k for e in h.events})
    assert ks[0] == 0
    for k in ks:
        r_all, _ = CON.state(h.t[k])
        el, _ = gc.elevation_azimuth(r_user[k], r_all)
        vis = np.flatnonzero(el > np.radians(h.mask_deg))
        best = min(gc.gdop(r_user[k], r_all[list(c)]) for c in itertools.combinations(vis, 4))
        assert h.gdop[k] == pytest.approx(best, rel=1e-9)
        assert sorted(h.slots[k]) == sorted(gc.best_gdop_set(r_user[k], r_all, el > np.radians(5.0))[0])


def test_hysteresis_rule_holds_at_evaluation_epochs(history):
    h = history
    r_user = profiles.build_profile("straight").subsample(1.0).r_ecef
    every = int(h.eval_interval_s)
    for k in range(every, h.t.size, every * 7):
        r_all, _ = CON.state(h.t[k])
        el, _ = gc.elevation_azimuth(r_user[k], r_all)
        _, g_best = gc.best_gdop_set(r_user[k], r_all, el > np.radians(h.mask_deg))
        assert h.gdop[k] <= g_best / (1.0 - h.gdop_margin) + 1e-9


def test_channel_continuity_and_tracked_svs_visible(history):
    h = history
    s = h.slots
    assert all(len(set(row)) == 4 for row in s)  # no SV on two channels
    r_user = profiles.build_profile("straight").subsample(1.0).r_ecef
    el, _ = gc.elevation_azimuth(r_user, h.r_sv)
    assert (el > np.radians(h.mask_deg)).all()
    for k in np.flatnonzero((s[1:] != s[:-1]).any(axis=1)) + 1:
        changed = np.flatnonzero(s[k] != s[k - 1])
        # continuing SVs keep their channel: every changed channel got an SV that is new to the set
        assert not set(s[k, changed]) & set(s[k - 1])
        ev = [e for e in h.events if e.k == k]
        assert sorted(e.channel for e in ev) == sorted(changed)
        for e in ev:
            assert e.old == CON.names[s[k - 1, e.channel]] and e.new == CON.names[s[k, e.channel]]
    assert 1 <= len(h.changes) <= 20


def _slots_per_sample(traj, mask_deg, eval_interval_s, gdop_margin):
    """The selection rule applied at every sample (the module docstring's rule, no skipping)."""
    r_user = traj.r_ecef
    r_all, _ = CON.state(traj.t)
    vis = gc.elevation_azimuth(r_user, r_all)[0] > np.radians(mask_deg)
    every = max(1, int(round(eval_interval_s / traj.dt)))
    cur = list(gc.best_gdop_set(r_user[0], r_all[0], vis[0])[0])
    slots, events = np.empty((traj.t.size, 4), dtype=int), []
    for k in range(traj.t.size):
        act = not vis[k, cur].all()
        if not act and k % every == 0 and k > 0:
            g_best = gc.best_gdop_set(r_user[k], r_all[k], vis[k])[1]
            act = g_best < (1.0 - gdop_margin) * gc.gdop(r_user[k], r_all[k, cur])
        if act:
            best = gc.best_gdop_set(r_user[k], r_all[k], vis[k])[0]
            new = iter(sorted(s for s in best if s not in cur))
            for c in range(4):
                if cur[c] not in best:
                    cur[c] = next(new)
                    events.append((k, c, cur[c]))
        slots[k] = cur
    return slots, events


@pytest.mark.parametrize("rule", [{}, {"eval_interval_s": 7.0, "gdop_margin": 0.0}, {"mask_deg": 20.0}])
def test_selection_equals_the_rule_applied_at_every_sample(rule):
    """select skips the samples where the rule cannot act; the outcome is the per-sample rule's."""
    traj = profiles.build_profile("straight").subsample(1.0)
    h = gc.select(traj, **rule)
    slots, events = _slots_per_sample(traj, h.mask_deg, h.eval_interval_s, h.gdop_margin)
    np.testing.assert_array_equal(h.slots, slots)
    assert [(e.k, e.channel, CON.index(e.new)) for e in h.changes] == events
    assert len(events) >= 3


def test_scenario_sv_state_helpers():
    sc = build_scenario("racetrack")
    k = 12345
    r, v = sc.sv_state(k, 2)
    r_ref, v_ref = CON.state(sc.traj.t[k], idx=np.array([CON.index(sc.slot(k, 2))]))
    np.testing.assert_allclose(r, r_ref[0])
    np.testing.assert_allclose(v, v_ref[0])
    for e in sc.sv_events:
        assert sc.sv_changed(e.k, e.channel) and sc.slot(e.k, e.channel) == e.new
    with pytest.raises(IndexError, match="channel 4"):
        sc.sv_state(0, 4)


def test_bad_rule_parameters():
    with pytest.raises(ValueError, match="-1"):
        gc.select(profiles.build_profile("straight").subsample(60.0), mask_deg=-1)


def test_concurrent_builds_of_one_scenario_take_turns_on_the_cache(tmp_path, monkeypatch):
    """Two processes asking for the same scenario on an empty cache: one builds, the other reads it."""
    import multiprocessing as mp
    import pickle
    import time

    from enrs.scenario import build

    monkeypatch.setenv("ENRS_CACHE_DIR", str(tmp_path))
    real = build._build

    def counted(name, dt):
        with open(tmp_path / "builds.log", "a") as fh:
            fh.write(f"{name} {dt}\n")
        time.sleep(0.5)  # long enough for the other process to ask for the same build meanwhile
        return real(name, dt)

    monkeypatch.setattr(build, "_build", counted)

    def child(out):
        build._build_scenario_cached.cache_clear()
        sc = build.build_scenario("straight", 5.0)
        with open(out, "wb") as fh:
            pickle.dump(sc.traj.r_ecef, fh)

    ctx = mp.get_context("fork")
    procs = [ctx.Process(target=child, args=(tmp_path / f"r{i}.pickle",)) for i in range(2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(120)
        assert p.exitcode == 0
    assert (tmp_path / "builds.log").read_text().splitlines() == ["straight 5.0"]  # built once
    a, b = (pickle.loads((tmp_path / f"r{i}.pickle").read_bytes()) for i in range(2))
    assert np.array_equal(a, b)
    assert len(list((tmp_path / "scenarios").glob("straight-dt5.0-*.pickle"))) == 1
