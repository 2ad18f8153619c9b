"""Sphinx extension: the reproduction notes, one page per docs/notes/ fragment, and a summary.

Engineers add fragments (``docs/notes/<part>.md``, each opening with a ``# `` heading, its bullets
opening with a bold lead: ``- **What** (thesis reference): ...``) as the replication grows; the
book picks a new fragment up with no edit anywhere:

* before the table of contents is read, a stub page ``book/notes/<part>.md`` is written for every
  fragment (stale stubs are removed; the folder is generated, not versioned). ``_toc.yml`` lists
  them under the notes page with the glob ``notes/*``, which this extension then replaces by the
  stubs in the pipeline's order (:func:`fragment_order`);
* when Sphinx reads a stub, its marker becomes the fragment's text (a heading that only repeats
  "Reproduction notes" is dropped, and every bullet gets a label to link to); the fragment is a
  dependency of its page, so an edit rebuilds it;
* ``book/reproduction_notes.md``'s marker ``{notes-summary}`` becomes a short list per fragment of
  its corrections of the printed thesis and its choices where the thesis is silent, each linking
  to its bullet. The grouping follows the bullet's own words ("printed ... used", "thesis
  silent", ...): see :func:`kind`.
"""

from __future__ import annotations

import re
from pathlib import Path

from sphinx.application import Sphinx
from sphinx.config import Config

PAGE = "reproduction_notes"
#: The notes page's marker (the summary) and a stub page's marker (its fragment's text).
MARKER = "{notes-summary}"
STUB_MARKER = "{notes-fragment}"
#: Folder of the generated stub pages, relative to the book root; _toc.yml globs it.
STUB_DIR = "notes"
STUB_GLOB = f"{STUB_DIR}/*"
# The pipeline's order (scenario -> models -> engine -> results -> studies); other fragments follow
# alphabetically, before the book's own notes.
FIRST = ("scenario", "ins", "ins_core", "aiding", "chapters", "engine", "readings", "precision",
         "appendix_c", "beyond", "sweeps")
LAST = ("book",)


def fragment_order(stems: list[str]) -> list[str]:
    """Order fragment stems: pipeline parts first, then the rest alphabetically, the book last."""
    first = [s for s in FIRST if s in stems]
    last = [s for s in LAST if s in stems]
    middle = sorted(set(stems) - set(first) - set(last))
    return first + middle + last


def _notes_dir(srcdir: str | Path) -> Path:
    return (Path(srcdir) / ".." / "docs" / "notes").resolve()


def _stems(srcdir: str | Path) -> list[str]:
    return fragment_order([p.stem for p in _notes_dir(srcdir).glob("*.md")])


#: A heading that repeats the notes page's title (dropped; its section's text stays).
_TITLE_AGAIN = re.compile(r"^#{1,6}\s+reproduction notes\s*$", re.I)
#: A top-level bullet with a bold lead, and the thesis reference in parentheses after it.
_BULLET = re.compile(r"^- \*\*(?P<lead>.+?)\*\*:?(?:\s*\((?P<ref>[^()]*(?:\([^()]*\)[^()]*)*)\))?")


def _slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-")[:48].strip("-") or "item"


def bullets(stem: str, text: str) -> list[dict]:
    """The fragment's top-level bold-lead bullets: lead, reference, body, line and label."""
    lines, found, seen, fence = text.splitlines(), [], set(), False
    for i, line in enumerate(lines):
        if line.lstrip().startswith(("```", "~~~")):
            fence = not fence
        m = None if fence else _BULLET.match(line)
        if not m:
            continue
        end = i + 1
        while end < len(lines) and (lines[end].startswith((" ", "\t")) or not lines[end].strip()):
            end += 1
        label = base = f"notes-{stem}-{_slug(m['lead'])}"
        n = 2
        while label in seen:
            label, n = f"{base}-{n}", n + 1
        seen.add(label)
        found.append({"lead": m["lead"], "ref": m["ref"] or "", "line": i, "label": label,
                      "body": "\n".join(lines[i:end])})
    return found


