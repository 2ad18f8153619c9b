"""Sphinx extension: render every reproduction-notes fragment of docs/notes/ on one page.

Engineers add fragments (``docs/notes/<part>.md``, each opening with a ``# `` heading) as the
replication grows. ``book/reproduction_notes.md`` carries the marker line ``{notes-fragments}``;
when Sphinx reads that page the marker becomes the text of every fragment, each heading shifted one
level down, so a new fragment appears without editing the page. A fragment's own "Reproduction
notes" sub-heading is dropped: on this page it would only repeat the page's title. The page is
re-read on every build, because a new fragment is not yet a dependency Sphinx knows of.
"""

from __future__ import annotations

import re
from pathlib import Path

from sphinx.application import Sphinx

PAGE = "reproduction_notes"
MARKER = "{notes-fragments}"
# The pipeline's order (scenario -> models -> engine -> results -> book); other fragments follow
# alphabetically, before the book's own notes.
FIRST = ("scenario", "ins", "ins_core", "aiding", "engine")
LAST = ("book",)


def fragment_order(stems: list[str]) -> list[str]:
    """Order fragment stems: pipeline parts first, then the rest alphabetically, the book last."""
    first = [s for s in FIRST if s in stems]
    last = [s for s in LAST if s in stems]
    middle = sorted(set(stems) - set(first) - set(last))
    return first + middle + last


def _notes_dir(app: Sphinx) -> Path:
    return (Path(app.srcdir) / ".." / "docs" / "notes").resolve()


#: A heading that repeats the page's title (dropped; its section's text stays).
_TITLE_AGAIN = re.compile(r"^#{1,6}\s+reproduction notes\s*$", re.I)


def fragment_text(text: str) -> str:
    """A fragment as it appears on the page: headings one level down, "Reproduction notes" dropped."""
    out, fence = [], False
    for line in text.splitlines():
        if line.lstrip().startswith(("```", "~~~")):
            fence = not fence
        if not fence and _TITLE_AGAIN.match(line):
            continue
        out.append("#" + line if not fence and re.match(r"#{1,5}\s", line) else line)
    return "\n".join(out) + "\n"


def _expand(app: Sphinx, docname: str, source: list[str]) -> None:
    if docname != PAGE or MARKER not in source[0]:
        return
    stems = fragment_order([p.stem for p in _notes_dir(app).glob("*.md")])
    blocks = [fragment_text((_notes_dir(app) / f"{stem}.md").read_text()) for stem in stems]
    source[0] = source[0].replace(MARKER, "\n".join(blocks))


def _always_reread(app: Sphinx, env, added, changed, removed) -> list[str]:
    return [PAGE] if PAGE in env.found_docs else []


def setup(app: Sphinx) -> dict:
    app.connect("source-read", _expand)
    app.connect("env-get-outdated", _always_reread)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
