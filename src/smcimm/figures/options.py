"""The options of the figures a command writes (format, resolution), without matplotlib: the command
line imports them to check its arguments, and the main process of ``reproduce`` never imports
matplotlib (its figure processes do)."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["FORMATS", "DEFAULT_DPI", "DPI_RANGE", "FigureOptions"]

#: File formats the figures are written in: the raster PNG and the vector PDF and SVG.
FORMATS = ("png", "pdf", "svg")
#: Resolution of the figures [dots per inch]: of a PNG's pixels; of the decimation of long traces
#: (:mod:`smcimm.figures.envelope`) in every format.
DEFAULT_DPI = 120
#: Resolutions accepted [dots per inch]: from a thumbnail to print (an 8 x 7 in figure at 600 dpi is
#: 20 megapixels).
DPI_RANGE = (20, 600)


@dataclass(frozen=True)
class FigureOptions:
    """How the figures of a command are written: ``fmt`` one of :data:`FORMATS`, ``dpi`` in
    :data:`DPI_RANGE` (:data:`DEFAULT_DPI` in every format: of a PNG's pixels, and of the decimation of
    long traces also in PDF and SVG)."""

    fmt: str = "png"
    dpi: float = DEFAULT_DPI

    def __post_init__(self):
        if self.fmt not in FORMATS:
            raise ValueError(f"figure format: expected one of {', '.join(FORMATS)}, got {self.fmt!r}")
        if not DPI_RANGE[0] <= self.dpi <= DPI_RANGE[1]:
            raise ValueError(f"figure dpi: expected {DPI_RANGE[0]} to {DPI_RANGE[1]}, got {self.dpi!r}")
