"""The PNG writer and the tick locator shared by the figures."""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

from smcimm.figures.canvas import png_bytes, save_png, sparse_ticks


@pytest.mark.parametrize("shape", [(1, 1), (7, 5), (40, 33)])
def test_png_bytes_decode_to_the_same_pixels_and_dpi(shape):
    rgb = np.random.default_rng(0).integers(0, 256, size=(*shape, 3), dtype=np.uint8)
    rgb[3:] = rgb[2] if shape[0] > 3 else rgb[3:]  # repeated rows, as in a plot
    image = Image.open(io.BytesIO(png_bytes(rgb, 120.0)))
    image.load()  # checks every chunk's CRC and zlib stream
    assert image.mode == "RGB" and np.array_equal(np.asarray(image), rgb)
    with_alpha = np.concatenate((rgb, np.full((*shape, 1), 255, np.uint8)), axis=2)
    assert png_bytes(with_alpha, 120.0) == png_bytes(rgb, 120.0)
    # pHYs holds whole pixels per metre: dpi to within 0.0254 / 2
    assert image.info["dpi"] == pytest.approx((120.0, 120.0), abs=0.0127)


def test_save_png_writes_what_agg_renders(tmp_path):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(2, 1), dpi=50)
    fig.subplots().plot([0, 1], [1, 0], color="tab:red")
    save_png(fig, tmp_path / "a.png")
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    expected = np.asarray(canvas.buffer_rgba())[..., :3]
    assert np.array_equal(np.asarray(Image.open(tmp_path / "a.png")), expected)


def test_sparse_ticks_are_inside_the_limits_and_few():
    from matplotlib.figure import Figure

    ax = Figure().subplots()
    ax.set_xlim(-0.4, 8.4)
    ax.set_ylim(-0.0866, 0.0866)
    sparse_ticks(ax, bins=(5, 9))
    assert list(ax.xaxis.get_majorticklocs()) == [0, 2, 4, 6, 8]
    y = ax.yaxis.get_majorticklocs()
    assert y.min() >= -0.0866 and y.max() <= 0.0866 and len(y) == 9  # steps of 0.02
