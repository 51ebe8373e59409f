"""Local view cells (eq. 13): profiles, shifted matching, thresholds, activity, errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hwsim.support import MemslamError, ParameterError, params_from_mapping
from slam.errors import InputError
from slam.local_view import (LocalView, LocalViewParams, intensity_profile, match_profile, match_ring_patch,
                             ring_patch)
from slam.world import DOWN_CAMERA, WorldParams, make_world, render


def _scene(seed: int, h: int = 240, w: int = 320) -> np.ndarray:
    """A random skyline: columns of random heights and grey levels, smoothed a little."""
    rng = np.random.default_rng(seed)
    heights = np.repeat(rng.integers(20, h - 20, w // 8), 8)
    levels = np.repeat(rng.integers(30, 220, w // 8), 8)
    rows = np.arange(h)[:, None]
    return np.where(rows >= h - heights[None, :], levels[None, :], 230).astype(np.uint8)


def test_same_image_matches_its_template_exactly():
    lv = LocalView()
    first = lv.observe(_scene(0))
    again = lv.observe(_scene(0))
    assert first.is_new and first.template_id == 0
    assert (again.template_id, again.is_new, again.shift_px) == (0, False, 0)
    assert again.difference == 0.0   # identical input, identical arithmetic


@pytest.mark.parametrize("shift_image_px, shift_profile_px", [(16, 3), (-16, -3), (11, 2)])
def test_shifted_copy_matches_with_the_right_shift(shift_image_px, shift_profile_px):
    # 320 px onto 60 bins: every 3 bins is exactly 16 px, so 16 px is exactly 3 bins;
    # 11 px is 2.06 bins: the nearest whole shift, 2, must win
    img = _scene(1)
    shifted = np.roll(img, shift_image_px, axis=1)
    lv = LocalView()
    lv.observe(img)
    r = lv.observe(shifted)
    assert (r.template_id, r.is_new, r.shift_px) == (0, False, shift_profile_px)
    # the wrapped-around columns fall outside the overlap only in part: small, not zero
    assert r.difference < LocalViewParams().new_template_threshold


def test_different_image_creates_new_template_and_activity_decays():
    lv = LocalView(LocalViewParams(activity_decay=0.5))
    a, b = lv.observe(_scene(2)), lv.observe(_scene(3))
    assert b.is_new and b.template_id == 1 and b.difference > 0.05   # ~0.2 measured: unrelated skylines
    np.testing.assert_array_equal(b.activity, [0.5, 1.0])
    c = lv.observe(_scene(2))
    assert (c.template_id, c.is_new) == (0, False)
    np.testing.assert_array_equal(c.activity, [1.0, 0.5])   # one frame of decay 0.5
    assert lv.n_templates == 2 and lv.templates.shape == (2, 60)


def test_threshold_decides_between_match_and_new():
    lv = LocalView()
    base = _scene(4)
    lv.observe(base)
    # a faint change on a band of columns: measure its difference, then set the threshold
    # just above and just below it
    changed = base.copy()
    changed[:, 100:140] = np.clip(changed[:, 100:140].astype(int) + 40, 0, 255).astype(np.uint8)
    d = lv.observe(changed).difference
    for thr, expect_new in [(d * 1.01, False), (d * 0.99, True)]:
        lv = LocalView(LocalViewParams(new_template_threshold=thr))
        lv.observe(base)
        assert lv.observe(changed).is_new is expect_new


def test_brightness_change_is_normalised_away():
    img = _scene(5)
    darker = (img * 0.7).astype(np.uint8)
    # mean normalisation divides the global gain out; uint8 truncation leaves < 1 %
    np.testing.assert_allclose(intensity_profile(darker), intensity_profile(img), rtol=0.01)


def test_match_is_vectorised_over_templates_like_a_loop():
    rng = np.random.default_rng(7)
    templates = rng.uniform(0, 1, (50, 60))
    profile = rng.uniform(0, 1, 60)
    best, shift = match_profile(profile, templates, 4)
    for k in range(50):   # reference: the plain per-shift loop over the overlap
        f = []
        for s in range(-4, 5):
            cur = profile[max(s, 0): 60 + min(s, 0)]
            tpl = templates[k, max(-s, 0): 60 - max(s, 0)]
            f.append(np.mean(np.abs(cur - tpl)))
        assert best[k] == pytest.approx(min(f), rel=1e-12)   # same sums, summation order only
        assert shift[k] == np.argmin(f) - 4


def test_deterministic():
    frames = [_scene(s) for s in (0, 1, 0, 2, 1)]
    runs = []
    for _ in range(2):
        lv = LocalView()
        runs.append([lv.observe(f)[:4] for f in frames])
    assert runs[0] == runs[1]
    assert [r[0] for r in runs[0]] == [0, 1, 0, 2, 1]


@pytest.mark.parametrize("bad", [np.zeros((240, 320), np.float32), np.zeros((240, 320, 3), np.uint8),
                                 np.zeros((0, 320), np.uint8), np.zeros((240, 10), np.uint8), [[1, 2]]])
def test_bad_images_raise_one_line_input_error(bad):
    with pytest.raises(InputError) as info:
        LocalView().observe(bad)
    assert isinstance(info.value, MemslamError) and "\n" not in str(info.value)


@pytest.mark.parametrize("key, value", [("profile_width_px", 1), ("shift_range_px", 31), ("shift_range_px", 2.5),
                                        ("new_template_threshold", 0.0), ("activity_decay", 1.0),
                                        ("row_stop_frac", 1.5), ("profile_mean", float("inf")),
                                        ("camera", "side"), ("bearing_shift_range", 37), ("ring_count", 0),
                                        ("ring_radius_frac", 1.2), ("down_template_threshold", -1.0)])
def test_bad_parameters_name_the_key(key, value):
    with pytest.raises(ParameterError, match=key):
        params_from_mapping(LocalViewParams, {key: value}, "cfg.toml [local_view]")
    with pytest.raises(ParameterError, match="shift_rnage_px"):
        LocalViewParams.from_mapping({"shift_rnage_px": 3})


def test_t4_launch_area_at_the_end():
    """T4 flies a square back to launch. Report what the local view makes of the end.

    The drone leaves launch facing +x (yaw 0) and comes back on the last leg facing -y
    (yaw -pi/2), so the front camera sees a different quarter of the world: the end is
    not expected to match the launch templates, and we assert only what holds: the
    launch frames re-observed match template 0 exactly, and the hover at the end is one
    stable place.
    """
    from slam.datasets import simulate

    ds = simulate("T4", seed=0)
    lv = LocalView()
    res = [lv.observe(f.image) for f in ds]
    ids = np.array([r.template_id for r in res])
    created_at = np.flatnonzero([r.is_new for r in res])
    pos = ds.position_xyz_m
    launch = np.linalg.norm(pos - pos[0], axis=1) < 1.0
    leaves = int(np.argmax(~launch))                    # first frame more than 1 m from launch
    launch_templates = np.unique(ids[:leaves])
    end_ids = np.unique(ids[-20:])
    profiles_end = np.array([intensity_profile(f.image) for f in list(ds)[-20:]])
    best_vs_launch = min(float(match_profile(p, lv.templates[launch_templates], 4)[0].min()) for p in profiles_end)
    print(f"T4 seed 0: {len(ds)} frames, {lv.n_templates} templates; launch templates {launch_templates.tolist()}; "
          f"last 20 frames -> templates {end_ids.tolist()} created at frames {created_at[end_ids].tolist()} "
          f"(ground truth {np.round(pos[created_at[end_ids]], 1).tolist()}, yaw "
          f"{np.round(ds.yaw_rad[created_at[end_ids]], 2).tolist()} rad vs {ds.yaw_rad[0]:.2f} at launch); "
          f"best difference of the end frames to the launch templates {best_vs_launch:.4f} "
          f"(threshold {lv.params.new_template_threshold})")
    assert lv.observe(ds[0].image)[:3] == (0, False, 0.0)
    assert end_ids.size == 1    # the hover at the end is recognised as one place
    assert np.all(np.linalg.norm(pos[created_at[end_ids]][:, :2] - pos[0, :2], axis=1) < 1.0)


def test_params_round_trip_through_toml(tmp_path):
    from hwsim import load_params, save_params

    p = LocalViewParams(profile_width_px=80, shift_range_px=6, new_template_threshold=0.02, activity_decay=0.9)
    assert load_params(LocalViewParams, save_params(p, tmp_path / "c.toml", "local_view"), "local_view") == p


# --------------------------------------------------------------------------------------
# down-camera ring templates

@pytest.fixture(scope="module")
def ground():
    """The default (repetitive) world of seed 0, and a down-camera view of it at 4 m."""
    world = make_world(WorldParams(), seed=0)
    return world, lambda x, y, yaw: render(world, DOWN_CAMERA, (x, y, 4.0), yaw)


def test_ring_patch_is_the_same_whichever_way_the_drone_faces(ground):
    _, view = ground
    p = LocalViewParams()
    ref = ring_patch(view(1.0, 2.0, 0.0), 0.0, 4.0, DOWN_CAMERA, p)
    assert ref.shape == (p.ring_count, p.bearing_count)
    assert ref.mean() == pytest.approx(p.profile_mean)
    for yaw in (math.pi / 2, -2.1, math.pi):
        turned = ring_patch(view(1.0, 2.0, yaw), yaw, 4.0, DOWN_CAMERA, p)
        d, s = match_ring_patch(turned, ref[None], p.bearing_shift_range)
        # nearest-pixel sampling of a rotated image: measured 0.003-0.006, well below the
        # threshold; the image itself is turned by yaw (an unturned patch is far off)
        unturned = ring_patch(view(1.0, 2.0, yaw), 0.0, 4.0, DOWN_CAMERA, p)
        d_un, _ = match_ring_patch(unturned, ref[None], p.bearing_shift_range)
        print(f"yaw {yaw:+.2f}: difference {d[0]:.4f} at shift {s[0]}; not turned {d_un[0]:.4f}")
        assert d[0] < 0.5 * p.down_template_threshold and s[0] == 0
        assert d_un[0] > p.down_template_threshold


def test_heading_error_is_absorbed_by_the_bearing_shift(ground):
    _, view = ground
    p = LocalViewParams()
    ref = ring_patch(view(1.0, 2.0, 0.0), 0.0, 4.0, DOWN_CAMERA, p)
    # the estimate's heading is 20 degrees short: the patch is the template turned by 4 bearings
    img = view(1.0, 2.0, 1.0)
    d, s = match_ring_patch(ring_patch(img, 1.0 - math.radians(20.0), 4.0, DOWN_CAMERA, p), ref[None], 6)
    assert s[0] == -4 and d[0] < 0.5 * p.down_template_threshold
    d0, _ = match_ring_patch(ring_patch(img, 1.0 - math.radians(20.0), 4.0, DOWN_CAMERA, p), ref[None], 0)
    assert d0[0] > p.down_template_threshold       # without the shifts it would not match


def test_down_templates_tell_places_a_metre_apart(ground):
    _, view = ground
    lv = LocalView(LocalViewParams(), DOWN_CAMERA)
    first = lv.observe_down(view(1.0, 2.0, 0.3), 0.3, 4.0)
    assert first.is_new and lv.heading_invariant
    again = lv.observe_down(view(1.0, 2.0, -1.2), -1.2, 4.0)
    assert (again.template_id, again.is_new) == (0, False)
    for dx, dy in [(1.0, 0.0), (0.0, -1.0), (1.5, 1.5), (-2.0, 0.5)]:
        r = lv.observe_down(view(1.0 + dx, 2.0 + dy, 0.0), 0.0, 4.0)
        print(f"moved ({dx}, {dy}) m: difference {r.difference:.4f}")
        assert r.is_new
    # the repetitive world's ground repeats every ground_tile_m: 4 m away looks the same
    tile = WorldParams().ground_tile_m
    alias = lv.observe_down(view(1.0 + tile, 2.0, 0.0), 0.0, 4.0)
    assert (alias.template_id, alias.is_new) == (0, False)


def test_down_view_refuses_front_frames_and_bad_estimates(ground):
    _, view = ground
    with pytest.raises(InputError, match="observe_down"):
        LocalView(LocalViewParams(), DOWN_CAMERA).observe(view(0.0, 0.0, 0.0))
    with pytest.raises(InputError, match="down_camera"):
        LocalView().observe_down(view(0.0, 0.0, 0.0), 0.0, 4.0)
    with pytest.raises(InputError, match="finite") as info:
        LocalView(LocalViewParams(), DOWN_CAMERA).observe_down(view(0.0, 0.0, 0.0), float("nan"), 4.0)
    assert "\n" not in str(info.value)


# --------------------------------------------------------------------------------------
# heading from the bearing shift of a familiar down view

BEARING_BIN = 2 * math.pi / LocalViewParams().bearing_count      # 5 degrees


def _turned_view(world, place, turn_rad, params=LocalViewParams(), height_m=4.0, learn_height_m=4.0):
    """Learn the template of ``place`` ((x, y, yaw)) with the right heading, then see it again
    with the drone turned by ``turn_rad`` while the estimate still says the old heading (the
    estimate is turn_rad short). Returns the second frame's ViewResult and the view."""
    x, y, yaw = place
    lv = LocalView(params, DOWN_CAMERA)
    first = lv.observe_down(render(world, DOWN_CAMERA, (x, y, learn_height_m), yaw), yaw, learn_height_m)
    assert first.is_new and first.template_id == 0
    image = render(world, DOWN_CAMERA, (x, y, height_m), yaw + turn_rad)
    return lv.observe_down(image, yaw, height_m), lv, image