_SILENT = re.compile(
    r"thesis(?: is)? silent|silent on|not in the thesis|no thesis (?:reference|rule|value)|"
    r"thesis gives no|thesis does not (?:say|give)|not public|thesis prints no|printed none|"
    r"thesis only says|thesis defers|gives no formula|not a thesis value", re.I)
_CORRECTED = re.compile(
    r"\bprinted\b(?:(?!\bas printed\b).)*?;\s*(?:the \w+ is|used|read|it is|the second is)|"
    r"typesetting slip|printed twice", re.I | re.S)
#: A stand-in says so in its lead or reference ("survey not public"), or says why ("the LN-93
#: gains are not public"); a note that only uses the stand-ins mentions them elsewhere.
_STAND_IN_LEAD = re.compile(r"not public|stand-in", re.I)
_STAND_IN_BODY = re.compile(r"\bare not public|\bis not public|is not available", re.I)


def kind(bullet: dict) -> str:
    """'standin', 'silent', 'corrected' or 'other': what a bullet's own wording says it is (a
    public value standing in for one that is not public; a choice where the thesis says nothing;
    "printed X; used Y"; anything else)."""
    text = bullet["ref"] + " " + bullet["body"]
    if _STAND_IN_LEAD.search(bullet["lead"] + " " + bullet["ref"]) or _STAND_IN_BODY.search(text):
        return "standin"
    if _SILENT.search(text):
        return "silent"
    if _CORRECTED.search(text):
        return "corrected"
    return "other"


_GREEK = {"theta": "\\theta", "alpha": "\\alpha", "rho": "\\rho", "lon": "\\lambda", "lat": "L"}
_SUPER = str.maketrans("0123456789-+", "⁰¹²³⁴⁵⁶⁷⁸⁹⁻⁺")
#: Spans left alone by :func:`typeset`: inline code, math, links' targets, HTML/MyST roles.
_PROTECTED = re.compile(r"(`+).*?\1|\$\$.*?\$\$|\$[^$\n]+\$|\]\([^)]*\)|\{[a-z-]+\}`[^`]*`", re.S)
_PROSE_RULES = (
    # 1e-6, 3.986005e14 -> 1 x 10^-6 with a real times sign and superscripts
    (re.compile(r"(?<![\w.])(\d+(?:\.\d+)?)e([-+]?)0*(\d+)\b"),
     lambda m: ("" if m[1] == "1" else f"{m[1]} × ")
     + "10" + (("-" if m[2] == "-" else "") + m[3]).translate(_SUPER)),
    # one-letter symbols with a short subscript (t_k, A_z, F_yzz, x_true); before the rules below,
    # whose math has such pairs inside ($\\delta S_3$)
    (re.compile(r"(?<![\w\\$])([A-Za-z])_(true|filter|[A-Za-z0-9]{1,3})\b"),
     lambda m: f"${m[1]}_" + (f"\\text{{{m[2]}}}$" if len(m[2]) > 3 else f"{{{m[2]}}}$")),
    (re.compile(r"\bPhi_([A-Za-z0-9]{1,2})\b"), lambda m: f"$\\Phi_{{{m[1]}}}$"),
    (re.compile(r"(?<=\d) deg\b"), lambda m: "°"),
    (re.compile(r"(?<=\s)\+-(?=\s?\d)"), lambda m: "±"),
    # the thesis' symbols written in ASCII: sigma_true, sigma_1, dtheta_x, dS3, P0 -> math
    (re.compile(r"(?<!\\)\b(sigma|mu|phi|psi|chi|nu|beta|tau|rho|omega|Omega)_(true|filter|[0-9a-zA-Z]{1,3})\b"),
     lambda m: f"$\\{m[1]}_" + (f"\\text{{{m[2]}}}$" if len(m[2]) > 3 else f"{{{m[2]}}}$")),
    (re.compile(r"\bd(theta|alpha|rho|lon|lat)_([xyzNE])\b"),
     lambda m: f"$\\delta{_GREEK.get(m[1], m[1])}_{m[2]}$"),
    (re.compile(r"\bd(S|V|h)_?([34xyzBLc])\b"), lambda m: f"$\\delta {m[1]}_{m[2]}$"),
    (re.compile(r"(?<!\\)\b(sigma|tau|beta|phi|psi|rho|mu|alpha|theta|omega|Omega)\b"),
     lambda m: f"$\\{m[1]}$"),
    # ft^2, s^-1, (PPM)^2, dt^4, sigma^2: the power as a superscript (not R^(-3/2))
    (re.compile(r"(?<=[A-Za-z)$])\^\(?(-?\d+)\)?(?!\d|[./]\d)"), lambda m: m[1].translate(_SUPER)),
    (re.compile(r"\bP0\b"), lambda m: "$P_0$"),
    (re.compile(r"\bQd\b"), lambda m: "$Q_d$"),
    (re.compile(r"\bPhi\b"), lambda m: "$\\Phi$"),
    (re.compile(r"(?<=\s)<= "), lambda m: "≤ "),
    (re.compile(r"(?<=\s)>= "), lambda m: "≥ "),
)


