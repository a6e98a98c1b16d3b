"""Tests for the headless software renderer (small images so the suite stays quick)."""

from __future__ import annotations

import colorsys
import os

import numpy as np
import pytest
from PIL import Image

import shapespace.render.raster as raster
from shapespace.errors import InputError
from shapespace.render import (
    Camera,
    MapTransform,
    default_camera,
    filmstrip,
    fit_camera,
    image_grid,
    landmark_palette,
    render_mesh,
    render_points,
    save_png,
    template_colors,
)
from shapespace.render.video import read_video_info, video_bytes, write_video


def _box(lo, hi):
    """Axis-aligned box as (8, 3) vertices and (12, 3) faces."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    v = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    f = []
    for a, b, c, d in quads:
        f += [(a, b, c), (a, c, d)]
    return v, np.array(f)


def _foreground(img, bg=(255, 255, 255)):
    return np.any(img != np.asarray(bg, np.uint8), axis=2)


FRONT_ORTHO = Camera(eye=(0, 0, -5), target=(0, 0, 0), orthographic=True, ortho_height=2.0)


def test_cube_render_centered_and_shaded():
    v, f = _box((-0.5,) * 3, (0.5,) * 3)
    img = render_mesh(v, f, size=(128, 128))
    assert img.shape == (128, 128, 3) and img.dtype == np.uint8
    fg = _foreground(img)
    assert 0.3 < fg.mean() < 0.95  # fitted: the cube fills much of the frame
    ys, xs = np.nonzero(fg)
    assert abs(xs.mean() - 64) < 10 and abs(ys.mean() - 64) < 10
    # Lighting: the three visible faces get clearly different shades.
    grey = img[fg].astype(int).sum(axis=1)
    levels, counts = np.unique(grey // 24, return_counts=True)
    assert (counts > 0.05 * fg.sum()).sum() >= 2
    assert grey.max() - grey.min() > 60


def test_non_square_size_and_empty_mesh():
    v, f = _box((-0.5,) * 3, (0.5,) * 3)
    assert render_mesh(v, f, size=(96, 48)).shape == (48, 96, 3)
    blank = render_mesh(v, np.zeros((0, 3), int), size=(40, 30), background=(0, 0, 0))
    assert blank.shape == (30, 40, 3) and not blank.any()


@pytest.mark.parametrize("reverse", [False, True])
def test_zbuffer_near_box_wins_regardless_of_face_order(reverse):
    big_v, big_f = _box((-0.8, -0.8, 0.2), (0.8, 0.8, 0.6))
    red_v, red_f = _box((-0.2, -0.2, -0.4), (0.2, 0.2, -0.2))
    v = np.concatenate([red_v, big_v])
    f = np.concatenate([red_f, big_f + len(red_v)])
    fc = np.concatenate([np.tile([0.9, 0.1, 0.1], (12, 1)), np.tile([0.6, 0.6, 0.6], (12, 1))])
    if reverse:
        f, fc = f[::-1], fc[::-1]
    img = render_mesh(v, f, camera=FRONT_ORTHO, size=(64, 64), face_colors=fc, edges=0).astype(int)
    r, g, b = img[32, 32]
    assert r > g + 80 and r > b + 80  # red box in front, at the center
    r, g, b = img[32, 8]
    assert abs(r - g) < 10 and abs(g - b) < 10 and r < 240  # grey box around it


@pytest.mark.parametrize("reverse", [False, True])
def test_zbuffer_is_per_pixel_not_per_triangle(reverse):
    # A slanted triangle (near on the left, far on the right, centroid farther than the flat
    # strip) against a flat strip at z=0: left of center the slanted one must win, right of
    # center the strip. Sorting whole triangles by depth (painter's) gets one side wrong.
    v = np.array(
        [[-1.0, -1.0, -1.0], [-1.0, 1.0, -1.0], [3.0, 0.0, 3.0],
         [-0.7, -0.2, 0.0], [0.7, -0.2, 0.0], [0.7, 0.2, 0.0], [-0.7, 0.2, 0.0]]
    )
    f = np.array([[0, 1, 2], [3, 4, 5], [3, 5, 6]])
    fc = np.array([[0.9, 0.1, 0.1], [0.1, 0.1, 0.9], [0.1, 0.1, 0.9]])
    if reverse:
        f, fc = f[::-1], fc[::-1]
    img = render_mesh(v, f, camera=FRONT_ORTHO, size=(64, 64), face_colors=fc, edges=0).astype(int)
    xy, _ = FRONT_ORTHO.project(np.array([[-0.45, 0.0, 0.0], [0.45, 0.0, 0.0]]), (64, 64))
    (lx, ly), (rx, ry) = xy.astype(int)
    left, right = img[ly, lx], img[ry, rx]
    assert left[0] > left[2] + 80  # slanted (red) triangle is nearer here
    assert right[2] > right[0] + 80  # flat (blue) strip is nearer here


def test_two_sided_lighting():
    tri = np.array([[-0.5, -0.5, 0.0], [0.5, -0.5, 0.0], [0.0, 0.5, 0.0]])
    a = render_mesh(tri, np.array([[0, 1, 2]]), camera=FRONT_ORTHO, size=(48, 48), edges=0)
    b = render_mesh(tri, np.array([[0, 2, 1]]), camera=FRONT_ORTHO, size=(48, 48), edges=0)
    np.testing.assert_array_equal(a, b)
    assert a[30, 24].astype(int).sum() > 300  # lit, not black


def test_render_points_positions_and_colors():
    pts = np.array([[-0.5, 0.4, 0.0], [0.5, 0.0, 0.0], [0.0, -0.5, 0.0]])
    cols = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    size = (80, 80)
    img = render_points(pts, cols, camera=FRONT_ORTHO, size=size, radius_px=3).astype(int)
    xy, _ = FRONT_ORTHO.project(pts, size)
    for (x, y), c in zip(xy.astype(int), np.argmax(cols, axis=1)):
        px = img[y, x]
        others = [k for k in range(3) if k != c]
        assert px[c] > 150 and all(px[c] > px[k] + 100 for k in others)
    fg = _foreground(img.astype(np.uint8))
    assert 0 < fg.sum() < 3 * 60  # three small discs, nothing else
    assert not fg[5, 5]


def test_render_points_depth_test():
    # Two points on one line of sight: the nearer (red) one is drawn, whatever the order.
    pts = np.array([[0.0, 0.0, 0.3], [0.0, 0.0, -0.3]])
    cols = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    for order in ([0, 1], [1, 0]):
        img = render_points(pts[order], cols[order], camera=FRONT_ORTHO, size=(40, 40), radius_px=4)
        r, g, b = img[20, 20].astype(int)
        assert r > b + 100


def test_deterministic():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(60, 3)) * 0.3
    f = rng.integers(0, 60, size=(80, 3))
    a = render_mesh(v, f, size=(64, 64))
    b = render_mesh(v, f, size=(64, 64))
    np.testing.assert_array_equal(a, b)
    p = rng.uniform(-0.5, 0.5, size=(300, 3))
    np.testing.assert_array_equal(render_points(p, template_colors(p), size=(64, 64)),
                                  render_points(p, template_colors(p), size=(64, 64)))


def test_camera_orbit_convention_and_projection():
    cam = Camera.orbit(0.0, 0.0, 3.0)
    np.testing.assert_allclose(cam.eye, (0.0, 0.0, -3.0), atol=1e-12)  # front is -z
    left = Camera.orbit(-90.0, 0.0, 3.0)
    np.testing.assert_allclose(left.eye, (-3.0, 0.0, 0.0), atol=1e-12)
    above = Camera.orbit(0.0, 30.0, 2.0)
    assert above.eye[1] > 0
    xy, depth = cam.project(np.array([[0.0, 0.0, 0.0], [0.0, 0.2, 0.0]]), (100, 50))
    np.testing.assert_allclose(xy[0], (50.0, 25.0))
    assert xy[1, 1] < 25.0  # +y projects upwards (smaller row)
    np.testing.assert_allclose(depth[0], 3.0)
    for cat in (None, "chair", "Tables", "airplane", "unknown"):
        c = default_camera(cat)
        assert isinstance(c, Camera) and c.distance > 1.0


@pytest.mark.parametrize("ortho", [False, True])
def test_fit_camera_fills_frame(ortho):
    rng = np.random.default_rng(1)
    pts = rng.uniform(-1, 1, size=(500, 3)) * [0.2, 0.5, 0.3] + [0.3, -0.1, 0.2]
    cam = fit_camera(pts, Camera.orbit(-40, 20, 10.0, orthographic=ortho), size=(200, 100), fill=0.9)
    xy, depth = cam.project(pts, (200, 100))
    assert np.all(depth > 0)
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    assert np.all(lo >= 0) and hi[0] <= 200 and hi[1] <= 100
    span = (hi - lo) / [200, 100]
    assert 0.85 < span.max() < 0.91
    np.testing.assert_allclose((lo + hi) / 2, (100, 50), atol=2.0)


def test_template_colors():
    rng = np.random.default_rng(2)
    p = rng.uniform(-0.5, 0.5, size=(400, 3))
    c = template_colors(p)
    assert c.shape == (400, 3) and c.min() >= 0.0 and c.max() <= 1.0
    np.testing.assert_array_equal(c, template_colors(p))
    # Smooth: nearby template points get nearby colors; far apart ones differ.
    q = p + 1e-3
    assert np.abs(template_colors(np.concatenate([p, q]))[400:] - c).max() < 0.05
    assert np.linalg.norm(c[np.argmin(p[:, 0])] - c[np.argmax(p[:, 0])]) > 0.2


def test_image_grid_and_filmstrip_shapes():
    imgs = [np.full((32, 48, 3), 40 * i, np.uint8) for i in range(5)]
    g = image_grid(imgs, ncols=3, pad=4)
    assert g.shape == (2 * 32 + 3 * 4, 3 * 48 + 4 * 4, 3) and g.dtype == np.uint8
    np.testing.assert_array_equal(g[4:36, 4:52], imgs[0])
    np.testing.assert_array_equal(g[40:72, 4:52], imgs[3])
    gl = image_grid(imgs, ncols=3, labels=[f"shape {i}" for i in range(5)], pad=4)
    assert gl.shape[1] == g.shape[1] and gl.shape[0] > g.shape[0]
    assert (gl[36:40 + 10] < 200).any()  # some caption ink under the first row
    s = filmstrip(imgs[:4])
    assert s.shape == (32 + 8, 4 * 48 + 5 * 4, 3)
    sl = filmstrip(imgs[:4], labels=list("abcd"))
    assert sl.shape[1] == s.shape[1] and sl.shape[0] > s.shape[0]


def test_save_png_round_trip(tmp_path):
    rng = np.random.default_rng(3)
    img = rng.integers(0, 256, size=(20, 30, 3), dtype=np.uint8)
    path = tmp_path / "sub" / "img.png"
    save_png(path, img)
    with Image.open(path) as im:
        assert im.format == "PNG"
        np.testing.assert_array_equal(np.asarray(im.convert("RGB")), img)
    assert sorted(os.listdir(path.parent)) == ["img.png"]  # no temporary files left behind
    save_png(path, img[::-1])  # overwriting works too
    with Image.open(path) as im:
        np.testing.assert_array_equal(np.asarray(im), img[::-1])


def test_chunking_and_banding_do_not_change_the_image(monkeypatch):
    v, f = _box((-0.5,) * 3, (0.5,) * 3)
    ref = render_mesh(v, f, size=(64, 64))
    monkeypatch.setattr(raster, "_CHUNK_FRAGMENTS", 300)  # tiny: many chunks, banded triangles
    np.testing.assert_array_equal(render_mesh(v, f, size=(64, 64)), ref)


def test_non_finite_vertices_are_skipped():
    v, f = _box((-0.5,) * 3, (0.5,) * 3)
    v = np.concatenate([v, [[np.nan, 0.0, 0.0]]])
    f = np.concatenate([f, [[0, 1, 8]]])
    with np.errstate(all="raise"):
        img = render_mesh(v, f, camera=default_camera(None), size=(48, 48))
    assert _foreground(img).mean() > 0.2


def test_map_transform_frames_the_landmarks_and_inverts():
    pos = np.array([[-1.0, 0.0], [3.0, 1.0], [0.5, -2.0]])
    tf = MapTransform.fit(pos, 200, margin=20)
    px = tf.to_pixels(pos)
    assert px.shape == (3, 2)
    lo, hi = px.min(axis=0), px.max(axis=0)
    np.testing.assert_allclose((lo + hi) / 2, (100, 100))  # centered
    np.testing.assert_allclose((hi - lo).max(), 160)  # the longer side spans size - 2 * margin
    assert px[2, 1] > px[1, 1]  # y up in the space is up (smaller row) in the picture
    np.testing.assert_allclose(tf.to_space(px), pos, atol=1e-12)
    centers = tf.pixel_centers()
    assert centers.shape == (200 * 200, 2)
    np.testing.assert_allclose(tf.to_pixels(centers[:2]), [[0.5, 0.5], [1.5, 0.5]], atol=1e-9)


def test_landmark_palette_hues_a_golden_angle_apart():
    c = landmark_palette(7)
    assert c.shape == (7, 3) and c.min() >= 0.0 and c.max() <= 1.0
    # hsl((i * 222.5) % 360, 55%, 82%): the explorer draws with these colors (test_explorer checks it)
    for i in range(7):
        np.testing.assert_allclose(c[i], colorsys.hls_to_rgb(((i * 222.5) % 360) / 360, 0.82, 0.55))
    assert len({tuple(np.round(x, 3)) for x in c}) == 7


def test_video_pads_odd_sizes_and_writes_atomically(tmp_path):
    frames = np.zeros((5, 33, 45, 3), np.uint8)
    frames[:, :, :, 0] = np.arange(5)[:, None, None] * 50  # every frame differs
    assert write_video(tmp_path / "v.mp4", frames, fps=10) == 5
    assert read_video_info(tmp_path / "v.mp4") == (5, 46, 34, 10.0)  # H.264 in yuv420p: even sizes
    assert write_video(tmp_path / "v.gif", iter(frames), fps=10) == 5
    assert read_video_info(tmp_path / "v.gif") == (5, 45, 33, 10.0)
    assert video_bytes(frames, 10, "mp4")[4:8] == b"ftyp" and video_bytes(frames, 10, "gif")[:6] == b"GIF89a"

    def broken():
        yield frames[0]
        raise RuntimeError("renderer failed")

    with pytest.raises(RuntimeError):
        write_video(tmp_path / "v.mp4", broken())
    assert read_video_info(tmp_path / "v.mp4")[0] == 5  # the old file stays, no temporary beside it
    assert sorted(p.name for p in tmp_path.iterdir()) == ["v.gif", "v.mp4"]
    with pytest.raises(InputError, match=r"v\.webm: unknown video format"):
        write_video(tmp_path / "v.webm", frames)
    with pytest.raises(ValueError, match="frame 1"):
        write_video(tmp_path / "w.mp4", [frames[0], frames[0, :10]])
