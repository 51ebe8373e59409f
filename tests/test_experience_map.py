"""Experience map (eqs. 27-31): scoring, creation, loop closure, relaxation, I/O."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hwsim.support import MemslamError, ParameterError, params_from_mapping
from slam.experience_map import ExperienceMap, ExperienceMapParams, torus_distance_cells, wrap_angle_rad

GRID = (30, 30, 30, 36)


def _fly_square(params, scale=1.02, yaw_bias=0.05, side_m=10.0, step_m=0.5, extra_steps=6, extra_loops=0):
    """Drive a square (left turns in place) and on past the start, with biased odometry.

    The pose-cell centroid is idealised as the true pose in cells (1 m per cell), as if
    the view calibration had pulled the packet back; the view id is the place (pose).
    Returns the map and the true position of each experience.
    """
    em = ExperienceMap(GRID, params)
    pos, yaw, places, truth = np.zeros(3), 0.0, {}, []

    def observe():
        key = (round(pos[0], 3) + 0.0, round(pos[1], 3) + 0.0, round(float(wrap_angle_rad(yaw)), 3) + 0.0)
        pc = np.array([pos[0] % 30, pos[1] % 30, 0.0, (yaw / (2 * math.pi) * 36) % 36])
        return pc, places.setdefault(key, len(places))

    em.update([0.0, 0.0, 0.0], 0.0, *observe())
    truth.append(pos.copy())
    steps = ([(step_m, 0.0)] * int(side_m / step_m) + [(0.0, math.pi / 2)]) * 4 + [(step_m, 0.0)] * extra_steps
    for d_m, dyaw in steps:
        yaw += dyaw
        pos = pos + np.array([math.cos(yaw) * d_m, math.sin(yaw) * d_m, 0.0])
        r = em.update([d_m * scale, 0.0, 0.0], dyaw * (1 + yaw_bias), *observe())
        if r.created:
            truth.append(pos.copy())
    em.relax(extra_loops)
    return em, np.array(truth)


def _rmse(em, truth):
    return float(np.sqrt(np.mean(np.sum((em.positions_xyz_m - truth) ** 2, axis=1))))


def test_square_loop_closes_and_relaxation_reduces_map_error():
    # same biased flight: without relaxation, and with 20 loops per update plus 3000 more
    # the biased odometry (18 deg of heading error) puts the return up to 3 m from the
    # start: wider than the default 2 m match gate, so this test of the relaxation opens it
    # to 12 m (the gate has its own tests)
    gate = 12.0
    raw, truth = _fly_square(ExperienceMapParams(relaxation_loops=0, max_match_distance_m=gate))
    relaxed, truth2 = _fly_square(ExperienceMapParams(relaxation_loops=20, max_match_distance_m=gate),
                                  extra_loops=3000)
    online, _ = _fly_square(ExperienceMapParams(relaxation_loops=20, max_match_distance_m=gate))
    before, after = _rmse(raw, truth), _rmse(relaxed, truth2)
    after_online = _rmse(online, truth)
    print(f"square 10 m, odometry scale 1.02, yaw +5%: {relaxed.n_experiences} experiences, "
          f"{relaxed.loop_closures} loop closure(s), RMSE {before:.3f} m -> {after_online:.3f} m "
          f"(20 loops per update) -> {after:.3f} m (3000 more)")
    assert relaxed.loop_closures == 1 and raw.loop_closures == 1
    # 80 places + 4 turns; every place the flight passes again matches its experience (the
    # centroids are ideal and the 12 m gate admits the 18 deg of odometry error): the map
    # grows with the places, not with the steps
    assert relaxed.n_experiences == truth2.shape[0] == 84
    # the bias must matter (else the test proves nothing): 18 deg of heading error
    assert before > 0.5
    # measured 0.98 -> 0.18 m; half is a margin for small changes of the update order
    assert after < 0.5 * before
    # the 7 updates after the closure (20 loops each) already help: measured 0.98 -> 0.78 m
    assert after_online < 0.9 * before
    # the anchored launch experience stays where it is
    np.testing.assert_array_equal(relaxed.positions_xyz_m[0], [0.0, 0.0, 0.0])


def test_without_loop_nothing_is_relaxed_and_map_is_dead_reckoning():
    # an open path: each experience is p_prev + delta p (eq. 30), no closure, no change
    em = ExperienceMap((10, 10, 10, 36))
    for k in range(5):
        r = em.update([1.0, 0.0, 0.0], math.pi / 2 if k == 2 else 0.0, [k, 0, 0, 0], k)
        assert r.created and not r.loop_closure
    # the first experience is the start plus the first frame's odometry; the midpoint
    # rule makes the 90 deg turn bend the third step by 45 deg
    h = math.sqrt(0.5)
    np.testing.assert_allclose(em.positions_xyz_m,
                               [[1, 0, 0], [2, 0, 0], [2 + h, h, 0], [2 + h, 1 + h, 0], [2 + h, 2 + h, 0]],
                               atol=1e-12)  # float rounding only
    assert em.loop_closures == 0
    links = em.links
    np.testing.assert_array_equal(links["from_id"], [0, 1, 2, 3])
    np.testing.assert_array_equal(links["to_id"], [1, 2, 3, 4])


def test_score_below_s_max_moves_to_experience_and_same_experience_stays():
    # a 4 m loop: shorter than the default min_loop_length_m, so use the paper's rule (0);
    # and OpenRatSLAM's one-cell match (mu_p = 1), which the scores below are written for
    em = ExperienceMap((10, 10, 10, 36), ExperienceMapParams(mu_p=1.0, min_loop_length_m=0.0))
    em.update([0, 0, 0], 0.0, [0, 0, 0, 0], 0)
    em.update([1, 0, 0], 0.0, [1.5, 0, 0, 0], 1)
    em.update([1, 0, 0], 0.0, [3.0, 0, 0, 0], 2)
    # same view 0 and P within 0.4 cells of experience 0: S = 0.4 < 1, not linked to 2
    r = em.update([-2, 0, 0], 0.0, [9.8, 0.3, 0, 0], 0)   # 9.8 wraps to -0.2
    assert (r.experience_id, r.created, r.loop_closure) == (0, False, True)
    assert r.score == pytest.approx(math.hypot(0.2, 0.3))
    # same again: stays, no new closure
    r = em.update([0, 0, 0], 0.0, [0.1, 0, 0, 0], 0)
    assert (r.experience_id, r.created, r.loop_closure) == (0, False, False)
    # the same P with a different view scores mu_v = 1 >= s_max: a new experience
    r = em.update([0, 0, 0], 0.0, [0.1, 0, 0, 0], 7)
    assert r.created and em.n_experiences == 4
    # moving back to experience 0 along a link is not a loop closure
    r = em.update([0, 0, 0], 0.0, [0.0, 0, 0, 0], 0)
    assert r.experience_id == 0 and not r.loop_closure and em.loop_closures == 1


def _out_and_back(params, out_m=6):
    """Out out_m along x in 1 m steps with new views, turn round, back to the start.

    The odometry over-reads by 5 % on the way out, so the return stops 0.05 out_m short
    of the start in the map and in the pose cells (the odometry in cells, 1 m each); the
    view there is the start's view 0 again.
    """
    em = ExperienceMap((100, 100, 10, 36), params, heading_axis=3)
    pc = np.array([0.0, 0.0, 0.0, 0.0])
    em.update([0, 0, 0], 0.0, pc, 0)
    for k in range(1, out_m + 1):
        pc = pc + [1.05, 0, 0, 0]
        em.update([1.05, 0, 0], 0.0, pc, k)
    pc = pc + [0, 0, 0, 18]
    em.update([0, 0, 0], math.pi, pc, 100)                     # turn round on the spot
    for k in range(out_m - 1, -1, -1):
        pc = pc - [1.0, 0, 0, 0]
        r = em.update([1.0, 0, 0], 0.0, pc, 200 + k if k else 0)
    return em, r


def test_a_match_closes_a_loop_only_after_min_loop_length():
    # back at the start after 6.3 + 6 m, 0.3 m off: heading 18 cells off, so heading-free
    # matching is needed too (the map's default for heading-invariant views)
    em, r = _out_and_back(ExperienceMapParams(min_loop_length_m=20.0))
    assert em.loop_closures == 0 and r.created          # the 18 heading cells keep it apart
    em = ExperienceMap((100, 100, 10, 36), ExperienceMapParams(min_loop_length_m=20.0), heading_axis=3)
    path = [([0, 0, 0], 0.0, [0, 0, 0, 0], 0), ([6.3, 0, 0], 0.0, [6.3, 0, 0, 0], 1),
            ([0, 0, 0], math.pi, [6.3, 0, 0, 18], 2), ([6.0, 0, 0], 0.0, [0.3, 0, 0, 18], 0)]
    for d, dyaw, pc, view in path:
        r = em.update(d, dyaw, pc, view, heading_free=True)
    # 12.3 m flown since experience 0: a match, but no loop (moves along the map, keeps the odometry)
    assert r.experience_id == 0 and not r.loop_closure and em.loop_closures == 0
    np.testing.assert_allclose(em.current_pose()[0], [0.3, 0, 0], atol=1e-12)
    em = ExperienceMap((100, 100, 10, 36), ExperienceMapParams(min_loop_length_m=10.0), heading_axis=3)
    for d, dyaw, pc, view in path:
        r = em.update(d, dyaw, pc, view, heading_free=True)
    assert r.experience_id == 0 and r.loop_closure and em.loop_closures == 1
    # the closure snaps the position onto the start and keeps the heading (pi)
    xyz, yaw = em.current_pose()
    np.testing.assert_allclose(xyz, [0, 0, 0], atol=1e-12)
    assert abs(float(wrap_angle_rad(yaw - math.pi))) < 1e-12


def test_heading_free_match_ignores_the_heading_axis_and_keeps_the_heading():
    # home facing 90 degrees away from the departure (T4's return): 9 heading cells off; a
    # 2 m gate keeps the third place (2.8 m away) out, so only the launch competes
    p = ExperienceMapParams(mu_p=1.0, min_loop_length_m=0.0, max_match_distance_m=2.0)
    steps = [([0, 0, 0], 0.0, [0, 0, 0, 0], 0), ([3, 0, 0], 0.0, [3, 0, 0, 0], 1),
             ([0, 0, 0], -math.pi / 2, [3, 0, 0, 27], 2),
             ([0, -2.8, 0], 0.0, [0.2, 0, 0, 27], 0)]   # body right is world -x at yaw -90 deg
    em = ExperienceMap((100, 100, 10, 36), p, heading_axis=3)
    for d, dyaw, pc, view in steps:
        r = em.update(d, dyaw, pc, view)
    assert r.created and not r.loop_closure and r.score > 9   # the heading counts: no match
    em = ExperienceMap((100, 100, 10, 36), p, heading_axis=3)
    for d, dyaw, pc, view in steps[:-1]:
        em.update(d, dyaw, pc, view, heading_free=True)
    em.integrate(*steps[-1][:2])
    before_xyz, before_yaw = em.current_pose()
    np.testing.assert_allclose(before_xyz, [0.2, 0, 0], atol=1e-12)
    r = em.match(*steps[-1][2:], heading_free=True)
    assert r.loop_closure and r.experience_id == 0 and r.score == pytest.approx(0.2)
    xyz, yaw = em.current_pose()
    np.testing.assert_allclose(xyz, em.positions_xyz_m[0], atol=1e-12)    # position snapped
    assert yaw == pytest.approx(before_yaw, abs=1e-12) and yaw == pytest.approx(-math.pi / 2)
    # the closing link carries the heading difference the map holds: relaxation turns nothing
    np.testing.assert_allclose(em.yaw_rad, [0.0, 0.0, -math.pi / 2], atol=1e-12)
    # without a heading axis heading_free has nothing to leave out
    plain = ExperienceMap((100, 100, 10, 36), p)
    for d, dyaw, pc, view in steps:
        r = plain.update(d, dyaw, pc, view, heading_free=True)
    assert r.created and not r.loop_closure


def test_torus_distance_wraps_each_axis():
    n = (30, 30, 36)
    assert torus_distance_cells([0.5, 0, 0], [29.5, 0, 0], n) == pytest.approx(1.0)
    assert torus_distance_cells([0, 0, 35], [0, 0, 1], n) == pytest.approx(2.0)
    assert torus_distance_cells([15, 0, 0], [0, 0, 0], n) == pytest.approx(15.0)   # half way: either way
    assert torus_distance_cells([3, 4, 0], [0, 0, 0], n) == pytest.approx(5.0)
    rng = np.random.default_rng(1)
    a, b = rng.uniform(0, 30, (100, 3)), rng.uniform(0, 30, (100, 3))
    d = torus_distance_cells(a, b, n)
    # symmetric, invariant to whole turns, never more than the half-diagonal
    np.testing.assert_allclose(d, torus_distance_cells(b, a, n), atol=1e-12)
    np.testing.assert_allclose(d, torus_distance_cells(a + np.array(n) * 3, b, n), atol=1e-9)
    assert np.all(d <= 0.5 * np.linalg.norm(n) + 1e-12)


def test_current_pose_adds_odometry_since_experience():
    em = ExperienceMap((10, 10, 10, 36), start_xyz_m=(1.0, 2.0, 3.0), start_yaw_rad=math.pi / 2)
    em.update([0, 0, 0], 0.0, [0, 0, 0, 0], 0)
    em.update([2.0, 0, 0.5], 0.0, [0, 0, 0, 0], 0)   # same experience: odometry accumulates
    xyz, yaw = em.current_pose()
    np.testing.assert_allclose(xyz, [1.0, 4.0, 3.5], atol=1e-12)   # forward is +y at yaw pi/2
    assert yaw == pytest.approx(math.pi / 2)


def test_deterministic_and_csv(tmp_path):
    a, _ = _fly_square(ExperienceMapParams())
    b, _ = _fly_square(ExperienceMapParams())
    np.testing.assert_array_equal(a.positions_xyz_m, b.positions_xyz_m)
    np.testing.assert_array_equal(a.yaw_rad, b.yaw_rad)
    path = a.to_csv(tmp_path / "experience_map.csv")
    data = np.loadtxt(path, delimiter=",", skiprows=1)
    assert open(path).readline().strip().split(",")[:6] == ["id", "x_m", "y_m", "z_m", "yaw_rad", "view_id"]
    np.testing.assert_array_equal(data[:, 1:4], a.positions_xyz_m)   # repr round-trips exactly
    links = np.loadtxt(a.links_to_csv(tmp_path / "links.csv"), delimiter=",", skiprows=1)
    assert links.shape == (len(a.links["from_id"]), 6)


@pytest.mark.parametrize("key, value", [("s_max", 0.0), ("correction_rate", 1.5), ("relaxation_loops", -1),
                                        ("relaxation_loops", 2.5), ("mu_p", -1.0), ("mu_v", float("nan")),
                                        ("normalise_by_links", 1), ("relaxation_max_link_updates", 0),
                                        ("relaxation_max_link_updates", 2.5)])
def test_bad_parameters_name_the_key(key, value):
    with pytest.raises(ParameterError, match=key):
        params_from_mapping(ExperienceMapParams, {key: value}, "cfg.toml [experience_map]")


def test_unknown_key_and_bad_inputs():
    with pytest.raises(ParameterError, match="s_maxx"):
        ExperienceMapParams.from_mapping({"s_maxx": 1.0}, "cfg.toml")
    em = ExperienceMap((10, 10, 10, 36))
    for args in [([0, 0], 0.0, [0, 0, 0, 0], 0), ([0, 0, 0], 0.0, [0, 0, 0], 0),
                 ([0, 0, math.nan], 0.0, [0, 0, 0, 0], 0), ([0, 0, 0], 0.0, [0, 0, 0, 0], -1)]:
        with pytest.raises(MemslamError) as info:
            em.update(*args)
        assert "\n" not in str(info.value)
    with pytest.raises(ParameterError, match="grid_shape_cells"):
        ExperienceMap((10, 0, 10))


def test_params_round_trip_through_toml(tmp_path):
    from hwsim import load_params, save_params

    p = ExperienceMapParams(mu_p=0.5, s_max=2.0, relaxation_loops=7, normalise_by_links=False)
    assert load_params(ExperienceMapParams, save_params(p, tmp_path / "c.toml", "experience_map"),
                       "experience_map") == p


def test_literal_eq31_also_relaxes_with_a_small_rate():
    # eq. (31) without the division by the links: stable for alpha * 2 * max links < 2,
    # here at most 3 links per experience, so alpha = 0.2 is safe (the 12 m gate as above)
    gate = 12.0
    raw, truth = _fly_square(ExperienceMapParams(relaxation_loops=0, max_match_distance_m=gate))
    lit, _ = _fly_square(ExperienceMapParams(normalise_by_links=False, correction_rate=0.2, max_match_distance_m=gate),
                         extra_loops=3000)
    assert _rmse(lit, truth) < 0.5 * _rmse(raw, truth)


def test_default_match_needs_the_same_view_and_packets_within_two_cells():
    # mu_p = 0.5, s_max = 1: the packets may be up to 2 cells apart (drift without view
    # injection); a different view never matches
    p = ExperienceMapParams(min_loop_length_m=0.0, max_match_distance_m=math.inf)
    assert p.mu_p * 2.0 == pytest.approx(p.s_max)
    for offset, view, matches in [(1.9, 0, True), (2.1, 0, False), (0.0, 5, False)]:
        em = ExperienceMap((100, 100, 10, 36), p)
        em.update([0, 0, 0], 0.0, [0, 0, 0, 0], 0)
        em.update([5, 0, 0], 0.0, [5, 0, 0, 0], 1)
        em.update([0, 5, 0], 0.0, [5, 5, 0, 0], 2)
        r = em.update([-5 + offset, -5, 0], 0.0, [offset, 0, 0, 0], view)
        assert (r.experience_id == 0 and r.loop_closure) == matches, (offset, view)
        assert r.created == (not matches)


# --------------------------------------------------------------------------------------
# what a loop closure corrects: heading, position, height

#: the square's odometry (turns 5 % too far) comes home more than the default 2 m match gate
#: from the start; the closure tests open the gate (it is tested on its own below)
WIDE_GATE_M = 12.0


def _square_to_closure(params, heading_axis=None, heading_free=False, yaw_bias=0.05, dz_per_step=0.02):
    """A 10 m square (1 m steps, left turns on the spot) back to the start facing the start's
    way, with odometry that turns 5 % too far and climbs 2 cm a step (the truth stays at
    z = 0). Idealised packets (the true pose in cells) and one view per pose. Runs up to the
    closing frame, integrates it and stops before its match.

    Returns the map, the closing frame's (centroid, view), and the true (position, yaw) of
    each experience in order of creation.
    """
    em = ExperienceMap((100, 100, 10, 36), params, heading_axis=heading_axis)
    pos, yaw, places, truth = np.zeros(3), 0.0, {}, []

    def observe():
        key = (round(pos[0], 3) + 0.0, round(pos[1], 3) + 0.0, round(float(wrap_angle_rad(yaw)), 3) + 0.0)
        pc = np.array([pos[0] % 100, pos[1] % 100, 0.0, (yaw / (2 * math.pi) * 36) % 36])
        return pc, places.setdefault(key, len(places))

    def record(r):
        if r.created:
            truth.append((pos.copy(), float(wrap_angle_rad(yaw))))

    record(em.update([0.0, 0.0, 0.0], 0.0, *observe(), heading_free=heading_free))
    steps = ([(1.0, 0.0)] * 10 + [(0.0, math.pi / 2)]) * 4
    for d_m, dyaw in steps[:-1]:
        yaw += dyaw
        pos = pos + np.array([math.cos(yaw) * d_m, math.sin(yaw) * d_m, 0.0])
        r = em.update([d_m, 0.0, dz_per_step * d_m], dyaw * (1 + yaw_bias), *observe(), heading_free=heading_free)
        assert not r.loop_closure
        record(r)
    d_m, dyaw = steps[-1]        # the last turn, on the spot at the start: facing the start's way
    yaw += dyaw
    em.integrate([0.0, 0.0, 0.0], dyaw * (1 + yaw_bias))
    pc, view = observe()
    assert view == 0             # the start's view again
    return em, (pc, view), truth


def _true_arrays(truth):
    return np.array([p for p, _ in truth]), np.array([y for _, y in truth])


def test_closure_snaps_heading_and_position_and_keeps_the_height():
    # an ordinary (heading-carrying) view: the closure takes the heading and x, y of the
    # matched experience, and keeps the estimate's height, which the views cannot see
    bias = 0.05
    em, (pc, view), _ = _square_to_closure(ExperienceMapParams(max_match_distance_m=WIDE_GATE_M))
    here, here_yaw = em.current_pose()
    # the odometry's error before: 5 % of 2 pi of heading, 40 steps x 2 cm of height
    assert wrap_angle_rad(here_yaw) == pytest.approx(bias * 2 * math.pi, abs=1e-9)
    assert here[2] == pytest.approx(0.8, abs=1e-12)
    assert np.linalg.norm(here[:2]) > 1.0
    z_before = em.positions_xyz_m[:, 2]
    xy_before = em.positions_xyz_m[:, :2]
    r = em.match(pc, view)
    assert r.loop_closure and r.experience_id == 0
    xyz, yaw = em.current_pose()
    # the anchored launch experience (0, 0, 0) at yaw 0 is where the truth is: rounding only
    assert abs(float(wrap_angle_rad(yaw))) <= 1e-12
    np.testing.assert_allclose(xyz[:2], [0.0, 0.0], atol=1e-12)
    assert xyz[2] == here[2]                          # the height is kept, not snapped to 0
    links = em.links
    assert (links["from_id"][-1], links["to_id"][-1]) == (em.n_experiences - 1, 0)
    # the closing link carries the map's height difference, so relaxation (20 loops per
    # update, and 2000 more) moves x and y but no height: every z residual is rounding
    assert links["delta_xyz_m"][-1, 2] == pytest.approx(z_before[0] - z_before[-1], abs=1e-12)
    em.relax(2000)
    np.testing.assert_allclose(em.positions_xyz_m[:, 2], z_before, rtol=0, atol=1e-9)
    assert np.abs(em.positions_xyz_m[:, :2] - xy_before).max() > 0.5
    # ablation: the same flight without a closure (the loop shorter than the gate) keeps the
    # odometry's heading and position
    em2, (pc2, view2), _ = _square_to_closure(ExperienceMapParams(min_loop_length_m=1000.0, max_match_distance_m=WIDE_GATE_M))
    r2 = em2.match(pc2, view2)
    assert r2.experience_id == 0 and not r2.loop_closure
    xyz2, yaw2 = em2.current_pose()
    assert wrap_angle_rad(yaw2) == pytest.approx(bias * 2 * math.pi, abs=1e-9)
    np.testing.assert_allclose(xyz2, here, atol=1e-9)


@pytest.mark.parametrize("measured", [True, False])
def test_heading_free_closure_corrects_the_heading_by_the_view_offset(measured):
    # a heading-invariant (down) view: the closure leaves the heading axis out of the match
    # and corrects the estimate's heading by the offset the view measured (here the true
    # error, est - true, relative to the launch template's zero error). The link then
    # carries that drift, and relaxation turns the map's headings towards the truth.
    # Ablation: no measured offset (0) keeps the odometry's heading, and the link agrees
    # with the map's headings, so relaxation turns none of them.
    bias = 0.05
    em, (pc, view), truth = _square_to_closure(ExperienceMapParams(max_match_distance_m=WIDE_GATE_M), heading_axis=3, heading_free=True, dz_per_step=0.0)
    _, here_yaw = em.current_pose()
    error = float(wrap_angle_rad(here_yaw))           # the truth faces yaw 0 (2 pi)
    assert error == pytest.approx(bias * 2 * math.pi, abs=1e-9)
    _, true_yaw = _true_arrays(truth)
    map_error_before = np.abs(wrap_angle_rad(em.yaw_rad - true_yaw))
    r = em.match(pc, view, heading_free=True, heading_offset_rad=error if measured else 0.0)
    assert r.loop_closure and r.experience_id == 0
    _, yaw = em.current_pose()
    expect = 0.0 if measured else error
    assert float(wrap_angle_rad(yaw - expect)) == pytest.approx(0.0, abs=1e-9)
    em.relax(2000)
    map_error_after = np.abs(wrap_angle_rad(em.yaw_rad - true_yaw))
    if measured:
        # the drift grew along the loop (up to 5 % of 270 degrees): spread back over it
        assert map_error_before.max() > 0.2
        assert map_error_after.mean() < 0.5 * map_error_before.mean()
    else:
        # every yaw residual is rounding: 2000 loops move the headings by ~1e-13 at most
        np.testing.assert_allclose(map_error_after, map_error_before, rtol=0, atol=1e-9)


# --------------------------------------------------------------------------------------
# relaxation: eq. (31) literally against the division by the links

def _clover(params):
    """Three 15 m triangular loops (1 m steps, sideways moves, yaw 0 throughout) through a
    hub at (0, 0), after a 2 m approach from (0, -2) where the map is anchored. The odometry
    drifts by (3, 1) cm a step (a scale error alone would not do: a scaled loop still
    closes), so each return to the hub closes an inconsistent loop; the hub gets 7 links
    (1 in, and out and back per loop). Idealised packets and one view per place."""
    em = ExperienceMap((100, 100, 10, 36), params, start_xyz_m=(0.0, -2.0, 0.0))
    pos, places = np.array([0.0, -2.0, 0.0]), {}

    def step_to(target):
        nonlocal pos
        d = np.asarray(target, float) - pos
        pos = np.asarray(target, float)
        key = (round(pos[0], 3) + 0.0, round(pos[1], 3) + 0.0)
        return em.update(d + [0.03, 0.01, 0.0], 0.0, [pos[0] % 100, pos[1] % 100, 0.0, 0.0], places.setdefault(key, len(places)))

    step_to([0.0, -2.0, 0.0])
    step_to([0.0, -1.0, 0.0])
    step_to([0.0, 0.0, 0.0])
    closures = 0
    for theta in np.radians([90.0, 210.0, 330.0]):
        a = 5 * np.array([math.cos(theta - math.pi / 6), math.sin(theta - math.pi / 6), 0.0])
        b = 5 * np.array([math.cos(theta + math.pi / 6), math.sin(theta + math.pi / 6), 0.0])
        for start, end in ((np.zeros(3), a), (a, b), (b, np.zeros(3))):
            for k in range(1, 6):
                closures += step_to(start + (end - start) * k / 5).loop_closure
    assert closures == 3 and em.loop_closures == 3
    return em


def _link_energy(em):
    """E = sum over links of |p_to - (p_from + R(yaw_from) dp)|^2 (eq. 31's residuals)."""
    links, xyz, yaw = em.links, em.positions_xyz_m, em.yaw_rad
    a, b, d = links["from_id"], links["to_id"], links["delta_xyz_m"]
    c, s = np.cos(yaw[a]), np.sin(yaw[a])
    pred = xyz[a] + np.stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1], d[:, 2]], axis=1)
    return float(np.sum((xyz[b] - pred) ** 2))


