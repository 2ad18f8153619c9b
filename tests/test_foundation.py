"""Checks on the project's foundation: environment files, notebooks, book layout, lint, CI script."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import nbformat
import pytest
import yaml
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

REPO = Path(__file__).resolve().parent.parent
BOOK = REPO / "book"
NOTEBOOKS = sorted((REPO / "notebooks").glob("*.ipynb"))
NOTES = sorted((REPO / "docs" / "notes").glob("*.md"))

sys.path.insert(0, str(REPO / "scripts"))
sys.path.insert(0, str(REPO / "book" / "_ext"))
import compile_bytecode  # noqa: E402
import enrs_notes  # noqa: E402
import nb_params  # noqa: E402
import sync_environment  # noqa: E402


def _pyproject() -> dict:
    return tomllib.loads((REPO / "pyproject.toml").read_text())


def _pins() -> dict[str, str]:
    pins = sync_environment.read_pins(REPO / "constraints.txt")
    return {canonicalize_name(name): version for name, version in pins.items()}


# ---- environment -------------------------------------------------------------------------------
def test_every_requirement_is_pinned_within_its_range():
    project = _pyproject()["project"]
    requirements = [Requirement(r) for r in project["dependencies"]]
    for extra in ("test", "book"):
        requirements += [Requirement(r) for r in project["optional-dependencies"][extra]]
    pins = _pins()
    for req in requirements:
        name = canonicalize_name(req.name)
        assert name in pins, f"{req.name} is not pinned in constraints.txt"
        assert req.specifier.contains(pins[name], prereleases=True), (
            f"constraints.txt pins {req.name}=={pins[name]}, outside pyproject's {req}"
        )
        if "distributed" in req.extras:  # dask[distributed]: the extra's package is pinned too
            assert "distributed" in pins, "dask[distributed] without a pinned distributed"


def test_requested_ranges():
    deps = {Requirement(r).name: Requirement(r) for r in _pyproject()["project"]["dependencies"]}
    assert str(deps["filterpy"].specifier) in {"<3,>=2", ">=2,<3"}
    assert deps["jupyter-book"].specifier.contains("1.0.4") and not deps["jupyter-book"].specifier.contains(
        "2.0.0"
    )
    assert {"netCDF4", "h5netcdf"} & set(deps), "xarray needs a netCDF engine"
    assert _pyproject()["project"]["requires-python"] == ">=3.11"
    assert _pyproject()["project"]["scripts"]["enrs"] == "enrs.cli:main"


def test_environment_yml_matches_constraints():
    env = yaml.safe_load((REPO / "environment.yml").read_text())
    deps = env["dependencies"]
    assert "python=3.11" in deps and "pip" in deps
    pip_section = next(d["pip"] for d in deps if isinstance(d, dict))
    assert "-e .[test,book]" in pip_section
    env_pins = dict(line.split("==") for line in pip_section if "==" in line)
    expected = {
        name: version
        for name, version in sync_environment.read_pins(REPO / "constraints.txt").items()
        if name.lower() not in sync_environment.CONDA_PROVIDED
    }
    assert env_pins == expected, "environment.yml is stale: run `python scripts/sync_environment.py`"
    # Byte-for-byte what the generator writes, so hand edits are caught too.
    assert (REPO / "environment.yml").read_text() == sync_environment.render(
        sync_environment.read_pins(REPO / "constraints.txt")
    )


def test_makefile_installs_constrained_and_has_the_targets():
    text = (REPO / "Makefile").read_text()
    # both installers take the exact pins of constraints.txt (uv first, pip where uv fails)
    assert re.search(r"^PIP_INSTALL := .*pip install .*-c constraints\.txt$", text, flags=re.M)
    assert re.search(r"^UV_INSTALL := .*uv pip install .*-c constraints\.txt$", text, flags=re.M)
    assert "$(PIP_INSTALL) --no-build-isolation -e '.[test,book]'" in text
    assert "$(UV_INSTALL) --no-build-isolation -e '.[test,book]'" in text
    for target in ("book", "test", "sweep", "clean"):
        assert re.search(rf"^{target}:", text, flags=re.M), f"no `{target}` target"
    assert "enrs sweep" in text and "papermill" in text and "-f $(PARAMS_DIR)" in text


def test_uv_installs_write_the_bytecode_of_the_imported_stacks_or_of_everything():
    """uv's install is followed by scripts/compile_bytecode.py, and by compileall where that fails."""
    text = (REPO / "Makefile").read_text()
    assert "--compile-bytecode" not in text.split("UV_INSTALL :=", 1)[1].splitlines()[0]
    assert re.search(r"^COMPILE_BYTECODE := \$\(BIN\)/python scripts/compile_bytecode\.py \|\| "
                     r"\$\(BIN\)/python -m compileall .*\$\(VENV\)/lib$", text, flags=re.M)
    assert "$(COMPILE_BYTECODE)" in text.split("$(STAMP):", 1)[1].split("touch $@", 1)[0]


