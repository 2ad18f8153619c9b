"""Write notebooks' papermill parameters from book/params.yaml, touching each file only on change.

Usage: ``python scripts/nb_params.py --dir OUT_DIR book/params.yaml STEM ...`` writes
``OUT_DIR/STEM.yaml`` for each notebook, all in one process (the Makefile's, once per build: a
process per file cost 0.4 s for a notebook with an entry, mostly the import of the package that
checks the names).

``book/params.yaml`` maps a notebook's file stem (``05_results``) to a mapping of papermill
parameters. Writing the output only when its content changes lets make re-execute just the
notebook whose parameters changed, although all of them live in one file.
"""

from __future__ import annotations

import sys
from pathlib import Path

import yaml

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"


def notebook_params(params_file: Path, stem: str) -> dict:
    """Return the papermill parameters of notebook ``stem`` from ``params_file``.

    Parameters
    ----------
    params_file : Path
        YAML file mapping notebook stems to parameter mappings (may be empty).
    stem : str
        File stem of a notebook under ``notebooks/``.

    Returns
    -------
    dict
        The notebook's parameters; empty when it is not listed.

    Raises
    ------
    ValueError
        If the file is not a mapping, names a notebook that does not exist, gives a notebook
        something other than a mapping of parameters, or a parameter its ``parameters`` cell
        does not assign (papermill would only warn, and the notebook would run with its default).
    """
    data = yaml.safe_load(params_file.read_text()) or {}
    if not isinstance(data, dict):
        raise ValueError(
            f"{params_file}: expected a mapping of notebook -> parameters, got {type(data).__name__}"
        )
    known = {p.stem for p in NOTEBOOKS.glob("*.ipynb")}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(f"{params_file}: unknown notebook(s) {', '.join(map(str, unknown))}")
    entry = data.get(stem) or {}
    if not isinstance(entry, dict):
        raise ValueError(f"{params_file}: parameters of {stem!r} must be a mapping, got {entry!r}")
    if entry:
        from enrs.study.sweep import notebook_parameters

        unknown = sorted(set(entry) - notebook_parameters(NOTEBOOKS / f"{stem}.ipynb"))
        if unknown:
            raise ValueError(f"{params_file}: {stem} has no parameter {', '.join(map(repr, unknown))}")
    return entry


def write_params(params_file: Path, stem: str, out: Path) -> None:
    """Write notebook ``stem``'s parameters (:func:`notebook_params`) to ``out`` as YAML when they
    differ from what it holds (raises ValueError as that does)."""
    text = yaml.safe_dump(notebook_params(params_file, stem), sort_keys=True)
    if not out.exists() or out.read_text() != text:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text)


def main(argv: list[str]) -> int:
    if len(argv) < 3 or argv[0] != "--dir":
        print("usage: nb_params.py --dir OUT_DIR PARAMS.yaml STEM ...", file=sys.stderr)
        return 2
    out_dir, params_file, stems = Path(argv[1]), Path(argv[2]), argv[3:]
    try:
        for stem in stems:
            write_params(params_file, stem, out_dir / f"{stem}.yaml")
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