@pytest.mark.parametrize("place", [(1.0, 2.0, 0.3), (-3.0, 5.5, -2.0)])
@pytest.mark.parametrize("turn_deg", [-26.0, -13.5, 0.0, 11.0, 21.5])
def test_bearing_shift_gives_the_heading_offset_of_a_turned_view(ground, place, turn_deg):
    # the heading offset is est - true = -turn. Bound: one bearing (5 degrees): the best
    # whole shift is within half a bearing of the turn (the difference is least where the
    # patch lines up), and refine_shift's apex moves at most half a bearing from it
    # (|m - p| <= max(m, p) - c). The turns stay within 0.3 bearings of a whole one: half
    # way between two the difference can exceed heading_max_difference, refusing the heading
    world, _ = ground
    view, _, _ = _turned_view(world, place, math.radians(turn_deg))
    assert (view.template_id, view.is_new, view.heading_measured) == (0, False, True)
    assert abs(view.heading_offset_rad + math.radians(turn_deg)) <= BEARING_BIN
    assert view.shift_px == round(-turn_deg / 5.0)
    # and the refinement moves from the whole shift towards the turn: the neighbour nearer
    # to it is the lower one (each turn here is at least 0.2 bearings off a whole one)
    whole, true = view.shift_px * BEARING_BIN, -math.radians(turn_deg)
    if turn_deg:
        assert (view.heading_offset_rad - whole) * (true - whole) > 0