def _linear_relaxation(em):
    """The relaxation of positions as the linear map it is when every yaw is 0: with the
    anchor (experience 0) fixed, e <- (I - G L) e for the deviation e of the free
    experiences from the least-squares map, L the graph Laplacian of the free experiences.
    Returns L, the degrees of the free experiences, the least-squares minimum E* and e."""
    links, xyz = em.links, em.positions_xyz_m
    a, b, d = links["from_id"], links["to_id"], links["delta_xyz_m"]
    n, m = em.n_experiences, a.size
    inc = np.zeros((m, n))
    inc[np.arange(m), a] -= 1.0
    inc[np.arange(m), b] += 1.0
    free = inc[:, 1:]
    rhs = d - inc[:, :1] * xyz[0]                        # free @ x_free ~ rhs, per axis
    x_star = np.linalg.lstsq(free, rhs, rcond=None)[0]
    e_star = float(np.sum((free @ x_star - rhs) ** 2))
    lap = free.T @ free
    return lap, np.diag(lap).copy(), e_star, xyz[1:] - x_star


def test_relaxation_divided_by_the_links_is_stable_where_literal_eq31_oscillates():
    # the docstring's claim: the simultaneous eq. (31) is gradient descent with step alpha,
    # which diverges, oscillating, for alpha lambda_max(L) > 2; divided by the links the
    # step's eigenvalues alpha mu (mu of D^-1/2 L D^-1/2, in (0, 2]) stay below 2 for
    # alpha < 1. At the default alpha = 0.5 the hub's 7 links put lambda_max above 7
    alpha = ExperienceMapParams().correction_rate
    ems = {norm: _clover(ExperienceMapParams(relaxation_loops=0, normalise_by_links=norm)) for norm in (True, False)}
    np.testing.assert_array_equal(ems[True].positions_xyz_m, ems[False].positions_xyz_m)   # same flight
    assert np.all(ems[True].yaw_rad == 0.0)            # the relaxation is exactly linear
    lap, deg, e_star, dev = _linear_relaxation(ems[True])
    assert deg.max() == 7
    lam, vec = np.linalg.eigh(lap)
    mu = np.linalg.eigvalsh(lap / np.sqrt(np.outer(deg, deg)))
    assert alpha * lam.max() > 2 and alpha * mu.max() < 2 and mu.min() > 0
    energy0 = _link_energy(ems[True])
    # E = E* + e^T L e; a mode of eigenvalue lambda is multiplied by (1 - alpha lambda) per
    # loop. Rounding: E is a sum of ~60 squares of O(0.1) m, 1e-12 relative
    assert energy0 == pytest.approx(e_star + float(np.sum(dev * (lap @ dev))), rel=1e-12)
    loops = 25
    # literal: the unstable modes (|1 - alpha lambda| > 1) grow at least by the least of
    # their factors q, and change sign every loop (1 - alpha lambda < -1)
    unstable = np.abs(1 - alpha * lam) > 1
    coef = vec.T @ dev                                   # (modes, 3)
    e_unstable = float(np.sum(lam[unstable, None] * coef[unstable] ** 2))
    q = np.abs(1 - alpha * lam[unstable]).min()
    assert np.all(1 - alpha * lam[unstable] < -1) and e_unstable > 0
    literal, hub = ems[False], 2                         # experience 2 is the hub
    signs = []
    for k in range(1, loops + 1):
        literal.relax(1)
        assert _link_energy(literal) >= (e_star + e_unstable * q ** (2 * k)) * (1 - 1e-9), k
        dominant = vec[:, -1] @ (literal.positions_xyz_m[1:] - (ems[True].positions_xyz_m[1:] - dev))
        signs.append(np.sign(dominant[0]))
    assert all(s1 == -s0 for s0, s1 in zip(signs, signs[1:]))
    assert int(np.argmax(np.abs(vec[:, -1]))) == hub - 1  # the fastest-diverging mode is the hub's
    # divided by the links: E never rises (each mode's energy shrinks by (1 - alpha mu)^2)
    # and falls at least as rho^2k towards E*, rho = max |1 - alpha mu| < 1
    normalised = ems[True]
    rho = np.abs(1 - alpha * mu).max()
    last = energy0
    for k in range(1, loops + 1):
        normalised.relax(1)
        energy = _link_energy(normalised)
        assert energy <= last * (1 + 1e-12)
        assert energy - e_star <= (energy0 - e_star) * rho ** (2 * k) * (1 + 1e-9) + 1e-12
        last = energy
    # and on to the least-squares map: after 2000 more loops within rho^4050 (1e-4 here) of
    # the initial excess (its slowest mode, mu = 0.0045, sets rho)
    normalised.relax(2000)
    excess = _link_energy(normalised) - e_star
    assert 0.0 <= excess + 1e-12 and excess <= (energy0 - e_star) * rho ** (2 * (loops + 2000)) * (1 + 1e-9) + 1e-12


