"""PC-MLIF pose-cell networks: the attractor holds, shifted delivery moves it at the
commanded speed, a view pulls it back, the pose is read from the spikes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hwsim import CrossbarConfig, NeuronParams
from hwsim.support import ParameterError
from slam.geometry import circular_centroid
from slam.pose_cells import PoseCellNetwork, PoseCellParams, router_shift, wraps_mean

ALT = NeuronParams(reset="alternating")


def make(shape=(24, 24, 24), centre=None, **kw) -> PoseCellNetwork:
    net = PoseCellNetwork(PoseCellParams(shape=shape, **kw), neuron=ALT)
    net.inject_packet(np.array(shape) // 2 if centre is None else centre, 2.0)
    return net


def frames(net: PoseCellNetwork, n_frames: int, v_m_s=(0.0, 0.0), heading_rad: float = 0.0, axis2_rate=0.0,
           injection=None, own_heading=False):
    """``n_frames`` frames of 100 steps (1 m cells: cells_per_m = dt); the frames' activity."""
    out = []
    for _ in range(n_frames):
        net.start_frame()
        if own_heading:
            net.run_steps(100, v_m_s, 1e-3, axis2_rate, heading_offset_rad=heading_rad, injection=injection)
        else:
            net.run_steps(100, v_m_s, 1e-3, axis2_rate, heading_rad=np.full(100, heading_rad), injection=injection)
        out.append(net.end_frame())
    return out


def torus_delta(a, b, shape):
    n = np.asarray(shape, dtype=np.float64)
    return (np.asarray(b) - np.asarray(a) + n / 2) % n - n / 2


@pytest.mark.parametrize("shape", [(24, 24, 24), (24, 24, 36)])
def test_packet_stays_one_packet_in_place_for_2s(shape):
    net = make(shape)
    frames(net, 3)  # settle
    c0 = net.pose_cells()
    for act in frames(net, 20):  # 2 s of neuron time, checked every 100 ms
        c = act.pose_cells
        assert np.max(np.abs(torus_delta(c0, c, shape))) < 0.25
        assert not act.split and act.silent_steps == 0
        active = np.argwhere(net.frame_counts > 0)
        # one packet: every active cell within 4 cells of the centroid on the torus
        dist = np.abs(torus_delta(c[None, :], active, shape))
        assert active.shape[0] > 20 and dist.max() <= 4.0
        # spikes per step near the gain control's set point (80)
        assert 40 < act.spikes / 100 < 160


# The acceptance of path integration: 30 s at a constant command on every axis, the speed
# from 0.2 to 5 m/s (1 m cells: cells/s) and the turn rate from 2 to 60 deg/s (36 heading
# cells: 0.2 to 6 cells/s). Each shifted delivery moves the packet one cell
# (cells_per_shift = 1, docs/design.md#path-integration), so after 30 s the packet is off
# by its decoding lag (the last 20 steps' mean: half of them at the speed, 0.06 cells at
# 6 cells/s) and by what the attractor's relaxation leaves (measured: 0.05 cells at most);
# 5 % of the shortest travel (6 cells) is 0.3 cells.
CASES = ([("x", 0, v) for v in (0.2, 1.0, 5.0)] + [("y", 1, v) for v in (0.2, 1.0, 5.0)]
         + [("z", 2, v) for v in (0.2, 1.0, 5.0)] + [("theta", 2, math.radians(w) * 36 / (2 * math.pi))
                                                   for w in (2.0, 20.0, 60.0)])


@pytest.mark.parametrize("axis_name, axis, rate_cells_s", CASES)
def test_packet_moves_at_the_commanded_speed_for_30s(axis_name, axis, rate_cells_s):
    shape = (24, 24, 36) if axis_name == "theta" else (24, 24, 24)
    net = make(shape)
    frames(net, 3)
    prev = net.pose_cells()
    moved = np.zeros(3)
    for _ in range(300):
        if axis < 2:
            act = frames(net, 1, (rate_cells_s, 0.0), heading_rad=0.0 if axis == 0 else math.pi / 2)[0]
        else:
            act = frames(net, 1, axis2_rate=rate_cells_s * 1e-3)[0]
        moved += torus_delta(prev, act.pose_cells, shape)
        prev = act.pose_cells
        # the router holds the rate and a remainder under one cell, nothing else
        assert np.all(np.abs(net.phase) <= 0.5)
    expected = rate_cells_s * 30.0
    assert abs(moved[axis] - expected) <= 0.05 * expected, (moved, expected)
    assert np.max(np.abs(np.delete(moved, axis))) < 0.3


