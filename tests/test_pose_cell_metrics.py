"""slam.pose_cell_metrics on synthetic trajectories: closure precision and recall against the
true revisits, the packet's tracking error on the torus, and its drift in a hover
(docs/design.md#pose-cell-metrics)."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from slam.pose_cell_metrics import (closure_scores, hover_drift, hover_stretches, pose_cell_metrics, torus_offset_cells,
                                    true_pose_cells, true_revisits)

SHAPE = (24.0, 24.0, 24.0, 36.0)
LAUNCH = (12.0, 12.0, 12.0, 0.0)


def out_and_back():
    """20 m out along x in 1 m frames and back (41 frames): frame k is at x = k, then 40 - k;
    the way out faces +x, the way back -x."""
    x = np.concatenate([np.arange(21.0), np.arange(19.0, -1.0, -1.0)])
    xyz = np.stack([x, np.zeros_like(x), np.full_like(x, 2.0)], axis=1)
    yaw = np.where(np.arange(41) <= 20, 0.0, math.pi)
    return xyz, yaw


#: the way out makes an experience per frame: experience j at frame j (x = j)
OUT_EXPERIENCES = {j: j for j in range(21)}


def test_true_revisits_are_the_way_back_far_enough_along_the_path():
    """On the way back, x = 40 - k is within 2 m of the way out's x_i <= x + 2 with 10 m of path
    between them when x_i <= 30 - x: x <= 16, frames 24 .. 40 (17). The way back faces the
    other way: with the front camera's 30 degree bound none is a revisit."""
    xyz, yaw = out_and_back()
    revisit = true_revisits(xyz, yaw, 10.0)
    assert np.flatnonzero(revisit).tolist() == list(range(24, 41))
    assert not true_revisits(xyz, yaw, 10.0, heading_rad=math.radians(30.0)).any()
    # the loop's guard: with 30 m of path, only x <= 5 is a revisit (x_i <= 10 - x, x_i >= x - 2)
    assert np.flatnonzero(true_revisits(xyz, yaw, 30.0)).tolist() == list(range(34, 41))


def test_precision_and_recall_of_known_closures():
    """A true closure at frame 24 (x = 16, onto the experience made at x = 16) recalls every
    revisit frame after it; a false one at frame 30 (x = 10, onto x = 2: 8 m off) halves the
    precision and ends the recall at frame 29; an experience made at frame 27 ends it there."""
    xyz, yaw = out_and_back()
    revisit = true_revisits(xyz, yaw, 10.0)
    one = closure_scores([(24, 16)], OUT_EXPERIENCES, revisit, xyz, yaw)
    assert one["closure_precision"] == 1.0 and one["closure_recall"] == 1.0 and one["revisit_frames"] == 17
    two = closure_scores([(24, 16), (30, 2)], OUT_EXPERIENCES, revisit, xyz, yaw)
    assert two["closure_precision"] == 0.5 and two["recalled_frames"] == 6      # frames 24 .. 29
    made = closure_scores([(24, 16)], {**OUT_EXPERIENCES, 21: 27}, revisit, xyz, yaw)
    assert made["recalled_frames"] == 3                                           # frames 24 .. 26
    none = closure_scores([], OUT_EXPERIENCES, revisit, xyz, yaw)
    assert none["closure_precision"] is None and none["closure_recall"] == 0.0
    assert closure_scores([], OUT_EXPERIENCES, np.zeros(41, bool), xyz, yaw)["closure_recall"] is None


def test_a_closure_moved_3_m_off_is_false():
    """Ablation: the same closure onto the experience 2 m along (the bound) stays true, onto
    the one 3 m along is false: precision drops from 1 to 0, and nothing is recalled."""
    xyz, yaw = out_and_back()
    revisit = true_revisits(xyz, yaw, 10.0)
    assert closure_scores([(24, 18)], OUT_EXPERIENCES, revisit, xyz, yaw)["closure_precision"] == 1.0
    moved = closure_scores([(24, 19)], OUT_EXPERIENCES, revisit, xyz, yaw)
    assert moved["closure_precision"] == 0.0 and moved["closure_recall"] == 0.0
    # with the front camera's heading bound the way back's closure is false too (it faces away)
    front = closure_scores([(24, 16)], OUT_EXPERIENCES, revisit, xyz, yaw, heading_rad=math.radians(30.0))
    assert front["closure_precision"] == 0.0


