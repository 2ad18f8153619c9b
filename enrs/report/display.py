"""Reader-ready output for the book: numbers, MyST tables and captioned figures.

The notebooks show every table and figure through these helpers, so that the pages read like a
book rather than a notebook dump:

* :func:`fmt_num`, :func:`fmt_ci` -- one number style everywhere: significant digits with their
  trailing zeros, a true minus sign, thousands separators, and powers of ten written as
  "6.67 x 10^-13" (with a real times sign and superscripts) instead of ``6.67e-13``;
* :func:`myst_table` / :func:`show_table` -- a DataFrame as a MyST ``list-table`` with a caption
  and a label, which the book numbers (the thesis' number when the label is ``table-5-4``, see
  ``book/_ext/enrs_numbers.py``); cells are escaped unless they are :class:`MyST` (then they may
  hold math, ``$\\delta R_b$``, or styled spans, ``[1.2]{.ci}``);
* :func:`show_figure` -- a matplotlib figure rendered to PNG (:func:`figure_png`: drawn once when it
  has a layout engine), glued into the page (myst-nb ``glue``) and shown by a ``{glue:figure}``
  directive with caption, label and alt text;
* :func:`show_markdown` -- prose computed in a notebook (rendered as MyST: math and links work).

Nothing here computes a result; the functions only format what the report layer returns.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping, Sequence

import numpy as np
import pandas as pd

__all__ = [
    "MyST",
    "md_escape",
    "tex",
    "fmt_num",
    "fmt_ci",
    "fmt_unit",
    "code",
    "state_table",
    "myst_table",
    "figure_directive",
    "show_table",
    "figure_png",
    "panel_title",
    "show_figure",
    "glue_html",
    "show_markdown",
]

MINUS = "\u2212"
EN_DASH = "\u2013"
TIMES = "\u00d7"
_SUPERSCRIPT = str.maketrans(
    "-0123456789", "\u207b\u2070\u00b9\u00b2\u00b3\u2074\u2075\u2076\u2077\u2078\u2079"
)


class MyST(str):
    """Text that is already MyST markup (math, roles, spans): put into a page as it is."""


def md_escape(text) -> MyST:
    """Plain text as MyST that renders as exactly that text (markup characters escaped)."""
    s = "" if text is None else str(text)
    s = re.sub(r"([\\`*_\[\]{}<>$|~#])", r"\\\1", s)
    # a cell or line that starts like a list item or a heading would become one
    s = re.sub(r"^(\s*)([-+])(\s|$)", r"\1\\\2\3", s)
    s = re.sub(r"^(\s*\d+)([.)])(\s|$)", r"\1\\\2\3", s)
    return MyST(re.sub(r"[ \t\r\n]+", " ", s).strip())  # no-break spaces stay


def tex(source: str) -> MyST:
    """Inline math: ``tex(r"\\delta R_b")`` is ``$\\delta R_b$``."""
    return MyST(f"${source.strip()}$") if source and source.strip() else MyST("")


def _finite(x) -> bool:
    try:
        return x is not None and not isinstance(x, bool) and math.isfinite(float(x))
    except (TypeError, ValueError):
        return False


def fmt_num(x, digits: int = 3, *, low: float = 1e-3, high: float = 1e5, integer: bool | None = None,
            keep_zeros: bool = True) -> str:
    """One number for a reader.

    Parameters
    ----------
    x : number
        NaN and None give "".
    digits : int
        Significant digits.
    low, high : float
        Magnitudes in [low, high) are written as decimals ("0.0264", "14.0", "2,350"); outside, as
        a power of ten ("6.67 x 10^-13", with the times sign and a superscript exponent).
    integer : bool, optional
        Write an integer value as an integer ("9,235", "25"). Default: when ``x`` is an int.
    keep_zeros : bool
        Keep trailing zeros ("14.0", "1.00"), so a column carries the same number of significant
        digits throughout; False gives the shortest form ("14", "1").
    """
    if not _finite(x):
        return ""
    v = float(x)
    if integer is None:
        integer = isinstance(x, (int, np.integer))
    if integer and v.is_integer() and abs(v) < high:
        return f"{int(v):,}".replace("-", MINUS)
    if v == 0.0:
        return "0"
    sign = MINUS if v < 0 else ""
    a = abs(v)
    exp = math.floor(math.log10(a))
    mant = round(a / 10.0**exp, digits - 1)
    if mant >= 10.0:  # 9.996 -> 10.0: carry into the exponent
        mant, exp = mant / 10.0, exp + 1
    if low <= mant * 10.0**exp < high:
        decimals = max(digits - 1 - exp, 0)
        s = f"{mant * 10.0**exp:,.{decimals}f}"
        if not keep_zeros and "." in s:
            s = s.rstrip("0").rstrip(".")
        return sign + s
    m = f"{mant:.{digits - 1}f}"
    if not keep_zeros and "." in m:
        m = m.rstrip("0").rstrip(".")
    # no-break spaces: a number never breaks across two lines of a table cell
    return f"{sign}{m}\u00a0{TIMES}\u00a010{str(exp).translate(_SUPERSCRIPT)}"


def fmt_ci(low, high, digits: int = 3) -> str:
    """An interval as "1.17-83.5" (en dash); "" when either end is missing."""
    if not (_finite(low) and _finite(high)):
        return ""
    return f"{fmt_num(low, digits)}{EN_DASH}{fmt_num(high, digits)}"


_UNIT_POWERS = {"^-1": "\u207b\u00b9", "^-2": "\u207b\u00b2", "^2": "\u00b2", "^3": "\u00b3"}


def fmt_unit(unit) -> str:
    """A unit for a reader: "ft/s^2" -> "ft/s²", "rad^2/sec" -> "rad²/s", "1" or "" -> "" (none)."""
    u = "" if unit is None else str(unit).strip()
    if u in ("", "1", "-"):
        return ""
    u = re.sub(r"\bsec\b", "s", u)
    u = re.sub(r"(\w+)\^\(?1/2\)?", "\u221a\\1", u)  # hr^1/2 -> square root of hr
    u = re.sub(r"sqrt\((\w+)\)", "\u221a\\1", u)
    for k, v in _UNIT_POWERS.items():
        u = u.replace(k, v)
    return u


def code(text) -> MyST:
    """Inline code (an identifier of the package: a state name, a file)."""
    t = str(text).replace("`", "")
    return MyST(f"`{t}`") if t else MyST("")


def state_table(table: pd.DataFrame, offset: int = 0, units: bool = True,
                extra: Mapping[str, Sequence] | None = None) -> pd.DataFrame:
    """A state table (:meth:`enrs.models.states.StateSet.table`) for readers.

    Columns: the state number (from ``offset + 1``, the thesis' numbering), the thesis' symbol
    typeset, the package's name as code, the unit (``units``) and the definition, then any
    ``extra`` columns (name -> values).
    """
    out = pd.DataFrame({
        "No.": (table["number"].astype(int) + int(offset)).to_numpy(),
        "Symbol": [tex(s) for s in table["symbol"]],
        "Name": [code(n) for n in table["name"]],
    })
    if units:
        out["Unit"] = [fmt_unit(u) for u in table["unit"]]
    out["Definition"] = table["definition"].to_numpy()
    for name, values in (extra or {}).items():
        out[name] = list(values)
    return out.set_index("No.")


def _cell(value, digits: int, fmt: Callable | None) -> MyST:
    if fmt is not None:
        value = fmt(value)
        if isinstance(value, MyST):
            return value
        return md_escape(value)
    if isinstance(value, MyST):
        return value
    if isinstance(value, (bool, np.bool_)):
        return MyST("yes" if value else "no")
    if isinstance(value, (int, float, np.integer, np.floating)) or value is None:
        return MyST(fmt_num(value, digits))
    return md_escape(value)


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def myst_table(df: pd.DataFrame, label: str, caption: str, *, index: bool = True,
               index_header: str | None = None, digits: int = 3,
               formats: Mapping[str, Callable] | None = None, headers: Mapping[str, str] | None = None,
               widths: Sequence[int] | None = None, classes: Sequence[str] = (),
               align: str | None = None) -> str:
    """A DataFrame as a captioned, labelled MyST ``list-table``.

    Parameters
    ----------
    df : DataFrame
        Flat columns. Cells: numbers (formatted by :func:`fmt_num` with ``digits``), strings
        (escaped), :class:`MyST` (as is), booleans ("yes"/"no"), NaN/None (empty).
    label : str
        The table's name for references (``{numref}`table-5-4```); ``table-<chapter>-<n>`` gives
        it the thesis' number.
    caption : str
        MyST inline text (math allowed), one paragraph.
    index : bool
        Show the index as the first (stub) column.
    index_header : str, optional
        Header of that column (default: the index name, or nothing).
    formats : mapping column -> callable, optional
        Per-column cell formatters (value -> str or :class:`MyST`).
    headers : mapping column -> str, optional
        Header text per column (MyST: math allowed); default the column name, escaped.
    widths : sequence of int, optional
        Relative column widths (``:widths:``); default automatic.
    classes : sequence of str
        Extra classes of the table (``enrs-table`` is always set; ``enrs-wide`` uses a smaller
        font, ``enrs-text`` left-aligns every column).
    align : {"left", "center", "right"}, optional
    """
    if not label or not re.fullmatch(r"[a-z0-9][a-z0-9-]*", label):
        raise ValueError(f"table label must be lower-case letters, digits and '-', got {label!r}")
    if isinstance(df.columns, pd.MultiIndex):
        raise ValueError("myst_table needs flat columns (join the levels first)")
    formats = dict(formats or {})
    headers = dict(headers or {})
    cols = list(df.columns)
    head = []
    if index:
        name = index_header if index_header is not None else (df.index.name or "")
        head.append(MyST(name) if isinstance(name, MyST) else md_escape(name))
    for c in cols:
        h = headers.get(c, c)
        head.append(h if isinstance(h, MyST) else md_escape(h))
    rows = [head]
    # column by column, so that an integer column stays integer (iterrows would upcast the row)
    values = [df.iloc[:, j].tolist() for j in range(len(cols))]
    for i, idx in enumerate(df.index):
        cells = []
        if index:
            cells.append(_cell(idx, digits, formats.get("__index__")))
        cells += [_cell(values[j][i], digits, formats.get(c)) for j, c in enumerate(cols)]
        rows.append(cells)
    opts = [":header-rows: 1", f":name: {label}", ":class: " + " ".join(["enrs-table", *classes])]
    if index:
        opts.insert(1, ":stub-columns: 1")
    if widths is not None:
        if len(widths) != len(head):
            raise ValueError(f"{len(widths)} widths for {len(head)} columns")
        opts.append(":widths: " + " ".join(str(int(w)) for w in widths))
    if align is not None:
        opts.append(f":align: {align}")
    # a colon fence: a backtick fence may not hold backticks (roles) in its first line
    lines = [f":::{{list-table}} {_one_line(caption)}", *opts, ""]
    for cells in rows:
        for j, cell in enumerate(cells):
            text = str(cell).split("\n")
            lead = "* - " if j == 0 else "  - "
            lines.append((lead + text[0]).rstrip())
            lines += ["    " + t for t in text[1:]]
    lines.append(":::")
    return "\n".join(lines)


def figure_directive(key: str, caption: str, alt: str) -> str:
    """The ``{glue:figure}`` directive that shows glued figure ``key`` with caption and alt text."""
    if not key or not re.fullmatch(r"[a-z0-9][a-z0-9-]*", key):
        raise ValueError(f"figure label must be lower-case letters, digits and '-', got {key!r}")
    if not _one_line(alt):
        raise ValueError(f"figure {key}: alt text is required")
    return "\n".join([f":::{{glue:figure}} {key}", f":name: {key}", f":alt: {_one_line(alt)}", "",
                      _one_line(caption), ":::"])


def show_table(df: pd.DataFrame, label: str, caption: str, collapsed: str | None = None, **kwargs) -> None:
    """Display :func:`myst_table` in a notebook (rendered by the book as a numbered table).

    ``collapsed``: the title of a closed drop-down that holds the table (a long reference table the
    reader opens on demand); the table keeps its number and caption.
    """
    text = myst_table(df, label, caption, **kwargs)
    if collapsed:
        text = f"::::{{dropdown}} {_one_line(collapsed)}\n{text}\n::::"
    show_markdown(text)


def _draws_its_layout(fig) -> bool:
    """Whether ``fig`` lays itself out at every draw (a constrained or tight layout engine).

    A one-off ``fig.tight_layout()`` leaves no engine (or matplotlib's placeholder, which does
    nothing at draw time), so such a figure does not count.
    """
    from matplotlib.layout_engine import ConstrainedLayoutEngine, TightLayoutEngine

    return isinstance(fig.get_layout_engine(), (ConstrainedLayoutEngine, TightLayoutEngine))


def _inside_canvas(fig, tol_px: float = 1.0) -> bool:
    """Whether everything drawn in ``fig`` (its tight box after the last draw) lies on the canvas."""
    get_renderer = getattr(fig.canvas, "get_renderer", None)  # the Agg canvas' renderer of that draw
    if get_renderer is None:
        return False
    box = fig.get_tightbbox(get_renderer())  # inches; no new draw
    if box is None:
        return True
    w, h = fig.get_size_inches()
    tol = tol_px / fig.dpi
    return box.x0 >= -tol and box.y0 >= -tol and box.x1 <= w + tol and box.y1 <= h + tol


class _Figure:
    """A rendered figure's mime bundle: the PNG (base64, as IPython's inline backend gives it) and
    the figure's text form, so that the glued output is the one ``glue(label, fig)`` would give."""

    def __init__(self, png: bytes, text: str):
        self.png, self.text = png, text

    def _repr_mimebundle_(self, include=None, exclude=None):
        from base64 import b64encode

        return {"image/png": b64encode(self.png).decode("ascii"), "text/plain": self.text}