def test_diagonal_motion_follows_the_heading():
    """A heading of 53 degrees splits 5 m/s into 3 and 4 cells/s on x' and y'."""
    net = make()
    frames(net, 3)
    prev = net.pose_cells()
    moved = np.zeros(3)
    for act in frames(net, 50, (5.0, 0.0), heading_rad=math.atan2(4.0, 3.0)):
        moved += torus_delta(prev, act.pose_cells, net.params.shape)
        prev = act.pose_cells
    np.testing.assert_allclose(moved[:2], [15.0, 20.0], atol=0.05 * 25.0)


def test_the_heading_network_rotates_its_own_planar_motion():
    """The (x', y', theta') network turns its planar rate by the heading it decodes: a
    quarter turn in place, then 4 m/s forward, moves it along y'."""
    net = make((24, 24, 36), centre=(12, 12, 0))
    frames(net, 3, own_heading=True)
    start = net.pose_cells()
    frames(net, 25, axis2_rate=9.0 / 2500.0, own_heading=True)   # 9 cells (90 deg) in 2.5 s
    assert torus_delta(start, net.pose_cells(), net.params.shape)[2] == pytest.approx(9.0, abs=0.3)
    mid = net.pose_cells()
    frames(net, 20, (4.0, 0.0), own_heading=True)
    d = torus_delta(mid, net.pose_cells(), net.params.shape)
    assert d[1] == pytest.approx(8.0, abs=0.4) and abs(d[0]) < 0.4


def test_a_seen_view_pulls_a_displaced_packet_back_within_1s():
    """eq. (26): a view linked at A, the packet moved 3 cells away, the view seen again."""
    net = make(centre=(8, 8, 8))
    frames(net, 3)
    a = net.pose_cells()
    net.learn_view(7)
    frames(net, 10, (3.0, 0.0))            # 3 cells along x' in 1 s
    b = net.pose_cells()
    assert torus_delta(a, b, net.params.shape)[0] == pytest.approx(3.0, abs=0.2)
    inj = net.injection(7, 1.0)
    frames(net, 10, injection=inj)         # the view, for 1 s
    c = net.pose_cells()
    assert np.max(np.abs(torus_delta(a, c, net.params.shape))) < 0.5
    frames(net, 5)                         # and it stays back at A without the view
    assert np.max(np.abs(torus_delta(a, net.pose_cells(), net.params.shape))) < 0.5


def test_without_the_view_the_displaced_packet_stays():
    """The ablation of the test above: no injection, no return."""
    net = make(centre=(8, 8, 8))
    frames(net, 3)
    a = net.pose_cells()
    net.learn_view(7)
    frames(net, 10, (3.0, 0.0))
    frames(net, 10)
    assert torus_delta(a, net.pose_cells(), net.params.shape)[0] == pytest.approx(3.0, abs=0.3)


@pytest.mark.parametrize("registered", [True, False])
def test_a_view_registers_the_decoded_pose_not_the_spikes(registered):
    """A step's spikes sit at the decoded pose minus the router's remainder. A view learnt
    with the remainder at +0.4 cell and seen again with it at -0.1 (3.5 cells on): its
    pattern moved by ``registered_shift`` brings the decoded pose back to the linked pose;
    the pattern as learnt (the ablation) brings the spikes back, and the decoded pose
    half a cell short, by the remainders' difference (docs/design.md#registered-injection).
    The bound, 0.15 cell: the packet holds in place within 0.25
    (test_packet_stays_one_packet_in_place_for_2s), a frame's decode is the mean of 20 steps."""
    net = make(centre=(8, 8, 8))
    frames(net, 3)
    frames(net, 1, (4.0, 0.0))             # 0.4 cell: under the half cell that shifts the delivery
    frames(net, 2)
    assert net.phase[0] == pytest.approx(0.4, abs=1e-9)
    a = net.pose_cells()
    net.learn_view(7)
    frames(net, 10, (3.5, 0.0))            # 3.5 cells on: remainder 3.9 - 4 shifts = -0.1
    frames(net, 2)
    assert net.phase[0] == pytest.approx(-0.1, abs=1e-9)
    shift = net.registered_shift(7, np.zeros((100, 3))) if registered else (0.0, 0.0, 0.0)
    inj = net.injection(7, 1.0, shift)
    frames(net, 10, injection=inj)         # the view, for 1 s
    err = torus_delta(a, net.pose_cells(), net.params.shape)
    expected = 0.0 if registered else -0.5
    assert err[0] == pytest.approx(expected, abs=0.15) and np.all(np.abs(err[1:]) < 0.15)


