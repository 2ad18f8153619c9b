"""Transponder sites, line of sight over the ellipsoid and the maximum range."""

import numpy as np
import pymap3d
import pytest

from enrs.scenario import earth, transponders
from enrs.scenario.build import build_scenario

TP = transponders.load_transponders()


def test_six_sites_in_ecef_feet():
    assert len(TP) == 6 and TP.ids == ("T1", "T2", "T3", "T4", "T5", "T6")
    for s, r in zip(TP.sites, TP.r_ecef, strict=True):
        ref = np.array(pymap3d.geodetic2ecef(np.degrees(s.lat), np.degrees(s.lon), s.h * earth.M_PER_FT))
        np.testing.assert_allclose(r * earth.M_PER_FT, ref, atol=1e-6)


def _point(site, north_ft, height_ft):
    """A point ``north_ft`` of the site along the meridian (surface arc) at ellipsoidal height."""
    rn, _ = earth.radii(site.lat)
    return earth.geodetic_to_ecef(site.lat + north_ft / rn, site.lon, height_ft)


def test_line_of_sight_includes_earth_curvature():
    s = TP.sites[0]
    d = 100.0 * earth.FT_PER_NMI
    rn, re = earth.radii(s.lat)
    drop = d**2 / (2 * np.sqrt(rn * re))  # the horizontal at the site is this far above the ground at d
    below = _point(s, d, s.h + 0.9 * drop)
    above = _point(s, d, s.h + 1.1 * drop)
    assert not TP.visible(below)[0] and TP.visible(above)[0]
    # straight above the site: elevation 90 deg, range = height difference
    over = earth.geodetic_to_ecef(s.lat, s.lon, s.h + 10000.0)
    assert TP.elevation(over)[0] == pytest.approx(np.pi / 2, abs=1e-9)
    assert TP.ranges(over)[0] == pytest.approx(10000.0, rel=1e-9)


def test_maximum_range():
    s = TP.sites[0]
    inside = _point(s, 140.0 * earth.FT_PER_NMI, 60000.0)
    outside = _point(s, 160.0 * earth.FT_PER_NMI, 60000.0)
    assert TP.visible(inside)[0] and not TP.visible(outside)[0]


def test_profiles_stay_in_coverage():
    for name, min_airborne in (("fighter", 3), ("racetrack", 6), ("straight", 1)):
        sc = build_scenario(name)
        tr = sc.traj
        high = tr.h > 9000.0  # above the approach/climb-out altitudes
        n = sc.transponder_visible.sum(axis=1)
        assert n[high].min() >= min_airborne, name
        k = int(np.argmax(high))
        assert sc.visible_transponders(k) == tuple(np.flatnonzero(TP.visible(tr.r_ecef[k])))
    np.testing.assert_allclose(sc.transponder_positions, TP.r_ecef)


def test_bad_inputs(tmp_path):
    p = tmp_path / "t.csv"
    p.write_text("id,name,lat_deg,lon_deg,h_ft,note\nT1,a,32,-106,4000,x\n")
    with pytest.raises(ValueError, match="got 1"):
        transponders.load_transponders(str(p))
    p.write_text("id,name,lat_deg,lon_deg,h_ft,note\nT1,a,north,-106,4000,x\n")
    with pytest.raises(ValueError, match="north"):
        transponders.load_transponders(str(p))
    with pytest.raises(ValueError, match="-5"):
        transponders.Transponders(TP.sites, max_range_nmi=-5)
