"""The procedural world and the pinhole renderer (issue 4: camera geometry).

Bounds: pixel sampling (a surface covers the pixels whose centres fall inside its
projection, so its drawn extent is within one pixel of the projected one), the pinhole
geometry, and rounding: float64 projection (u = eps / 2) and the renderer's float32 rays
(u32 = 2^-24).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hwsim.support import ParameterError
from slam.world import (
    DOWN_CAMERA,
    FRONT_CAMERA,
    CameraParams,
    Landmarks,
    World,
    WorldParams,
    clear_path,
    make_world,
    project_points,
    render,
)


def _world_with(kinds, centers, sizes, heights, shades=None, style="repetitive") -> World:
    """A world with exactly the given landmarks (0 box, 1 pillar, 2 tree)."""
    base = make_world(WorldParams(style=style), seed=0)
    n = len(kinds)
    lm = Landmarks(np.asarray(kinds, dtype=np.int64), np.asarray(centers, float).reshape(n, 2),
                   np.asarray(sizes, float), np.asarray(heights, float),
                   np.asarray(shades if shades is not None else [0.95] * n, float))
    return World(params=base.params, seed=0, ground_texture=base.ground_texture, landmarks=lm)


U = float(np.finfo(float).eps) / 2
U32 = float(np.finfo(np.float32).eps) / 2


def _changed(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs(a.astype(int) - b.astype(int)) > 0


def test_world_is_deterministic_per_seed():
    a, b, c = make_world(seed=3), make_world(seed=3), make_world(seed=4)
    np.testing.assert_array_equal(a.ground_texture, b.ground_texture)
    for x, y in zip(a.landmarks, b.landmarks):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a.landmarks.center_xy_m, c.landmarks.center_xy_m)


def test_repetitive_by_default_richer_option():
    rep, rich = make_world(seed=0), make_world(WorldParams(style="rich"), seed=0)
    assert rep.params.style == "repetitive"
    # repetitive: three landmark prototypes; rich: every landmark its own size and shade
    assert np.unique(rep.landmarks.shade).size == 3 and np.unique(rep.landmarks.size_m).size == 3
    assert np.unique(rich.landmarks.shade).size > 100
    # the ground texture tiles every 4 m (repetitive) against every 64 m (rich)
    assert rep.ground_texture.shape[0] < rich.ground_texture.shape[0]
    # the three kinds are there in both
    assert set(np.unique(rep.landmarks.kind)) == {0, 1, 2} == set(np.unique(rich.landmarks.kind))


def test_ground_repeats_with_the_tile_period():
    w = _world_with([], np.zeros((0, 2)), [], [])
    cam = DOWN_CAMERA
    tile = w.params.ground_tile_m
    a = render(w, cam, (0.3, 0.2, 6.0), 0.0)
    b = render(w, cam, (0.3 + tile, 0.2 - 2 * tile, 6.0), 0.0)
    c = render(w, cam, (0.3 + tile / 2, 0.2, 6.0), 0.0)
    # a whole number of tiles apart the two views hit the same texels, except where float32
    # ray arithmetic moves a hit across a texel boundary. The ground point o + t d is formed
    # with a few roundings (4 u32) of coordinates up to |o| + z tan of the widest ray, in
    # texels; a pixel can flip only within that distance of a boundary, on either side, on
    # either axis
    per_texel = w.ground_texture.shape[0] / tile
    t_x = math.tan(math.radians(cam.hfov_deg) / 2)
    widest = math.hypot(t_x, t_x * cam.height_px / cam.width_px)
    reach_m = 2 * tile + 0.5 + 6.0 * widest
    delta_texel = 4 * U32 * reach_m * per_texel
    assert _changed(a, b).mean() <= 2 * 2 * delta_texel
    assert _changed(a, c).mean() > 0.5


def test_projection_matches_the_pinhole_formula():
    cam = FRONT_CAMERA  # 320 x 240, hfov 90 -> f = 160 px, cx = 159.5, cy = 119.5
    assert cam.focal_px == pytest.approx(160.0)
    body = np.array([3.0, -2.0, 5.0])
    mx, my, mz = cam.mount_xyz_m
    # yaw 0: a point 10 m ahead, 2 m to the left, 1 m below the camera
    p = body + [mx + 10.0, my + 2.0, mz - 1.0]
    uv, front = project_points(cam, body, 0.0, p)
    assert front[0]
    # float64 projection: a rotation, a quotient and a product by f of coordinates up to
    # |p| ~ 10 m at depth 10 m: a few u of f (16 u f covers them); the 90 degree turn adds
    # cos(pi/2) = 6e-17 instead of 0, i.e. u |p| / z of f
    tol = 16 * U * cam.focal_px * (1 + np.abs(p).max() / 10.0)
    np.testing.assert_allclose(uv[0], [159.5 - 160.0 * 2 / 10, 119.5 + 160.0 * 1 / 10], rtol=0, atol=tol)
    # the same relative point after a 90 deg left turn of the body and the point
    p90 = body + [-(my + 2.0), mx + 10.0, mz - 1.0]
    uv90, _ = project_points(cam, body, math.pi / 2, p90)
    np.testing.assert_allclose(uv90, uv, rtol=0, atol=2 * tol)
    # behind the camera
    _, front_b = project_points(cam, body, 0.0, body - [10.0, 0, 0])
    assert not front_b[0]


def test_landmark_renders_where_the_pinhole_model_puts_it():
    # one box, 20 m ahead and 3 m left of the drone, over the plain ground
    box = _world_with([0], [[23.0, 3.0]], [1.0], [4.0])
    empty = _world_with([], np.zeros((0, 2)), [], [])
    pos, yaw = np.array([3.0, 0.0, 2.0]), 0.0
    changed = _changed(render(box, FRONT_CAMERA, pos, yaw), render(empty, FRONT_CAMERA, pos, yaw))
    rows, cols = np.nonzero(changed)
    corners = np.array([[x, y, z] for x in (22, 24) for y in (2, 4) for z in (0, 4)], float)
    uv, front = project_points(FRONT_CAMERA, pos, yaw, corners)
    assert front.all()
    # the box covers the pixels whose centres fall inside the projected hull: its extreme
    # pixels lie within one pixel of the projected corners, give or take the float32 rays'
    # error (u32 of ~20 m at 20 m depth, times f: 1e-5 px)
    px = 1.0 + 16 * U32 * FRONT_CAMERA.focal_px
    assert abs(cols.min() - uv[:, 0].min()) <= px and abs(cols.max() - uv[:, 0].max()) <= px
    assert abs(rows.min() - uv[:, 1].min()) <= px
    # the bottom edge meets the ground at the horizon-side row of the near corners
    assert abs(rows.max() - uv[:, 1].max()) <= px


def test_down_camera_sees_ahead_at_the_top_of_the_image():
    # a box 4 m ahead of a drone hovering at 12 m: the down camera (pitch 90 deg) shows it
    # above the image centre, horizontally centred, and the projection agrees
    w = _world_with([0], [[4.0, 0.0]], [0.8], [1.0])
    empty = _world_with([], np.zeros((0, 2)), [], [])
    pos = np.array([0.0, 0.0, 12.0])
    rows, cols = np.nonzero(_changed(render(w, DOWN_CAMERA, pos, 0.0), render(empty, DOWN_CAMERA, pos, 0.0)))
    (u, v), = project_points(DOWN_CAMERA, pos, 0.0, [[4.0, 0.0, 1.0]])[0]
    cx, cy = DOWN_CAMERA.principal_point_px
    # 4 m ahead at 11 m below the camera (less the mount's 0.4 m): f 3.6 / 11 = 44 px above
    # the centre; on the optical axis sideways, so u = cx to the projection's rounding
    assert v < cy - 10 and abs(u - cx) <= 16 * U * DOWN_CAMERA.focal_px * 2
    # the top face's centre projects inside the box's pixels; the box is symmetric about the
    # image's middle column, so its pixel columns are too (to float32 flips at its edge,
    # each moving the mean by less than a pixel over the count)
    assert abs(cols.mean() - u) < 1.0 and rows.min() <= v <= rows.max()


def test_yaw_turn_shifts_the_image():
    # a pillar straight ahead; turning left (yaw > 0, counter-clockwise from above) moves
    # it right in the image, by f tan(yaw) for a point on the optical axis
    cam = CameraParams(mount_xyz_m=(0.0, 0.0, 0.0))
    w = _world_with([1], [[30.0, 0.0]], [0.5], [10.0], [0.05])
    empty = _world_with([], np.zeros((0, 2)), [], [])
    f, (cx, _) = cam.focal_px, cam.principal_point_px
    alpha = math.asin(0.5 / 30.0)  # the pillar's angular half-width
    for yaw_deg in (0.0, 5.0, -12.0):
        args = (cam, (0.0, 0.0, 3.0), math.radians(yaw_deg))
        pillar = _changed(render(w, *args), render(empty, *args))[100]  # a row above the horizon
        col = np.nonzero(pillar)[0].mean()
        expected = cx + f * math.tan(math.radians(yaw_deg))
        # the covered pixel centres are the integers between the silhouette's edges, so
        # their mean is within half a pixel of the edges' midpoint; the edges lie at the
        # angles theta -+ alpha, whose midpoint in pixels is f tan(theta) + f tan(theta)
        # sec^2(theta) alpha^2 to second order; float32 rays add ~1e-5 px
        th = math.radians(yaw_deg)
        asym = f * abs(math.tan(th)) / math.cos(th) ** 2 * alpha**2
        assert abs(col - expected) <= 0.5 + asym + 16 * U32 * f


def test_yaw_turn_shifts_the_intensity_profile():
    # in the full repetitive world the column-intensity profile (what the local view cells
    # compare, eq. 13) moves right by about f * dyaw pixels when the drone turns left
    world = make_world(seed=1)
    cam = CameraParams(width_px=160, height_px=120, mount_xyz_m=(0.0, 0.0, 0.0))
    pos = (1.0, 1.0, 4.0)
    a = render(world, cam, pos, 0.3).astype(float).mean(axis=0)
    dyaw = math.radians(4.0)
    b = render(world, cam, pos, 0.3 + dyaw).astype(float).mean(axis=0)
    shifts = np.arange(-20, 21)
    err = [np.abs(a[max(0, -s):len(a) - max(0, s)] - b[max(0, s):len(b) - max(0, -s)]).mean() for s in shifts]
    best = shifts[int(np.argmin(err))]
    # a column at angle theta from the axis moves by f (tan(theta + dyaw) - tan(theta)):
    # f dyaw = 5.6 px on the axis, up to 12 px at the image's edge (theta = hfov / 2); the
    # best whole shift of the profile lies between those, to half a pixel
    f, half = cam.focal_px, math.radians(cam.hfov_deg) / 2
    lo, hi = f * dyaw, f * (math.tan(half + dyaw) - math.tan(half))
    assert best > 0 and lo - 0.5 <= best <= hi + 0.5


def test_render_shape_dtype_and_determinism():
    world = make_world(seed=0)
    cam = CameraParams(width_px=64, height_px=48)
    a = render(world, cam, (5.0, 5.0, 3.0), 1.0)
    assert a.shape == (48, 64) and a.dtype == np.uint8
    np.testing.assert_array_equal(a, render(world, cam, (5.0, 5.0, 3.0), 1.0))
    assert a.std() > 5  # there is something to see


def test_clear_path_removes_landmarks_in_the_way():
    world = _world_with([1, 1, 0], [[10.0, 0.5], [10.0, 8.0], [20.0, 0.0]], [0.5, 0.5, 1.0], [8.0, 8.0, 1.0])
    path = np.stack([np.linspace(0, 30, 301), np.zeros(301), np.full(301, 5.0)], axis=1)
    kept = clear_path(world, path).landmarks
    # the pillar on the path goes; the pillar 8 m aside and the low box under the path stay
    np.testing.assert_array_equal(kept.center_xy_m, [[10.0, 8.0], [20.0, 0.0]])


def test_camera_and_world_params_are_validated():
    with pytest.raises(ParameterError, match="width_px"):
        CameraParams(width_px=0)
    with pytest.raises(ParameterError, match="hfov_deg"):
        CameraParams(hfov_deg=180.0)
    with pytest.raises(ParameterError, match="mount_xyz_m"):
        CameraParams(mount_xyz_m=(0.0, 1.0))
    with pytest.raises(ParameterError, match="style"):
        WorldParams(style="forest")