# --------------------------------------------------------------------------------------
# the two guards the paper does not have, each ablated

def _square_off_by_two_metres(params):
    """A 4 m square (1 m sideways steps, yaw 0) back to the start, the odometry reading the
    first side 50 % long: at the start again the estimate is exactly 2 m east of the launch
    experience after 18 m of odometric path (float sums of 1.5 and 1.0: exact)."""
    em = ExperienceMap((100, 100, 10, 36), params)
    em.update([0.0, 0.0, 0.0], 0.0, [0.0, 0.0, 0.0, 0.0], 0)
    pos, view = np.zeros(2), 0
    for direction, scale in (((1, 0), 1.5), ((0, 1), 1.0), ((-1, 0), 1.0), ((0, -1), 1.0)):
        for _ in range(4):
            pos = pos + direction
            view = 0 if not pos.any() else view + 1
            r = em.update([direction[0] * scale, direction[1] * scale, 0.0], 0.0, [pos[0] % 100, pos[1] % 100, 0, 0],
                          view)
    return em, r


@pytest.mark.parametrize("max_match_distance_m, closes", [(1.9, False), (2.1, True), (math.inf, True)])
def test_max_match_distance_gates_the_closure(max_match_distance_m, closes):
    # view and packet match the launch experience exactly (score 0); only its distance to
    # the estimate, 2 m, decides whether it is a candidate
    em, r = _square_off_by_two_metres(ExperienceMapParams(max_match_distance_m=max_match_distance_m))
    assert r.loop_closure is closes and em.loop_closures == int(closes)
    if closes:
        assert r.experience_id == 0 and r.score == 0.0
    else:   # the launch experience is no candidate; the nearer ones hold other views
        assert r.created and r.score >= em.params.s_max


