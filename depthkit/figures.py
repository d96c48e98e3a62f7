"""How every picture depthkit writes looks and says what it is.

Two kinds of picture share these conventions:

* figures (charts, maps, reconstructions) are drawn with matplotlib's object API
  (`new_figure`: a `Figure` on an Agg canvas, no pyplot state, safe in threads and worker
  processes): axes in metres, depth colour bars in metres, titles above the data and
  legends beside it;
* contact sheets stay images (`depthkit.viz` tiles): labels in a real font on a band above
  each tile (`draw_label`), and a colour scale bar under the sheet (`scale_bar`).

Both are written by `save_figure` / `save_image`, which put a PNG ``Title`` and
``Description`` (tEXt chunks) into the file, so a picture says what it shows wherever it is
copied. matplotlib is imported inside the functions only: commands that draw nothing do not
pay for it at start-up.
"""

from __future__ import annotations

import io
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from depthkit.outputs import output_target, write_file

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.colors import Colormap
    from matplotlib.figure import Figure
    from matplotlib.image import AxesImage

__all__ = [
    "DPI",
    "FONT_SIZE",
    "add_depth_colorbar",
    "depth_colormap",
    "depth_lut",
    "depth_scale_bar",
    "draw_label",
    "label_band_height",
    "new_figure",
    "save_figure",
    "save_image",
    "scale_bar",
    "show_depth",
]

DPI = 100
FONT_SIZE = 11  # points at DPI: readable at 100 % zoom
SOFTWARE = "depthkit"


def _write(path: Path, data: bytes) -> Path:
    """The one place a picture's bytes reach the disk: a regular file, replaced whole (`depthkit.outputs`)."""
    target = output_target(path)  # a device or fifo is refused before a folder is made for it
    target.parent.mkdir(parents=True, exist_ok=True)
    write_file(path, data)
    return path


def _metadata(title: str, description: str) -> dict[str, str]:
    if not title.strip():
        raise ValueError("a picture needs a title")
    return {"Title": title, "Description": description, "Software": SOFTWARE}


# -- figures ------------------------------------------------------------------------------------


def new_figure(width_px: int, height_px: int) -> Figure:
    """A blank figure of exactly `width_px` x `height_px` pixels with depthkit's text sizes."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_px / DPI, height_px / DPI), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save_figure(path: str | Path, fig: Figure, *, title: str, description: str = "") -> Path:
    """Write `fig` as a PNG of its own pixel size, `title` and `description` in its metadata."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    if not isinstance(fig.canvas, FigureCanvasAgg):
        FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, metadata=_metadata(title, description))
    return _write(Path(path), buf.getvalue())


def depth_colormap() -> Colormap:
    """The colours of `depthkit.viz.colorize_depth` (near red, far blue) as a matplotlib colormap;
    masked pixels (no depth) black."""
    from matplotlib.colors import ListedColormap

    return ListedColormap(depth_lut() / 255.0, name="depthkit-depth").with_extremes(bad="black")


def show_depth(ax: Axes, depth_m: np.ndarray, max_depth_m: float, valid: np.ndarray | None = None) -> AxesImage:
    """Depth in metres on `ax`, invalid pixels black, pixel axes hidden (the colour bar carries the scale)."""
    valid = (depth_m > 0) if valid is None else valid.astype(bool)
    image = ax.imshow(
        np.ma.masked_array(depth_m, mask=~valid),
        cmap=depth_colormap(),
        vmin=0.0,
        vmax=max_depth_m,
        interpolation="nearest",
    )
    ax.set_xticks([])
    ax.set_yticks([])
    return image


def add_depth_colorbar(fig: Figure, image: AxesImage, axes: Any, label: str = "depth [m]") -> None:
    """One colour bar in metres beside `axes` (an Axes or a list of them)."""
    bar = fig.colorbar(image, ax=axes, fraction=0.05, pad=0.02, aspect=30)
    bar.set_label(label, fontsize=FONT_SIZE)
    bar.ax.tick_params(labelsize=FONT_SIZE - 1)


# -- contact sheets -----------------------------------------------------------------------------


def save_image(path: str | Path, rgb: np.ndarray, *, title: str, description: str = "") -> Path:
    """Write an RGB uint8 image (a contact sheet) as a PNG with `title` and `description` in its metadata."""
    from PIL import Image
    from PIL.PngImagePlugin import PngInfo

    info = PngInfo()
    for key, value in _metadata(title, description).items():
        info.add_text(key, value)
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(rgb, dtype=np.uint8), "RGB").save(buf, format="PNG", pnginfo=info)
    return _write(Path(path), buf.getvalue())