def test_the_attractor_holds_theta_only_on_whole_cells():
    """docs/design.md#laps-follow-the-heading-network: the packet sits on a whole cell, so
    only the router's remainder carries a fraction of one. Put 0.3 cell off a cell on
    theta' (24 x 24 x 36, at rest, no view), its spikes are on the cell within 0.05 from
    the second frame on and stay there for 2 s, and the decoded pose with them (nothing
    else carries the 0.3); put on the cell (the contrast) they stay. The 0.3 moved is six
    times the bound; at rest a packet's centroid wanders by about 0.01."""
    for start in (10.3, 10.0):
        net = make((24, 24, 36), centre=(12, 12, start))
        cents = []
        for _ in range(20):
            frames(net, 1)
            cents.append(circular_centroid(net.frame_counts, 36, 2))
        assert np.all(np.abs(np.array(cents[1:]) - 10.0) < 0.05), (start, cents)
        assert net.pose_cells()[2] == pytest.approx(10.0, abs=0.05)


def test_wraps_mean_counts_the_router_s_shifts():
    """wraps_mean (what registered_shift adds for a frame's steps) is the mean over the
    steps of the shifts router_shift makes, run step by step: rates of both signs, up to
    the half cell per step the router takes, from random phases."""
    rng = np.random.default_rng(5)
    for _ in range(20):
        phase0 = rng.uniform(-0.5, 0.5, 3)
        rates = rng.uniform(-0.5, 0.5, (100, 3)) * rng.uniform(0.0, 1.0, 3)
        phase, total, seen = phase0.copy(), np.zeros(3), []
        for r in rates:
            total += router_shift(phase, r)
            seen.append(total.copy())
        np.testing.assert_array_equal(wraps_mean(phase0, rates), np.mean(seen, axis=0))
    assert np.array_equal(wraps_mean(np.zeros(3), np.zeros((0, 3))), np.zeros(3))


def test_a_fractional_shift_splits_the_pattern_between_its_neighbours():
    """injection() with a fractional shift: each axis's fraction f of the current moves one
    whole cell further, 1 - f stays (linear interpolation), the total is kept; whole shifts
    give the pattern moved as before."""
    net = make(centre=(8, 8, 8))
    frames(net, 2)
    net.learn_view(3)
    cells, cur = net.injection(3, 1.0)
    whole, cur_w = net.injection(3, 1.0, (1.0, -2.0, 0.0))
    assert np.array_equal(cur_w, cur)
    coords = np.array(np.unravel_index(cells, net.params.shape))
    assert np.array_equal(np.sort(whole), np.sort(np.ravel_multi_index(
        tuple((coords + np.array([[1], [-2], [0]])) % 24), net.params.shape)))
    moved, cur_f = net.injection(3, 1.0, (0.25, 0.0, -0.5))
    assert cur_f.sum() == pytest.approx(cur.sum(), rel=1e-12)
    dense = np.zeros(net.n_cells)
    dense[cells] = cur
    dense = dense.reshape(net.params.shape)
    want = (0.75 * 0.5 * dense + 0.25 * 0.5 * np.roll(dense, 1, axis=0)
            + 0.75 * 0.5 * np.roll(dense, -1, axis=2) + 0.25 * 0.5 * np.roll(np.roll(dense, 1, axis=0), -1, axis=2))
    got = np.zeros(net.n_cells)
    got[moved] = cur_f
    np.testing.assert_allclose(got.reshape(net.params.shape), want, rtol=1e-12, atol=0)