@pytest.mark.parametrize("min_loop_length_m, closes", [(18.5, False), (17.5, True), (0.0, True)])
def test_min_loop_length_gates_the_closure(min_loop_length_m, closes):
    # the match is made either way (score 0, within the distance gate); whether it closes a
    # loop depends on the 18 m flown since the launch experience
    em, r = _square_off_by_two_metres(ExperienceMapParams(min_loop_length_m=min_loop_length_m))
    assert r.experience_id == 0 and not r.created
    assert r.loop_closure is closes and em.loop_closures == int(closes)
    xyz, _ = em.current_pose()
    # a closure snaps onto the launch experience; a match without one keeps the odometry
    np.testing.assert_allclose(xyz, [0.0, 0.0, 0.0] if closes else [2.0, 0.0, 0.0], atol=1e-12)


def _laps(em, n_laps=6, seed=0, origin=(0.0, 0.0), side_m=(12.0, 6.0), step_m=0.25, scale=1.03, yaw_bias=0.02,
          heading_free=False):
    """Laps of a rectangle with biased, noisy odometry; the centroid is the true pose in cells
    (1 m per cell) plus noise, the view the true place on a 1 m grid: revisits match, closures
    relax the map. Yields each update's outcome and the map's candidates of that frame."""
    rng = np.random.default_rng(seed)
    pos, yaw = np.array([origin[0], origin[1], 5.0]), 0.0
    legs = [(side_m[0], 0.0), (side_m[1], math.pi / 2), (side_m[0], math.pi), (side_m[1], -math.pi / 2)]
    steps = []
    for _ in range(n_laps):
        for length, heading in legs:
            steps.append((0.0, float(wrap_angle_rad(heading - yaw)) if not steps else math.pi / 2))
            steps += [(step_m, 0.0)] * int(length / step_m)
            yaw = heading
    pos, yaw = np.array([origin[0], origin[1], 5.0]), 0.0
    for d_m, dyaw in steps:
        yaw += dyaw
        pos = pos + np.array([math.cos(yaw) * d_m, math.sin(yaw) * d_m, 0.0])
        pc = np.array([pos[0] % 30, pos[1] % 30, pos[2] % 30, (yaw / (2 * math.pi) * 36) % 36])
        pc[:3] = (pc[:3] + rng.normal(0.0, 0.2, 3)) % 30
        view = int(np.floor(pos[0] + 500)) * 1000 + int(np.floor(pos[1] + 500))
        odo = np.array([d_m * scale, rng.normal(0.0, 0.01), rng.normal(0.0, 0.01)])
        offset = float(rng.normal(0.0, 0.01)) if heading_free else 0.0
        em.integrate(odo, dyaw * (1 + yaw_bias) + rng.normal(0.0, 0.002))
        yield em.match(pc, view, heading_free=heading_free, heading_offset_rad=offset)
        if heading_free and rng.random() < 0.3:
            em.correct_heading(offset, 0.3)