@cache
def _font(size_px: int) -> Any:
    """DejaVu Sans (shipped with matplotlib) at `size_px` pixels."""
    import matplotlib
    from PIL import ImageFont

    return ImageFont.truetype(str(Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans.ttf"), size_px)


def _font_px(height: int) -> int:
    return int(np.clip(round(height / 10), 12, 20))


def label_band_height(tile_height: int) -> int:
    """Height of the text band `draw_label` puts above a tile of `tile_height` pixels."""
    return _font_px(tile_height) + 8


def draw_label(rgb: np.ndarray, text: str) -> np.ndarray:
    """`rgb` with a dark band above it holding `text` in white (shrunk, then cut short, to fit)."""
    from PIL import Image, ImageDraw

    h, w = rgb.shape[:2]
    band_h = label_band_height(h)
    size = _font_px(h)
    font = _font(size)
    while size > 9 and font.getlength(text) > w - 8:
        size -= 1
        font = _font(size)
    while len(text) > 1 and font.getlength(text) > w - 8:
        text = text[:-2] + "…"
    band = Image.new("RGB", (w, band_h), (24, 24, 28))
    ImageDraw.Draw(band).text((4, band_h // 2), text, fill=(255, 255, 255), font=font, anchor="lm")
    return np.concatenate([np.asarray(band, np.uint8), np.ascontiguousarray(rgb, dtype=np.uint8)], axis=0)


def scale_bar(
    width: int,
    colors: np.ndarray,
    lo: float,
    hi: float,
    label: str,
    *,
    note: str = "",
) -> np.ndarray:
    """An RGB strip `width` wide: the colour ramp `colors` (N x 3, low to high) from `lo` to `hi`
    with tick values and `label` (e.g. "depth [m]"); `note` after it (e.g. "black: no depth")."""
    from matplotlib.ticker import MaxNLocator
    from PIL import Image, ImageDraw

    font = _font(13)
    text = f"{label}   {note}" if note else label
    margin = 12
    label_w = int(font.getlength(text)) + 2 * margin
    bar_w = max(60, width - 2 * margin - label_w) if width - label_w > 120 else width - 2 * margin
    stacked = bar_w == width - 2 * margin  # too narrow: the label goes under the ticks
    height = 56 if stacked else 40
    strip = Image.new("RGB", (width, height), (255, 255, 255))
    draw = ImageDraw.Draw(strip)
    ramp = np.asarray(colors, np.uint8)[np.linspace(0, len(colors) - 1, bar_w).round().astype(int)]
    bar = np.broadcast_to(ramp[None], (12, bar_w, 3))
    strip.paste(Image.fromarray(np.ascontiguousarray(bar), "RGB"), (margin, 6))
    draw.rectangle((margin - 1, 5, margin + bar_w, 18), outline=(0, 0, 0))
    span = hi - lo if hi > lo else 1.0
    for tick in MaxNLocator(nbins=int(np.clip(bar_w // 110, 2, 10))).tick_values(lo, hi):
        if tick < lo - 1e-9 or tick > hi + 1e-9:
            continue
        x = margin + round((tick - lo) / span * (bar_w - 1))
        draw.line((x, 18, x, 22), fill=(0, 0, 0))
        draw.text((x, 23), f"{tick:g}", fill=(0, 0, 0), font=font, anchor="mt")
    if stacked:
        draw.text((margin, 40), text, fill=(0, 0, 0), font=font, anchor="lt")
    else:
        draw.text((2 * margin + bar_w, 12), text, fill=(0, 0, 0), font=font, anchor="lm")
    return np.asarray(strip, np.uint8)


def depth_scale_bar(width: int, max_depth_m: float) -> np.ndarray:
    """`scale_bar` of `depthkit.viz.colorize_depth`'s colours, 0 to `max_depth_m` metres."""
    return scale_bar(width, depth_lut(), 0.0, max_depth_m, "depth [m]", note="black: no depth")


def depth_lut() -> np.ndarray:
    """`depthkit.viz.colorize_depth`'s 256 colours, near (red) to far (blue)."""
    from depthkit.viz import colorize_depth

    ramp = np.linspace(0.0, 1.0, 256)[None]
    return colorize_depth(ramp, 1.0, np.ones_like(ramp, bool))[0]
