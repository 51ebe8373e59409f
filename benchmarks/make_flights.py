"""Write the evaluation flights of memslam as TUM files into slam/flights/.

    .venv/bin/python benchmarks/make_flights.py

Flights that revisit places at other headings and altitudes, for the Rat-SLAM evaluation
(docs/design.md#evaluation-flights); built with the same planner as T1-T6 (straight legs,
turns on the spot, minimum-jerk profiles at 4 m/s and 60 deg/s), sampled at 10 Hz. The
files are committed: running this again rewrites them byte for byte.
"""

from __future__ import annotations

from pathlib import Path

from slam.trajectories import FlightParams, FlightPlan, write_tum

OUT = Path(__file__).resolve().parent.parent / "slam" / "flights"
RATE_HZ = 10.0


def crossing(p: FlightPlan) -> FlightPlan:
    """Legs that cross each other at other headings and other heights (about 3 minutes)."""
    p.climb_to(4.0)
    for x, y, z in [(30, 0, 4), (30, 20, 4), (0, 20, 6), (15, -10, 4), (15, 30, 5), (-5, 10, 4),
                    (25, 10, 6), (10, -5, 5), (0, 0, 4)]:
        p.goto(x, y, z)
    return p.climb_to(0.2)


def laps(p: FlightPlan, n_laps: int = 11) -> FlightPlan:
    """Laps of a 30 m x 20 m rectangle at 5 m (about 10 minutes)."""
    p.climb_to(5.0)
    for _ in range(n_laps):
        for x, y in [(30, 0), (30, 20), (0, 20), (0, 0)]:
            p.goto(x, y, 5.0)
    return p.climb_to(0.2)


def hover(p: FlightPlan) -> FlightPlan:
    """Out, a 2-minute hover, and back over the start by another way (about 4 minutes)."""
    p.climb_to(4.0)
    p.goto(20, 10, 4.0)
    p.hover(120.0)
    for x, y in [(20, -10), (0, -10), (0, 10), (0, 0)]:
        p.goto(x, y, 4.0)
    return p.climb_to(0.2)


def lawnmower(p: FlightPlan) -> FlightPlan:
    """Overlapping passes along x, then across them along y (about 6 minutes)."""
    p.climb_to(5.0)
    for k, y in enumerate(range(0, 24, 4)):
        a, b = (0, 30) if k % 2 == 0 else (30, 0)
        p.goto(a, y, 5.0)
        p.goto(b, y, 5.0)
    for k, x in enumerate(range(30, -1, -6)):
        a, b = (20, 0) if k % 2 == 0 else (0, 20)
        p.goto(x, a, 5.0)
        p.goto(x, b, 5.0)
    p.goto(0, 0, 5.0)
    return p.climb_to(0.2)


def laps_hover(p: FlightPlan) -> FlightPlan:
    """Laps, a 2-minute hover at a corner, laps again (about 10 minutes)."""
    p.climb_to(5.0)
    for half in range(2):
        for _ in range(4):
            for x, y in [(30, 0), (30, 20), (0, 20), (0, 0)]:
                p.goto(x, y, 5.0)
        if half == 0:
            p.goto(30, 0, 5.0)
            p.hover(120.0)
            p.goto(0, 0, 5.0)
    return p.climb_to(0.2)


FLIGHTS = {"crossing": crossing, "laps": laps, "hover": hover, "lawnmower": lawnmower, "laps_hover": laps_hover}


def write_flights(flights: dict, out: Path) -> None:
    """Each planned flight of ``flights`` (name -> plan builder), between two hovers, as
    ``out/<name>.tum`` at RATE_HZ."""
    out.mkdir(parents=True, exist_ok=True)
    flight = FlightParams()
    for name, build in flights.items():
        plan = FlightPlan(flight).hover(flight.hover_s)
        traj = build(plan).hover(flight.hover_s).build(name)
        st = traj.resample(RATE_HZ)
        path = write_tum(out / f"{name}.tum", st.t_s, st.position_xyz_m, st.yaw_rad)
        print(f"{path.relative_to(out.parent.parent)}: {traj.duration_s:.0f} s, {st.t_s.size} poses")


def main() -> None:
    write_flights(FLIGHTS, OUT)


if __name__ == "__main__":
    main()
