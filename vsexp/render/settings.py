"""The renderer's rows of the parameter table (`render.*`), declared by the feature types that
measure from rendered images (`features.luminance`). Every row is structural: an engine batch
renders with one renderer, so each swept value is its own batch (`noise.sigma`, the sensor
noise, stays per episode). Kept free of heavy imports: the table is read at every command's
start."""

from __future__ import annotations

from vsexp.common.setting import Param

TEXTURES = ("procedural", "camera", "astronaut", "file")
INTERPOLATIONS = ("bilinear", "nearest")
LEVELS = ("float", "clip", "8bit")
DESIRED = ("same", "reference")
IMAGE_TYPES = ("ibvs_luminance", "ibvs_discs")
"""The feature types that read the rows of the image's size and formation (`image=True`); the
texture's rows are the luminance feature's alone (the disc target, `features.discs`, draws
its own)."""
REGION_FORMATION = {"moments_region": {"region.source": ("image",)}}
"""Who else reads the formation's rows (`formation=True`): the region moments
(`features.region`), where they measure the rendered region (`render.polygon`)."""


def _r(key: str, kind: str, default, doc: str, unit: str = "", when: dict | None = None,
       image: bool = False, formation: bool = False, **kwargs) -> Param:
    return Param(key, kind, default, doc, structural=True, used_when=when or {},
                 used_by=(*IMAGE_TYPES, *REGION_FORMATION) if formation else
                 IMAGE_TYPES if image else (),
                 used_when_by=REGION_FORMATION if formation else {},
                 extra={"unit": unit, **kwargs.pop("extra", {})}, **kwargs)


RENDER_SETTINGS = (
    _r("render.texture", "str", "procedural",
       "the target plane's texture: 'procedural' (the seeded texture of render.seed), "
       "scikit-image's photographs 'camera' or 'astronaut' (greyscaled), or 'file' "
       "(render.file)", choices=TEXTURES),
    _r("render.seed", "int", 0, "seed of the procedural texture (as photometric.texture's)",
       minimum=0, when={"render.texture": ("procedural",)}),
    _r("render.file", "path", None,
       "image file of the texture (any format OpenCV reads, PGM included; relative to the "
       "working folder), read as grey levels", when={"render.texture": ("file",)}),
    _r("render.size", "float", 2.0,
       "width of the texture on the plane (m), centred on the goal's origin in its plane Z = 0; "
       "its height is render.texture_height", unit="m", minimum=0,
       exclusive_minimum=True),
    _r("render.texture_height", "float", None,
       "height of the texture on the plane (m); unset: render.size times the image's rows over "
       "its columns (procedural: render.size)", unit="m", minimum=0, exclusive_minimum=True),
    _r("render.texels", "int", 1024,
       "texels across the width the procedural texture is sampled at", unit="texels",
       minimum=2, maximum=16384, when={"render.texture": ("procedural",)}),
    _r("render.width", "int", None, "rendered image width; default camera.width", unit="px",
       minimum=1, maximum=65536, image=True),
    _r("render.height", "int", None, "rendered image height; default camera.height", unit="px",
       minimum=1, maximum=65536, image=True),
    _r("render.interpolation", "str", "bilinear", "texture interpolation of the warp",
       choices=INTERPOLATIONS),
    _r("render.background", "float", 0.0, "intensity off the texture", unit="grey levels",
       minimum=-1e6, maximum=1e6),
    _r("render.gain", "float", 1.0, "illumination gain on the target (I -> gain I + offset)",
       minimum=0, formation=True),
    _r("render.offset", "float", 0.0, "illumination offset on the target", unit="grey levels",
       minimum=-1e6, maximum=1e6, formation=True),
    _r("render.blur", "float", 0.0, "defocus: Gaussian blur sigma; 0: none", unit="px",
       minimum=0, maximum=100, formation=True),
    _r("render.levels", "str", "float",
       "'float': intensities as formed; 'clip': saturated to [0, 255] grey levels; '8bit': "
       "saturated and quantised to 256 levels", choices=LEVELS, formation=True),
    _r("render.occluder", "floats", None,
       "occluding patch [u, v, width, height] (px of the rendered image: its left-top corner "
       "and size), in front of the target; unset: none", unit="px", length=4, formation=True),
    _r("render.occluder_level", "float", 0.0, "the occluder's intensity", unit="grey levels",
       minimum=-1e6, maximum=1e6, formation=True),
    _r("render.desired", "str", "same",
       "how the desired image is formed: 'same' as the current ones; 'reference' without the "
       "illumination change (gain, offset), the occluder and the blur (taken before they "
       "came; the interpolation, background and levels kept)", choices=DESIRED),
    _r("render.tile", "int", 16,
       "episodes rendered at once (bounds the renderer's temporaries; no result depends on "
       "it)", unit="episodes", minimum=1, maximum=100000, image=True),
)