def test_the_bytecode_list_is_the_pinned_environments():
    """scripts/bytecode_modules.txt is recorded for the committed constraints.txt (``make lock``
    records both), and its files are this venv's: a stale list would make every fresh venv fall
    back to importing the stacks, a wrong one compile files no process imports."""
    listed = compile_bytecode.read_list()
    assert listed is not None, ("bytecode_modules.txt is missing or for other constraints: run make lock, "
                                "or scripts/compile_bytecode.py --record in a venv of constraints.txt")
    assert len(listed) > 3000 and all(f.endswith(".py") and not f.startswith("/") for f in listed)
    lock = REPO / "Makefile"
    recipe = lock.read_text().split("\nlock:", 1)[1].split("\n\n", 1)[0]
    assert recipe.index("> constraints.txt") < recipe.index("compile_bytecode.py --record")
    if Path(sys.prefix).resolve() == (REPO / ".venv").resolve():  # the project's own venv
        site = compile_bytecode.site_packages()
        present = sum((site / f).exists() for f in listed)
        assert present >= 0.99 * len(listed), f"{len(listed) - present} listed files are not installed"


def test_a_missing_or_stale_bytecode_list_is_not_used(tmp_path):
    constraints = tmp_path / "c.txt"
    constraints.write_text("numpy==2.0.0\n")
    listing = tmp_path / "list.txt"
    assert compile_bytecode.read_list(listing, constraints) is None
    listing.write_text(f"# constraints {compile_bytecode.constraints_digest(constraints)}\na/b.py\n")
    assert compile_bytecode.read_list(listing, constraints) == ["a/b.py"]
    constraints.write_text("numpy==2.0.1\n")  # the pins changed without a new list
    assert compile_bytecode.read_list(listing, constraints) is None
    assert compile_bytecode.main(["--bogus"]) == 2


