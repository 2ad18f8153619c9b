"""Sweeps: grid expansion, validation, parallel papermill execution, resume, collection."""

import os
from pathlib import Path

import nbformat
import numpy as np
import pytest
import yaml

from enrs.study import sweep


def _notebook(path):
    nb = nbformat.v4.new_notebook()
    params = nbformat.v4.new_code_cell("a = 1\nb = 'x'\nfail = False\nresult_path = 'r.nc'")
    params.metadata["tags"] = ["parameters"]
    body = nbformat.v4.new_code_cell(
        "import numpy as np, xarray as xr, os\n"
        "if fail:\n    raise RuntimeError('asked to fail')\n"
        "ds = xr.Dataset({'y': ('k', np.arange(3) * float(a))}, attrs={'b': b})\n"
        "tmp = result_path + '.tmp'\nds.to_netcdf(tmp)\nos.replace(tmp, result_path)"
    )
    nb.cells = [params, body]
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nbformat.write(nb, path)


def _spec(tmp_path, grid, fixed=None):
    (tmp_path / "notebooks").mkdir(exist_ok=True)
    (tmp_path / "sweeps").mkdir(exist_ok=True)
    _notebook(tmp_path / "notebooks" / "exp.ipynb")
    doc = {"name": "t", "notebook": "notebooks/exp.ipynb", "output_dir": "out", "grid": grid}
    if fixed:
        doc["fixed"] = fixed
    f = tmp_path / "sweeps" / "t.yaml"
    f.write_text(yaml.safe_dump(doc))
    return f


def test_points_are_the_grid_product_and_ids_order_free(tmp_path):
    spec = sweep.load_sweep(_spec(tmp_path, {"a": [1, 2, 3], "b": ["p", "q"]}, {"fail": False}))
    pts = sweep.points(spec)
    assert len(pts) == 6 and all(p["fail"] is False for p in pts)
    assert sweep.point_id({"a": 1, "b": "p"}) == sweep.point_id({"b": "p", "a": 1})
    assert len({sweep.point_id(p) for p in pts}) == 6


@pytest.mark.parametrize(
    "grid, message",
    [({"a": []}, "grid\\['a'\\]"), ({"a": 3}, "grid\\['a'\\]"), ({"a": [[1]]}, "\\[1\\]")],
)
def test_bad_grid_is_named(tmp_path, grid, message):
    with pytest.raises(ValueError, match=message):
        sweep.load_sweep(_spec(tmp_path, grid))


def test_bad_file_is_named(tmp_path):
    f = _spec(tmp_path, {"a": [1]})
    f.write_text("name: t\nnotebook: notebooks/exp.ipynb\ngrid: {a: [1]}\nbogus: 1\n")
    with pytest.raises(ValueError, match="bogus"):
        sweep.load_sweep(f)
    with pytest.raises(ValueError, match="nope.yaml"):
        sweep.load_sweep(tmp_path / "nope.yaml")


def test_run_resume_and_collect(tmp_path):
    spec = sweep.load_sweep(_spec(tmp_path, {"a": [1, 2], "fail": [False, True]}))
    with pytest.raises(RuntimeError):
        sweep.run_sweep(spec, workers=2)
    done = [p for p in sweep.points(spec) if (sweep.point_folder(spec, p) / "result.nc").exists()]
    # the failing points lost nothing already made: the good ones are finished and kept
    assert sorted(p["a"] for p in done) == [1, 2] and not any(p["fail"] for p in done)
    first = {
        sweep.point_folder(spec, p).name: os.stat(sweep.point_folder(spec, p) / "result.nc").st_mtime_ns
        for p in done
    }
    # resume with the failing values removed: finished points are not run again
    spec2 = sweep.load_sweep(_spec(tmp_path, {"a": [1, 2], "fail": [False]}))
    sweep.run_sweep(spec2, workers=1)
    for pid, mtime in first.items():
        assert os.stat(spec2.output_dir / pid / "result.nc").st_mtime_ns == mtime
        assert (spec2.output_dir / pid / "executed.ipynb").exists()
    ds = sweep.collect(spec2)
    assert ds.sizes["point"] == 2
    assert sorted(ds["a"].values.tolist()) == [1, 2]
    assert float(ds["y"].sel(point=ds.point[ds["a"] == 2]).max()) == 4.0


def test_a_kernel_that_dies_at_start_is_started_again_and_no_other_error_is(tmp_path, monkeypatch):
    """jupyter_client's port race ("Address already in use": the kernel dies before its first
    reply) costs a point nothing; an error of the point itself is raised at once."""
    import papermill

    calls = []

    def fake(notebook, out, parameters, **kwargs):
        calls.append(parameters)
        if len(calls) <= n_deaths:
            raise RuntimeError("Kernel died before replying to kernel_info")
        if error is not None:
            raise error
        Path(parameters["result_path"]).write_text("r")
        Path(out).write_text("{}")

    monkeypatch.setattr(papermill, "execute_notebook", fake)
    nb = str(tmp_path / "exp.ipynb")
    for n_deaths, error, expect in ((1, None, None), (sweep.KERNEL_START_ATTEMPTS - 1, None, None),
                                    (sweep.KERNEL_START_ATTEMPTS, None, "died before replying"),
                                    (0, RuntimeError("asked to fail"), "asked to fail")):
        calls.clear()
        folder = tmp_path / f"p{n_deaths}{error is not None}"
        if expect is None:
            assert sweep._execute_point(nb, str(folder), {"a": 1}, "python3") == str(folder / "result.nc")
            assert len(calls) == n_deaths + 1 and (folder / "executed.ipynb").exists()
        else:
            with pytest.raises(RuntimeError, match=expect):
                sweep._execute_point(nb, str(folder), {"a": 1}, "python3")
            assert len(calls) == max(n_deaths, 1) and not (folder / "result.nc").exists()
    assert not sweep.kernel_died_at_start(ValueError("Kernel died before replying to kernel_info"))