def test_injection_shifted_on_the_third_axis():
    net = make((24, 24, 36), centre=(12, 12, 10))
    frames(net, 2)
    net.learn_view(3)
    cells, cur = net.injection(3, 1.0)
    moved, cur2 = net.injection(3, 1.0, (0, 0, 5))
    np.testing.assert_array_equal(cur, cur2)
    z = np.unravel_index(cells, net.params.shape)[2]
    z2 = np.unravel_index(moved, net.params.shape)[2]
    np.testing.assert_array_equal(z2, (z + 5) % 36)
    assert net.injection(99, 1.0) is None and net.injection(3, 0.0) is None


def test_a_silenced_network_decodes_no_pose():
    """No spikes, no pose: nothing outside the network holds one."""
    net = PoseCellNetwork(PoseCellParams(exc_current_a=1e-15, bias_a=0.0), neuron=ALT)
    net.inject_packet((12, 12, 12), 2.0)
    acts = frames(net, 3, (2.0, 0.0))
    assert acts[-1].spikes == 0 and acts[-1].silent_steps == 100
    assert np.all(np.isnan(net.pose_cells()))


def test_two_packets_are_a_split():
    """A frame whose spikes form two packets far apart is counted as split; one is not."""
    net = make()
    two = make().spikes | make(centre=(2, 2, 2)).spikes
    net.start_frame()
    net.frame_counts[:] = two
    assert net.end_frame().split
    net.start_frame()
    net.frame_counts[:] = make().spikes
    assert not net.end_frame().split


def test_router_shift_keeps_a_remainder_under_half_a_cell():
    phase = np.zeros(3)
    total = np.zeros(3, dtype=np.int64)
    rate = np.array([0.3, -0.45, 0.0004])
    for _ in range(1000):
        total += router_shift(phase, rate)
        assert np.all((-0.5 <= phase) & (phase < 0.5))
    # the shifts deliver the commanded displacement to within the remainder
    np.testing.assert_allclose(total + phase, 1000 * rate, atol=1e-9)


def test_deterministic():
    runs = []
    for _ in range(2):
        net = make((16, 16, 16), centre=(4, 5, 6))
        frames(net, 5, (3.0, 1.0))
        runs.append((net.frame_counts.copy(), net.pop.v_v.copy(), net.crossbar.counters().totals()))
    assert np.array_equal(runs[0][0], runs[1][0]) and np.array_equal(runs[0][1], runs[1][1])
    assert runs[0][2] == runs[1][2]


def test_counters_tick():
    net = make((16, 16, 16), centre=(4, 5, 6))
    frames(net, 2)
    tot = net.crossbar.counters().totals()
    assert tot["output_spikes"] > 0
    # every spiking cell of a step is a row activation in each tile its row reaches
    assert tot["row_activations"] >= net.spike_total - 2 * 80   # a cell may fire twice in a step


def test_circular_centroid_wraps():
    counts = np.zeros((10, 1, 1))
    counts[[9, 0, 1], 0, 0] = 1
    c = circular_centroid(counts, 10, 0)
    assert min(c, 10.0 - c) == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("kwargs", [dict(shape=(4, 24, 24)), dict(exc_current_a=0.0), dict(bias_a=-1e-6),
                                    dict(method="rk4"), dict(shape=(24, 24)), dict(kernel="gpu"),
                                    dict(cells_per_shift=0.0), dict(decode_steps=0), dict(link_threshold=1.0),
                                    dict(shape=(24.5, 24, 24)), dict(router="verilog"),
                                    dict(router_frac_bits=1), dict(router_frac_bits=49)])
def test_bad_parameters(kwargs):
    with pytest.raises(ParameterError):
        PoseCellParams(**kwargs)


def _fused_and_reference(shape, crossbar=None, neuron=ALT, router="float"):
    nets = [PoseCellNetwork(PoseCellParams(shape=shape, kernel=k, router=router), neuron=neuron, crossbar=crossbar)
            for k in ("reference", "fused")]
    for net in nets:
        net.inject_packet((4, 5, 6), 2.0)
    return nets