def test_a_turn_beyond_the_shift_range_gives_no_heading(ground):
    # ablation of the shifts: with 2 bearings each way a 21.5 degree turn (4.3 bearings)
    # has its best shift at the end of the range, where the curve has no second side
    world, _ = ground
    place, turn = (1.0, 2.0, 0.3), math.radians(21.5)
    wide, _, _ = _turned_view(world, place, turn)
    assert wide.heading_measured
    narrow, _, _ = _turned_view(world, place, turn, LocalViewParams(bearing_shift_range=2))
    assert not narrow.heading_measured and narrow.heading_offset_rad == 0.0
    assert narrow.is_new or abs(narrow.shift_px) == 2


def _refused(view, measured):
    """The gate refused only the heading: the match itself stands."""
    assert (view.template_id, view.is_new) == (measured.template_id, measured.is_new) == (0, False)
    assert view.difference == measured.difference and view.shift_px == measured.shift_px
    assert not view.heading_measured and view.heading_offset_rad == 0.0


def test_heading_max_difference_refuses_a_poor_match(ground):
    world, _ = ground
    place, turn = (1.0, 2.0, 0.3), math.radians(21.5)
    measured, _, _ = _turned_view(world, place, turn)
    assert measured.heading_measured
    d = measured.difference
    assert 0 < d <= LocalViewParams().heading_max_difference
    ok, _, _ = _turned_view(world, place, turn, LocalViewParams(heading_max_difference=1.01 * d))
    no, _, _ = _turned_view(world, place, turn, LocalViewParams(heading_max_difference=0.99 * d))
    assert ok.heading_measured and ok.heading_offset_rad == measured.heading_offset_rad
    _refused(no, measured)


