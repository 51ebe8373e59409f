"""The paper's six flights, and flights replayed from TUM or EuRoC ground-truth files.

Conventions: world frame ENU (x east, y north, z up, metres), body frame FLU (x forward,
y left, z up; ROS REP 103). The pose is 4-DoF as in the paper (Section 4): position and
yaw, the body stays level (roll = pitch = 0). Yaw is measured about +z from +x; inside a
:class:`TrajectoryState` it is continuous (unwrapped), so its derivative is the yaw rate.

The built-in flights T1..T6 follow the paper's Section 5 (Figs. 6, 7, 8, 9, 12, 13):

- T1 zig-zag: climb, zig-zag at constant altitude, descend (Fig. 6);
- T2 return to launch, altitude changes on the way (Fig. 7);
- T3 point to point, no return (Fig. 8);
- T4 square, back to launch (Fig. 9);
- T5 spiral ascent above 30 m (Fig. 12);
- T6 return to home without passing the same place twice (Fig. 13).

They are made of minimum-jerk pieces (Flash & Hogan 1985): straight legs flown at a
fixed yaw, turns on the spot, and helical arcs flown with the yaw along the tangent.
Each piece starts and ends at rest in velocity and acceleration, so the whole flight
has continuous position, velocity, acceleration and yaw. Peak speed of a piece of
length L flown in T seconds is 1.875 L / T, peak acceleration 5.7735 L / T^2; the
durations are chosen from those so that the quadrotor limits (5 m/s, 90 deg/s) hold.

References
----------
Pirozzo et al. 2025, Section 5. T. Flash, N. Hogan, J. Neurosci. 5 (1985), 1688-1703.
TUM RGB-D benchmark file format (Sturm et al. 2012): ``t tx ty tz qx qy qz qw``.
EuRoC MAV dataset ground truth (Burri et al. 2016): ``state_groundtruth_estimate0/data.csv``
with ``#timestamp [ns], p_RS_R_x [m], ..., q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z [], ...``.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, NamedTuple

import numpy as np
from scipy.interpolate import CubicSpline

from hwsim.support import MemslamError, ParameterError, atomic_write_text, check_field, read_text

from .errors import InputError
from .geometry import wrap_angle_rad  # re-exported: slam.trajectories.wrap_angle_rad

__all__ = [
    "FlightParams",
    "TrajectoryState",
    "Trajectory",
    "TRAJECTORY_NAMES",
    "builtin_trajectory",
    "load_trajectory",
    "trajectory_from_poses",
    "read_tum",
    "read_euroc_groundtruth",
    "read_text_lines",
    "write_tum",
    "yaw_from_quat_xyzw",
    "quat_xyzw_from_yaw",
    "wrap_angle_rad",
    "FlightStatistics",
    "flight_statistics",
    "LAUNCH_XYZ_M",
]

# Landed Hector quadrotor: base_link about 0.2 m above the ground.
LAUNCH_XYZ_M = (0.0, 0.0, 0.2)

# Minimum-jerk profile u(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 (Flash & Hogan 1985):
_PEAK_RATE = 1.875            # max du/dtau, at tau = 1/2
_PEAK_ACCEL = 10.0 / math.sqrt(3.0)  # max |d2u/dtau2| = 5.7735, at tau = 1/2 -+ sqrt(3)/6


@dataclass(frozen=True)
class FlightParams:
    """How the built-in flights are flown (the quadrotor limits are checked against these).

    Attributes
    ----------
    cruise_speed_m_s : peak speed of each leg; at most 5 m/s (quadrotor limit).
    max_accel_m_s2 : peak linear acceleration along a leg.
    cruise_yaw_rate_deg_s : peak yaw rate of each turn; at most 90 deg/s.
    max_yaw_accel_deg_s2 : peak yaw acceleration of a turn.
    hover_s : hover before take-off and after the last leg.
    """

    cruise_speed_m_s: float = 4.0
    max_accel_m_s2: float = 2.0
    cruise_yaw_rate_deg_s: float = 60.0
    max_yaw_accel_deg_s2: float = 90.0
    hover_s: float = 1.0

    def __post_init__(self) -> None:
        for name, limit in (("cruise_speed_m_s", None), ("max_accel_m_s2", 100.0), ("cruise_yaw_rate_deg_s", None),
                            ("max_yaw_accel_deg_s2", 1e4)):
            check_field(self, name, positive=True, maximum=limit)
        check_field(self, "hover_s", nonneg=True, maximum=3600.0)
        if self.cruise_speed_m_s > 5.0:
            raise ParameterError(
                f"FlightParams.cruise_speed_m_s: quadrotor limit is 5 m/s, got {self.cruise_speed_m_s:g}")
        if self.cruise_yaw_rate_deg_s > 90.0:
            raise ParameterError(
                f"FlightParams.cruise_yaw_rate_deg_s: quadrotor limit is 90 deg/s, "
                f"got {self.cruise_yaw_rate_deg_s:g}")


class TrajectoryState(NamedTuple):
    """Samples of a flight at times ``t_s`` (shape (n,)); world frame, SI units."""

    t_s: np.ndarray
    position_xyz_m: np.ndarray        # (n, 3)
    velocity_xyz_m_s: np.ndarray      # (n, 3)
    acceleration_xyz_m_s2: np.ndarray  # (n, 3)
    yaw_rad: np.ndarray               # (n,), continuous (unwrapped)
    yaw_rate_rad_s: np.ndarray        # (n,)


@dataclass(frozen=True)
class Trajectory:
    """A flight: ``state(t_s)`` evaluates it at any times in [0, duration_s] (clamped outside)."""

    name: str
    duration_s: float
    evaluate: Callable[[np.ndarray], TrajectoryState]
    source: str = "builtin"

    def state(self, t_s: np.ndarray | float) -> TrajectoryState:
        """Position, velocity, acceleration, yaw and yaw rate at ``t_s`` (seconds)."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        return self.evaluate(np.clip(t, 0.0, self.duration_s))

    def sample_times(self, rate_hz: float) -> np.ndarray:
        """Times k / rate_hz for k = 0, 1, ... within the flight (an exact integer grid)."""
        n = int(math.floor(self.duration_s * rate_hz + 1e-9)) + 1
        return np.arange(n) / float(rate_hz)

    def resample(self, rate_hz: float) -> TrajectoryState:
        """The flight sampled uniformly at ``rate_hz``."""
        return self.state(self.sample_times(rate_hz))