def typeset(text: str) -> str:
    """Prose of a fragment with its plain-text units and numbers typeset (ft^2 -> ft², 1e-6 ->
    1 × 10⁻⁶, 340 deg -> 340°, +- -> ±); code, math and links are left as written, so the
    fragment itself stays plain ASCII for its developer readers."""
    out, fence, display = [], False, False
    for line in text.splitlines():
        if line.lstrip().startswith(("```", "~~~")):
            fence = not fence
        if not fence and line.count("$$") % 2:  # a display block of several lines opens or closes
            display = not display
            out.append(line)
            continue
        if fence or display or line.lstrip().startswith(("```", "~~~", "(")) and line.rstrip().endswith(")="):
            out.append(line)
            continue
        parts, pos = [], 0
        for m in _PROTECTED.finditer(line):
            parts.append(_prose(line[pos:m.start()]))
            parts.append(m[0])
            pos = m.end()
        parts.append(_prose(line[pos:]))
        out.append("".join(parts))
    return "\n".join(out)


def _prose(text: str) -> str:
    for pattern, repl in _PROSE_RULES:
        text = pattern.sub(repl, text)
    return text


def fragment_text(stem: str, text: str) -> str:
    """A fragment as its page shows it: no repeated title, a label before every bold-lead bullet,
    units typeset (:func:`typeset`).

    A label splits the list (each bullet becomes a list of its own), which renders the same.
    """
    out = typeset(text).splitlines()
    for b in reversed(bullets(stem, text)):
        out[b["line"]:b["line"]] = ["", f"({b['label']})=", ""]
    fence, kept = False, []
    for line in out:
        if line.lstrip().startswith(("```", "~~~")):
            fence = not fence
        if fence or not _TITLE_AGAIN.match(line):
            kept.append(line)
    return "\n".join(kept) + "\n"


def _title(text: str) -> str:
    return next(line for line in text.splitlines() if line.startswith("# "))[2:].strip()


_GROUPS = (("corrected", "Corrected"), ("silent", "Chosen where the thesis is silent"),
           ("standin", "Public stand-ins for data that are not public"),
           ("other", "Readings, checks and measurements"))


def _summary_name(bullet: dict) -> str:
    """A bullet's lead as the summary lists it: a bare matrix element "(4,5)" gets its table."""
    lead = bullet["lead"]
    if lead.startswith("(") and bullet["ref"]:
        return f"{bullet['ref'].split(';')[0].strip()} {lead}"
    return lead


#: "Table 5.9", "Figure D.8": book/_ext/enrs_numbers.py links such a mention to its object.
_MENTION = re.compile(r"\b(?:Figure|Fig\.|Table)\s+(?:\d+|[A-K])\.\d+\b")