def test_heading_min_rise_refuses_a_flat_curve(ground):
    world, _ = ground
    place, turn = (1.0, 2.0, 0.3), math.radians(21.5)
    p = LocalViewParams()
    measured, lv, image = _turned_view(world, place, turn)
    assert measured.heading_measured
    # the rise of the curve one bearing either side of its best shift, over the difference
    patch = ring_patch(image, place[2], 4.0, DOWN_CAMERA, p)
    _, _, curves = match_ring_patch(patch, lv.templates.reshape(-1, p.ring_count, p.bearing_count),
                                    p.bearing_shift_range, with_curve=True)
    curve, b = curves[0], measured.shift_px + p.bearing_shift_range
    rise = (min(curve[b - 1], curve[b + 1]) - curve[b]) / measured.difference
    assert rise >= p.heading_min_rise
    ok, _, _ = _turned_view(world, place, turn, LocalViewParams(heading_min_rise=0.99 * rise))
    no, _, _ = _turned_view(world, place, turn, LocalViewParams(heading_min_rise=1.01 * rise))
    assert ok.heading_measured
    _refused(no, measured)


def test_heading_height_tolerance_refuses_a_template_seen_from_elsewhere(ground):
    # a patch spans a disc proportional to the height: seen 2.5 % higher than its template,
    # the view still matches, and gives a heading only if the tolerance admits 2.5 %
    world, _ = ground
    place, turn, h = (1.0, 2.0, 0.3), math.radians(10.0), 4.1
    ratio = abs(h / 4.0 - 1.0)
    measured, _, _ = _turned_view(world, place, turn, height_m=h)
    assert measured.heading_measured and ratio <= LocalViewParams().heading_height_tolerance
    ok, _, _ = _turned_view(world, place, turn, LocalViewParams(heading_height_tolerance=1.01 * ratio), height_m=h)
    no, _, _ = _turned_view(world, place, turn, LocalViewParams(heading_height_tolerance=0.99 * ratio), height_m=h)
    assert ok.heading_measured
    _refused(no, measured)