def _assert_same_state(ref: PoseCellNetwork, fused: PoseCellNetwork):
    assert np.array_equal(ref.spikes, fused.spikes)
    assert np.array_equal(ref.frame_counts, fused.frame_counts)
    assert np.array_equal(ref.pop.v_v, fused.pop.v_v) and np.array_equal(ref.pop.phi_v_s, fused.pop.phi_v_s)
    assert np.array_equal(ref.pop.polarity, fused.pop.polarity)
    assert np.array_equal(ref.pop.spike_count, fused.pop.spike_count)
    assert np.array_equal(ref.phase, fused.phase)
    np.testing.assert_array_equal(ref.pose_cells(), fused.pose_cells())
    assert ref.gain == fused.gain and ref.shift_events == fused.shift_events
    assert ref.router_saturated_steps == fused.router_saturated_steps
    assert ref.spike_total == fused.spike_total and ref.steps == fused.steps
    assert ref.pop.spike_total == fused.pop.spike_total and ref.pop.toggles == fused.pop.toggles
    ca, cb = ref.crossbar.counters(), fused.crossbar.counters()
    assert ca.steps == cb.steps
    for name in ("row_activations", "cell_reads", "column_integrations", "synaptic_events", "output_spikes"):
        assert np.array_equal(getattr(ca, name), getattr(cb, name)), name
    assert np.array_equal(ref.crossbar.row_reads, fused.crossbar.row_reads)
    assert np.array_equal(ref.crossbar.gdiff_s, fused.crossbar.gdiff_s)
    # the same conductances summed in another order (per frame instead of per read)
    assert np.allclose(ca.read_conductance_s, cb.read_conductance_s, rtol=1e-12, atol=0)
    for a, b in ((ref.pop.energy_total, fused.pop.energy_total), (ref.pop.energy, fused.pop.energy)):
        # the same terms summed over blocks of cells in another order: rounding of ~1e4 terms
        assert a.source_j == pytest.approx(b.source_j, rel=1e-11)
        assert a.memristor_j == pytest.approx(b.memristor_j, rel=1e-9, abs=1e-18)
        assert a.reset_j == pytest.approx(b.reset_j, rel=1e-11)


@pytest.mark.parametrize("crossbar,router", [(None, "float"), (CrossbarConfig(sigma=0.05, seed=3), "float"),
                                             (None, "rtl"), (CrossbarConfig(read_flux_v_s=1e-6), "float")])
def test_fused_kernel_equals_the_reference_steps(crossbar, router):
    """The compiled frame loop (slam._pose_cells_numba) against PoseCellNetwork.step: the
    heading network steering itself, a turn, a learnt view seen again, a clock tick; with
    an ideal crossbar (the dense read) and a varied one (the stored-cell read), with
    the RTL router's words (the reference steps hwsim.rtl.RouterModel itself), and with
    reads that disturb the synapses (moved at each frame's end)."""
    ref, fused = _fused_and_reference((16, 16, 24), crossbar, router=router)
    rng = np.random.default_rng(3)
    headings = []
    for frame in range(24):
        v = rng.normal(0.0, 2.0, 2)
        axis2 = rng.normal(0.0, 0.05)
        out = []
        for net in (ref, fused):
            inj = net.injection(5, 1.0, (0, 0, 2)) if 16 <= frame < 19 else None  # view 5 learnt at frame 3
            net.start_frame()
            out.append(net.run_steps(100, v, 1e-3, axis2, heading_offset_rad=0.4, injection=inj))
            net.end_frame()
            if frame == 3:
                net.learn_view(5)
        np.testing.assert_array_equal(out[0], out[1])
        headings.append(out[1])
        _assert_same_state(ref, fused)
    assert ref.shift_events > 20  # the router moved the packet
    assert ref.pop.clock_ticks > 10
    # the headings followed the third axis: they changed during the flight
    assert np.ptp(np.concatenate(headings)) > 0.5


