"""The textures a rendered target carries: a photograph scikit-image ships, an image file the
user names, or the procedural texture (`Texture`, which the grid-sampled photometric feature
samples directly), each as a grey-level raster in [0, 1] with its physical size.

The raster lies on the goal frame's plane Z = 0, centred on its origin: texel (row i, column j)
at X = (j + 1/2) w / n_cols - w/2, Y = (i + 1/2) h / n_rows - h/2 (metres), so a camera looking
along the goal's Z axis with no rotation sees it upright (image u along X, v along Y).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

PHOTOS = ("camera", "astronaut")
"""scikit-image's bundled photographs (`skimage.data`) a texture may name; astronaut is
greyscaled (ITU-R 601 luma, `skimage.color.rgb2gray`)."""
SOURCES = ("procedural", *PHOTOS, "file")
"""`render.texture`'s choices: 'file' reads `render.file`."""


class Texture:
    """I(X, Y) = 0.5 + Σ_k a_k cos(2π f_k · (X, Y) + φ_k) on the goal plane (metres), in [0, 1].

    Six components with spatial frequencies of 1 to 4 cycles per metre and random directions,
    drawn from `seed`: smooth enough for gradients, rich enough to fix all six degrees of freedom.
    """

    def __init__(self, seed: int = 0, components: int = 6):
        r = np.random.default_rng(seed)
        angle = r.uniform(0, np.pi, components)
        freq = r.uniform(1.0, 4.0, components)
        self.k = 2 * np.pi * freq[:, None] * np.stack([np.cos(angle), np.sin(angle)], -1)
        self.phase = r.uniform(0, 2 * np.pi, components)
        amp = r.uniform(0.5, 1.0, components)
        self.amp = 0.5 * amp / amp.sum()

    def __call__(self, X: Array, Y: Array) -> Array:
        # in place: the same operations in the same order as 0.5 + Σ amp cos(X k_x + Y k_y + φ),
        # without four more (..., 6) temporaries, each a fresh block of memory to fault in
        arg = X[..., None] * self.k[:, 0]
        arg += Y[..., None] * self.k[:, 1]
        arg += self.phase
        np.cos(arg, out=arg)
        arg *= self.amp
        return 0.5 + np.sum(arg, axis=-1)


class TextureError(ValueError):
    """A texture file that cannot be read (the message names the file)."""


@dataclass(frozen=True)
class PlaneTexture:
    """A grey-level raster (rows, cols) in [0, 1] and its width and height on the plane (m)."""

    image: Array
    width: float
    height: float

    def texel_to_plane(self) -> Array:
        """A (3, 3): homogeneous texel (column, row, 1) -> plane point (X, Y, 1) (metres)."""
        rows, cols = self.image.shape
        sx, sy = self.width / cols, self.height / rows
        return np.array([[sx, 0.0, 0.5 * sx - 0.5 * self.width],
                         [0.0, sy, 0.5 * sy - 0.5 * self.height],
                         [0.0, 0.0, 1.0]])


@functools.lru_cache(maxsize=8)
def _photo(name: str) -> Array:
    from skimage import color, data

    img = getattr(data, name)()
    if img.ndim == 3:
        return np.ascontiguousarray(color.rgb2gray(img[..., :3]), dtype=np.float64)
    return np.ascontiguousarray(img, dtype=np.float64) / 255.0


def read_file(path: str) -> Array:
    """The grey levels of an image file OpenCV reads (PGM, PNG, JPEG, ...) in [0, 1]; 16-bit
    files scaled by 65535. Raises TextureError if it is missing or unreadable."""
    import os

    import cv2

    if not os.path.isfile(path):  # before OpenCV, which would print its own warning
        raise TextureError(f"no image file at {str(path)!r}" + (
            " (ViSP's images: Debian's visp-images-data, which make test installs where it can)"
            if "visp-images-data" in str(path) else ""))
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE | cv2.IMREAD_ANYDEPTH)
    if img is None or img.size == 0:
        raise TextureError(f"cannot read an image from {path!r} (missing, or not a format "
                           "OpenCV reads)")
    scale = 65535.0 if img.dtype == np.uint16 else 255.0 if img.dtype == np.uint8 else 1.0
    return np.ascontiguousarray(img, dtype=np.float64) / scale


@functools.lru_cache(maxsize=4)
def procedural(seed: int, width: float, height: float, texels: int) -> Array:
    """`Texture(seed)` sampled at the texel centres, `texels` across, read-only: computed once
    per process for its arguments (a 1024-texel raster is six million cosines, which every
    chunk of a sweep would otherwise pay again; `make_texture` hands out copies)."""
    cols = int(texels)
    rows = max(1, round(cols * height / width))
    X = (np.arange(cols) + 0.5) * (width / cols) - 0.5 * width
    Y = (np.arange(rows) + 0.5) * (height / rows) - 0.5 * height
    XX, YY = np.meshgrid(X, Y)
    raster = np.ascontiguousarray(Texture(seed)(XX, YY))
    raster.setflags(write=False)
    return raster


def make_texture(source: str, width: float, *, height: float | None = None, seed: int = 0,
                 path: str | None = None, texels: int = 1024) -> PlaneTexture:
    """The texture of `source` (a `SOURCES` name) `width` metres wide; its height is `height`
    or, unset, the width times the raster's rows over columns (a procedural texture: square).
    """
    if source == "procedural":
        h = width if height is None else height
        return PlaneTexture(procedural(seed, width, h, texels).copy(), width, h)
    if source in PHOTOS:
        img = _photo(source)
    elif source == "file":
        img = read_file(path)
    else:
        raise ValueError(f"unknown texture source {source!r}; expected one of {SOURCES}")
    h = width * img.shape[0] / img.shape[1] if height is None else height
    return PlaneTexture(img, width, h)
