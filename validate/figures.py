"""The drawing helpers every plot of the tool shares: the headless pyplot, PNG bytes at the tool's
resolution, log axes with plain labels, bars, candidate-id ticks and margins in inches.

Kept apart from what is drawn (:mod:`validate.plots` for runs and sweeps, the design table of
:mod:`binary_hands.design`), so every figure looks and encodes alike.
"""

from __future__ import annotations

import re

import numpy as np

__all__ = ["pyplot", "png", "positive_log", "plain_log_label", "log_axis", "margins", "bars", "rotate_ids",
           "id_ticks", "MINOR_TICK_DECADES", "DPI"]

DPI = 110


def pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)  # headless: never a display backend
    import matplotlib.pyplot as plt

    return plt


def png(fig) -> bytes:
    import io

    from PIL import Image  # matplotlib's own PNG writer

    # savefig's rendering, then the PNG of the opaque RGB pixels at deflate level 3: an RGBA
    # image at matplotlib's level 6 takes twice as long to encode for a file of about the same size.
    fig.set_dpi(DPI)
    fig.canvas.draw()
    rgb = np.asarray(fig.canvas.buffer_rgba())[..., :3]
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="png", compress_level=3)
    pyplot().close(fig)
    return buf.getvalue()


def positive_log(values, floor: float) -> np.ndarray:
    # log axes cannot show 0: an exact residual is drawn at the floor (float64 rounding of the
    # task's coordinates, eps * L), NaN (not measured) is left out.
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    return np.maximum(v, floor)


#: Superscript forms of what a log axis' exponent holds.
_SUPERSCRIPT = str.maketrans("0123456789-", "\u2070\u00b9\u00b2\u00b3\u2074\u2075\u2076\u2077\u2078\u2079\u207b")
_MATHTEXT = re.compile(r"^\$\\mathdefault\{(.*)\}\$$")
_POWER = re.compile(r"\^\{(-?[0-9]+)\}")


def plain_log_label(text: str) -> str:
    """``$\\mathdefault{2\\times10^{-12}}$`` as the plain ``2\u00d710\u207b\u00b9\u00b2``.

    Log axes label their ticks in mathtext, and laying out mathtext (a pyparsing grammar per
    label) costs more than drawing the rest of a run's figures; the same label in Unicode
    superscripts is plain text. Anything else is returned unchanged (still drawn as mathtext)."""
    m = _MATHTEXT.match(text)
    if m is None:
        return text
    inner = _POWER.sub(lambda p: p.group(1).translate(_SUPERSCRIPT), m.group(1).replace("\\times", "\u00d7"))
    return text if any(c in inner for c in "\\{}^$") else inner


#: A log axis spanning more decades than this has no minor ticks (2..9 x 10^k): on a residual
#: axis of ten decades they are clutter, and laying out their tick objects was a third of the
#: time of drawing a run's figures.
MINOR_TICK_DECADES = 3


def log_axis(ax, which: str) -> None:
    """Log scale on ``ax``'s ``which`` axis ("x" or "y"), its tick labels in plain text, minor
    ticks only over at most :data:`MINOR_TICK_DECADES` decades."""
    from matplotlib.ticker import LogFormatterSciNotation, LogLocator

    class Plain(LogFormatterSciNotation):
        def __call__(self, x, pos=None):
            return plain_log_label(super().__call__(x, pos))

    class Minor(LogLocator):
        def tick_values(self, vmin, vmax):
            lo, hi = sorted((vmin, vmax))
            if lo > 0 and hi / lo > 10.0 ** MINOR_TICK_DECADES:
                return np.array([])
            return super().tick_values(vmin, vmax)

    (ax.set_xscale if which == "x" else ax.set_yscale)("log")
    axis = ax.xaxis if which == "x" else ax.yaxis
    # As matplotlib's LogScale sets them (base 10, minor ticks labelled where there is room).
    axis.set_major_formatter(Plain(10.0))
    axis.set_minor_locator(Minor(10.0, subs="auto"))
    axis.set_minor_formatter(Plain(10.0, labelOnlyBase=False))


def margins(fig, left: float, right: float, bottom: float, top: float, wspace: float | None = None) -> None:
    """Fixed margins in inches (tick labels, axis labels, titles): the room ``tight_layout`` would
    find, without measuring every tick label's extent first (a second text layout pass)."""
    w, h = fig.get_size_inches()
    fig.subplots_adjust(left=left / w, right=1 - right / w, bottom=bottom / h, top=1 - top / h,
                        wspace=wspace)


def bars(ax, x, heights, width: float, color: str, label: str) -> None:
    """``ax.bar(x, heights, width)`` as one collection: a bar chart of a few hundred candidates
    is otherwise as many patches, each autoscaled and drawn on its own."""
    from matplotlib.collections import PolyCollection

    x, h = np.asarray(x, float), np.asarray(heights, float)
    lo, hi = x - width / 2, x + width / 2
    z = np.zeros_like(h)
    verts = np.stack([np.stack([lo, z], -1), np.stack([lo, h], -1), np.stack([hi, h], -1), np.stack([hi, z], -1)], 1)
    ax.add_collection(PolyCollection(list(verts), facecolors=color, edgecolors="none", linewidths=0, label=label))


def rotate_ids(labels: list[str]) -> bool:
    """Ids of more than 4 digits at 7 pt are wider than a bar pair (0.35 in): upright they run together."""
    return max(map(len, labels), default=0) > 4


def id_ticks(ax, k, labels: list[str]) -> float:
    """Tick marks and labels ``labels`` at ``k`` on the x axis: one marker line and one text per
    label instead of a matplotlib tick object each (hundreds of them in a large run). Returns the
    depth in points below the axis that the labels take (the x label goes below it)."""
    from matplotlib.markers import TICKDOWN
    from matplotlib.transforms import ScaledTranslation, blended_transform_factory

    ax.set_xticks([])
    ax.set_xlim(float(np.min(k)) - 0.6, float(np.max(k)) + 0.6)  # the bars, not 5 % of them blank on each side
    under = blended_transform_factory(ax.transData, ax.transAxes)
    ax.plot(k, np.zeros(len(k)), ls="none", marker=TICKDOWN, markersize=3.5, markeredgewidth=0.8, color="black",
            transform=under, clip_on=False)
    gap = 5.5  # points: the tick mark and matplotlib's tick label pad
    offset = under + ScaledTranslation(0, -gap / 72, ax.figure.dpi_scale_trans)
    longest = max(map(len, labels), default=0)
    rotation = 90 if rotate_ids(labels) else 0
    for x, text in zip(k, labels):
        ax.text(x, 0, text, transform=offset, fontsize=7, ha="center", va="top", rotation=rotation, clip_on=False)
    return gap + (longest * 4.6 if rotation else 8.5)  # a digit is 0.64 em wide, a line 1.2 em high