@pytest.mark.parametrize("method", ["exact", "euler"])
def test_fused_kernel_equals_the_reference_with_given_headings(method):
    nets = [PoseCellNetwork(PoseCellParams(shape=(16, 16, 16), kernel=k, method=method), neuron=ALT)
            for k in ("reference", "fused")]
    for net in nets:
        net.inject_packet((4, 5, 6), 2.0)
    rng = np.random.default_rng(4)
    for _ in range(10):
        h = np.cumsum(rng.normal(0.0, 0.01, 100)) + 1.0
        for net in nets:
            net.start_frame()
            net.run_steps(100, (2.5, -1.0), 1e-3, 1e-3, heading_rad=h)
            net.end_frame()
        _assert_same_state(*nets)
    assert nets[0].shift_events >= 3   # 1 s at 2.7 m/s: about 2.7 + 1 cells


def test_rtl_router_is_the_float_rule_on_rate_words():
    """router = "rtl": the network's phase after every frame is the float rule run on the
    rates rounded to the event_router's words (hwsim.rtl.float_router_shifts of
    words_to_rates(rate_words(r))), and within n_steps x 2^-25 cells (half an LSB of
    rounding per step) of the float router's; rates beyond 1/2 cell per step saturate in the
    RTL router only. The ablation: the float router's phase is not on the 2^-24 grid."""
    from hwsim import rtl

    nets = {r: PoseCellNetwork(PoseCellParams(shape=(12, 12, 12), router=r), neuron=ALT) for r in ("float", "rtl")}
    for net in nets.values():
        net.inject_packet((4, 5, 6), 2.0)
    rate = np.array([0.0123456789, -0.00731, 0.2e-3 / 3])
    n = 0
    for _ in range(5):
        for net in nets.values():
            net.start_frame()
            net.run_steps(100, (1.0, 0.0), rate[0], rate[2], heading_rad=np.zeros(100))  # rate = (k v, 0, axis2)
            net.end_frame()
        n += 100
        q = rtl.words_to_rates(rtl.rate_words([rate[0], 0.0, rate[2]]))
        _, expect = rtl.float_router_shifts(q, n)
        assert np.array_equal(nets["rtl"].phase, expect)
        d = np.abs(nets["rtl"].phase - nets["float"].phase)
        assert np.all(np.minimum(d, 1 - d) <= n * 2.0**-25)
    words = np.ldexp(nets["rtl"].phase, rtl.FRAC)
    assert np.array_equal(words, np.rint(words))
    assert not np.array_equal(np.ldexp(nets["float"].phase, rtl.FRAC), np.rint(np.ldexp(nets["float"].phase, rtl.FRAC)))
    for r, net in nets.items():
        net.start_frame()
        net.run_steps(10, (1.0, 0.0), 0.7, 0.0, heading_rad=np.zeros(10))
        net.end_frame()
        assert net.router_saturated_steps == (10 if r == "rtl" else 0)


def test_rtl_event_counters_hold_the_ledgers_counts():
    """router = "rtl": after every frame the event_counter registers hold the crossbar's row
    activations per tile and each column band's spikes at its foot tile; a float network
    has no registers."""
    cfg = CrossbarConfig(tile_rows=256, tile_cols=256)   # 1,728 cells: a 7 x 7 grid of tiles
    net = PoseCellNetwork(PoseCellParams(shape=(12, 12, 12), router="rtl"), neuron=ALT, crossbar=cfg)
    assert PoseCellNetwork(PoseCellParams(shape=(12, 12, 12)), neuron=ALT, crossbar=cfg).rtl_counters is None
    net.inject_packet((4, 5, 6), 2.0)
    xb = net.crossbar
    assert xb.n_tiles > 1 and xb.n_tile_cols > 1
    for _ in range(3):
        net.start_frame()
        net.run_steps(100, (3.0, 1.0), 1e-3, 1e-3, heading_rad=np.full(100, 0.3))
        net.end_frame()
        c = xb.counters()
        reg = net.rtl_counters.counts
        np.testing.assert_array_equal(reg[:, 0], c.row_activations)
        band_spikes = np.bincount(xb.tiles[:, 1], weights=reg[:, 1], minlength=xb.n_tile_cols)
        np.testing.assert_array_equal(band_spikes, c.output_spikes)
        assert np.all(reg[:, 2] == 0)
        # each band's spikes sit on one tile, the band's lowest
        for band in range(xb.n_tile_cols):
            held = np.flatnonzero((xb.tiles[:, 1] == band) & (reg[:, 1] > 0))
            assert held.size <= 1 and (held.size == 0 or xb.tiles[held[0], 0] == xb.tiles[xb.tiles[:, 1] == band, 0].max())
    assert c.output_spikes.sum() > 0


