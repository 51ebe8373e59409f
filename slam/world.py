"""A procedural world for the drone to look at, and a pinhole camera that renders it.

The world is a textured ground plane (z = 0) with landmarks standing on it: boxes,
pillars (vertical cylinders) and trees (a trunk and a round canopy). By default it is
repetitive, like the Gazebo world the paper flew in (Section 6: "the environment we used
was highly repetitive"): landmarks of three identical kinds on a regular lattice, slightly
jittered, over a ground texture that repeats every few metres. ``style = "rich"`` places
landmarks of random kind, size and shade, over a ground texture that repeats only every
64 m. Both are deterministic for a seed.

The renderer casts one ray per pixel, with numpy only. Every landmark part is an
analytic primitive (axis-aligned box, vertical cylinder with a top cap, sphere); each is
projected to its bounding rectangle on the image, and only the (pixel, primitive) pairs
inside those rectangles are intersected, all in one vectorised pass per primitive kind.
Shading is Lambertian under a fixed sun, with exponential haze towards the horizon.

Camera conventions: pixel (u, v) = (column, row), pixel centres at integers, principal
point at the image centre, square pixels, f = (width / 2) / tan(hfov / 2). The camera's
link frame is mounted on the body (FLU) by ``mount_xyz_m`` and ``mount_rpy_deg`` (ROS
fixed-axis roll, pitch, yaw); its optical frame has z forward, x right, y down (REP 103).
The defaults are the Hector quadrotor's front camera (hector_quadrotor_description,
quadrotor_with_cam.urdf.xacro: front_cam, 320 x 240, hfov 90 deg, 10 Hz, at
(0.05, 0, -0.06) m) and downward camera (quadrotor_downward_cam.urdf.xacro: hfov 100 deg,
at (0.4, 0, 0) m, pitch 90 deg; rendered at 320 x 240 instead of 640 x 480 here).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np

from hwsim.support import ParameterError, check_bool, check_field, check_integer, check_vector3

__all__ = [
    "WorldParams",
    "CameraParams",
    "FRONT_CAMERA",
    "DOWN_CAMERA",
    "Landmarks",
    "World",
    "make_world",
    "clear_path",
    "camera_rotation",
    "camera_origin",
    "project_points",
    "render",
]

_BOX, _PILLAR, _TREE = 0, 1, 2
_SUN = np.array([0.45, 0.3, 0.84]) / np.linalg.norm([0.45, 0.3, 0.84])
_NEAR_M = 0.05


#: the largest lengths of a world (m): 100 km across, landmarks up to 10 km apart
_WORLD_MAX_M = {"extent_m": 1e5, "landmark_spacing_m": 1e4, "ground_tile_m": 1e4, "texel_m": 1e3,
                "visibility_m": 1e6, "jitter_m": 1e3, "clearance_m": 1e3}
#: the most landmarks a world may hold (the default one has 625; a million take ~100 MB)
MAX_LANDMARKS = 1_000_000


@dataclass(frozen=True)
class WorldParams:
    """The procedural world.

    Attributes
    ----------
    style : "repetitive" (default, like the paper's world) or "rich".
    extent_m : landmarks fill the square [-extent_m, extent_m]^2 around the launch point.
    landmark_spacing_m : lattice spacing of the landmarks.
    jitter_m : random offset of each landmark from its lattice point (repetitive style; rich: 0.4 spacing).
    ground_tile_m : period of the ground texture (repetitive style; rich uses 64 m).
    texel_m : size of a ground texel (rich: at least 0.125 m; the texture side is a power of two texels).
    visibility_m : haze e-folding distance; landmarks beyond 2.5 visibility are not drawn.
    clearance_m : margin by which landmarks in the flight's way are removed (see :func:`clear_path`).
    """

    style: str = "repetitive"
    extent_m: float = 150.0
    landmark_spacing_m: float = 12.0
    jitter_m: float = 1.0
    ground_tile_m: float = 4.0
    texel_m: float = 0.05
    visibility_m: float = 60.0
    clearance_m: float = 2.0

    def __post_init__(self) -> None:
        if self.style not in ("repetitive", "rich"):
            raise ParameterError(f"WorldParams.style: expected 'repetitive' or 'rich', got {self.style!r}")
        for name in ("extent_m", "landmark_spacing_m", "ground_tile_m", "texel_m", "visibility_m"):
            check_field(self, name, positive=True, maximum=_WORLD_MAX_M[name])
        for name in ("jitter_m", "clearance_m"):
            check_field(self, name, nonneg=True, maximum=_WORLD_MAX_M[name])
        if self.ground_tile_m / self.texel_m > 2048:
            raise ParameterError("WorldParams: ground_tile_m / texel_m must be <= 2048 texels")
        ratio = self.extent_m / self.landmark_spacing_m
        if not 2 * ratio + 1 <= math.sqrt(MAX_LANDMARKS):
            raise ParameterError(f"WorldParams: extent_m / landmark_spacing_m = {ratio:.3g} would place about "
                                 f"(2 x {ratio:.3g})^2 landmarks, more than {MAX_LANDMARKS:g}")


@dataclass(frozen=True)
class CameraParams:
    """A pinhole camera on the body (defaults: Hector's front camera, grayscale).

    Attributes
    ----------
    width_px, height_px : image size in pixels.
    hfov_deg : horizontal field of view (degrees).
    mount_xyz_m : camera position in the body frame (FLU, metres).
    mount_rpy_deg : camera orientation in the body frame (roll, pitch, yaw, degrees; pitch 90 looks down).
    rate_hz : frame rate.
    enabled : whether a dataset records this camera.
    """

    width_px: int = 320
    height_px: int = 240
    hfov_deg: float = 90.0
    mount_xyz_m: tuple[float, float, float] = (0.05, 0.0, -0.06)
    mount_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rate_hz: float = 10.0
    enabled: bool = True

    def __post_init__(self) -> None:
        for name in ("width_px", "height_px"):
            check_field(self, name, check_integer, minimum=2, maximum=8192)
        check_field(self, "hfov_deg", positive=True)
        if not self.hfov_deg < 170.0:
            raise ParameterError(f"CameraParams.hfov_deg: must be < 170 for a pinhole, got {self.hfov_deg:g}")
        check_field(self, "rate_hz", positive=True, maximum=1e4)
        check_field(self, "mount_xyz_m", check_vector3)
        check_field(self, "mount_rpy_deg", check_vector3)
        if max(map(abs, self.mount_xyz_m)) > 100 or max(map(abs, self.mount_rpy_deg)) > 360:
            raise ParameterError(f"CameraParams: a mount within 100 m of the body and 360 degrees, got "
                                 f"{list(self.mount_xyz_m)} m and {list(self.mount_rpy_deg)} deg")
        check_field(self, "enabled", check_bool)

    @property
    def focal_px(self) -> float:
        """Focal length in pixels, f = (width / 2) / tan(hfov / 2)."""
        return 0.5 * self.width_px / math.tan(math.radians(self.hfov_deg) / 2.0)

    @property
    def principal_point_px(self) -> tuple[float, float]:
        """(cx, cy): the image centre, with pixel centres at integer coordinates."""
        return (self.width_px - 1) / 2.0, (self.height_px - 1) / 2.0


FRONT_CAMERA = CameraParams()
DOWN_CAMERA = CameraParams(hfov_deg=100.0, mount_xyz_m=(0.4, 0.0, 0.0), mount_rpy_deg=(0.0, 90.0, 0.0),
                           enabled=False)


class Landmarks(NamedTuple):
    """Landmarks standing on the ground, one row each."""

    kind: np.ndarray         # (n,) int: 0 box, 1 pillar, 2 tree
    center_xy_m: np.ndarray  # (n, 2)
    size_m: np.ndarray       # (n,) half-width of a box, radius of a pillar or canopy
    height_m: np.ndarray     # (n,)
    shade: np.ndarray        # (n,) albedo in [0, 1]

    def select(self, keep: np.ndarray) -> "Landmarks":
        return Landmarks(*(a[keep] for a in self))


class _Prims(NamedTuple):
    """Analytic primitives of one kind, with axis-aligned bounding boxes."""

    lo: np.ndarray      # (k, 3) AABB lower corner
    hi: np.ndarray      # (k, 3) AABB upper corner
    a: np.ndarray       # (k, 3) kind-specific: box lo; cylinder (cx, cy, r); sphere centre
    b: np.ndarray       # (k, 3) kind-specific: box hi; cylinder (z0, z1, -); sphere (r, -, -)
    shade: np.ndarray   # (k,)


@dataclass(frozen=True, eq=False)  # arrays inside: compare fields explicitly
class World:
    """A world: its parameters, ground texture and landmarks (and their primitives)."""

    params: WorldParams
    seed: int
    ground_texture: np.ndarray  # (n, n) float32 albedo, periodic
    landmarks: Landmarks
    _prims: dict = field(repr=False, compare=False, default_factory=dict)

    def primitives(self) -> dict[str, _Prims]:
        """The landmarks as analytic primitives, by kind (computed once)."""
        if not self._prims:
            prims = _primitives(self.landmarks)
            self._prims.update(prims)
        return {k: self._prims[k] for k in ("box", "cylinder", "sphere")}

    def _bounds(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, slice]]:
        """AABB corners (K, 8, 3), centres (K, 3), radii (K,) of all primitives, and their kinds."""
        if "_bounds" not in self._prims:
            prims = self.primitives()
            lo = np.concatenate([p.lo for p in prims.values()]).reshape(-1, 3)
            hi = np.concatenate([p.hi for p in prims.values()]).reshape(-1, 3)
            corners = np.stack([np.where(np.array([i & 1, i & 2, i & 4], bool), hi, lo) for i in range(8)], axis=1)
            sizes = np.cumsum([0] + [p.lo.shape[0] for p in prims.values()])
            slices = {k: slice(int(a), int(b)) for k, a, b in zip(prims, sizes[:-1], sizes[1:])}
            self._prims["_bounds"] = (corners, lo, hi, slices)
        return self._prims["_bounds"]


def _periodic_texture(rng: np.random.Generator, n: int, texel_m: float, scales_m: tuple[float, ...],
                      weights: tuple[float, ...]) -> np.ndarray:
    """Band-limited noise on an n x n torus (FFT filtering makes it periodic), in [0, 1]."""
    k = np.fft.fftfreq(n, d=texel_m)  # cycles per metre
    kk = np.hypot(k[:, None], k[None, :])
    out = np.zeros((n, n))
    for scale, weight in zip(scales_m, weights):
        white = rng.standard_normal((n, n))
        envelope = np.exp(-0.5 * (kk * scale) ** 2) - np.exp(-0.5 * (kk * scale * 2.0) ** 2)
        layer = np.fft.ifft2(np.fft.fft2(white) * envelope).real
        out += weight * layer / (layer.std() + 1e-12)
    out = 0.45 + 0.12 * out / max(sum(weights), 1e-12)
    return np.clip(out, 0.05, 0.95).astype(np.float32)


def _tile_m(params: WorldParams) -> float:
    return 64.0 if params.style == "rich" else params.ground_tile_m


def _texture_size(params: WorldParams) -> int:
    texel_m = max(params.texel_m, 0.125) if params.style == "rich" else params.texel_m
    return 1 << max(3, math.ceil(math.log2(_tile_m(params) / texel_m)))


def make_world(params: WorldParams = WorldParams(), seed: int = 0) -> World:
    """Build the world for a seed (same seed and parameters, same world)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x574F524C]))  # "WORL"
    rich = params.style == "rich"
    tile_m = _tile_m(params)
    # a power of two, so that the texture lookup wraps with a bitwise and
    n_tex = _texture_size(params)
    texel = tile_m / n_tex
    if rich:
        tex = _periodic_texture(rng, n_tex, texel, (0.3, 1.5, 6.0, 20.0), (1.0, 1.0, 1.5, 2.0))
    else:
        tex = _periodic_texture(rng, n_tex, texel, (0.2, 0.8), (1.0, 1.0))

    s = params.landmark_spacing_m
    m = int(math.floor(params.extent_m / s))
    gi, gj = np.meshgrid(np.arange(-m, m + 1), np.arange(-m, m + 1), indexing="ij")
    gi, gj = gi.ravel(), gj.ravel()
    n = gi.size
    base = np.stack([gi * s + s / 2, gj * s + s / 2], axis=1)
    if rich:
        kind = rng.integers(0, 3, n)
        center = base + rng.uniform(-0.4 * s, 0.4 * s, (n, 2))
        scale = rng.uniform(0.6, 1.6, n)
        shade = rng.uniform(0.15, 0.9, n)
    else:
        kind = np.mod(gi + gj, 3)
        center = base + rng.uniform(-params.jitter_m, params.jitter_m, (n, 2))
        scale = np.ones(n)
        shade = np.array([0.8, 0.3, 0.22])[kind]
    size = np.array([1.5, 0.6, 2.0])[kind] * scale
    height = np.array([3.0, 8.0, 7.0])[kind] * np.where(rich, rng.uniform(0.7, 1.4, n), 1.0)
    height = np.maximum(height, np.where(kind == _TREE, 2.5 * size, 0.5))
    lm = Landmarks(kind.astype(np.int64), center, size, height, shade)
    return World(params=params, seed=int(seed), ground_texture=tex, landmarks=lm)


