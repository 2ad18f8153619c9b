"""The digest of the result-computing code and data: part of every results cache key."""

from __future__ import annotations

from pathlib import Path

#: What can change a cached result: the world, the models and the engine, and the study modules
#: that turn a configuration into a Problem and store its result. Presentation (report, cli) and
#: the analyses that do not go through the results cache (Appendix C, the precision study, the
#: sweeps) are left out, so editing them does not invalidate the cache.
_RESULT_CODE = ("scenario", "models", "engine", "study/config.py", "study/problem.py", "study/results.py",
                "study/budget.py", "study/version.py")


def _model_version(root: Path | None = None) -> str:
    """A digest of every source and data file that can change a result.

    The digest covers the package's computing code (:data:`_RESULT_CODE`) and the model data
    files (parameters, profiles, the constellation and the sites). It is part of the results
    cache key, so a result file made by other code or other parameters is never reused: no
    hand-bumped version to forget.
    """
    import hashlib

    root = Path(__file__).resolve().parents[2] if root is None else Path(root)
    pkg = root / "enrs"
    data = root / "data"
    files: list[Path] = []
    for part in _RESULT_CODE:
        path = pkg / part
        files += sorted(path.rglob("*.py")) if path.is_dir() else [path]
    files += sorted(p for ext in ("*.csv", "*.yaml") for p in data.glob(ext))
    files += sorted((data / "profiles").glob("*.yaml"))
    h = hashlib.sha256()
    for f in files:
        h.update(str(f.relative_to(pkg.parent)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


#: Digest of the result-computing code and data (see :func:`_model_version`); part of the
#: results cache key (enrs.study.results), so stale result files are never reused.
MODEL_VERSION = _model_version()
