"""The rendered region's image formation (vsexp.render.polygon with vsexp.render.formation,
vsexp.features.region with region.source = 'image'): the default formation leaves every bit as
it was; blur keeps a region's area and centroid and adds its variance to the second moments; an
occluder removes its own area; an illumination gain scales the moments and an offset adds a
constant image, which a threshold cancels; 8-bit levels cost at most half a level a pixel;
the formed images are the same in any batch and tile; the settings are refused where the
region is not rendered, and sweep where it is."""

from __future__ import annotations

import numpy as np
import pytest

from vsexp.common.errors import SpecError
from vsexp.config.spec import load_experiment
from vsexp.features.base import Observation
from vsexp.features.region import ORDER, RegionFeature, _formation, polygon
from vsexp.geometry import se3
from vsexp.geometry.camera import CentralCamera, to_camera
from vsexp.geometry.polygon import central_moments, moment_index, raw_moments
from vsexp.geometry.targets import plane_of, transform_plane
from vsexp.render.formation import GREY_LEVEL, Formation, gaussian_kernel
from vsexp.render.polygon import image_moments, render_polygon
from vsexp.render.renderer import intrinsics
from vsexp.run.servo import build

W = H = 256
CAM = CentralCamera(rho=40e-6, resolution=(W, H))  # 4 mm a pixel on the target at 1 m
TARGET = polygon(7)  # simple, no symmetry
SQUARE = np.array([[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]])  # centred, symmetric
POSES = np.stack([se3.trans(0, 0, -1.0), se3.trans(0.02, -0.01, -1.1) @ se3.rpy(0.2, -0.1, 0.5),
                  se3.trans(-0.03, 0.02, -0.9) @ se3.rpy(-0.1, 0.15, -1.0)])  # T_w_c
K = np.broadcast_to(intrinsics(CAM.fpix, CAM.u0, CAM.v0), (len(POSES), 3, 3))
_IDX = {pq: k for k, pq in enumerate(moment_index(2))}


def _pixel_moments(img: np.ndarray) -> dict:
    """m00, the centroid (px) and the central second moments (px^4) of images (B, H, W)."""
    m = image_moments(img, 2, 1.0, 0.0, 0.0)  # f = 1, no offset: pixel coordinates
    a = m[:, _IDX[0, 0]]
    u, v = m[:, _IDX[1, 0]] / a, m[:, _IDX[0, 1]] / a
    return {"a": a, "u": u, "v": v, "mu20": m[:, _IDX[2, 0]] - u * m[:, _IDX[1, 0]],
            "mu02": m[:, _IDX[0, 2]] - v * m[:, _IDX[0, 1]],
            "mu11": m[:, _IDX[1, 1]] - u * m[:, _IDX[0, 1]]}


def _render(V: np.ndarray, formation: Formation | None = None, samples: int = 4,
            noise: np.ndarray | None = None, tile: int = 16) -> np.ndarray:
    return render_polygon(K, se3.inv(POSES), V, W, H, samples, tile, formation, noise)


def _observe(T: np.ndarray, sigma: float = 0.0) -> Observation:
    """The view of TARGET from camera poses T (B, 4, 4), with pixel noise of `sigma` grey
    levels from a fixed stream where sigma > 0."""
    P_c = to_camera(T, np.broadcast_to(TARGET, (len(T), *TARGET.shape)))
    rng = np.random.default_rng(3)
    noise = (lambda shape: sigma * rng.standard_normal((len(T), *shape))) if sigma else None
    return Observation(CAM.project_camera(P_c)[0], P_c, transform_plane(plane_of(TARGET),
                       se3.inv(T)), se3.inv(T), CAM, noise=noise)


def test_the_default_formation_is_the_region_as_before_bit_for_bit():
    plain = _render(TARGET[:, :2])
    np.testing.assert_array_equal(_render(TARGET[:, :2], Formation()), plain)
    noise = np.random.default_rng(1).normal(size=plain.shape) * 2.0
    np.testing.assert_array_equal(_render(TARGET[:, :2], Formation(), noise=noise * GREY_LEVEL),
                                  plain + noise * GREY_LEVEL)  # before: noise added after
    # the feature with the defaults' formation measures what the unformed feature measured,
    # noise and all (the same stream)
    defaults = _formation({})
    assert defaults == Formation()
    for sigma in (0.0, 2.0):
        old = RegionFeature(7, source="image").measure(_observe(POSES, sigma), CAM)
        new = RegionFeature(7, source="image", formation=defaults).measure(
            _observe(POSES, sigma), CAM)
        np.testing.assert_array_equal(new.m, old.m)
        np.testing.assert_array_equal(new.s, old.s)