def _across_the_edge():
    """15 m along x, 3 m along -y, 0.5 m up and a turn through 350 degrees, 31 frames: x'
    crosses the grid's edge (12 + 15 > 24), so does theta' (350 deg = 35 of 36 cells)."""
    s = np.linspace(0.0, 1.0, 31)
    xyz = np.stack([15.0 * s, -3.0 * s, 1.0 + 0.5 * s], axis=1)
    yaw = np.angle(np.exp(1j * np.radians(350.0) * s))    # wrapped into (-pi, pi], as a dataset has it
    return xyz, yaw


def test_tracking_error_is_zero_for_the_true_pose_and_the_offset_for_a_shifted_one():
    xyz, yaw = _across_the_edge()
    truth = true_pose_cells(xyz, yaw, LAUNCH, 1.0, 36)
    assert truth[-1] == pytest.approx([27.0, 9.0, 12.5, 35.0])
    decoded = truth % np.array(SHAPE)       # what a network decodes: in [0, n)
    assert decoded[-1, 0] == pytest.approx(3.0)
    assert np.abs(torus_offset_cells(decoded, truth, SHAPE)).max() < 1e-9
    offset = np.array([0.5, -1.0, 0.25, -2.0])
    err = torus_offset_cells((truth + offset) % np.array(SHAPE), truth, SHAPE)
    assert err == pytest.approx(np.broadcast_to(offset, err.shape))
    # across the edge the shorter way: 23.5 against a true 24.5 (= 0.5) is -1, not 23
    assert torus_offset_cells([23.5, 35.5], [0.5, 0.5], [24.0, 36.0]) == pytest.approx([-1.0, -1.0])
    # ablation: without the wrap the same pose would be 24 cells off
    assert abs((decoded - truth)[-1, 0]) == pytest.approx(24.0)


def _hover_flight():
    """30 s at 10 Hz: 1 m/s along x for 5 s, a 20 s hover at x = 5, then 1 m/s again."""
    t = np.arange(301) * 0.1
    x = np.clip(t, 0.0, 5.0) + np.clip(t - 25.0, 0.0, None)
    return t, np.stack([x, np.zeros_like(x), np.full_like(x, 2.0)], axis=1)


def test_hover_drift_on_a_synthetic_hover():
    """The packet's error grows 0.5 cell/min on x' and 1 cell/min on theta' in the hover (and
    jumps outside it, which must not count): the drift is 0.5 and 1 cells per minute."""
    t, xyz = _hover_flight()
    stretches = hover_stretches(t, xyz)
    assert stretches == [(50, 250)]
    hover = (t >= 5.0) & (t <= 25.0)
    err = np.zeros((t.size, 4))
    err[:, 0] = np.where(hover, 0.5 * (t - 5.0) / 60.0, 3.0)
    err[:, 3] = np.where(hover, -(t - 5.0) / 60.0, 7.0)
    drift = hover_drift(t, err, stretches, SHAPE)
    assert drift["hover_s"] == pytest.approx(20.0)
    assert drift["xyz_cells_per_min"] == pytest.approx(0.5) and drift["theta_cells_per_min"] == pytest.approx(1.0)
    # a 4 s stop at a corner is no hover (HOVER_MIN_S = 10 s), and a flight without one has none
    assert hover_stretches(t, xyz, min_s=25.0) == []
    assert hover_drift(t, err, [], SHAPE) is None


def test_a_flight_without_a_hover_or_a_closure_gives_nulls_and_no_warning():
    """The metrics of a run with no closure, no revisit and no hover: None where there is
    nothing to measure, without a warning (warnings as errors)."""
    t = np.arange(41) * 0.1
    xyz = np.stack([t, np.zeros_like(t), np.full_like(t, 2.0)], axis=1)
    yaw = np.zeros_like(t)
    decoded = true_pose_cells(xyz, yaw, LAUNCH, 1.0, 36) % np.array(SHAPE)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        m = pose_cell_metrics(t, xyz, yaw, decoded, LAUNCH, SHAPE, 1.0, [], {0: 0}, 10.0, True)
    assert m["closure_precision"] is None and m["closure_recall"] is None
    assert m["hover_drift_cells_per_min"] is None and m["pose_cell_metrics"]["hover"] is None
    assert m["packet_error_p95_cells"] == pytest.approx(0.0, abs=1e-9)
    assert m["pose_cell_metrics"]["revisit_heading_deg"] is None     # the down camera: heading-free