def figure_png(fig) -> bytes:
    """``fig`` as the PNG the book shows (what IPython's inline backend would give, drawn once).

    The inline backend saves with ``bbox_inches="tight"``; through ``savefig`` a figure with a layout
    engine is drawn twice either way (matplotlib draws it once, without output, before the real draw,
    to lay it out or to find the box around everything drawn). The rule here:

    * a figure that lays itself out at draw time (a constrained or tight layout engine,
      ``layout="constrained"``) on an Agg canvas (pyplot's, the inline backend's) is drawn once, on
      its whole canvas (``FigureCanvasAgg.print_png``): its draw runs the layout first, which keeps
      titles, labels, legends and suptitles inside the canvas. Should anything still stick out (an
      artist the engine does not know), the tight box after that draw (measured, not drawn) says
      so and the figure is saved with the tight box as before: never clipped;
    * any other figure (no engine, a one-off ``fig.tight_layout()``, another canvas) is saved with
      the tight box, exactly as the inline backend does.

    Both use the inline backend's settings: the figure's dpi (the notebooks' rcParams
    ``figure.dpi``) and face and edge colours, PNG without size metadata (no retina). A figure drawn
    once is ``figsize x dpi`` pixels, a few pixels smaller than the tight crop (which trims the
    engine's padding, 3/72 in, and adds 0.1 in around).
    """
    from io import BytesIO

    from matplotlib.backends.backend_agg import FigureCanvasAgg

    if _draws_its_layout(fig) and isinstance(fig.canvas, FigureCanvasAgg):
        buf = BytesIO()
        fig.canvas.print_png(buf)  # one draw at fig.dpi, the figure's own colours
        if _inside_canvas(fig):
            return buf.getvalue()
    buf = BytesIO()
    fig.savefig(buf, format="png", dpi=fig.dpi, facecolor=fig.get_facecolor(),
                edgecolor=fig.get_edgecolor(), bbox_inches="tight")
    return buf.getvalue()