@pytest.mark.parametrize("gate,heading_free", [(2.0, False), (2.0, True), (0.6, False), (5.0, True)])
def test_indexed_search_gives_the_map_of_the_plain_search(gate, heading_free):
    """The grid index (slam.experience_map._GridIndex) against the distance to every
    experience, on laps whose closures relax the map (and, with a narrow gate, move
    experiences past half a cell, so the index bins them again): the same candidates every
    frame, hence the same outcomes, positions, headings and links, bit for bit."""
    params = ExperienceMapParams(max_match_distance_m=gate)
    maps = [ExperienceMap(GRID, params, heading_axis=3, spatial_index=s) for s in (True, False)]
    runs = [_laps(m, heading_free=heading_free) for m in maps]
    examined = []
    for a, b in zip(*runs):
        assert a == b
        assert maps[0].last_scored == maps[1].last_scored
        examined.append((maps[0].last_examined, maps[1].last_examined))
    for name in ("positions_xyz_m", "yaw_rad", "view_ids", "pose_cell_centroids"):
        assert np.array_equal(getattr(maps[0], name), getattr(maps[1], name)), name
    for name, v in maps[0].links.items():
        assert np.array_equal(v, maps[1].links[name]), name
    assert maps[0].loop_closures == maps[1].loop_closures > 5
    assert np.array_equal(maps[0].current_pose()[0], maps[1].current_pose()[0])
    idx, plain = np.array(examined).T
    assert idx.max() < plain[-1] and plain[-1] == maps[1].n_experiences
    if gate == 0.6:
        assert maps[0].index_rebins > 0