class FlightStatistics(NamedTuple):
    """What a flight covers, from its poses (see :func:`flight_statistics`)."""

    duration_s: float
    path_length_m: float
    max_speed_m_s: float
    max_yaw_rate_rad_s: float
    end_from_launch_m: float
    max_altitude_m: float


def flight_statistics(t_s: np.ndarray, position_xyz_m: np.ndarray, yaw_rad: np.ndarray) -> FlightStatistics:
    """Duration, path length, peak speed and yaw rate, end distance and altitude of sampled poses.

    Speeds are finite differences between consecutive samples; the yaw is unwrapped first.
    """
    t = np.asarray(t_s, dtype=float)
    pos = np.asarray(position_xyz_m, dtype=float)
    dt = np.diff(t)
    step_m = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    yaw_rate = np.abs(np.diff(np.unwrap(np.asarray(yaw_rad, dtype=float)))) / dt
    return FlightStatistics(duration_s=float(t[-1] - t[0]), path_length_m=float(step_m.sum()),
                            max_speed_m_s=float((step_m / dt).max()), max_yaw_rate_rad_s=float(yaw_rate.max()),
                            end_from_launch_m=float(np.linalg.norm(pos[-1] - pos[0])),
                            max_altitude_m=float(pos[:, 2].max()))


# --------------------------------------------------------------------------------------
# angles and quaternions