def panel_title(ax, text: str, **kwargs):
    """``ax.set_title(text, **kwargs)`` at the top edge of the axes (``y = 1``), as matplotlib places it
    when nothing sits above the axes.

    matplotlib's automatic placement (``rcParams["axes.titley"] = None``) looks, at every layout
    pass and at the draw, for tick labels or an x label above each titled axes, to lift the title
    over them. The book's panels put none there, so the placement never moves a title: the image
    is the same to the byte, and an appendix figure of three titled panels renders in a fifth less
    time (0.37 -> 0.30 s). An axes with labels above it (a polar axes' 0-degree label, tick labels on
    top) needs the automatic placement: call ``ax.set_title`` for it. Checked on the whole book: the
    124 images of a build are the automatic placement's to the byte but the sky plot's, whose
    title then sat on its 0-degree label (it keeps ``ax.set_title``).
    """
    return ax.set_title(text, y=1.0, **kwargs)


def show_figure(fig, label: str, caption: str, alt: str, close: bool = True) -> None:
    """Display a matplotlib figure as a numbered, captioned figure of the book.

    The figure is rendered to PNG by :func:`figure_png` (once, for a figure with a layout engine;
    with the tight box otherwise) and glued (myst-nb) under ``label`` without being displayed, then
    a ``{glue:figure}`` directive places it with ``caption`` (MyST inline text) and ``alt`` (the
    image's text alternative); ``fig-<chapter>-<n>`` gives it the thesis' number.
    """
    from myst_nb import glue

    directive = figure_directive(label, caption, alt)  # validate before gluing
    if fig.axes or fig.lines:
        glue(label, _Figure(figure_png(fig), repr(fig)), display=False)
    else:  # IPython gives an empty figure no image either
        glue(label, fig, display=False)
    if close:
        import matplotlib.pyplot as plt

        plt.close(fig)
    show_markdown(directive)