def test_search_work_does_not_grow_with_the_experiences_elsewhere():
    """Acceptance of issue 12 for the map: the drone works in one area (laps of a 12 m x 6 m
    rectangle, closures included) while the map holds 0, 2,000 or 10,000 experiences made
    elsewhere (a straight flight 200-250 m away): with the index, each frame measures and
    scores the same experiences whatever the map's size; the plain search measures all of
    them. Relaxation is off, so that the area's map is the same whatever lies elsewhere (a
    closure's correction would also spread along the far flight)."""
    params = ExperienceMapParams(relaxation_loops=0)
    per_frame = {}
    for n_far in (0, 2000, 10000):
        for indexed in (True, False):
            em = ExperienceMap(GRID, params, start_xyz_m=(200.0 if n_far else 0.0, 0.0, 0.0), heading_axis=3,
                               spatial_index=indexed)
            for k in range(n_far):   # a new view each frame: a new experience each frame
                em.integrate([0.025 if k else 0.0, 0.0, 0.0], 0.0)
                em.match(np.array([k % 30, 0.0, 0.0, 0.0]), 10**7 + k)
            assert em.n_experiences == n_far
            if n_far:
                em.integrate([-em.current_pose()[0][0], 0.0, 0.0], 0.0)   # fly home
            work = [(em.last_examined, em.last_scored, u.loop_closure)
                    for u in _laps(em, n_laps=3, scale=1.005, yaw_bias=0.005)]
            per_frame[n_far, indexed] = np.array(work)
    base = per_frame[0, True]
    assert base[:, 0].max() < 100 and base[:, 2].sum() >= 1 and np.count_nonzero(base[:, 1]) > 200
    for n_far in (2000, 10000):
        assert np.array_equal(per_frame[n_far, True], base)        # the same work, frame for frame
        np.testing.assert_array_equal(per_frame[n_far, False][:, 1:], base[:, 1:])   # the same scored, closures
        assert per_frame[n_far, False][:, 0].min() >= n_far         # the plain search measures all


