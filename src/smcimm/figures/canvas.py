"""What the figures of ``reproduce`` share: rendering and writing them, their ticks, and warming up
(the report's figures are drawn once per report and use matplotlib's own ``savefig``).

* :func:`save_figure` writes a figure in one of :data:`FORMATS`: PNG through :func:`save_png`, the
  vector formats (PDF, SVG, for reports) through matplotlib's ``savefig``.
* :func:`save_png` renders a figure with Agg and writes it as an 8-bit RGB PNG (:func:`png_bytes`):
  the figures are opaque (white face), so their alpha channel carries nothing; without it, every
  row filtered against the one above and zlib at level :data:`PNG_COMPRESS_LEVEL`, the files are
  smaller than matplotlib's (RGBA, zlib level 6) and encode in about a quarter of the time.
* :func:`sparse_ticks` puts at most :data:`TICK_BINS` intervals on an axis, and no tick outside its
  limits: every tick is a few matplotlib artists (marks, grid line, label) created and laid out one
  by one.
* :func:`warm_up` does once what the first figure of a process would do (imports of the Agg
  canvas and the PNG writer, the font, the mathtext parser), in a process that later forks the
  drawing processes, so that they inherit it instead of each repeating it.
"""

from __future__ import annotations

import io
import struct
import zlib
from pathlib import Path
from typing import BinaryIO

import numpy as np
from matplotlib import rc_context
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from smcimm.figures.options import DEFAULT_DPI, DPI_RANGE, FORMATS, FigureOptions

__all__ = [
    "FORMATS",
    "DEFAULT_DPI",
    "DPI_RANGE",
    "FigureOptions",
    "PNG_COMPRESS_LEVEL",
    "TICK_BINS",
    "figure_bytes",
    "figure_path",
    "save_figure",
    "save_png",
    "png_bytes",
    "sparse_ticks",
    "warm_up",
]

#: zlib level of the PNGs (0-9): 3 is within 10 % of the size of level 6 at about half its time.
PNG_COMPRESS_LEVEL = 3
#: Most intervals between ticks across an axis's limits (x, y) by default; matplotlib's own choice is
#: about one per three label heights: 9-10 on the time axes of these figures.
TICK_BINS = (5, 9)


def figure_path(path: str | Path, fmt: str) -> Path:
    """``path`` with the suffix of format ``fmt`` (one of :data:`FORMATS`)."""
    return Path(path).with_suffix(f".{fmt}")


def figure_bytes(fig: Figure, fmt: str = "png") -> bytes:
    """The file of ``fig`` in format ``fmt`` (:data:`FORMATS`) at the figure's dpi.

    PNG: :func:`png_bytes` of the Agg rendering. PDF, SVG: matplotlib's vector backends (fonts embedded
    in the PDF), no creation date and (SVG) element ids from a fixed salt rather than random ones, so
    that the same figure gives the same bytes.
    """

    FigureOptions(fmt)  # checks the format
    if fmt == "png":
        canvas = FigureCanvasAgg(fig)
        canvas.draw()
        return png_bytes(np.asarray(canvas.buffer_rgba()), fig.dpi)
    image = io.BytesIO()
    metadata = {"CreationDate": None} if fmt == "pdf" else {"Date": None}
    with rc_context({"svg.hashsalt": "smcimm"}):
        fig.savefig(image, format=fmt, metadata=metadata)
    return image.getvalue()


def save_figure(fig: Figure, path: str | Path, fmt: str = "png") -> Path:
    """Write :func:`figure_bytes` of ``fig`` to ``path`` with its suffix replaced by ``fmt``
    (:data:`FORMATS`); the path written."""
    target = figure_path(path, fmt)
    target.write_bytes(figure_bytes(fig, fmt))
    return target


def save_png(fig: Figure, path: Path | BinaryIO) -> Path | BinaryIO:
    """Render ``fig`` with Agg at its dpi and write it to ``path`` (or a binary file) as an RGB PNG;
    ``path``."""
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    data = png_bytes(np.asarray(canvas.buffer_rgba()), fig.dpi)
    if isinstance(path, (str, Path)):
        Path(path).write_bytes(data)
    else:
        path.write(data)
    return path


def png_bytes(rgb: np.ndarray, dpi: float) -> bytes:
    """An 8-bit RGB PNG of ``rgb`` (shape (height, width, 3 or 4), uint8; a fourth channel, alpha, is
    left out), ``dpi`` recorded (pHYs).

    Every row with the "Up" filter (the difference to the row above, PNG spec. 9.2): a plot's rows
    mostly repeat the one above, so the differences are mostly zero. One vectorised pass, where a
    PNG library chooses a filter per row in a loop over the five (about twice the encoding time, for
    files of the same size).
    """
    height, width = rgb.shape[:2]
    rgb = rgb[..., :3]
    rows = np.empty((height, 1 + 3 * width), dtype=np.uint8)
    rows[:, 0] = 2  # filter type Up
    pixels = rows[:, 1:].reshape(height, width, 3)  # a view: each row is contiguous
    pixels[0] = rgb[0]  # above the first row: zeros
    np.subtract(rgb[1:], rgb[:-1], out=pixels[1:])  # modulo 256 (uint8)
    per_metre = int(round(dpi / 0.0254))

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    return b"".join(
        (
            b"\x89PNG\r\n\x1a\n",
            chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)),
            chunk(b"pHYs", struct.pack(">IIB", per_metre, per_metre, 1)),
            chunk(b"IDAT", zlib.compress(rows.tobytes(), PNG_COMPRESS_LEVEL)),
            chunk(b"IEND", b""),
        )
    )


class _ShownTicks(MaxNLocator):
    """:class:`~matplotlib.ticker.MaxNLocator`'s ticks inside the view interval only (it adds one beyond
    each end, which matplotlib creates as artists and then does not draw)."""

    def tick_values(self, vmin, vmax):
        ticks = super().tick_values(vmin, vmax)
        low, high = min(vmin, vmax), max(vmin, vmax)
        slack = 1e-10 * (high - low)  # a tick on the limit, up to rounding of the step
        return ticks[(ticks >= low - slack) & (ticks <= high + slack)]


def sparse_ticks(*axes, bins: tuple[int, int] = TICK_BINS) -> None:
    """At most ``bins`` (x, y) tick intervals across the limits, and only ticks inside them, on each of
    ``axes``; steps 1, 2 or 5 x 10^k (no 2.5: its labels need a digit more)."""
    for ax in axes:
        for axis, n in zip((ax.xaxis, ax.yaxis), bins):
            axis.set_major_locator(_ShownTicks(nbins=n, steps=[1, 2, 5, 10]))


def warm_up() -> None:
    """Render a small figure with plain and mathtext text to memory: the one-time costs of a process."""
    fig = Figure(figsize=(1, 1), dpi=50)
    ax = fig.subplots()
    ax.set_title("warm-up $x_d$")
    ax.plot([0, 1], [0, 1], label="$s_k$")
    ax.legend()
    save_png(fig, io.BytesIO())