def test_shrink_status_and_sweep_files_write_collected(tmp_path, capsys):
    f = _spec(tmp_path, {"a": [1, 2, 3], "b": ["p", "q"]}, {"fail": False})
    spec = sweep.load_sweep(f)
    small = sweep.shrink(spec, tmp_path / "small", grid={"a": [5]}, )
    assert [p["a"] for p in sweep.points(small)] == [5, 5] and small.output_dir == tmp_path / "small"
    with pytest.raises(ValueError, match="'zz'"):
        sweep.shrink(spec, tmp_path / "x", grid={"zz": [1]})
    with pytest.raises(ValueError, match="'a'"):
        sweep.shrink(spec, tmp_path / "x", fixed={"a": 1})
    assert sweep.status(spec) == (0, 6)
    # the CLI path: run every file, then collect atomically into <output_dir>/collected.nc;
    # a null grid value (YAML null -> None) must survive the netCDF file
    f2 = _spec(tmp_path, {"a": [1], "fail": [False, None]})
    assert sweep.main([str(f2), "--workers", "1"]) == 0
    spec2 = sweep.load_sweep(f2)
    assert sweep.status(spec2) == (2, 2)
    import xarray as xr

    with xr.open_dataset(sweep.collected_path(spec2)) as ds:
        assert ds.sizes["point"] == 2
        assert sorted(ds["fail"].values.tolist()) == ["False", "None"]
    assert "2/2 points" in capsys.readouterr().out
    assert not list(spec2.output_dir.glob("*.tmp"))


def test_main_names_a_bad_file(tmp_path, capsys):
    assert sweep.main([str(tmp_path / "nope.yaml")]) == 2
    assert "nope.yaml" in capsys.readouterr().err


def test_the_real_sweep_files_are_valid():
    from pathlib import Path

    from enrs.study.config import load_config
    from enrs.study.experiment import experiment_config

    root = Path(__file__).resolve().parents[1]
    for name in ("r_tuning", "runs_convergence"):
        spec = sweep.load_sweep(root / "sweeps" / f"{name}.yaml")
        for p in sweep.points(spec):
            # every point resolves to a valid configuration (no point fails on its parameters)
            cfg = experiment_config(p["config"], p["runs"], p["seed"], p["duration_s"], p["pr_variance_ft2"])
            assert cfg.name == load_config(p["config"]).name and cfg.duration is None


def test_pseudorange_override_changes_only_the_filter_R():
    from enrs.study.experiment import experiment_config

    base = experiment_config("69-NRS")
    cfg = experiment_config("69-NRS", runs=3, pr_variance_ft2=100)
    pr = [m for m in cfg.measurements if m.name == "gps_pr"][0]
    pr0 = [m for m in base.measurements if m.name == "gps_pr"][0]
    assert pr.R_filter == 100.0 and pr.R_truth == pr0.R_truth and cfg.runs == 3
    others = [m for m in cfg.measurements if m.name != "gps_pr"]
    assert others == [m for m in base.measurements if m.name != "gps_pr"]
    assert cfg.key() != base.key()
    # the thesis value reproduces the configuration itself (same results cache key)
    assert experiment_config("48-ENRS-P", pr_variance_ft2=30.0).key() == experiment_config("48-ENRS-P").key()
    with pytest.raises(ValueError, match="-5"):
        experiment_config("69-NRS", pr_variance_ft2=-5)
    with pytest.raises(ValueError, match="46-CIRIS-P"):
        experiment_config("46-CIRIS-P", pr_variance_ft2=50)
    with pytest.raises(ValueError, match="runs"):
        experiment_config("69-NRS", runs=1)


def test_run_sets_are_nested_under_one_root_seed():
    # run i draws from SeedSequence(seed, spawn_key=(i, stream)): the first n runs of a larger set
    # are the n-run set, so runs_convergence's points are nested
    from enrs import engine
    from enrs.study.experiment import experiment_config
    from enrs.study.problem import build_problem

    prob = engine.prepare(build_problem(experiment_config("22-DGPS-P", duration_s=60.0)))
    a = engine.run_monte_carlo(prob, runs=2, seed=1991)
    b = engine.run_monte_carlo(prob, runs=5, seed=1991)
    np.testing.assert_allclose(b.q_error[:2], a.q_error, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(b.error[:2], a.error, rtol=1e-12, atol=1e-12)


def test_sweeps_sharing_a_folder_run_common_points_once(tmp_path):
    spec = sweep.load_sweep(_spec(tmp_path, {"a": [1, 2]}, {"b": "p"}))
    s1 = sweep.shrink(spec, tmp_path / "shared", grid={"a": [1, 2]})
    s2 = sweep.shrink(spec, tmp_path / "shared", grid={"a": [2, 3]})
    todo, results = sweep._plan([s1, s2])
    assert sorted(p["a"] for *_, p in todo) == [1, 2, 3]
    assert results[0][1] == results[1][0]  # the common point's result file is the same