def glue_html(key: str, html: str) -> None:
    """Glue HTML under ``key`` unshown, for another page to paste (``{glue:any}`` with ``:doc:``)."""
    from IPython.display import HTML
    from myst_nb import glue

    glue(key, HTML(html), display=False)


def inline_html(text: str, root: str = "") -> str:
    """One paragraph of simple MyST (``**bold**``, ``{doc}`text </path>```) as HTML, for a page
    that pastes it (the root page pastes HTML; links relative to ``root``). Anything else is
    escaped and shown as written."""
    import html
    import re

    out = html.escape(text, quote=False)
    out = re.sub(r"\*\*(.+?)\*\*", r"<b>\1</b>", out)
    return re.sub(r"\{doc\}`([^`<]+?)\s*&lt;/?([^`>]+?)&gt;`",
                  lambda m: f'<a href="{root}{m.group(2)}.html">{m.group(1).strip()}</a>', out)


def glue_finding(key: str, text: str) -> None:
    """Glue a finding (simple MyST, :func:`inline_html`) as an HTML paragraph for the root page."""
    glue_html(key, f"<p>{inline_html(text)}</p>")


def show_markdown(text: str) -> None:
    """Display MyST text (the book renders notebook Markdown outputs as MyST)."""
    from IPython.display import Markdown, display

    display(Markdown(text))
