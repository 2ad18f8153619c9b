"""Write environment.yml (conda) from constraints.txt, so both describe the same environment.

Usage: ``python scripts/sync_environment.py`` (run by ``make lock``; tests/test_foundation.py
checks the two files agree). Conda supplies Python and pip; every other package is installed by
pip at the exact version of constraints.txt, then the package itself, editable, with its extras.
"""

from __future__ import annotations

import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
# Installer tooling: conda provides pip itself; setuptools/wheel come with it; uv is the Makefile's
# installer, not a dependency.
CONDA_PROVIDED = {"pip", "setuptools", "wheel", "uv"}
PYTHON = "3.11"

HEADER = """\
# Conda environment equal to the pip one: `conda env create -f environment.yml`, then
# `conda activate enrs`. Generated from constraints.txt by scripts/sync_environment.py (make lock);
# do not edit the pins by hand.
"""


def read_pins(path: Path) -> dict[str, str]:
    """Return ``{name: version}`` of the ``name==version`` lines of a constraints file.

    Raises
    ------
    ValueError
        On a line that is neither a comment nor an exact pin.
    """
    pins = {}
    for number, raw in enumerate(path.read_text().splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        name, sep, version = line.partition("==")
        if not sep or not name or not version:
            raise ValueError(f"{path}:{number}: not an exact pin: {raw!r}")
        pins[name.strip()] = version.strip()
    return pins


def render(pins: dict[str, str]) -> str:
    """Return the text of environment.yml for the given pins."""
    lines = [
        HEADER,
        "name: enrs",
        "channels:",
        "  - conda-forge",
        "dependencies:",
        f"  - python={PYTHON}",
        "  - pip",
        "  - pip:",
    ]
    lines += [
        f"      - {name}=={version}"
        for name, version in sorted(pins.items(), key=lambda kv: kv[0].lower())
        if name.lower() not in CONDA_PROVIDED
    ]
    lines.append("      - -e .[test,book]")
    return "\n".join(lines) + "\n"


def main() -> int:
    text = render(read_pins(REPO / "constraints.txt"))
    (REPO / "environment.yml").write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