def test_pruned_down_match_equals_the_full_comparison(ground):
    """LocalView.match_down rules out the templates whose sorted-ring bound exceeds the best
    difference found: along a flight over the repetitive world (a look-alike place every
    4 m, so many templates are close), with exact copies of templates among them (ties: the
    lowest index wins in both), each frame's view (template, new or not, difference, shift,
    heading offset, the matches and their offsets) is that of the comparison of every
    template, and the ruled-out ones differ by more than the best (the bound holds). For
    the best alone (threshold 0) a quarter are ruled out here; with the matches (every
    template within the familiar threshold) nearly none in this world of look-alikes."""
    _, view = ground
    p = LocalViewParams()
    views = [LocalView(p, DOWN_CAMERA, prune=True), LocalView(p, DOWN_CAMERA, prune=False)]
    rng = np.random.default_rng(4)
    scored, total = 0, 0
    for k in range(160):
        x, y = 0.4 * k % 24.0, 1.7 * (k // 60) + rng.normal(0.0, 0.05)
        yaw = 0.3 * math.sin(0.05 * k) + rng.normal(0.0, 0.02)
        img = view(x, y, yaw)
        a, b = (v.observe_down(img, yaw + 0.01, 4.0) for v in views)
        assert a.template_id == b.template_id and a.is_new == b.is_new and a.shift_px == b.shift_px
        assert a.difference == b.difference and a.heading_offset_rad == b.heading_offset_rad
        assert a.heading_measured == b.heading_measured and np.array_equal(a.activity, b.activity)
        assert np.array_equal(a.matches, b.matches) and a.matches[0] == a.template_id
        assert np.array_equal(a.match_offsets_rad, b.match_offsets_rad, equal_nan=True)
        if k == 80:   # copies of the first templates: ties of every difference with them
            for v in views:
                for j in range(4):
                    v.add_template(v.templates[j].copy(), v.template_heights_m[j])
        if views[0].n_templates >= LocalView.PRUNE_MIN_TEMPLATES:
            patch = ring_patch(img, yaw + 0.01, 4.0, DOWN_CAMERA, p)
            d_full = views[1].match_down(patch)[0]
            for threshold in (0.0, p.down_template_threshold):
                d_pruned = views[0].match_down(patch, threshold)[0]
                kept = np.isfinite(d_pruned)
                assert np.array_equal(d_pruned[kept], d_full[kept])
                assert np.all(d_full[~kept] > max(d_full.min(), threshold))
            views[0].match_down(patch)
            scored += views[0].last_scored
            total += views[0].n_templates
    assert views[0].n_templates > 40 and scored < 0.8 * total   # measured: 74 %


def test_a_view_of_a_repetitive_world_matches_its_look_alikes(ground):
    """ViewResult.matches: over the repetitive world (a look-alike every 4 m) a familiar view
    matches every template within match_threshold_ratio x the threshold, best first, those
    within the threshold itself first (close_matches); their differences are eq. (13)'s
    (match_ring_patch of each against the frame) and each offset is the heading offset its
    own match gives (the best's is heading_offset_rad). Ablation: ratio 1 keeps only the
    close ones, and here every familiar view had more matches than close ones.""" 
    _, view = ground
    p = LocalViewParams()
    lv = LocalView(p, DOWN_CAMERA)
    strict = LocalView(LocalViewParams(match_threshold_ratio=1.0), DOWN_CAMERA)
    wider = familiar = 0
    # 200 places over two ground periods each way
    rng = np.random.default_rng(1)
    places = [tuple(rng.uniform(0.0, 8.0, 2)) for _ in range(200)]
    for k, (x, y) in enumerate(places):
        img = view(x, y, 0.0)
        v, w = lv.observe_down(img, 0.0, 4.0), strict.observe_down(img, 0.0, 4.0)
        assert v.template_id == w.template_id and v.is_new == w.is_new
        if v.is_new:
            assert v.matches.tolist() == [v.template_id] and v.close_matches == 1
            assert v.match_view_distances().tolist() == [0.0]
            continue
        assert v.matches[0] == v.template_id and 1 <= v.close_matches <= v.matches.size
        d = v.match_differences
        assert np.all(np.diff(d) >= 0) and np.all(d[: v.close_matches] <= p.down_template_threshold)
        assert np.all(d <= p.match_threshold_ratio * p.down_template_threshold)
        assert np.all(d[v.close_matches:] > p.down_template_threshold)
        assert v.match_limit == p.match_threshold_ratio * p.down_template_threshold
        assert np.array_equal(v.match_view_distances(), np.clip(d / v.match_limit, 0.0, 1.0))
        patch = ring_patch(img, 0.0, 4.0, DOWN_CAMERA, p)
        n = lv.n_templates
        ref = match_ring_patch(patch, lv.templates.reshape(n, p.ring_count, p.bearing_count), p.bearing_shift_range)[0]
        assert np.array_equal(d, ref[v.matches])
        assert np.array_equal(ref <= p.match_threshold_ratio * p.down_template_threshold,
                              np.isin(np.arange(n), v.matches))
        assert v.match_offsets_rad[0] == v.heading_offset_rad or not v.heading_measured
        assert np.array_equal(w.matches, v.matches[: v.close_matches])
        wider += v.matches.size > v.close_matches
        familiar += 1
    assert familiar > 20 and wider > 0.5 * familiar


def test_match_threshold_ratio_below_one_is_refused():
    with pytest.raises(ParameterError, match="match_threshold_ratio"):
        LocalViewParams(match_threshold_ratio=0.9)


def test_a_template_learnt_here_gives_way_for_the_heading(ground):
    """``learn_last`` (the loop's views of this place, docs/design.md#views-of-this-place):
    the frame's template is stored though it matched, keeps the offset measured against
    the template it matched, and afterwards gives way for the heading to a template learnt
    as new that measures one. A place is learnt
    facing east; the drone comes back turned 11 degrees with the estimate still east
    (offset -11 degrees, within a bearing, the bound of the turned-view test); that frame
    is learnt. Seen again the same way, the frame matches the learnt-here template best (the
    same image) and the first one too: its heading is measured against the first (-11
    degrees), while the learnt-here one alone would say 0 (the ablation, its own offset in
    ``match_offsets_rad``)."""
    world, _ = ground
    lv = LocalView(LocalViewParams(), DOWN_CAMERA)
    x, y, z = 1.0, 2.0, 4.0
    first = lv.observe_down(render(world, DOWN_CAMERA, (x, y, z), 0.0), 0.0, z)
    assert first.is_new and first.template_id == 0
    with pytest.raises(InputError, match="learn_last"):
        LocalView(LocalViewParams(), DOWN_CAMERA).learn_last(first)
    turned = render(world, DOWN_CAMERA, (x, y, z), math.radians(11.0))
    seen = lv.observe_down(turned, 0.0, z)
    assert (seen.template_id, seen.is_new, seen.heading_measured) == (0, False, True)
    assert abs(seen.heading_offset_rad + math.radians(11.0)) <= BEARING_BIN
    here = lv.learn_last(seen)
    assert (here.template_id, here.is_new, lv.n_templates) == (1, True, 2)
    assert list(here.matches) == [1] and here.heading_measured
    assert here.heading_offset_rad == seen.heading_offset_rad
    again = lv.observe_down(turned, 0.0, z)
    assert list(again.matches[:2]) == [1, 0] and again.difference == 0.0
    own = again.match_offsets_rad[0]
    assert abs(own) <= BEARING_BIN / 2   # the learnt-here template: its own patch, no turn
    assert again.heading_measured and again.heading_offset_rad == again.match_offsets_rad[1]
    assert abs(again.heading_offset_rad + math.radians(11.0)) <= BEARING_BIN


def test_a_template_learnt_here_measures_the_heading_where_no_other_does(ground):
    """The heading's reference of last resort (docs/design.md#views-of-this-place: through
    a hover the templates learnt as new that a frame matches may measure no heading). As
    in the test above, but the first template's height is recorded 2x (seen from
    elsewhere: ``heading_height_tolerance`` refuses its heading): the frame's heading then
    comes from the learnt-here template (its own patch: 0 within half a bearing). The
    ablation: without the learnt-here template the same frame measures no heading."""
    world, _ = ground
    x, y, z = 1.0, 2.0, 4.0
    turned = render(world, DOWN_CAMERA, (x, y, z), math.radians(11.0))
    views = {}
    for learn in (True, False):
        lv = LocalView(LocalViewParams(), DOWN_CAMERA)
        lv.observe_down(render(world, DOWN_CAMERA, (x, y, z), 0.0), 0.0, z)
        seen = lv.observe_down(turned, 0.0, z)
        assert seen.heading_measured and not seen.is_new
        if learn:
            lv.learn_last(seen)
        heights = lv.template_heights_m
        heights[0] = 2.0 * z   # the same templates, the first recorded as seen from 2x the height
        relearnt = LocalView(LocalViewParams(), DOWN_CAMERA)
        for template, height, as_new in zip(lv.templates, heights, lv.learnt_as_new):
            relearnt.add_template(template, height, learnt_as_new=as_new)
        assert np.array_equal(relearnt.learnt_as_new, [True, False] if learn else [True])
        views[learn] = relearnt.observe_down(turned, 0.0, z)
    again = views[True]
    assert list(again.matches[:2]) == [1, 0] and math.isnan(again.match_offsets_rad[1])
    assert again.heading_measured and again.heading_offset_rad == again.match_offsets_rad[0]
    assert abs(again.heading_offset_rad) <= BEARING_BIN / 2
    assert list(views[False].matches) == [0] and not views[False].heading_measured


def test_view_match_work_does_not_grow_over_one_area(ground):
    """Issue 12 for the view match: the templates compared per frame follow the ground seen,
    not the time spent over it. Six passes over the same 30 places (1 cm and 0.3 degrees of
    noise each pass): the templates are learnt in the first pass and then stop growing, and
    the last pass compares per frame at most what the second did. Ablation: over new ground
    (the same number of frames, a new place each) templates and work keep growing. (With
    3 cm of noise a patch is sampled at new pixels often enough to pass the threshold:
    30, 36, 41, ... 56 templates over ten passes, measured; new ground at the patch's
    resolution, learnt ever more slowly as the passes cover it.)"""
    _, view = ground
    rng = np.random.default_rng(5)
    places = [(0.55 * k % 6.0, 0.9 * (k // 11), 0.2 * k) for k in range(30)]
    lv = LocalView(LocalViewParams(), DOWN_CAMERA)
    templates, work = [], []
    for _ in range(6):
        for x, y, yaw in places:
            x, y, yaw = x + rng.normal(0.0, 0.01), y + rng.normal(0.0, 0.01), yaw + rng.normal(0.0, 0.006)
            lv.observe_down(view(x, y, yaw), yaw, 4.0)
            work.append(lv.last_scored)
        templates.append(lv.n_templates)
    work = np.array(work).reshape(6, len(places))
    assert templates[0] > 5 and templates[-1] == templates[0]      # learnt in the first pass only
    assert work[-1].max() <= work[1].max() and work[-1].sum() <= work[1].sum()
    new = LocalView(LocalViewParams(), DOWN_CAMERA)
    fresh = []
    for k in range(6 * len(places)):
        x, y = 2.3 * k % 40.0 + 100.0, 3.1 * (k // 17)
        new.observe_down(view(x, y, 0.0), 0.0, 4.0)
        fresh.append(new.last_scored)
    assert new.n_templates > 2 * templates[-1] and max(fresh) > work[-1].max()


def test_the_heading_measurement_noise_is_the_documented_one():
    """RatSlamParams.heading_view_sd_deg (0.17 degrees, R of slam.ratslam.heading_weight):
    a template learnt at a random place and heading at 5 m, seen again turned by up to a
    degree with the estimate up to a few cm off (as between two frames of a flight). The
    measured offsets' standard deviation about the true turn, over the views that measure
    one (about 60 of 150 here: the others are new or refused), is within 35 % of the
    documented value: the sample sd's relative standard error is 1 / sqrt(2 n), under 10 %,
    so 35 % is 3.5 of them. Their mean is within 3 standard errors of 0 (no bias), and each
    offset is measured against the template the view names (heading_template_id)."""
    from slam.ratslam import RatSlamParams

    world = make_world(WorldParams(), seed=0)
    rng = np.random.default_rng(11)
    errors = []
    for _ in range(150):
        x, y, yaw = rng.uniform(-20.0, 20.0), rng.uniform(-20.0, 20.0), rng.uniform(-math.pi, math.pi)
        lv = LocalView(LocalViewParams(), DOWN_CAMERA)
        first = lv.observe_down(render(world, DOWN_CAMERA, (x, y, 5.0), yaw), yaw, 5.0)
        turn = math.radians(rng.uniform(-1.0, 1.0))
        dx, dy = rng.normal(0.0, 0.05, 2)
        v = lv.observe_down(render(world, DOWN_CAMERA, (x + dx, y + dy, 5.0), yaw + turn), yaw, 5.0)
        if v.is_new or not v.heading_measured:
            assert v.heading_template_id == -1 or not v.is_new
            continue
        assert v.heading_template_id == first.template_id
        errors.append(math.degrees(v.heading_offset_rad + turn))
    e = np.array(errors)
    sd = RatSlamParams().heading_view_sd_deg
    assert e.size >= 40
    assert abs(e.std(ddof=1) / sd - 1.0) < 0.35
    assert abs(e.mean()) < 3.0 * e.std(ddof=1) / math.sqrt(e.size)


def test_add_template_refuses_a_template_of_another_size():
    """LocalView.add_template stores a template of the view's kind only (profile_width_px
    values, or ring_count x bearing_count for down views), finite, with its height."""
    lv = LocalView(LocalViewParams(), DOWN_CAMERA)
    p = lv.params
    assert lv.add_template(np.full(p.ring_count * p.bearing_count, 0.4), 3.0) == 0
    assert list(lv.template_heights_m) == [3.0] and list(lv.learnt_as_new) == [True]
    for bad in (np.zeros(5), np.full(p.ring_count * p.bearing_count, np.nan)):
        with pytest.raises(InputError, match="template"):
            lv.add_template(bad, 3.0)
    assert lv.n_templates == 1