def yaw_from_quat_xyzw(quat_xyzw: np.ndarray) -> np.ndarray:
    """Yaw (rotation about z, ZYX Euler) of unit quaternions given as (x, y, z, w)."""
    q = np.asarray(quat_xyzw, dtype=float)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def quat_xyzw_from_yaw(yaw_rad: np.ndarray) -> np.ndarray:
    """Unit quaternions (x, y, z, w) of a pure yaw rotation, shape (n, 4)."""
    half = 0.5 * np.asarray(yaw_rad, dtype=float)
    out = np.zeros(half.shape + (4,))
    out[..., 2] = np.sin(half)
    out[..., 3] = np.cos(half)
    return out


# --------------------------------------------------------------------------------------
# minimum-jerk pieces

def _min_jerk(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """u, du/dtau, d2u/dtau2 of the minimum-jerk profile on tau in [0, 1]."""
    t2 = tau * tau
    u = t2 * tau * (10.0 - 15.0 * tau + 6.0 * t2)
    du = 30.0 * t2 * (1.0 - 2.0 * tau + t2)
    ddu = 60.0 * tau * (1.0 - 3.0 * tau + 2.0 * t2)
    return u, du, ddu


@dataclass(frozen=True)
class _Piece:
    kind: str                  # "line", "turn", "hover" or "helix"
    duration_s: float
    start_xyz_m: tuple[float, float, float]
    start_yaw_rad: float
    delta_xyz_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # line
    delta_yaw_rad: float = 0.0                                  # turn, helix (sweep angle)
    center_xy_m: tuple[float, float] = (0.0, 0.0)               # helix
    radius_m: float = 0.0                                       # helix
    start_angle_rad: float = 0.0                                # helix: polar angle at start

    def end_state(self) -> tuple[np.ndarray, float]:
        st = self.evaluate(np.array([self.duration_s]))
        return st.position_xyz_m[0], float(st.yaw_rad[0])

    def evaluate(self, tl: np.ndarray) -> TrajectoryState:
        n = tl.shape[0]
        T = self.duration_s
        if T > 0:
            u, du, ddu = _min_jerk(np.clip(tl / T, 0.0, 1.0))
            du = du / T
            ddu = ddu / (T * T)
        else:
            u, du, ddu = np.ones(n), np.zeros(n), np.zeros(n)
        p0 = np.asarray(self.start_xyz_m)
        pos = np.broadcast_to(p0, (n, 3)).copy()
        vel = np.zeros((n, 3))
        acc = np.zeros((n, 3))
        yaw = np.full(n, self.start_yaw_rad)
        yaw_rate = np.zeros(n)
        if self.kind == "line":
            d = np.asarray(self.delta_xyz_m)
            pos += u[:, None] * d
            vel = du[:, None] * d
            acc = ddu[:, None] * d
        elif self.kind == "turn":
            yaw = yaw + self.delta_yaw_rad * u
            yaw_rate = self.delta_yaw_rad * du
        elif self.kind == "helix":
            sweep, r = self.delta_yaw_rad, self.radius_m
            phi = self.start_angle_rad + sweep * u
            dphi, ddphi = sweep * du, sweep * ddu
            c, s = np.cos(phi), np.sin(phi)
            cx, cy = self.center_xy_m
            climb = self.delta_xyz_m[2]
            pos[:, 0] = cx + r * c
            pos[:, 1] = cy + r * s
            pos[:, 2] = p0[2] + climb * u
            vel[:, 0] = -r * s * dphi
            vel[:, 1] = r * c * dphi
            vel[:, 2] = climb * du
            acc[:, 0] = -r * c * dphi**2 - r * s * ddphi
            acc[:, 1] = -r * s * dphi**2 + r * c * ddphi
            acc[:, 2] = climb * ddu
            yaw = yaw + sweep * u          # the heading follows the tangent
            yaw_rate = dphi
        elif self.kind != "hover":  # pragma: no cover - internal
            raise AssertionError(self.kind)
        return TrajectoryState(tl, pos, vel, acc, yaw, yaw_rate)


class _Plan:
    """Builds a flight piece by piece from the launch pose."""

    def __init__(self, flight: FlightParams, start_xyz_m=LAUNCH_XYZ_M, start_yaw_rad: float = 0.0):
        self.flight = flight
        self.pieces: list[_Piece] = []
        self.pos = np.asarray(start_xyz_m, dtype=float)
        self.yaw = float(start_yaw_rad)

    def _push(self, piece: _Piece) -> None:
        self.pieces.append(piece)
        self.pos, self.yaw = piece.end_state()
        # snap the end exactly onto the intended point, so rounding cannot accumulate
        if piece.kind == "line":
            self.pos = np.asarray(piece.start_xyz_m) + np.asarray(piece.delta_xyz_m)

    def _linear_duration(self, length_m: float) -> float:
        f = self.flight
        return max(_PEAK_RATE * length_m / f.cruise_speed_m_s,
                   math.sqrt(_PEAK_ACCEL * length_m / f.max_accel_m_s2))

    def _angular_duration(self, angle_rad: float) -> float:
        f = self.flight
        a = abs(angle_rad)
        return max(_PEAK_RATE * a / math.radians(f.cruise_yaw_rate_deg_s),
                   math.sqrt(_PEAK_ACCEL * a / math.radians(f.max_yaw_accel_deg_s2)))

    def hover(self, duration_s: float) -> "_Plan":
        if duration_s > 0:
            self._push(_Piece("hover", duration_s, tuple(self.pos), self.yaw))
        return self

    def turn_to(self, yaw_rad: float) -> "_Plan":
        delta = float(wrap_angle_rad(yaw_rad - self.yaw))
        if abs(delta) > 1e-9:
            self._push(_Piece("turn", self._angular_duration(delta), tuple(self.pos), self.yaw,
                              delta_yaw_rad=delta))
        return self

    def goto(self, x_m: float, y_m: float, z_m: float) -> "_Plan":
        """Face the horizontal direction of travel (if any), then fly straight there."""
        d = np.array([x_m, y_m, z_m]) - self.pos
        if math.hypot(d[0], d[1]) > 0.5:
            self.turn_to(math.atan2(d[1], d[0]))
        length = float(np.linalg.norm(d))
        if length > 1e-9:
            self._push(_Piece("line", self._linear_duration(length), tuple(self.pos), self.yaw,
                              delta_xyz_m=tuple(d)))
        return self

    def climb_to(self, z_m: float) -> "_Plan":
        return self.goto(self.pos[0], self.pos[1], z_m)

    def helix(self, center_xy_m: tuple[float, float], sweep_rad: float, climb_m: float) -> "_Plan":
        """Fly around ``center_xy_m`` by ``sweep_rad`` (counter-clockwise > 0), climbing."""
        rel = self.pos[:2] - np.asarray(center_xy_m, dtype=float)
        radius = float(np.hypot(*rel))
        phi0 = math.atan2(rel[1], rel[0])
        self.turn_to(phi0 + math.copysign(math.pi / 2, sweep_rad))
        length = math.hypot(radius * sweep_rad, climb_m)
        duration = max(self._linear_duration(length), self._angular_duration(sweep_rad))
        # centripetal acceleration v^2 / r must respect the limit too: v_peak = 1.875 L / T
        if radius > 0:
            duration = max(duration, _PEAK_RATE * length / math.sqrt(self.flight.max_accel_m_s2 * radius))
        self._push(_Piece("helix", duration, tuple(self.pos), self.yaw,
                          delta_xyz_m=(0.0, 0.0, climb_m), delta_yaw_rad=sweep_rad,
                          center_xy_m=tuple(map(float, center_xy_m)), radius_m=radius,
                          start_angle_rad=phi0))
        return self

    def build(self, name: str) -> Trajectory:
        pieces = tuple(self.pieces)
        starts = np.concatenate([[0.0], np.cumsum([p.duration_s for p in pieces])])
        total = float(starts[-1])

        def evaluate(t_s: np.ndarray) -> TrajectoryState:
            idx = np.clip(np.searchsorted(starts, t_s, side="right") - 1, 0, len(pieces) - 1)
            n = t_s.shape[0]
            pos, vel, acc = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
            yaw, rate = np.empty(n), np.empty(n)
            for k in np.unique(idx):
                m = idx == k
                st = pieces[k].evaluate(t_s[m] - starts[k])
                pos[m], vel[m], acc[m] = st.position_xyz_m, st.velocity_xyz_m_s, st.acceleration_xyz_m_s2
                yaw[m], rate[m] = st.yaw_rad, st.yaw_rate_rad_s
            return TrajectoryState(t_s, pos, vel, acc, yaw, rate)

        return Trajectory(name=name, duration_s=total, evaluate=evaluate)


# --------------------------------------------------------------------------------------
# the paper's six flights (sizes like its figures: tens of metres)

def _t1(p: _Plan) -> _Plan:
    # Fig. 6: climb in a straight line, zig-zag at constant altitude, descend at the end
    p.climb_to(5.0)
    for k, (x, y) in enumerate([(10, 8), (20, 0), (30, 8), (40, 0), (50, 8)]):
        p.goto(x, y, 5.0)
    return p.climb_to(LAUNCH_XYZ_M[2])


def _t2(p: _Plan) -> _Plan:
    # Fig. 7: return to the launch point, altitude changed at several points on the way
    p.climb_to(4.0)
    for x, y, z in [(20, 0, 4), (30, 15, 7), (15, 30, 7), (-5, 25, 3), (-12, 10, 5), (0, 0, 5)]:
        p.goto(x, y, z)
    return p.climb_to(LAUNCH_XYZ_M[2])


def _t3(p: _Plan) -> _Plan:
    # Fig. 8: a long flight from one point to another, no return
    p.climb_to(5.0)
    for x, y, z in [(25, 6, 5), (45, -8, 6), (70, 0, 6), (85, 20, 5)]:
        p.goto(x, y, z)
    return p.climb_to(LAUNCH_XYZ_M[2])


def _t4(p: _Plan) -> _Plan:
    # Fig. 9: a square back to the launch point (a smaller area than T3)
    p.climb_to(4.0)
    for x, y in [(20, 0), (20, 20), (0, 20), (0, 0)]:
        p.goto(x, y, 4.0)
    return p.climb_to(LAUNCH_XYZ_M[2])


def _t5(p: _Plan) -> _Plan:
    # Fig. 12: a spiral ascent to above 30 m, x, y and z changing together
    p.climb_to(2.0)
    return p.helix(center_xy_m=(10.0, 0.0), sweep_rad=3 * 2 * math.pi, climb_m=30.0)


def _t6(p: _Plan) -> _Plan:
    # Fig. 13: climb, a trip out and a different way back (a simple polygon in x-y,
    # so no place is passed twice and no loop is closed), descend at home
    p.climb_to(5.0)
    for x, y, z in [(15, 10, 5), (35, 12, 6), (45, -5, 6), (30, -18, 8), (10, -12, 8), (0, 0, 8)]:
        p.goto(x, y, z)
    return p.climb_to(LAUNCH_XYZ_M[2])


_BUILDERS = {"T1": _t1, "T2": _t2, "T3": _t3, "T4": _t4, "T5": _t5, "T6": _t6}
_ALIASES = {"zigzag": "T1", "return_to_launch": "T2", "point_to_point": "T3", "square": "T4",
            "spiral": "T5", "return_home": "T6"}
TRAJECTORY_NAMES = tuple(_BUILDERS)


FlightPlan = _Plan  # the public name of the planner (benchmarks/make_flights.py builds with it)


def evaluation_flights() -> dict[str, Path]:
    """The revisiting flights shipped with memslam (slam/flights/*.tum), by name."""
    folder = Path(__file__).resolve().parent / "flights"
    return {p.stem: p for p in sorted(folder.glob("*.tum"))}


def builtin_trajectory(name: str, flight: FlightParams = FlightParams()) -> Trajectory:
    """One of the paper's flights, by name (T1..T6, case-insensitive, or an alias)."""
    key = _ALIASES.get(name.lower(), name.upper())
    if key not in _BUILDERS:
        raise InputError(
            f"unknown trajectory {name!r} (known: {', '.join(TRAJECTORY_NAMES)}, "
            f"{', '.join(_ALIASES)}, {', '.join(evaluation_flights())}, or a TUM .txt/.tum or EuRoC .csv file)")
    plan = _Plan(flight).hover(flight.hover_s)
    _BUILDERS[key](plan).hover(flight.hover_s)
    return plan.build(key)


# --------------------------------------------------------------------------------------
# replayed flights

#: a replayed flight faster than this between two poses is refused: the fastest racing
#: drones reach about 100 m/s, Hector's quadrotor 5 m/s (FlightParams)
MAX_REPLAY_SPEED_M_S = 100.0
#: positions farther than this from the origin are refused (the world is 300 m wide)
MAX_REPLAY_DISTANCE_M = 1e5


def check_replay_physics(where: str, t_s: np.ndarray, position_xyz_m: np.ndarray) -> None:
    """A recorded flight a quadrotor can fly: positions within :data:`MAX_REPLAY_DISTANCE_M`
    of the origin and speeds between poses up to :data:`MAX_REPLAY_SPEED_M_S`."""
    far = np.flatnonzero(np.abs(position_xyz_m).max(axis=1) > MAX_REPLAY_DISTANCE_M)
    if far.size:
        raise InputError(f"{where}: pose {far[0] + 1} lies {np.abs(position_xyz_m[far[0]]).max():.3g} m from the "
                         f"origin, more than {MAX_REPLAY_DISTANCE_M:g} m (positions in metres?)")
    with np.errstate(all="ignore"):
        speed = np.linalg.norm(np.diff(position_xyz_m, axis=0), axis=1) / np.diff(t_s)
    fast = np.flatnonzero(~(speed <= MAX_REPLAY_SPEED_M_S))
    if fast.size:
        k = fast[0]
        raise InputError(f"{where}: {speed[k]:.3g} m/s between poses {k + 1} and {k + 2}, faster than a quadrotor "
                         f"flies ({MAX_REPLAY_SPEED_M_S:g} m/s): are the times in seconds and positions in metres?")


def trajectory_from_poses(name: str, t_s: np.ndarray, position_xyz_m: np.ndarray,
                          yaw_rad: np.ndarray, source: str = "") -> Trajectory:
    """A flight through recorded poses: cubic splines of position and (unwrapped) yaw.

    Times are shifted to start at 0; ``state`` then resamples at any rate, with velocity,
    acceleration and yaw rate from the spline derivatives.
    """
    t = np.asarray(t_s, dtype=float)
    pos = np.asarray(position_xyz_m, dtype=float)
    yaw = np.unwrap(np.asarray(yaw_rad, dtype=float))
    where = source or name
    if t.ndim != 1 or t.shape[0] < 2:
        raise InputError(f"{where}: need at least 2 poses, got {t.shape[0] if t.ndim else 0}")
    if pos.shape != (t.shape[0], 3) or yaw.shape != t.shape:
        raise InputError(f"{where}: positions {pos.shape} and yaws {yaw.shape} do not match {t.shape[0]} times")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(pos)) and np.all(np.isfinite(yaw))):
        raise InputError(f"{where}: non-finite pose values")
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        raise InputError(f"{where}: timestamps not increasing at pose {bad[0] + 1} "
                         f"({t[bad[0] + 1]!r} after {t[bad[0]]!r})")
    check_replay_physics(where, t, pos)
    t = t - t[0]
    sp_pos = CubicSpline(t, pos, axis=0)
    sp_yaw = CubicSpline(t, yaw)

    def evaluate(tq: np.ndarray) -> TrajectoryState:
        return TrajectoryState(tq, sp_pos(tq), sp_pos(tq, 1), sp_pos(tq, 2), sp_yaw(tq), sp_yaw(tq, 1))

    return Trajectory(name=name, duration_s=float(t[-1]), evaluate=evaluate, source=str(source or name))


