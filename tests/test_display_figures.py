"""show_figure renders a figure once (layout engine) or with the tight box (no engine), never clipped."""

from __future__ import annotations

import base64
import io

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from IPython.core.formatters import format_display_data  # noqa: E402
from PIL import Image  # noqa: E402

from enrs import report  # noqa: E402
from enrs.report import display  # noqa: E402


@pytest.fixture
def glued(monkeypatch):
    """What show_figure glues: label -> the mime bundle IPython makes of the glued object."""
    import myst_nb

    out = {}

    def glue(name, variable, display=True):
        assert display is False
        out[name] = format_display_data(variable)[0]

    monkeypatch.setattr(myst_nb, "glue", glue)
    monkeypatch.setattr(display, "show_markdown", lambda text: out.setdefault("markdown", []).append(text))
    return out


def _draws(fig) -> list:
    n = []
    fig.canvas.mpl_connect("draw_event", lambda event: n.append(event))
    return n


def _png_size(bundle) -> tuple[int, int]:
    return Image.open(io.BytesIO(base64.b64decode(bundle["image/png"]))).size


def _sample(fig, ax):
    ax.plot(np.arange(10), np.arange(10) ** 2, label="a curve")
    ax.set(xlabel="time (s)", ylabel="ft", title="a title")
    ax.legend()


def test_constrained_figure_is_drawn_once_and_glued_as_png(glued):
    plt.rcParams.update({"figure.dpi": 100})
    fig, ax = plt.subplots(figsize=(4.0, 3.0), layout="constrained")
    _sample(fig, ax)
    fig.suptitle("a suptitle")
    draws = _draws(fig)
    display.show_figure(fig, "fig-x-1", "A caption.", "An alt text.")
    assert len(draws) == 1  # savefig, with or without the tight box, would draw it twice
    bundle = glued["fig-x-1"]
    assert _png_size(bundle) == (400, 300)  # the whole canvas at the figure's dpi, no tight crop
    assert bundle["text/plain"] == "<Figure size 400x300 with 1 Axes>"  # as glue(label, fig) gives
    assert glued["markdown"][0].startswith(":::{glue:figure} fig-x-1")
    assert not plt.fignum_exists(fig.number)  # closed


def test_png_follows_the_figure_dpi():
    fig, ax = plt.subplots(figsize=(4.0, 3.0), dpi=72, layout="constrained")
    _sample(fig, ax)
    assert Image.open(io.BytesIO(display.figure_png(fig))).size == (288, 216)
    plt.close(fig)


def test_figure_without_layout_engine_gets_the_tight_box(glued):
    # no engine: a label beyond the canvas is kept (the tight box grows past figsize x dpi)
    fig, ax = plt.subplots(figsize=(4.0, 3.0), dpi=100)
    _sample(fig, ax)
    fig.text(1.02, 0.5, "beyond the right edge")
    draws = _draws(fig)
    display.show_figure(fig, "fig-x-2", "A caption.", "An alt text.")
    assert len(draws) == 2  # the tight box: one draw to find it, one to render
    w, h = _png_size(glued["fig-x-2"])
    assert w > 450 and h != 300

    # a one-off fig.tight_layout() leaves no engine that lays out at draw time: tight box as well
    fig, ax = plt.subplots(figsize=(4.0, 3.0), dpi=100)
    _sample(fig, ax)
    fig.tight_layout()
    display.show_figure(fig, "fig-x-3", "A caption.", "An alt text.")
    assert _png_size(glued["fig-x-3"]) != (400, 300)


def test_constrained_figure_with_an_artist_outside_falls_back_to_the_tight_box():
    fig, ax = plt.subplots(figsize=(4.0, 3.0), dpi=100, layout="constrained")
    _sample(fig, ax)
    fig.text(1.02, 0.5, "beyond the right edge")  # constrained layout does not place figure texts
    w, _ = Image.open(io.BytesIO(display.figure_png(fig))).size
    assert w > 450
    plt.close(fig)


def _inside(fig, tol_px: float = 1.0) -> tuple[bool, tuple]:
    fig.canvas.draw()
    box = fig.get_tightbbox(fig.canvas.get_renderer())
    w, h = fig.get_size_inches()
    tol = tol_px / fig.dpi
    ok = box.x0 >= -tol and box.y0 >= -tol and box.x1 <= w + tol and box.y1 <= h + tol
    return ok, (box.bounds, (w, h))


@pytest.fixture(scope="module")
def small_program(tmp_path_factory):
    d = tmp_path_factory.mktemp("results")
    return report.thesis_program(["22-DGPS-P"], runs=2, duration_s=300.0, directory=d)


def test_the_package_figures_lie_on_their_canvas(small_program):
    """The real figures have a layout engine and nothing outside the canvas: drawn once, unclipped."""
    from enrs.report import chapters
    from enrs.scenario.build import build_scenario

    plt.rcParams.update({"figure.dpi": 100, "font.size": 10})
    cfg = report.thesis_configs(["22-DGPS-P"], runs=2, duration_s=300.0)["22-DGPS-P"]
    ds = small_program["22-DGPS-P"]
    figures = {it["label"]: it["figure"] for it in report.appendix_items(ds, cfg, "I", first=2)}
    figures["ratio"] = report.ratio_figure(report.our_table(small_program))
    figures["blocks"] = report.model_blocks_figure(chapters.filter_map().index)
    figures["reduction"] = report.reduction_figure(chapters.reduction_demo(runs=4, span=600.0))
    scen = {"straight": build_scenario("straight", 5.0)}
    figures["profiles"] = report.profiles_figure(scen)
    figures["tracks"] = report.ground_track_figure(scen)
    figures["load"] = report.load_factor_figure(scen)
    figures["sky"] = report.sky_figure(scen["straight"], "straight")
    assert len(figures) >= 10
    for label, fig in figures.items():
        assert display._draws_its_layout(fig), label  # drawn once by show_figure
        ok, where = _inside(fig)
        assert ok, (label, where)
        plt.close(fig)


def test_panel_titles_at_the_top_edge_are_the_automatic_placement_to_the_byte(small_program, monkeypatch):
    """display.panel_title skips matplotlib's search for labels above each titled axes (a fifth of
    an appendix figure's rendering): where the package uses it, the images are the ones the
    automatic placement gives, byte for byte (the sky plot, whose title must clear its polar
    0-degree label, keeps the automatic placement)."""
    from enrs.report import beyond, budget, figures
    from enrs.scenario.build import build_scenario

    plt.rcParams.update({"figure.dpi": 100, "font.size": 10})
    cfg = report.thesis_configs(["22-DGPS-P"], runs=2, duration_s=300.0)["22-DGPS-P"]
    ds = small_program["22-DGPS-P"]
    scen = {"straight": build_scenario("straight", 5.0)}

    def pngs() -> list[bytes]:
        figs = [it["figure"] for it in report.appendix_items(ds, cfg, "I", first=2)]
        for fig in figs[3:]:  # the profile and two panel figures are enough: the others are alike
            plt.close(fig)
        figs = figs[:3]
        figs += [report.sky_figure(scen["straight"], "straight"), report.profiles_figure(scen)]
        out = [display.figure_png(fig) for fig in figs]
        for fig in figs:
            plt.close(fig)
        return out

    top_edge = pngs()
    for module in (figures, beyond, budget):
        monkeypatch.setattr(module, "panel_title", lambda ax, text, **kw: ax.set_title(text, **kw))
    automatic = pngs()
    assert len(top_edge) == 5
    assert [i for i, (a, b) in enumerate(zip(top_edge, automatic, strict=True)) if a != b] == []