@pytest.mark.parametrize("normalise,anchor", [(True, True), (False, False), (True, False)])
def test_compiled_relaxation_equals_the_numpy_form(normalise, anchor, monkeypatch):
    """slam._relax_numba against slam.experience_map.relax_reference (eq. 31 in numpy): laps whose
    closures relax the map every frame, and 500 more iterations at the end: the same
    outcomes, positions and headings, bit for bit (the same operations in the same order);
    the literal eq. (31) (not normalised) with a small rate, which it needs to stay stable."""
    params = ExperienceMapParams(normalise_by_links=normalise, anchor_first_experience=anchor,
                                 correction_rate=0.5 if normalise else 0.05)
    compiled = ExperienceMap(GRID, params, heading_axis=3)
    reference = ExperienceMap(GRID, params, heading_axis=3)
    plain_relax = ExperienceMap.relax
    monkeypatch.setattr(reference, "relax", lambda loops: plain_relax(reference, loops, reference=True))
    for a, b in zip(_laps(compiled, heading_free=True), _laps(reference, heading_free=True)):
        assert a == b
    assert compiled.loop_closures > 5
    compiled.relax(500)
    plain_relax(reference, 500, reference=True)
    assert np.array_equal(compiled.positions_xyz_m, reference.positions_xyz_m)
    assert np.array_equal(compiled.yaw_rad, reference.yaw_rad)


def test_compiled_wrap_equals_wrap_angle_rad():
    """slam._relax_numba.wrap_angle skips the remainder where x + pi is in [0, 2 pi): the same
    angles as slam.geometry.wrap_angle_rad, bit for bit, at the ends of the range and beyond."""
    import numba as nb

    from slam._relax_numba import wrap_angle

    @nb.njit
    def wrap_all(x):
        out = np.empty_like(x)
        for i in range(x.size):
            out[i] = wrap_angle(x[i])
        return out

    pi = math.pi
    edges = [pi, -pi, np.nextafter(pi, 0), np.nextafter(-pi, 0), np.nextafter(pi, 4), np.nextafter(-pi, -4),
             3 * pi, -3 * pi, 0.0, -0.0, 1e-300, -1e-300, 2 * pi, -2 * pi, 1e6, -1e6]
    x = np.concatenate([edges, np.random.default_rng(5).uniform(-50, 50, 100_000),
                        np.random.default_rng(6).normal(0.0, 1e-3, 10_000)])
    assert np.array_equal(wrap_all(x), wrap_angle_rad(x))
    assert np.array_equal(np.signbit(wrap_all(x)), np.signbit(wrap_angle_rad(x)))