class PoseSeries(NamedTuple):
    """Poses read from a file: times (s), positions (m), quaternions (x, y, z, w)."""

    t_s: np.ndarray
    position_xyz_m: np.ndarray
    quat_xyzw: np.ndarray


def read_text_lines(path: Path) -> list[str]:
    """The lines of a UTF-8 text file; a missing, unreadable or binary file is a one-line InputError."""
    try:
        return read_text(path, "file").splitlines()
    except MemslamError as exc:
        raise InputError(str(exc)) from None


def _timestamps_to_s(tokens: list[str], unit: str, path: Path, line_numbers: list[int]) -> np.ndarray:
    """Timestamp tokens in s or ns to float seconds; ``unit`` is "s", "ns" or "auto".

    "auto" takes nanoseconds when every token is an integer and either a value reaches
    1e12 (31,700 years in seconds) or the median step is >= 1e5 (a day between poses in
    seconds, 0.1 ms in nanoseconds); otherwise seconds.
    """
    if unit not in ("s", "ns", "auto"):
        raise ParameterError(f"time unit must be 's', 'ns' or 'auto', got {unit!r}")
    all_int = all(tok.lstrip("+-").isdigit() for tok in tokens)
    if unit == "auto":
        values = np.array([float(tok) for tok in tokens])
        steps = np.diff(values)
        unit = "ns" if all_int and (np.max(np.abs(values)) >= 1e12
                                     or (steps.size and np.median(steps) >= 1e5)) else "s"
    if unit == "s":
        return np.array([float(tok) for tok in tokens])
    if all_int:  # exact integer nanoseconds, split so that float64 keeps the fraction
        ns = [int(tok) for tok in tokens]
        return np.array([q + r / 1e9 for q, r in (divmod(v, 10**9) for v in ns)], dtype=float)
    return np.array([float(tok) for tok in tokens]) / 1e9


