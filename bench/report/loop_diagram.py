"""The benchmark's feedback loop as a figure (docs/figures/loop-diagram.svg, docs/conventions.md).

Plant ``P``, controller ``K``, process noise ``w``, measurement noise ``v``, the seed's input
perturbation ``Delta`` at the plant input, the point where the loop is broken for the margins
(``L = -K P``, negative feedback with the sign inside ``K``) and the two controller forms. Drawn with
matplotlib's object interface and its SVG canvas (no pyplot state), with a fixed hash salt and no
date, so the same matplotlib writes the same file.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib
from matplotlib.backends.backend_svg import FigureCanvasSVG
from matplotlib.figure import Figure
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch

#: Hash salt of the SVG element ids (matplotlib's ``svg.hashsalt``): fixed for a reproducible file.
HASH_SALT = "lqgbench-loop-diagram"

_PLANT = (r"$P$:  $x_{t+1} = A\,x_t + B\,\tilde u_t + B_w\,w_t$" "\n"
          r"output $C\,x_t + D\,\tilde u_t$")
_CONTROLLER = (r"$K$:  $z_{t+1} = A_K\,z_t + B_K\,y_t$" "\n"
               r"$\quad\ \ u_t = C_K\,z_t + D_K\,y_t$")
_DELTA = r"$\Delta$" "\n" r"$\tilde u_i = (1+\delta_i)\,u_i$"
_FORMS = (r"delayed form: $D_K = 0$, $u_t$ uses $y_0,\ldots,y_{t-1}$ (the benchmark's default, LQG)" "\n"
          r"current form: $D_K \neq 0$, $u_t$ uses $y_0,\ldots,y_t$")
_SIGNS = (r"no minus sign at any junction: the sign is inside $K$ (LQG: $C_K = -F$)" "\n"
          r"loop at the plant input $L(z) = -K(z)\,P(z)$,  $S_i = (I + L)^{-1}$,  $T_i = I - S_i$")
_BREAK = (r"loop broken here (plant input): margins of $L = -KP$;" "\n"
          r"test input $d$: $u = C_K z + D_K y + d$, map $d \to u$ is $S_i$")


def _box(ax: "matplotlib.axes.Axes", x: float, y: float, w: float, h: float, text: str,
         colour: str, size: float = 11.0) -> None:
    """A rounded block centred at ``(x, y)`` with ``text`` inside."""
    ax.add_patch(FancyBboxPatch((x - w / 2, y - h / 2), w, h, boxstyle="round,pad=0.02,rounding_size=0.08",
                                linewidth=1.5, edgecolor="black", facecolor=colour))
    ax.text(x, y, text, ha="center", va="center", fontsize=size)


def _arrow(ax: "matplotlib.axes.Axes", points: list[tuple[float, float]], label: str = "",
           at: tuple[float, float] | None = None) -> None:
    """A polyline through ``points`` with an arrow head at the last one, and an optional label."""
    for (x0, y0), (x1, y1) in zip(points[:-2], points[1:-1]):
        ax.plot([x0, x1], [y0, y1], color="black", linewidth=1.5, solid_capstyle="round")
    ax.add_patch(FancyArrowPatch(points[-2], points[-1], arrowstyle="-|>", mutation_scale=14,
                                 linewidth=1.5, color="black", shrinkA=0, shrinkB=0))
    if label and at is not None:
        ax.text(at[0], at[1], label, ha="center", va="center", fontsize=12)


def draw(path: str | Path) -> Path:
    """Draw the loop diagram to ``path`` (SVG, or any format matplotlib writes by its suffix).

    Parameters
    ----------
    path : str or pathlib.Path
        Output file; an ``.svg`` file is byte-for-byte reproducible for one matplotlib version
        (fixed `HASH_SALT`, no date in the metadata, text as paths).

    Returns
    -------
    pathlib.Path
        ``path``.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> out = draw(pathlib.Path(tempfile.mkdtemp()) / "loop.svg")
    >>> out.read_text().lstrip().startswith("<?xml")
    True
    """
    path = Path(path)
    with matplotlib.rc_context({"svg.hashsalt": HASH_SALT, "svg.fonttype": "path", "font.family": "DejaVu Sans",
                                "mathtext.fontset": "dejavusans"}):
        fig = Figure(figsize=(10.0, 6.4))
        canvas = FigureCanvasSVG(fig) if path.suffix.lower() == ".svg" else None
        ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
        ax.set_xlim(0.0, 10.0)
        ax.set_ylim(0.0, 6.4)
        ax.set_axis_off()

        y_top, y_bot = 4.3, 1.9
        # Blocks: Delta and P on the forward path, K on the return path.
        _box(ax, 2.3, y_top, 1.5, 1.0, _DELTA, "#fde9c9", 10.5)
        _box(ax, 5.3, y_top, 3.4, 1.0, _PLANT, "#d7e8f7", 10.5)
        _box(ax, 5.3, y_bot, 3.4, 1.0, _CONTROLLER, "#dcefd6", 10.5)
        # Sum for the measurement noise.
        sx = 7.9
        ax.add_patch(matplotlib.patches.Circle((sx, y_top), 0.16, facecolor="white", edgecolor="black", linewidth=1.5))
        ax.text(sx - 0.30, y_top + 0.22, "+", fontsize=10)
        ax.text(sx + 0.08, y_top + 0.26, "+", fontsize=10)

        # Forward path: u~ into P, P's output into the sum, y out.
        _arrow(ax, [(3.05, y_top), (3.6, y_top)], r"$\tilde u$", (3.32, y_top + 0.25))
        _arrow(ax, [(7.0, y_top), (sx - 0.16, y_top)])
        # Noises.
        _arrow(ax, [(4.4, 5.7), (4.4, y_top + 0.5)], r"$w$", (4.25, 5.55))
        _arrow(ax, [(sx, 5.7), (sx, y_top + 0.16)], r"$v$", (sx - 0.18, 5.55))
        ax.text(8.2, 5.95, r"$w \sim (0, W)$,  $v \sim (0, V)$,  $E[w v^{T}] = S$", fontsize=9.5, ha="center")
        # Measurement back to the controller.
        _arrow(ax, [(sx + 0.16, y_top), (9.0, y_top), (9.0, y_bot), (7.0, y_bot)], r"$y$", (9.22, 3.1))
        ax.text(8.85, 3.75, r"$y_t = C x_t + D \tilde u_t + v_t$", fontsize=9.5, ha="right")
        # Controller output around to Delta, through the loop-breaking point.
        _arrow(ax, [(3.6, y_bot), (0.8, y_bot), (0.8, y_top), (1.55, y_top)], r"$u$", (0.58, 2.6))
        ax.plot([0.8], [3.2], marker="x", markersize=13, markeredgewidth=2.5, color="#c0392b")
        ax.text(1.0, 3.2, _BREAK, fontsize=8.8, va="center", ha="left", color="#c0392b")
        ax.text(2.3, y_top + 0.75, r"$\delta_i \sim U[-b_i, b_i]$ per channel; margins: $\delta = 0$",
                fontsize=8.8, ha="center")

        ax.text(5.0, 0.95, _FORMS, fontsize=9.5, ha="center", va="center")
        ax.text(5.0, 0.3, _SIGNS, fontsize=9.5, ha="center", va="center")

        if canvas is not None:
            canvas.print_svg(str(path), metadata={"Date": None})
        else:
            fig.savefig(path, metadata={"Date": None} if path.suffix.lower() == ".pdf" else None)
    return path
