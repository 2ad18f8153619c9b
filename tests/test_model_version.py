"""The results cache key follows the code and data that make results, and nothing else."""

import shutil

from enrs.study import config, version


def test_model_version_tracks_model_data_not_presentation(tmp_path):
    root = config.CONFIG_DIR.parent
    shutil.copytree(root / "enrs", tmp_path / "enrs", ignore=shutil.ignore_patterns("__pycache__"))
    # the outputs and caches under data/ (GBs while the book tests fill them) are no inputs of the digest
    shutil.copytree(root / "data", tmp_path / "data",
                    ignore=shutil.ignore_patterns("results", "sweeps", "cache"))
    base = version._model_version(tmp_path)
    assert base == version._model_version(tmp_path) == version.MODEL_VERSION
    (tmp_path / "enrs" / "report" / "tables.py").write_text("# presentation only\n")
    (tmp_path / "enrs" / "study" / "sweep.py").write_text("# not in the results cache\n")
    assert version._model_version(tmp_path) == base
    params = tmp_path / "data" / "ln93_parameters.csv"
    params.write_text(params.read_text() + "\n")
    changed = version._model_version(tmp_path)
    assert changed != base
    (tmp_path / "enrs" / "engine" / "kalman.py").write_text("# another engine\n")
    assert version._model_version(tmp_path) not in (base, changed)