def clear_path(world: World, path_xyz_m: np.ndarray) -> World:
    """Remove the landmarks the drone would fly into along ``path_xyz_m`` (n, 3).

    A landmark goes when the path passes within its radius plus ``clearance_m``
    horizontally while flying lower than its top plus ``clearance_m``.
    """
    path = np.asarray(path_xyz_m, dtype=float)
    lm = world.landmarks
    clear = world.params.clearance_m
    keep = np.ones(lm.kind.size, dtype=bool)
    radius = np.where(lm.kind == _BOX, lm.size_m * math.sqrt(2.0), lm.size_m)
    for chunk in np.array_split(path, max(1, path.shape[0] // 256)):
        d = np.hypot(chunk[None, :, 0] - lm.center_xy_m[:, None, 0], chunk[None, :, 1] - lm.center_xy_m[:, None, 1])
        hit = (d < (radius + clear)[:, None]) & (chunk[None, :, 2] < (lm.height_m + clear)[:, None])
        keep &= ~hit.any(axis=1)
    return World(params=world.params, seed=world.seed, ground_texture=world.ground_texture,
                 landmarks=lm.select(keep))


def _primitives(lm: Landmarks) -> dict[str, _Prims]:
    z0 = np.zeros(lm.kind.size)
    cx, cy = lm.center_xy_m[:, 0], lm.center_xy_m[:, 1]
    box = lm.kind == _BOX
    b_lo = np.stack([cx - lm.size_m, cy - lm.size_m, z0], axis=1)[box]
    b_hi = np.stack([cx + lm.size_m, cy + lm.size_m, lm.height_m], axis=1)[box]
    boxes = _Prims(b_lo, b_hi, b_lo, b_hi, lm.shade[box])

    pil, tree = lm.kind == _PILLAR, lm.kind == _TREE
    trunk_r = 0.12 * lm.size_m
    canopy_z = lm.height_m - lm.size_m
    cyl_r = np.concatenate([lm.size_m[pil], trunk_r[tree]])
    cyl_x = np.concatenate([cx[pil], cx[tree]])
    cyl_y = np.concatenate([cy[pil], cy[tree]])
    cyl_top = np.concatenate([lm.height_m[pil], canopy_z[tree]])
    cyl_shade = np.concatenate([lm.shade[pil], np.minimum(1.0, lm.shade[tree] + 0.15)])
    zeros = np.zeros_like(cyl_r)
    cyl = _Prims(np.stack([cyl_x - cyl_r, cyl_y - cyl_r, zeros], 1),
                 np.stack([cyl_x + cyl_r, cyl_y + cyl_r, cyl_top], 1),
                 np.stack([cyl_x, cyl_y, cyl_r], 1), np.stack([zeros, cyl_top, zeros], 1), cyl_shade)

    r = lm.size_m[tree]
    c = np.stack([cx[tree], cy[tree], canopy_z[tree]], 1)
    sph = _Prims(c - r[:, None], c + r[:, None], c, np.stack([r, 0 * r, 0 * r], 1), lm.shade[tree])
    return {"box": boxes, "cylinder": cyl, "sphere": sph}


# --------------------------------------------------------------------------------------
# camera geometry

def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


# columns: optical x (right) = -y_link, optical y (down) = -z_link, optical z = x_link
_LINK_FROM_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def _body_from_optical(camera: CameraParams) -> np.ndarray:
    roll, pitch, yaw = (math.radians(a) for a in camera.mount_rpy_deg)
    return _rot_z(yaw) @ _rot_y(pitch) @ _rot_x(roll) @ _LINK_FROM_OPTICAL  # ROS fixed-axis rpy


def camera_rotation(camera: CameraParams, yaw_rad: float) -> np.ndarray:
    """Rotation world <- optical frame of ``camera`` on a level body at ``yaw_rad``."""
    return _rot_z(float(yaw_rad)) @ _body_from_optical(camera)


def camera_origin(camera: CameraParams, position_xyz_m, yaw_rad: float) -> np.ndarray:
    """World position of the camera centre on a body at ``position_xyz_m``, ``yaw_rad``."""
    return np.asarray(position_xyz_m, dtype=float) + _rot_z(float(yaw_rad)) @ np.asarray(camera.mount_xyz_m)


def project_points(camera: CameraParams, position_xyz_m, yaw_rad: float, points_xyz_m: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Pinhole projection of world points: pixel coordinates (n, 2) as (u, v), and depth > 0.

    u = cx + f x_c / z_c, v = cy + f y_c / z_c in the optical frame.
    """
    r_wc = camera_rotation(camera, yaw_rad)
    pc = (np.atleast_2d(np.asarray(points_xyz_m, float)) - camera_origin(camera, position_xyz_m, yaw_rad)) @ r_wc
    f = camera.focal_px
    cx, cy = camera.principal_point_px
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.stack([cx + f * pc[:, 0] / pc[:, 2], cy + f * pc[:, 1] / pc[:, 2]], axis=1)
    return uv, pc[:, 2] > 0


@functools.lru_cache(maxsize=16)
def _rays_body(camera: CameraParams) -> np.ndarray:
    """Unit ray directions of every pixel in the body frame, (h * w, 3) float32, row-major."""
    f = camera.focal_px
    cx, cy = camera.principal_point_px
    v, u = np.mgrid[0:camera.height_px, 0:camera.width_px].astype(float)
    d = np.stack([(u - cx) / f, (v - cy) / f, np.ones_like(u)], axis=-1).reshape(-1, 3)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    out = (d @ _body_from_optical(camera).T).astype(np.float32)
    out.setflags(write=False)
    return out


# --------------------------------------------------------------------------------------
# rendering
#
# Large products are written out element-wise: numpy's matmul goes to a multi-threaded
# BLAS, which is no faster for 3x3 rotations and stalls badly on a loaded machine.

def _yawed(v: np.ndarray, yaw: float) -> np.ndarray:
    """Rotate vectors (n, 3) about +z by ``yaw`` (same dtype)."""
    c, s = v.dtype.type(math.cos(yaw)), v.dtype.type(math.sin(yaw))
    out = np.empty_like(v)
    out[:, 0] = c * v[:, 0] - s * v[:, 1]
    out[:, 1] = s * v[:, 0] + c * v[:, 1]
    out[:, 2] = v[:, 2]
    return out


def _apply(v: np.ndarray, m: np.ndarray) -> np.ndarray:
    """m @ v for every vector on the last axis of ``v`` (..., 3)."""
    return v[..., 0:1] * m[:, 0] + v[..., 1:2] * m[:, 1] + v[..., 2:3] * m[:, 2]


_EDGES = np.array([(i, i | bit) for i in range(8) for bit in (1, 2, 4) if not i & bit])  # 12 box edges


def _rects(world: World, camera: CameraParams, r_wc: np.ndarray, origin: np.ndarray,
           max_range_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Pixel rectangles [u0, u1) x [v0, v1) bounding every primitive of ``world``; which to draw.

    The bound is exact for the AABB clipped by the near plane: the hull of the projected
    corners in front of it and of the points where the box edges cross it.
    """
    corners, lo, hi, _ = world._bounds()
    w, h = camera.width_px, camera.height_px
    k = lo.shape[0]
    rect = np.zeros((k, 4), np.int64)
    draw = np.zeros(k, bool)
    if k == 0:
        return rect, draw
    # coarse cull: bounding sphere against the range and the cone around the optical axis
    centre = 0.5 * (lo + hi)
    radius = 0.5 * np.linalg.norm(hi - lo, axis=1)
    rel = centre - origin
    dist = np.sqrt(np.einsum("ij,ij->i", rel, rel))
    half_fov = math.atan(math.hypot(w / 2.0, h / 2.0) / camera.focal_px)
    with np.errstate(divide="ignore", invalid="ignore"):
        cos_ang = (rel * r_wc[:, 2]).sum(axis=1) / dist
        # inside the cone widened by the sphere's angular radius (cos is decreasing)
        spread = np.arcsin(np.minimum(radius / dist, 1.0))
    near = (dist <= radius) | ((cos_ang >= np.cos(np.minimum(half_fov + spread, math.pi)))
                               & (dist - radius < max_range_m))
    sel = np.flatnonzero(near)
    if sel.size == 0:
        return rect, draw
    r_sel, d_sel = _rects_exact(corners[sel], lo[sel], hi[sel], camera, r_wc, origin, max_range_m)
    rect[sel], draw[sel] = r_sel, d_sel
    return rect, draw


def _rects_exact(corners: np.ndarray, lo: np.ndarray, hi: np.ndarray, camera: CameraParams,
                 r_wc: np.ndarray, origin: np.ndarray, max_range_m: float) -> tuple[np.ndarray, np.ndarray]:
    w, h = camera.width_px, camera.height_px
    k = lo.shape[0]
    pc = _apply(corners - origin, r_wc.T)                                # optical frame
    pa, pb = pc[:, _EDGES[:, 0]], pc[:, _EDGES[:, 1]]                     # (k, 12, 3)
    za, zb = pa[..., 2], pb[..., 2]
    crosses = (za - _NEAR_M) * (zb - _NEAR_M) < 0
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(crosses, (_NEAR_M - za) / (zb - za), 0.0)
    cut = pa + s[..., None] * (pb - pa)
    pts = np.concatenate([pc, cut], axis=1)                              # (k, 20, 3)
    valid = np.concatenate([pc[..., 2] > _NEAR_M, crosses], axis=1)
    z = np.where(valid, np.maximum(pts[..., 2], _NEAR_M), 1.0)
    f = camera.focal_px
    cx, cy = camera.principal_point_px
    u = cx + f * pts[..., 0] / z
    v = cy + f * pts[..., 1] / z
    nearest = np.linalg.norm(np.clip(origin, lo, hi) - origin, axis=1)
    draw = valid.any(axis=1) & (nearest < max_range_m)
    rect = np.empty((k, 4))
    rect[:, 0] = np.floor(np.where(valid, u, np.inf).min(axis=1))
    rect[:, 1] = np.ceil(np.where(valid, u, -np.inf).max(axis=1)) + 1
    rect[:, 2] = np.floor(np.where(valid, v, np.inf).min(axis=1))
    rect[:, 3] = np.ceil(np.where(valid, v, -np.inf).max(axis=1)) + 1
    rect[~draw] = 0
    rect[:, 0:2] = np.clip(rect[:, 0:2], 0, w)
    rect[:, 2:4] = np.clip(rect[:, 2:4], 0, h)
    rect = rect.astype(np.int64)
    draw &= (rect[:, 1] > rect[:, 0]) & (rect[:, 3] > rect[:, 2])
    return rect, draw


def _pairs(rect: np.ndarray, width: int) -> tuple[np.ndarray, np.ndarray]:
    """(primitive index, flat pixel index) of every pixel inside every rectangle."""
    rw = rect[:, 1] - rect[:, 0]
    area = rw * (rect[:, 3] - rect[:, 2])
    total = int(area.sum())
    prim = np.repeat(np.arange(rect.shape[0]), area)
    local = np.arange(total) - np.repeat(np.cumsum(area) - area, area)
    row = rect[prim, 2] + local // rw[prim]
    col = rect[prim, 0] + local % rw[prim]
    return prim, row * width + col


def _hit_boxes(p: _Prims, k, d, o):
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t1 = (p.a[k] - o) * inv
        t2 = (p.b[k] - o) * inv
    tn = np.fmin(t1, t2)
    tf = np.fmax(t1, t2)
    axis = np.argmax(tn, axis=1)
    t_near = np.take_along_axis(tn, axis[:, None], 1)[:, 0]
    t_far = tf.min(axis=1)
    ok = (t_near <= t_far) & (t_near > 0)
    # the face normal is -sign(d) along the axis where the ray entered
    sign = -np.sign(np.take_along_axis(d, axis[:, None], 1)[:, 0])
    lam = sign * _SUN[axis]
    return np.where(ok, t_near, np.inf), lam


def _hit_cylinders(p: _Prims, k, d, o):
    cx, cy, r = p.a[k, 0], p.a[k, 1], p.a[k, 2]
    z0, z1 = p.b[k, 0], p.b[k, 1]
    ox, oy = o[0] - cx, o[1] - cy
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = d[:, 0] * ox + d[:, 1] * oy
    c = ox * ox + oy * oy - r * r
    disc = b * b - a * c
    with np.errstate(divide="ignore", invalid="ignore"):
        t_side = (-b - np.sqrt(disc)) / a
        z_side = o[2] + t_side * d[:, 2]
        side_ok = (disc >= 0) & (a > 1e-12) & (t_side > 0) & (z_side >= z0) & (z_side <= z1)
        t_cap = (z1 - o[2]) / d[:, 2]
    xc, yc = ox + t_cap * d[:, 0], oy + t_cap * d[:, 1]
    cap_ok = (d[:, 2] < 0) & (t_cap > 0) & (xc * xc + yc * yc <= r * r)
    t_side = np.where(side_ok, t_side, np.inf)
    t_cap = np.where(cap_ok, t_cap, np.inf)
    use_cap = t_cap < t_side
    with np.errstate(invalid="ignore", over="ignore"):
        nx = (ox + t_side * d[:, 0]) / r
        ny = (oy + t_side * d[:, 1]) / r
        lam = np.where(use_cap, _SUN[2], nx * _SUN[0] + ny * _SUN[1])
    return np.minimum(t_side, t_cap), lam


def _hit_spheres(p: _Prims, k, d, o):
    oc = o - p.a[k]
    r = p.b[k, 0]
    b = np.einsum("ij,ij->i", d, oc)
    c = np.einsum("ij,ij->i", oc, oc) - r * r
    disc = b * b - c
    with np.errstate(invalid="ignore"):
        t = -b - np.sqrt(disc)
    ok = (disc >= 0) & (t > 0)
    t = np.where(ok, t, np.inf)
    with np.errstate(invalid="ignore", over="ignore"):
        lam = ((oc + t[:, None] * d) / r[:, None]) * _SUN
        lam = lam.sum(axis=1)
    return t, lam


_HITS = {"box": _hit_boxes, "cylinder": _hit_cylinders, "sphere": _hit_spheres}


def render(world: World, camera: CameraParams, position_xyz_m, yaw_rad: float) -> np.ndarray:
    """Grayscale image (height_px, width_px) uint8 of ``world`` seen by ``camera``.

    The body is level at ``position_xyz_m`` (world, m) with heading ``yaw_rad``.
    Per-pixel work is in float32 (1e-5 m at 150 m: far below a pixel).
    """
    w, h = camera.width_px, camera.height_px
    yaw = float(yaw_rad)
    r_yaw = _rot_z(yaw)
    dirs = _yawed(_rays_body(camera), yaw)   # (P, 3) unit rays, world frame
    o = camera_origin(camera, position_xyz_m, yaw)
    vis = world.params.visibility_m
    haze = np.float32(0.78)

    # sky, brightening upwards; the horizon has the haze's shade so that distance fades into it
    shade = haze + np.float32(0.17) * np.sqrt(np.clip(dirs[:, 2], 0.0, 1.0))
    depth = np.full(w * h, np.inf, dtype=np.float32)

    # ground plane z = 0 with its periodic texture
    down = np.flatnonzero(dirs[:, 2] < -1e-6)
    if o[2] > 0 and down.size:
        d = dirs[down]
        t_g = np.float32(-o[2]) / d[:, 2]
        tex = world.ground_texture
        n_tex = tex.shape[0]
        per_texel = np.float32(n_tex / _tile_m(world.params))
        ix = np.floor((np.float32(o[0]) + t_g * d[:, 0]) * per_texel).astype(np.int64) & (n_tex - 1)
        iy = np.floor((np.float32(o[1]) + t_g * d[:, 1]) * per_texel).astype(np.int64) & (n_tex - 1)
        depth[down] = t_g
        shade[down] = tex[iy, ix] * np.float32(0.55 + 0.45 * _SUN[2])

    # landmarks: one vectorised pass per primitive kind over the pixels of its rectangles
    r_wc = r_yaw @ _body_from_optical(camera)
    max_range = 2.5 * vis
    rect_all, draw_all = _rects(world, camera, r_wc, o, max_range)
    slices = world._bounds()[3]
    for kind, prims in world.primitives().items():
        rect, draw = rect_all[slices[kind]], draw_all[slices[kind]]
        if not draw.any():
            continue
        idx = np.flatnonzero(draw)
        k_local, pix = _pairs(rect[idx], w)
        k = idx[k_local]
        t, lam = _HITS[kind](prims, k, dirs[pix].astype(np.float64), o)
        t = t.astype(np.float32)
        hit = np.flatnonzero(t < depth[pix])
        if not hit.size:
            continue
        k, pix, t, lam = k[hit], pix[hit], t[hit], lam[hit]
        # nearest hit per pixel (z-buffer): the minimum depth wins; ties are the same surface
        np.minimum.at(depth, pix, t)
        win = np.flatnonzero(t == depth[pix])
        shade[pix[win]] = prims.shade[k[win]] * (0.55 + 0.45 * np.clip(lam[win], 0.0, 1.0))

    # haze: I = I_surface e^(-d/V) + I_haze (1 - e^(-d/V)); the sky has d = inf, so I = I_sky
    finite = np.flatnonzero(depth < np.inf)
    fog = np.exp(depth[finite] * np.float32(-1.0 / vis))
    shade[finite] = haze + (shade[finite] - haze) * fog
    img = np.clip(shade * np.float32(255.0) + np.float32(0.5), 0.0, 255.0).astype(np.uint8)
    return img.reshape(h, w)


def with_resolution(camera: CameraParams, width_px: int, height_px: int) -> CameraParams:
    """The same camera at another resolution (same field of view)."""
    return replace(camera, width_px=width_px, height_px=height_px)