def _three_places():
    """Experiences 0, 1, 2 made with views 0, 1, 2 at P = 0, 3, 6 cells along x' (and the
    map 0, 3, 6 m along x); the paper's rule for loops (min_loop_length_m = 0)."""
    em = ExperienceMap((24, 24, 24, 36), ExperienceMapParams(min_loop_length_m=0.0))
    em.update([0, 0, 0], 0.0, [0, 0, 0, 0], 0)
    em.update([3, 0, 0], 0.0, [3, 0, 0, 0], 1)
    em.update([3, 0, 0], 0.0, [6, 0, 0, 0], 2)
    return em


def test_a_frame_that_matches_several_views_matches_an_experience_of_any():
    """A view in a world of look-alikes matches several templates (ViewResult.matches):
    |V_i - V_j| is 0 for an experience of any of them (docs/design.md#look-alike-views).
    Ablation: the best template alone (here view 5, no experience) makes a new experience."""
    em = _three_places()
    em.integrate([-2.8, 0, 0], 0.0)          # flown back to experience 1's place
    r = em.match([3.2, 0, 0, 0], [5, 1])     # its P, its view among the matches
    assert (r.experience_id, r.created) == (1, False)
    em = _three_places()
    em.integrate([-2.8, 0, 0], 0.0)
    r = em.match([3.2, 0, 0, 0], 5)
    assert r.created and em.n_experiences == 4


def test_graded_view_distance_picks_the_experience_seen_best():
    """With view_distance, eq. (28)'s view term is graded: of two experiences at the same P,
    the one whose template the frame differs from least wins; a distance that, with the
    packets' distance, reaches s_max matches none."""
    for dist, expected in (([0.1, 0.8], 1), ([0.8, 0.1], 0)):
        em = ExperienceMap((24, 24, 24, 36), ExperienceMapParams(min_loop_length_m=0.0, max_match_distance_m=5.0))
        em.update([0, 0, 0], 0.0, [0, 0, 0, 0], 0)
        em.update([0.5, 0, 0], 0.0, [0.5, 0, 0, 0], 1)
        em.update([3, 0, 0], 0.0, [3.5, 0, 0, 0], 2)
        em.update([-3, 0, 0], 0.0, [0.5, 0, 0, 0], 9)    # a new view 9 back near both
        r = em.match([0.25, 0, 0, 0], [1, 0], view_distance=dist)
        assert (r.experience_id, r.created) == (expected, False), dist
    em = _three_places()
    em.integrate([-2.5, 0, 0], 0.0)
    r = em.match([3.5, 0, 0, 0], [1], view_distance=[0.9])   # S = 0.5 x 0.5 + 0.9 >= 1
    assert r.created


@pytest.mark.parametrize("kwargs", [dict(view_id=[]), dict(view_id=[1.5]), dict(view_id=[1, -1]),
                                    dict(view_id=True), dict(view_id=[1, 2], heading_offset_rad=[0.0]),
                                    dict(view_id=[1, 2], heading_offset_rad=[0.0, math.inf]),
                                    dict(view_id=1, heading_offset_rad=math.nan),
                                    dict(view_id=[1, 2], view_distance=[0.0, 1.5]),
                                    dict(view_id=[1, 2], view_distance=[0.0])])
def test_bad_view_sets_are_one_line_input_errors(kwargs):
    em = _three_places()
    with pytest.raises(MemslamError) as info:
        em.match([0, 0, 0, 0], **kwargs)
    assert "\n" not in str(info.value) and "experience map" in str(info.value)


def test_relaxation_runs_at_a_bounded_rate():
    """relaxation_max_link_updates (issue 12: relaxation at a bounded rate). Under the bound
    a frame runs relaxation_loops iterations over every link, exactly as an unbounded map
    (the same outcomes and map, bit for bit, on laps whose closures relax the map every
    frame). Below one iteration, a frame makes either no link update or one iteration over
    every link, every ceil(links / bound) frames, so the updates per frame average at most the
    bound; and because these are whole iterations of eq. (31), the bounded map after 2k
    frames is, bit for bit, the unbounded map after k iterations (every 2 frames one
    iteration): the same relaxation, spread over more frames, towards the same fixed point."""
    import copy

    under = ExperienceMap(GRID, ExperienceMapParams(), heading_axis=3)
    unbounded = ExperienceMap(GRID, ExperienceMapParams(relaxation_max_link_updates=10**12), heading_axis=3)
    work = []
    for a, b in zip(_laps(under), _laps(unbounded)):
        assert a == b
        work.append((under.last_link_updates, under.n_links, under.loop_closures))
    assert np.array_equal(under.positions_xyz_m, unbounded.positions_xyz_m)
    work = np.array(work)
    relaxed = work[:, 2] > 0
    assert np.array_equal(work[relaxed, 0], 20 * work[relaxed, 1])   # every link, 20 times, every frame

    budget = 10
    bounded = ExperienceMap(GRID, ExperienceMapParams(relaxation_max_link_updates=budget), heading_axis=3)
    updates, links = [], []
    for _ in _laps(bounded):
        updates.append(bounded.last_link_updates)
        links.append(bounded.n_links)
    updates, links = np.array(updates), np.array(links)
    assert links[-1] > 5 * budget and bounded.loop_closures >= 5
    assert set(np.unique(updates[links > budget])) <= {0} | set(links[links > budget].tolist())
    assert np.count_nonzero(updates[links > budget]) > 10         # it did relax, at its rate
    assert updates.sum() <= budget * updates.size                 # on average within the bound
    assert updates.max() <= links.max()                           # a frame: at most one iteration

    # the same iterations: from one map, 2k bounded frames (links <= 2 x bound) against k iterations
    fixed = ExperienceMap(GRID, ExperienceMapParams(relaxation_loops=0), heading_axis=3)
    for _ in _laps(fixed, n_laps=2):
        pass
    m, before = fixed.n_links, fixed.positions_xyz_m
    slow = copy.deepcopy(fixed)
    slow.params = ExperienceMapParams(relaxation_max_link_updates=(m + 1) // 2)   # every 2nd frame
    for _ in range(2 * 300):
        slow.relax_bounded(20)
    fixed.relax(300)
    assert np.max(np.abs(fixed.positions_xyz_m - before)) > 0.1   # the iterations moved the map
    assert np.array_equal(slow.positions_xyz_m, fixed.positions_xyz_m)
    assert np.array_equal(slow.yaw_rad, fixed.yaw_rad)
