"""Write the device-tolerance flights of memslam as TUM files into benchmarks/tolerance_flights/.

    .venv/bin/python benchmarks/make_tolerance_flights.py

Short flights whose accuracy rests on loop closures (docs/devices.md#where-the-pose-cells-break):
they revisit the same ground several times at one height, so that without the pose cells'
closures the odometry's drift is the error. They are not the evaluation flights of
slam/flights/ and nothing was tuned on them. Built with the planner of T1-T6 and of
benchmarks/make_flights.py (straight legs, turns on the spot, minimum-jerk profiles),
sampled at 10 Hz; running this again rewrites them byte for byte.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from make_flights import write_flights  # noqa: E402

from slam.trajectories import FlightPlan  # noqa: E402

OUT = Path(__file__).resolve().parent / "tolerance_flights"


def eight(p: FlightPlan, n_laps: int = 3) -> FlightPlan:
    """Three laps of a figure of eight: two 12 m squares sharing a side, at 5 m (about 3.5 minutes)."""
    p.climb_to(5.0)
    for _ in range(n_laps):
        for x, y in [(12, 0), (12, 12), (0, 12), (0, -12), (-12, -12), (-12, 0), (0, 0)]:
            p.goto(x, y, 5.0)
    return p.climb_to(0.2)


def box_laps(p: FlightPlan, n_laps: int = 4) -> FlightPlan:
    """Four laps of a 16 m x 10 m rectangle at 4 m, the last two the other way round (about 3 minutes)."""
    p.climb_to(4.0)
    corners = [(16, 0), (16, 10), (0, 10), (0, 0)]
    for k in range(n_laps):
        for x, y in (corners if k < n_laps // 2 else [(0, 10), (16, 10), (16, 0), (0, 0)]):
            p.goto(x, y, 4.0)
    return p.climb_to(0.2)


FLIGHTS = {"eight": eight, "box_laps": box_laps}


def main() -> None:
    write_flights(FLIGHTS, OUT)

if __name__ == "__main__":
    main()