def test_read_disturb_moves_the_weights_the_packet_reads():
    """Ablation of the device effect: with the paper's read (1e-4 V s) the synapses of the
    rows the packet drove move during the flight (every cell of those rows has a device
    that moved, those of rows never read did not), and the spikes differ from the undisturbed network's
    (read_flux_v_s = 0, the ideal crossbar: the same weights as programmed)."""
    nets = {}
    for flux in (0.0, 1e-4):
        cfg = CrossbarConfig(read_flux_v_s=flux)
        net = PoseCellNetwork(PoseCellParams(shape=(12, 12, 12)), neuron=ALT, crossbar=cfg)
        net.inject_packet((4, 5, 6), 2.0)
        g0 = (net.crossbar.gp_s.copy(), net.crossbar.gm_s.copy())
        for _ in range(5):
            net.start_frame()
            net.run_steps(100, (1.0, 0.0), 1e-3, 0.0, heading_rad=np.zeros(100))
            net.end_frame()
        nets[flux] = (net, g0)
    net, g0 = nets[1e-4]
    xb = net.crossbar
    read = xb.row_reads > 0
    assert read.any() and not read.all()
    rows_of = np.repeat(np.arange(xb.n_in), np.diff(xb.indptr))
    moved = (xb.gp_s != g0[0]) | (xb.gm_s != g0[1])
    assert moved[read[rows_of]].all() and not moved[~read[rows_of]].any()
    assert not np.array_equal(nets[0.0][0].frame_counts, net.frame_counts)
    assert np.array_equal(nets[0.0][0].crossbar.gp_s, nets[0.0][1][0])


def test_run_steps_refuses_wrong_heading_count():
    net = PoseCellNetwork(PoseCellParams(shape=(8, 8, 8), kernel_radius_cells=3))
    with pytest.raises(ParameterError, match="3 headings for 4 steps"):
        net.run_steps(4, (0.0, 0.0), 1e-3, 0.0, heading_rad=np.zeros(3))


@pytest.mark.parametrize("shape,crossbar", [
    ((24, 24, 24), None), ((24, 24, 36), None), ((12, 12, 12), CrossbarConfig(levels=16)),
    ((12, 12, 12), CrossbarConfig(levels=4096, tile_rows=7, tile_cols=13)),
    ((12, 12, 12), CrossbarConfig(sigma=0.05, seed=3))])
def test_network_built_from_offsets_equals_the_reference_construction(shape, crossbar):
    """PoseCellNetwork maps its weights with Crossbar.from_wraparound and takes the dense
    read's kernel from it: the crossbar's arrays equal Crossbar.from_weights of
    recurrent_weights (the COO reference matrix), and the kernel equals the reference scan
    of every stored cell's offset (bit for bit); levels 16 rounds some weights to a
    cancelling pair (no dense kernel, in both), 4096 levels keep all 343, a varied crossbar
    has none."""
    from hwsim import Crossbar
    from hwsim import wraparound_weight_matrix_reference   # the plain COO reference of the fast construction
    from slam.pose_cells import recurrent_kernel

    p = PoseCellParams(shape=shape)
    net = PoseCellNetwork(p, neuron=ALT, crossbar=crossbar)
    ref = Crossbar.from_weights(wraparound_weight_matrix_reference(shape, recurrent_kernel(p)), crossbar)
    for name, x in vars(ref).items():
        y = vars(net.crossbar)[name]
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and np.array_equal(x, y), name
        elif name != "wraparound_gdiff_s":
            assert x == y, name
    fast, scan = net.translation_invariant_kernel(), net.translation_invariant_kernel(reference=True)
    assert fast.shape == scan.shape and np.array_equal(fast, scan)
    assert net.dense_kernel.size == (0 if crossbar is not None and (crossbar.levels == 16 or crossbar.sigma) else 7**3)