def _check_series(path: Path, t_s: np.ndarray, line_numbers: list[int]) -> None:
    bad = np.flatnonzero(np.diff(t_s) <= 0)
    if bad.size:
        k = bad[0] + 1
        raise InputError(f"{path}:{line_numbers[k]}: timestamp not increasing "
                         f"({t_s[k]!r} s after {t_s[k - 1]!r} s)")


def _parse_rows(path: Path, lines: list[str], n_fields: int, sep: str | None, what: str
                ) -> tuple[list[str], np.ndarray, list[int]]:
    stamps, rows, numbers = [], [], []
    for no, raw in enumerate(lines, start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        tokens = [tok.strip() for tok in line.split(sep)] if sep else line.split()
        if len(tokens) < n_fields:
            raise InputError(f"{path}:{no}: expected {n_fields} {what} fields, got {len(tokens)} "
                             f"(truncated or not a {what} file?)")
        try:
            values = [float(tok) for tok in tokens[1:n_fields]]
            float(tokens[0])
        except ValueError:
            raise InputError(f"{path}:{no}: not a number in {line[:60]!r}") from None
        if not all(math.isfinite(v) for v in values) or not math.isfinite(float(tokens[0])):
            raise InputError(f"{path}:{no}: non-finite value (NaN or inf)")
        stamps.append(tokens[0])
        rows.append(values)
        numbers.append(no)
    if len(rows) < 2:
        raise InputError(f"{path}: need at least 2 poses, found {len(rows)}")
    return stamps, np.array(rows), numbers


def _normalise_quats(path: Path, q: np.ndarray, numbers: list[int]) -> np.ndarray:
    norm = np.linalg.norm(q, axis=1)
    bad = np.flatnonzero(np.abs(norm - 1.0) > 1e-3)
    if bad.size:
        raise InputError(f"{path}:{numbers[bad[0]]}: quaternion norm {norm[bad[0]]:.6g} is not 1")
    return q / norm[:, None]


def read_tum(path: str | os.PathLike, time_unit: str = "auto") -> PoseSeries:
    """Read a TUM trajectory file: ``t tx ty tz qx qy qz qw`` per line, '#' comments."""
    p = Path(path)
    stamps, rows, numbers = _parse_rows(p, read_text_lines(p), 8, None, "TUM")
    t_s = _timestamps_to_s(stamps, time_unit, p, numbers)
    _check_series(p, t_s, numbers)
    return PoseSeries(t_s, rows[:, 0:3], _normalise_quats(p, rows[:, 3:7], numbers))


def read_euroc_groundtruth(path: str | os.PathLike, time_unit: str = "auto") -> PoseSeries:
    """Read a EuRoC ground-truth CSV: ``t, px, py, pz, qw, qx, qy, qz[, ...]`` (t in ns)."""
    p = Path(path)
    stamps, rows, numbers = _parse_rows(p, read_text_lines(p), 8, ",", "EuRoC")
    t_s = _timestamps_to_s(stamps, time_unit, p, numbers)
    _check_series(p, t_s, numbers)
    q_wxyz = _normalise_quats(p, rows[:, 3:7], numbers)
    return PoseSeries(t_s, rows[:, 0:3], q_wxyz[:, [1, 2, 3, 0]])


def write_tum(path: str | os.PathLike, t_s: np.ndarray, position_xyz_m: np.ndarray,
              yaw_rad: np.ndarray) -> Path:
    """Write poses as a TUM file (atomically); values with 17 significant digits (exact)."""
    q = quat_xyzw_from_yaw(yaw_rad)
    lines = ["# timestamp tx ty tz qx qy qz qw"]
    for t, pos, qq in zip(np.asarray(t_s, float), np.asarray(position_xyz_m, float), q):
        lines.append(" ".join(repr(float(v)) for v in (t, *pos, *qq)))
    return atomic_write_text(path, "\n".join(lines) + "\n")


def _looks_like_euroc(path: Path) -> bool:
    try:
        with path.open("r", encoding="utf-8", errors="replace") as fh:
            head = fh.read(4096)
    except OSError:
        return False
    first = next((ln for ln in head.splitlines() if ln.strip()), "")
    return "," in first


def load_trajectory(name_or_path: str | os.PathLike, flight: FlightParams = FlightParams(),
                    time_unit: str = "auto") -> Trajectory:
    """A built-in flight by name (T1..T6), or a flight replayed from a TUM or EuRoC file.

    A path ending in ``.csv`` (or whose first line has commas) is read as EuRoC ground
    truth, anything else as TUM.
    """
    text = str(name_or_path)
    if not isinstance(name_or_path, os.PathLike) and (text.upper() in _BUILDERS or text.lower() in _ALIASES):
        return builtin_trajectory(text, flight)   # a name wins over a file of that name
    packaged = evaluation_flights()
    if not isinstance(name_or_path, os.PathLike) and text.lower() in packaged:
        p = packaged[text.lower()]
        series = read_tum(p, time_unit)
        return trajectory_from_poses(text.lower(), series.t_s, series.position_xyz_m,
                                     yaw_from_quat_xyzw(series.quat_xyzw), source=f"slam/flights/{p.name}")
    p = Path(text)
    if not (p.suffix != "" or os.sep in text or p.exists()):
        return builtin_trajectory(text, flight)   # raises: unknown trajectory name
    if not p.exists():
        raise InputError(f"{p}: file not found (and not a trajectory name: "
                         f"{', '.join(TRAJECTORY_NAMES)})")
    series = (read_euroc_groundtruth(p, time_unit) if p.suffix.lower() == ".csv" or _looks_like_euroc(p)
              else read_tum(p, time_unit))
    return trajectory_from_poses(p.stem, series.t_s, series.position_xyz_m,
                                 yaw_from_quat_xyzw(series.quat_xyzw), source=str(p))