def _link(text: str, target: str) -> str:
    """``text`` as a link to ``target``, except its mentions of a numbered table or figure, which
    stay outside (the book links them to that table or figure, and a link named "Table 5.9"
    should lead there)."""
    parts, pos = [], 0
    for m in _MENTION.finditer(text):
        parts += [(text[pos:m.start()], True), (m[0], False)]
        pos = m.end()
    parts.append((text[pos:], True))
    out = []
    for piece, linked in parts:
        if linked and piece.strip():
            lead, core, tail = re.match(r"(\s*)(.*?)(\s*)$", piece, flags=re.S).groups()
            out.append(f"{lead}[{core}]({target}){tail}")
        else:
            out.append(piece)
    return "".join(out)


def summary_text(srcdir: str | Path) -> str:
    """The notes page's summary: per fragment, its bullets' leads grouped by :func:`kind`."""
    blocks = []
    for stem in _stems(srcdir):
        text = (_notes_dir(srcdir) / f"{stem}.md").read_text()
        found = bullets(stem, text)
        # the heading plain (a "Table B.1" in it is linked to the table), the page one line below
        lines = [f"## {_title(text)}", "",
                 f"- [All notes of this part, in full]({STUB_DIR}/{stem}.md) ({len(found)})"]
        for key, name in _GROUPS:
            items = [_link(_summary_name(b), f"#{b['label']}") for b in found if kind(b) == key]
            if items:
                lines.append(f"- **{name}** ({len(items)}): " + "; ".join(items))
        blocks.append("\n".join(lines) + "\n")
    return "\n".join(blocks)


def write_stubs(srcdir: str | Path) -> None:
    """One stub page per fragment under book/notes/; rewritten only on change, stale ones removed."""
    folder = Path(srcdir) / STUB_DIR
    folder.mkdir(exist_ok=True)
    stems = _stems(srcdir)
    for stem in stems:
        stub = folder / f"{stem}.md"
        text = (f"% Generated by book/_ext/enrs_notes.py: the text is docs/notes/{stem}.md.\n"
                f"{STUB_MARKER}\n")
        if not stub.exists() or stub.read_text() != text:
            stub.write_text(text)
    for old in folder.glob("*.md"):
        if old.stem not in stems:
            old.unlink()


def _config_inited_early(app: Sphinx, config: Config) -> None:
    write_stubs(app.srcdir)


def _order_the_glob(app: Sphinx, config: Config) -> None:
    """Replace _toc.yml's ``notes/*`` glob by the stubs in the pipeline's order."""
    from sphinx_external_toc.api import Document, FileItem, GlobItem

    site_map = getattr(config, "external_site_map", None)
    if site_map is None or PAGE not in site_map:
        return
    files = [f"{STUB_DIR}/{stem}" for stem in _stems(app.srcdir)]
    for tree in site_map[PAGE].subtrees:
        if GlobItem(STUB_GLOB) in tree.items:
            i = tree.items.index(GlobItem(STUB_GLOB))
            tree.items[i:i + 1] = [FileItem(f) for f in files]
            for f in files:
                if f not in site_map:
                    site_map[f] = Document(f)


def _expand(app: Sphinx, docname: str, source: list[str]) -> None:
    if docname == PAGE and MARKER in source[0]:
        source[0] = source[0].replace(MARKER, summary_text(app.srcdir))
    elif docname.startswith(f"{STUB_DIR}/") and STUB_MARKER in source[0]:
        stem = docname.split("/", 1)[1]
        path = _notes_dir(app.srcdir) / f"{stem}.md"
        app.env.note_dependency(str(path))
        source[0] = source[0].replace(STUB_MARKER, fragment_text(stem, path.read_text()))


def _always_reread(app: Sphinx, env, added, changed, removed) -> list[str]:
    # The summary is built from every fragment: a new or edited one is not a dependency Sphinx knows.
    return [PAGE] if PAGE in env.found_docs else []


def setup(app: Sphinx) -> dict:
    # Before sphinx-external-toc (priority 900) reads _toc.yml, and after it.
    app.connect("config-inited", _config_inited_early, priority=100)
    app.connect("config-inited", _order_the_glob, priority=950)
    app.connect("source-read", _expand)
    app.connect("env-get-outdated", _always_reread)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
