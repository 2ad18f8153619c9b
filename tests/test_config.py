"""Configurations: the twelve thesis filters as data, validated on load."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from enrs.study import config, problem
from enrs.study.config import CONFIG_DIR, list_configs, load_config, parse_config

#: The twelve filters as read from Chapters III-V (truth, filter, measurements, profile, runs).
THESIS = {
    "128-NRS": ("INS72+RRS26+GPS30", "INS72+RRS26+GPS30", "range,gps_pr", "fighter", 10),
    "97-NRS": ("INS41+RRS26+GPS30", "INS41+RRS26+GPS30", "range,gps_pr", "fighter", 10),
    "69-NRS": ("INS41+RRS26+GPS30", "INS41+RRS26+GPS2", "range,gps_pr", "fighter", 10),
    "89-ENRS": ("INS41+RRS26+DGPS22", "INS41+RRS26+DGPS22", "range,dgps_pr", "fighter", 10),
    "48-ENRS-P": ("INS41+RRS26+DGPS22", "INS20+RRS26+DGPS2", "range,dgps_pr", "fighter", 10),
    "22-DGPS-P": ("INS41+DGPS22", "INS20+DGPS2", "dgps_pr", "fighter", 10),
    "22-DGPS-1": ("INS41+DGPS22", "INS20+DGPS2", "dgps_pr,delta_range", "fighter", 10),
    "22-DGPS-2": ("INS41+DGPS22", "INS20+DGPS2", "dgps_pr,delta_range", "straight", 10),
    "46-CIRIS-P": ("INS41+RRS26", "INS20+RRS26", "range", "fighter", 10),
    "46-CIRIS-1": ("INS41+RRS26", "INS20+RRS26", "range,range_rate", "fighter", 10),
    "46-CIRIS-2": ("INS41+RRS26", "INS20+RRS26", "range,range_rate", "racetrack", 10),
    "48-ENRS": ("INS41+RRS26+DGPS22", "INS20+RRS26+DGPS2", "range,range_rate,dgps_pr,delta_range",
                "fighter", 25),
}
SIZES = {"INS72": 72, "INS41": 41, "INS20": 20, "RRS26": 26, "GPS30": 30, "GPS2": 2, "DGPS22": 22, "DGPS2": 2}


def test_the_twelve_configurations_match_the_thesis():
    from enrs.study.beyond import BEYOND_CONFIGS

    # the thesis' twelve, and the recommendations' experiments of the part "Beyond the thesis"
    assert sorted(list_configs()) == sorted(set(THESIS) | set(BEYOND_CONFIGS))
    for name, (truth, filt, meas, profile, runs) in THESIS.items():
        s = config.config_summary(load_config(name))
        assert (s["truth"], s["filter"], s["measurements"], s["profile"], s["runs"]) == (
            truth, filt, meas, profile, runs), name
        # The name's number is the filter's state count (sec. 3-4).
        assert sum(SIZES[b] for b in filt.split("+")) == int(name.split("-")[0]), name


def test_noise_variances_precision_and_clock_scale_follow_chapter_v():
    r = {n: {m.name: m for m in load_config(n).measurements} for n in THESIS}
    assert r["69-NRS"]["gps_pr"].R_filter == 300.0  # Table 5.13
    for n in ("48-ENRS-P", "22-DGPS-P", "22-DGPS-1", "22-DGPS-2", "48-ENRS"):
        assert r[n]["dgps_pr"].R_filter == 30.0, n  # Table 5.13
    assert r["128-NRS"]["gps_pr"].R_truth == 2.0 == r["128-NRS"]["gps_pr"].R_filter  # Stacey, sec. 3.3.3.3
    assert r["97-NRS"]["gps_pr"].R_truth is None and r["89-ENRS"]["dgps_pr"].R_filter is None  # 9 ft^2
    for n in THESIS:
        c = load_config(n)
        full_order = n in ("128-NRS", "97-NRS", "89-ENRS")
        assert c.clock_variance_scale == (1e-4 if full_order else 1.0), n  # sec. 5.1.1
        ins20 = any(b.block == "INS20" for b in c.filter)
        assert bool(c.Q_filter_add) == ins20, n  # Table 5.9 applies to the 20-state INS filters
        assert all(b.tuning == "filter" for b in c.filter if not b.block.startswith("INS")), n
    add = dict(load_config("48-ENRS").Q_filter_add)
    assert add["dtheta_x"] == add["dtheta_y"] == 1e-16 and add["dS4"] == 1e-5 and add["dS3"] == 1e-8


def _base():
    return yaml.safe_load((CONFIG_DIR / "22-DGPS-P.yaml").read_text())


@pytest.mark.parametrize(
    "change, match",
    [
        (lambda d: d.update(colour="red"), "unknown key 'colour'"),
        (lambda d: d.update(runs=-3), "runs must be a positive integer, got -3"),
        (lambda d: d.update(runs="ten"), "runs must be a positive integer, got 'ten'"),
        (lambda d: d.update(runs=2.5), "runs"),
        (lambda d: d.update(seed=-1), "seed"),
        (lambda d: d.update(precision="float16"), "float16"),
        (lambda d: d.update(profile="loop"), "unknown profile 'loop'"),
        (lambda d: d["truth"].append("INS99"), "unknown model block 'INS99'"),
        (lambda d: d["filter"][1].update(tuning="best"), "unknown tuning 'best'"),
        (lambda d: d["filter"][1].update(colour=1), "unknown key 'colour'"),
        (lambda d: d["measurements"].append({"name": "lidar"}), "unknown measurement 'lidar'"),
        (lambda d: d["measurements"][0].update(R_filter=-30.0), "R_filter must be a positive number"),
        (lambda d: d["measurements"][0].update(R_filter="big"), "R_filter"),
        (lambda d: d["Q_filter_add"].update(dS3=-1e-8), r"Q_filter_add\[dS3\] = -1e-08 is not >= 0"),
        (lambda d: d.update(Q_filter={"dgps_clk_b": -1.0}), "PSD"),
        (lambda d: d.update(dt=0), "dt must be a positive number"),
        (lambda d: d.update(output_interval=3.0), "not a multiple of dt"),
        (lambda d: d.pop("filter"), "missing key 'filter'"),
        (lambda d: d["truth"].append("INS41"), "repeats a block"),
        (lambda d: d.update(duration=-5), "duration"),
    ],
)
def test_bad_values_raise_one_line_errors_naming_them(change, match):
    d = _base()
    change(d)
    with pytest.raises(ValueError, match=match) as info:
        parse_config(d, "22-DGPS-P.yaml")
    assert "\n" not in str(info.value)
    assert str(info.value).startswith("22-DGPS-P.yaml")


def test_files_and_names(tmp_path):
    with pytest.raises(ValueError, match="unknown configuration 'NOPE'"):
        load_config("NOPE")
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [unclosed\n")
    with pytest.raises(ValueError, match="malformed YAML"):
        load_config(bad)
    with pytest.raises(ValueError, match="does not exist"):
        load_config(tmp_path / "missing.yaml")
    ok = tmp_path / "x.yaml"
    ok.write_text(yaml.safe_dump(_base()))
    assert load_config(ok).name == "22-DGPS-P"


def test_round_trip_and_cache_key():
    for n in THESIS:
        c = load_config(n)
        assert parse_config(yaml.safe_load(c.to_yaml())) == c
    c = load_config("48-ENRS")
    assert c.key() == load_config("48-ENRS").key()
    assert c.with_overrides(runs=3).key() != c.key()
    assert c.with_overrides(seed=7).key() != c.key()
    assert c.key(model_version="other") != c.key()
    assert c.key() == c.key() and c.key(model_version="other") == c.key("other")  # memoized per version
    assert c.with_overrides(description="changed words").key() == c.key()
    assert c.with_overrides(runs=None) == c
    with pytest.raises(ValueError, match="runs"):
        c.with_overrides(runs=0)
    with pytest.raises(ValueError, match="unknown configuration key 'speed'"):
        c.with_overrides(speed=2)


def test_blocks_are_built_with_tuning_and_clock_scale():
    from enrs.models.base import CompositeModel

    def model(cfg, which):
        specs = cfg.truth if which == "truth" else cfg.filter
        blocks = []
        for spec in specs:
            m, mod = problem._make_block(spec)
            q = cfg.Q_filter if which == "filter" else ()
            qa = cfg.Q_filter_add if which == "filter" else ()
            blocks.append(problem._annotate(spec, m, mod, q, cfg.clock_variance_scale, qa))
        return CompositeModel(which, tuple(blocks))

    c = load_config("48-ENRS-P")
    t, f = model(c, "truth"), model(c, "filter")
    assert len(t.states) == 89 and len(f.states) == 48
    t.states.map_to(f.states)
    i_t, i_f = t.states.index("dtheta_x"), f.states.index("dtheta_x")
    assert f.Qc(None, 0)[i_f, i_f] == pytest.approx(t.Qc(None, 0)[i_t, i_t] + 1e-16, rel=0, abs=1e-30)
    j = f.states.index("dgps_clk_b")
    assert f.Qc(None, 0)[j, j] == 1e-2  # Table 5.12
    c89 = load_config("89-ENRS")
    t89, f89 = model(c89, "truth"), model(c89, "filter")
    for m in (t89, f89):
        k = m.states.index("dgps_clk_b")
        assert m.P0()[k, k] == pytest.approx(9.0e14 * 1e-4)  # sec. 5.1.1
    assert np.all(np.linalg.eigvalsh(f89.P0()) >= 0)
    blk = [b for b in t89.blocks if b.states.label == "DGPS22"][0]
    assert blk.channel_state_names(1) == ["dgps_sv2_trop", "dgps_sv2_ion", "dgps_sv2_x", "dgps_sv2_y",
                                          "dgps_sv2_z"]
    assert blk.channel_kind == "sv"