@pytest.mark.parametrize("workers", [1, 2])
def test_compiled_bytecode_is_what_the_import_system_reads(tmp_path, monkeypatch, workers):
    """The .pyc that compile_files writes is the one an import under PYTHONDONTWRITEBYTECODE uses:
    the source is then changed to another text of the same size and stamp, and the import still
    gives the compiled value (it read the bytecode, validated by the source's stamp)."""
    import importlib.util

    monkeypatch.setenv("SOURCE_DATE_EPOCH", "0")  # would select hash-checked bytecode in py_compile
    mods = []
    for i in range(3):
        src = tmp_path / f"bc_mod{i}.py"
        src.write_text(f"VALUE = {i + 1}\n")
        mods.append(src)
    assert compile_bytecode.compile_files([*map(str, mods), str(tmp_path / "absent.py")], workers) == 3
    for i, src in enumerate(mods):
        pyc = Path(importlib.util.cache_from_source(str(src)))
        assert int.from_bytes(pyc.read_bytes()[4:8], "little") == 0  # flags 0: the source-stamp form
        st = src.stat()
        src.write_text(f"VALUE = {i + 7}\n")  # the same size
        os.utime(src, ns=(st.st_atime_ns, st.st_mtime_ns))
    code = (f"import sys; sys.path.insert(0, {str(tmp_path)!r}); "
            "import bc_mod0, bc_mod1, bc_mod2; print(bc_mod0.VALUE, bc_mod1.VALUE, bc_mod2.VALUE)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, "PYTHONDONTWRITEBYTECODE": "1"}).stdout
    assert out.split() == ["1", "2", "3"]


def test_the_venv_gets_pip_before_any_use_of_its_pip():
    """The venv is made without pip (uv comes from the interpreter's pip); each path that runs the
    venv's pip (no usable outer pip, INSTALLER=pip, uv failing) gives it pip from ensurepip first."""
    text = (REPO / "Makefile").read_text()
    assert "$(PYTHON) -m venv --without-pip $(VENV)" in text.split("$(BIN)/python:", 1)[1].split("\n\n", 1)[0]
    recipe = text.split("$(STAMP): pyproject.toml", 1)[1].split("touch $@", 1)[0]
    uses = [m.start() for m in re.finditer(r"\$\(PIP_INSTALL\)", recipe)]
    assert uses and all(recipe[:u].rstrip().endswith("$(VENV_PIP) &&") or "$(PIP_INSTALL) pip setuptools" in
                        recipe[u - 60:u] for u in uses), recipe
    assert "ensurepip" in text.split("VENV_PIP :=", 1)[1].splitlines()[0]


def test_every_module_of_the_bytecode_stacks_is_installed():
    """A renamed or dropped dependency would silently leave its stack without bytecode."""
    import importlib.util

    path = REPO / "scripts" / "compile_bytecode.py"
    spec = importlib.util.spec_from_file_location("compile_bytecode", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    missing = [f"{stack}: {name}" for stack, names in mod.STACKS.items() for name in names
               if not mod.module_exists(name)]
    assert not missing, missing
    assert not mod.module_exists("sphinx.no_such_module") and not mod.module_exists("no_such_package.*")


def test_every_test_queued_first_exists():
    """conftest.SLOW_FIRST names tests by node id: a renamed test would silently leave the queue."""
    import conftest

    for nodeid in conftest.SLOW_FIRST:
        path, name = nodeid.split("::")
        assert re.search(rf"^def {re.escape(name)}\(", (REPO / path).read_text(), flags=re.M), nodeid


def test_constraints_parser_rejects_a_loose_line(tmp_path):
    bad = tmp_path / "c.txt"
    bad.write_text("numpy>=2\n")
    with pytest.raises(ValueError, match="numpy>=2"):
        sync_environment.read_pins(bad)


# ---- notebooks ---------------------------------------------------------------------------------
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_is_committed_clean_with_a_parameters_cell(path):
    nb = nbformat.read(path, as_version=4)
    code = [c for c in nb.cells if c.cell_type == "code"]
    dirty = [i for i, c in enumerate(code) if c.get("outputs") or c.get("execution_count") is not None]
    assert not dirty, f"{path.name}: code cells {dirty} have outputs or execution counts (clear them)"
    assert code and "parameters" in code[0].metadata.get("tags", []), (
        f"{path.name}: the first code cell must be tagged 'parameters'"
    )
    assert nb.metadata.get("kernelspec", {}).get("name", "python3") == "python3"
    assert nb.cells[0].cell_type == "markdown" and nb.cells[0].source.lstrip().startswith("# "), (
        f"{path.name}: the first cell must be a markdown title"
    )


def test_every_notebook_is_in_the_toc_and_every_toc_entry_exists(toc_files):
    toc = toc_files
    executed = {f.split("/", 1)[1] for f in toc if f.startswith("executed/")}
    stems = {p.stem for p in NOTEBOOKS}
    assert stems == executed, (
        f"not in the toc: {sorted(stems - executed)}; no notebook: {sorted(executed - stems)}"
    )
    pages = [f for f in toc if not f.startswith("executed/")]
    missing = [f for f in pages if not any((BOOK / f"{f}{ext}").exists() for ext in (".md", ".ipynb"))]
    assert not missing, f"toc entries without a file: {missing}"
    assert len(set(toc)) == len(toc), "a page is listed twice in the toc"


def test_book_params_name_existing_notebooks():
    data = yaml.safe_load((BOOK / "params.yaml").read_text()) or {}
    for stem in data:
        assert isinstance(nb_params.notebook_params(BOOK / "params.yaml", stem), dict)


def test_book_params_reject_an_unknown_notebook(tmp_path):
    bad = tmp_path / "params.yaml"
    bad.write_text("99_nonexistent:\n  runs: 3\n")
    with pytest.raises(ValueError, match="99_nonexistent"):
        nb_params.notebook_params(bad, "01_introduction")


def test_book_params_reject_a_parameter_the_notebook_does_not_have(tmp_path):
    bad = tmp_path / "params.yaml"
    bad.write_text("05_results:\n  runs: 3\n  rnus: 4\n")
    with pytest.raises(ValueError, match="05_results has no parameter 'rnus'"):
        nb_params.notebook_params(bad, "05_results")
    assert nb_params.notebook_params(BOOK / "params.yaml", "05_results")  # the book's own entries pass


def test_all_parameter_files_in_one_process_touch_only_what_changed(tmp_path):
    """``--dir`` writes every notebook's file at once, rewriting only those whose entry changed
    (what lets make re-execute just those notebooks); a bad entry is one line, exit 1."""
    params = tmp_path / "params.yaml"
    params.write_text("05_results:\n  runs: 3\n")
    out = tmp_path / "p"
    stems = ["05_results", "01_introduction"]
    assert nb_params.main(["--dir", str(out), str(params), *stems]) == 0
    assert yaml.safe_load((out / "05_results.yaml").read_text()) == {"runs": 3}
    assert yaml.safe_load((out / "01_introduction.yaml").read_text()) == {}
    stamps = {s: (out / f"{s}.yaml").stat().st_mtime_ns for s in stems}
    os.utime(out / "01_introduction.yaml", ns=(1, 1))  # an old file: any rewrite would show
    params.write_text("05_results:\n  runs: 4\n")
    assert nb_params.main(["--dir", str(out), str(params), *stems]) == 0
    assert (out / "01_introduction.yaml").stat().st_mtime_ns == 1
    assert yaml.safe_load((out / "05_results.yaml").read_text()) == {"runs": 4}
    assert (out / "05_results.yaml").stat().st_mtime_ns >= stamps["05_results"]
    params.write_text("05_results:\n  rnus: 4\n")
    assert nb_params.main(["--dir", str(out), str(params), *stems]) == 1
    assert nb_params.main(["--dir"]) == 2
    # the Makefile writes them so, once, before any notebook
    text = (REPO / "Makefile").read_text()
    assert re.search(r"^params: FORCE.*\n\t@\$\(BIN\)/python scripts/nb_params\.py --dir \$\(PARAMS_DIR\) "
                     r"\$\(PARAMS\) \$\(patsubst notebooks/%\.ipynb,%,\$\(NOTEBOOKS\)\)$", text, flags=re.M)
    assert "$(NB_PARAMS): params ;" in text
    assert re.search(r"^\$\(EXEC_DIR\)/%\.ipynb: notebooks/%\.ipynb \$\(PARAMS_DIR\)/%\.yaml ", text,
                     flags=re.M)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_papermill_sees_every_parameter(path, caplog):
    """papermill's line parser skips a line with two '=' (a comment "None = ..." was one): it then
    warns "Passed unknown parameter" at every build although the value is injected."""
    import papermill

    from enrs.study.sweep import notebook_parameters

    with caplog.at_level("WARNING", logger="papermill"):
        seen = set(papermill.inspect_notebook(str(path)))
    assert seen == notebook_parameters(path), caplog.text


def test_book_toc_covers_the_thesis_structure(toc_files):
    toc = yaml.safe_load((BOOK / "_toc.yml").read_text())
    chapters = [c["file"] for c in toc["parts"][0]["chapters"]]
    assert [c.split("/")[1][:2] for c in chapters] == ["01", "02", "03", "04", "05", "06"]
    nrs = toc["parts"][0]["chapters"][2]
    assert [s["file"] for s in nrs["sections"]] == [
        "executed/03a_scenario",
        "executed/03b_ins_model",
        "executed/03c_aiding_models",
    ]
    for letter in "abcdefghijk":  # Appendices A-K, as notebooks (or markdown pages until written)
        assert any(f.split("/")[-1].startswith(f"appendix_{letter}") for f in toc_files), letter
    for page in ("reproduction_notes", "how_to_rerun", "bibliography"):
        assert page in toc_files


def test_book_config_is_offline_strict_and_numbered():
    config = yaml.safe_load((BOOK / "_config.yml").read_text())
    assert config["execute"]["execute_notebooks"] == "off"
    assert "sphinx-mathjax-offline" in config["sphinx"]["extra_extensions"]
    sphinx = config["sphinx"]["config"]
    assert sphinx["numfig"] is True and sphinx["math_numfig"] is True
    assert {"dollarmath", "amsmath"} <= set(config["parse"]["myst_enable_extensions"])
    assert config["bibtex_bibfiles"] == ["references.bib"]


def test_reproduction_notes_page_includes_every_fragment():
    page = (BOOK / "reproduction_notes.md").read_text()
    assert enrs_notes.MARKER in page
    config = yaml.safe_load((BOOK / "_config.yml").read_text())
    assert config["sphinx"]["local_extensions"]["enrs_notes"] == "_ext"
    toc = yaml.safe_load((BOOK / "_toc.yml").read_text())
    notes = next(c for part in toc["parts"] for c in part["chapters"] if c["file"] == "reproduction_notes")
    assert {"glob": enrs_notes.STUB_GLOB} in notes["sections"]  # the fragments' pages, generated
    stems = [p.stem for p in NOTES]
    assert {"scenario", "ins", "aiding", "engine", "book"} <= set(stems)
    order = enrs_notes.fragment_order(stems)
    assert sorted(order) == sorted(stems) and order[0] == "scenario" and order[-1] == "book"
    for note in NOTES:
        first = next(line for line in note.read_text().splitlines() if line.strip())
        assert first.startswith("# "), f"{note.name} must start with a '# ' heading"


def test_a_new_notes_fragment_gets_its_page_with_no_edit(tmp_path):
    """A fragment added to docs/notes (say anomaly.md) gets a stub page under book/notes; a removed
    one loses it; the pipeline's parts come first, the book last."""
    (tmp_path / "book").mkdir()
    notes = tmp_path / "docs" / "notes"
    notes.mkdir(parents=True)
    for stem in ("book", "scenario", "anomaly"):
        (notes / f"{stem}.md").write_text(f"# {stem}\n\n- **A note** (thesis silent): text.\n")
    enrs_notes.write_stubs(tmp_path / "book")
    stubs = tmp_path / "book" / enrs_notes.STUB_DIR
    assert sorted(p.stem for p in stubs.glob("*.md")) == ["anomaly", "book", "scenario"]
    assert enrs_notes.STUB_MARKER in (stubs / "anomaly.md").read_text()
    assert enrs_notes._stems(tmp_path / "book") == ["scenario", "anomaly", "book"]
    assert "(notes/anomaly.md)" in enrs_notes.summary_text(tmp_path / "book")
    (notes / "anomaly.md").unlink()
    enrs_notes.write_stubs(tmp_path / "book")
    assert not (stubs / "anomaly.md").exists()


def test_notes_fragment_text_as_the_page_shows_it():
    text = ("# Part\n\n## Reproduction notes\n\n- **Earth model** (thesis silent): 1e-6 g, ft^2, 340 deg,\n"
            "  sigma_true of dtheta_x; `ft^2 sigma_1` and $x^2$ stay.\n"
            "- **(4,5)** (Table B.1): printed `omega_it_x`; used `omega_it_z`, and t_k:\n\n"
            "  $$\\begin{aligned}\n  e &= k_1 \\sigma_1 \\\\\n  \\end{aligned}$$\n")
    out = enrs_notes.fragment_text("part", text)
    assert "Reproduction notes" not in out  # the page title, not repeated
    assert "(notes-part-earth-model)=" in out and "(notes-part-4-5)=" in out
    assert "10\u207b\u2076 g, ft\u00b2, 340\u00b0" in out
    assert "$\\sigma_\\text{true}$ of $\\delta\\theta_x$" in out
    assert "`ft^2 sigma_1` and $x^2$ stay" in out  # code and math as written
    assert "and $t_{k}$:" in out and "  e &= k_1 \\sigma_1 \\\\\n" in out  # a display block too
    kinds = [enrs_notes.kind(b) for b in enrs_notes.bullets("part", text)]
    assert kinds == ["silent", "corrected"]


# ---- lint and CI ---------------------------------------------------------------------------------
def test_ruff_check_passes(venv_bin):
    proc = subprocess.run(
        [venv_bin("ruff"), "check", "--output-format", "concise", "."],
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]


def test_ci_script_is_strict_bash_and_runs_the_readme_command():
    script = REPO / ".ci" / "run"
    text = script.read_text()
    assert text.startswith("#!/usr/bin/env bash")
    assert "set -euo pipefail" in text
    assert re.search(r"^\s*make test\b", text, flags=re.M)
    assert not re.search(r"^[^#\n]*\bpytest\b", text, flags=re.M), ".ci/run runs `make test` only"
    proc = subprocess.run(["bash", "-n", str(script)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    readme = (REPO / "README.md").read_text()
    assert "make book" in readme and "make test" in readme


def test_make_test_gets_the_browser_or_says_how(tmp_path):
    """scripts/ensure_chromium.sh: present -> nothing; a bad path -> one line naming it, at once."""
    script = REPO / "scripts" / "ensure_chromium.sh"
    fake = tmp_path / "chromium"
    fake.write_text("#!/bin/sh\n")
    fake.chmod(0o755)
    ok = subprocess.run(["bash", str(script)], env={**os.environ, "ENRS_CHROMIUM": str(fake)},
                        capture_output=True, text=True, timeout=30)
    assert ok.returncode == 0 and ok.stdout == ok.stderr == ""
    missing = tmp_path / "nowhere" / "chromium"
    bad = subprocess.run(["bash", str(script)], env={**os.environ, "ENRS_CHROMIUM": str(missing)},
                         capture_output=True, text=True, timeout=30)
    assert bad.returncode != 0
    assert bad.stderr.count("\n") == 1 and str(missing) in bad.stderr
    makefile = (REPO / "Makefile").read_text()
    recipe = makefile.split("\ntest:", 1)[1].split("\n\n", 1)[0]
    assert recipe.index("ensure_chromium.sh") < recipe.index("pytest"), "the browser check comes first"