@pytest.mark.parametrize("shape", ["square", "polygon"])
def test_blur_keeps_the_area_and_centroid_and_adds_its_variance(shape):
    V = SQUARE if shape == "square" else TARGET[:, :2]
    sharp = _pixel_moments(_render(V))
    sigma = 2.0
    blurred = _pixel_moments(_render(V, Formation(blur=sigma)))
    # the kernel is normalised and symmetric, the region far from the image's border: the
    # area and the centroid are kept to round-off, whatever the shape
    np.testing.assert_allclose(blurred["a"], sharp["a"], rtol=1e-12)
    np.testing.assert_allclose(blurred["u"], sharp["u"], atol=1e-9)
    np.testing.assert_allclose(blurred["v"], sharp["v"], atol=1e-9)
    # and the normalised second moments grow by the kernel's own variance (the sampled
    # Gaussian truncated at 3 sigma: 1.2 % under sigma^2), the cross moment unchanged
    g = gaussian_kernel(sigma)
    var = np.sum(g * (np.arange(len(g)) - len(g) // 2) ** 2)
    assert 0.98 * sigma ** 2 < var < sigma ** 2
    for k in ("mu20", "mu02"):
        np.testing.assert_allclose((blurred[k] - sharp[k]) / sharp["a"], var, rtol=1e-9)
    np.testing.assert_allclose(blurred["mu11"] - sharp["mu11"], 0, atol=1e-6 * sharp["mu20"].max())


def test_an_occluder_takes_away_its_own_area():
    def render(f=None):  # the facing view: the square 40 px a side about the image's centre
        return render_polygon(K[:1], se3.inv(POSES[:1]), SQUARE, W, H, 4, 16, f)

    sharp = _pixel_moments(render())
    # a 10 x 6 px patch inside the square: the pixels whose centres it covers go dark
    patch = Formation(occluder=(123.0, 125.0, 10.0, 6.0))
    hidden = _pixel_moments(render(patch))
    np.testing.assert_allclose(sharp["a"] - hidden["a"], 60.0, atol=1e-9)
    # occluded at its own level: a patch as bright as the region changes nothing
    np.testing.assert_array_equal(render(Formation(occluder=(123.0, 125.0, 10.0, 6.0),
                                                   occluder_level=255.0)), render())
    # and the centroid moves away from the patch, by its area's moment
    u = (sharp["a"] * sharp["u"] - 60.0 * 127.5) / hidden["a"]
    np.testing.assert_allclose(hidden["u"], u, atol=1e-9)


def test_illumination_scales_and_offsets_the_grey_moments_and_a_threshold_cancels_it():
    sharp = _pixel_moments(_render(TARGET[:, :2]))
    brighter = _pixel_moments(_render(TARGET[:, :2], Formation(gain=1.3)))
    np.testing.assert_allclose(brighter["a"], 1.3 * sharp["a"], rtol=1e-12)
    np.testing.assert_allclose(brighter["u"], sharp["u"], atol=1e-9)  # the centroid is kept
    lifted = _pixel_moments(_render(TARGET[:, :2], Formation(offset=10.0)))
    np.testing.assert_allclose(lifted["a"], sharp["a"] + 10 * GREY_LEVEL * W * H, rtol=1e-12)
    # the feature: a gain reads the depth a_n off by 1 / sqrt(gain)
    obs = _observe(POSES)
    s = RegionFeature(7, source="image").measure(obs, CAM).s
    s_gain = RegionFeature(7, source="image", formation=Formation(gain=1.3)).measure(obs, CAM).s
    np.testing.assert_allclose(s_gain[:, 2], s[:, 2] / np.sqrt(1.3), rtol=1e-12)
    # a threshold between the two levels: binary pixels (one sample each) give the same
    # region whatever the illumination that keeps it there
    one = RegionFeature(7, source="image", samples=1, threshold=128.0)
    base = one.measure(obs, CAM)
    for f in (Formation(gain=1.3), Formation(offset=30.0), Formation(gain=0.8, offset=-20.0)):
        changed = RegionFeature(7, source="image", samples=1, threshold=128.0,
                                formation=f).measure(obs, CAM)
        np.testing.assert_array_equal(changed.m, base.m)


def test_eight_bit_levels_cost_at_most_half_a_level_a_pixel():
    fine = _render(TARGET[:, :2], samples=4)
    coarse = _render(TARGET[:, :2], Formation(levels="8bit"), samples=4)
    np.testing.assert_array_equal(np.rint(coarse * 255), coarse * 255)
    edge = (fine > 0) & (fine < 1)  # only the antialiased edge has levels between
    assert np.all(coarse[~edge] == fine[~edge])
    assert np.all(np.abs(coarse - fine) <= 0.5 * GREY_LEVEL + 1e-15)
    da = np.abs(coarse.sum(axis=(1, 2)) - fine.sum(axis=(1, 2)))
    assert np.all(da <= 0.5 * GREY_LEVEL * edge.sum(axis=(1, 2)))
    # saturation: a gain that lifts the inside above 255 grey levels is clipped to it
    clipped = _render(TARGET[:, :2], Formation(gain=2.0, levels="clip"))
    assert clipped.max() == 1.0 and np.array_equal(clipped[fine == 1], np.ones((fine == 1).sum()))


def test_the_formed_region_is_the_same_in_any_batch_and_tile():
    f = Formation(gain=1.1, offset=5.0, occluder=(100.0, 90.0, 40.0, 30.0), blur=1.5,
                  levels="8bit")
    noise = np.random.default_rng(5).normal(size=(len(POSES), H, W)) * 3 * GREY_LEVEL
    whole = _render(TARGET[:, :2], f, 3, noise, tile=2)
    for i in range(len(POSES)):
        alone = render_polygon(K[i:i + 1], se3.inv(POSES[i:i + 1]), TARGET[:, :2], W, H, 3, 1, f,
                               noise[i:i + 1])
        np.testing.assert_array_equal(alone[0], whole[i])
    assert len(np.unique(whole)) > 3  # formed: grey levels, not the bare coverage


def test_the_rendered_region_servo_with_formation_is_its_episodes_alone_bit_for_bit():
    from vsexp.testing.scene import concat, same

    starts = POSES[[1, 2, 0]]
    def run(rows):
        n = len(starts[rows])  # the patch a list, so given once an episode
        settings = {"region.source": "image", "region.samples": 2, "render.blur": 1.0,
                    "render.levels": "8bit", "render.occluder": [[0.0, 0.0, 30.0, 30.0]] * n}
        return build("moments_region", CAM, TARGET, starts[rows], seed=np.arange(3)[rows],
                     niter=15, record="none", noise=2.0, settings=settings).run().engine

    whole = run(slice(0, 3))
    same(whole, concat([run(slice(i, i + 1)) for i in range(3)]))


def _experiment(tmp_path, body: str):
    p = tmp_path / "exp.toml"
    p.write_text('name = "f"\n[target]\ntype = "points"\npoints = ' + str(TARGET.tolist())
                 + '\n[controller]\ntype = "moments_region"\n' + body)
    return load_experiment(p)


@pytest.mark.parametrize("key, value", [("blur", "1.0"), ("gain", "1.2"), ("offset", "3.0"),
                                        ("levels", '"8bit"'), ("occluder", "[0, 0, 5, 5]"),
                                        ("occluder_level", "100.0")])
def test_the_formation_is_refused_where_the_region_is_not_rendered(tmp_path, key, value):
    with pytest.raises(SpecError) as e:
        _experiment(tmp_path, f"[render]\n{key} = {value}\n")
    assert f"render.{key}: not used with region.source = 'polygon' (used by moments_region " \
        "only with region.source = 'image'); remove it" in str(e.value)
    exp = _experiment(tmp_path, f'[region]\nsource = "image"\n[render]\n{key} = {value}\n')
    assert exp.base[f"render.{key}"] is not None


def test_the_threshold_is_refused_off_the_image_and_the_formation_sweeps(tmp_path):
    with pytest.raises(SpecError, match=r"region\.threshold: not used with region\.source"):
        _experiment(tmp_path, "[region]\nthreshold = 128.0\n")
    exp = _experiment(tmp_path, '[region]\nsource = "image"\nthreshold = 128.0\n'
                      '[sweep.grid]\n"render.blur" = [0.0, 1.0, 2.0]\n')
    assert len(exp.sweep) == 3
    # swept with the polygon: no episode reads it, refused
    with pytest.raises(SpecError, match=r"sweep\.grid\.render\.blur: not used with region\.source"):
        _experiment(tmp_path, '[sweep.grid]\n"render.blur" = [0.0, 1.0]\n')
    # swept region.source: read by the episodes that render, accepted
    exp = _experiment(tmp_path, '[render]\nblur = 1.0\n[sweep.grid]\n'
                      '"region.source" = ["polygon", "image"]\n')
    assert len(exp.sweep) == 2


def test_threshold_moments_are_the_binary_regions():
    obs = _observe(POSES)
    f = RegionFeature(7, source="image", samples=4, threshold=128.0)
    img = render_polygon(K, se3.inv(POSES), TARGET[:, :2], W, H, 4)
    want = image_moments((img > 128 * GREY_LEVEL).astype(float), ORDER, CAM.fpix, CAM.u0,
                         CAM.v0)
    np.testing.assert_array_equal(f.measure(obs, CAM).m, want)
    # which is the polygon's own region to binary quantisation (measured: a part in 270)
    exact = central_moments(raw_moments(CAM.normalized(obs.uv), 3))[0, 0]
    np.testing.assert_allclose(want[:, 0], exact, rtol=6e-3)
