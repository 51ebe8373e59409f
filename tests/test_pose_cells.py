"""PC-MLIF pose-cell networks: the attractor holds, path integration moves it, views pull it."""

from __future__ import annotations

import numpy as np
import pytest

from hwsim.errors import ParameterError
from slam.pose_cells import PoseCellNetwork, PoseCellParams, circular_centroid


def run_frames(net: PoseCellNetwork, n_frames: int, velocity_cells_s=(0.0, 0.0, 0.0), view=None,
               activity: float = 0.0) -> np.ndarray:
    d = np.asarray(velocity_cells_s, dtype=np.float64) * net.neuron.dt_s
    for _ in range(n_frames):
        net.start_frame()
        for _ in range(100):
            net.step(d, view, activity)
        net.end_frame()
    return net.centroid_cells()


def torus_delta(a, b, shape):
    n = np.asarray(shape, dtype=np.float64)
    return (np.asarray(b) - np.asarray(a) + n / 2) % n - n / 2


@pytest.mark.parametrize("shape", [(24, 24, 24), (20, 20, 36)])
def test_packet_stays_one_packet_in_place_for_2s(shape):
    net = PoseCellNetwork(PoseCellParams(shape=shape))
    start = np.array(shape) // 3
    net.inject_packet(start, 2.0)
    run_frames(net, 3)  # settle
    c0 = net.centroid_cells()
    for _ in range(20):  # 2 s of neuron time, checked every 100 ms
        c = run_frames(net, 1)
        assert np.max(np.abs(torus_delta(c0, c, shape))) < 0.25
        active = np.argwhere(net.frame_counts > 0)
        # one packet: every active cell within 4 cells of the centroid on the torus
        dist = np.abs(torus_delta(c[None, :], active, shape))
        assert active.shape[0] > 20 and dist.max() <= 4.0
        assert 20 < net.frame_counts.sum() / 100 < 120  # spikes per step near the set point


@pytest.mark.parametrize("velocity", [(3.0, 0.0, 0.0), (0.0, -3.0, 0.0), (0.0, 0.0, 5.0), (2.5, 2.5, -2.5)])
def test_constant_velocity_moves_the_packet_by_v_t(velocity):
    shape = (24, 24, 24)
    net = PoseCellNetwork(PoseCellParams(shape=shape))
    net.inject_packet((8, 8, 8), 2.0)
    c0 = run_frames(net, 3)
    t_s = 2.0
    run_frames(net, int(t_s * 10), velocity)
    c1 = run_frames(net, 2)  # stop and let it settle, then measure where the packet is
    moved = torus_delta(c0, c1, shape)
    expected = np.asarray(velocity) * t_s
    # the acceptance bound: within 10 % of v t (axes with no command must not move); the
    # packet trails the router by up to half a cell, so every commanded axis moves >= 5 cells
    for m, e in zip(moved, expected):
        if e == 0:
            assert abs(m) < 0.3
        else:
            assert abs(m - e) <= 0.1 * abs(e), (moved, expected)
    # and the router's sub-cell pose is where the command put it
    assert np.allclose(torus_delta(np.array([8.0, 8.0, 8.0]), net.pose_cells(), shape), expected, atol=1e-9)


def test_seen_view_pulls_the_packet_back():
    shape = (24, 24, 24)
    net = PoseCellNetwork(PoseCellParams(shape=shape))
    net.inject_packet((6, 6, 6), 2.0)
    a = run_frames(net, 3)
    net.learn_view(7)  # eq. (26): link view 7 to the packet at A
    run_frames(net, 20, (4.0, 3.0, 0.0))  # fly 8 x 6 cells away
    b = run_frames(net, 3)
    assert np.linalg.norm(torus_delta(a, b, shape)) > 8
    run_frames(net, 10, view=7, activity=1.0)  # see view 7 again
    c = run_frames(net, 5)  # and after it is gone, the packet stays back at A
    assert np.max(np.abs(torus_delta(a, c, shape))) < 0.5
    assert np.max(np.abs(torus_delta(a, net.pose_cells(), shape))) < 0.5


def test_unlinked_view_changes_nothing():
    nets = [PoseCellNetwork(PoseCellParams(shape=(16, 16, 16))) for _ in range(2)]
    for net in nets:
        net.inject_packet((5, 5, 5), 2.0)
    run_frames(nets[0], 3)
    run_frames(nets[1], 3, view=99, activity=1.0)
    assert np.array_equal(nets[0].frame_counts, nets[1].frame_counts)


def test_deterministic():
    runs = []
    for _ in range(2):
        net = PoseCellNetwork(PoseCellParams(shape=(16, 16, 16)))
        net.inject_packet((4, 5, 6), 2.0)
        run_frames(net, 5, (3.0, 1.0, 0.0))
        runs.append((net.frame_counts.copy(), net.pop.v_v.copy(), net.crossbar.counters().totals()))
    assert np.array_equal(runs[0][0], runs[1][0]) and np.array_equal(runs[0][1], runs[1][1])
    assert runs[0][2] == runs[1][2]


def test_counters_tick():
    net = PoseCellNetwork(PoseCellParams(shape=(16, 16, 16)))
    net.inject_packet((4, 5, 6), 2.0)
    run_frames(net, 2)
    tot = net.crossbar.counters().totals()
    assert tot["output_spikes"] == net.spike_total > 0
    # every spike of a step is a row activation in each tile its row reaches
    assert tot["row_activations"] >= net.spike_total


def test_circular_centroid_wraps():
    counts = np.zeros((10, 1, 1))
    counts[[9, 0, 1], 0, 0] = 1
    c = circular_centroid(counts, 10, 0)
    assert min(c, 10.0 - c) == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("kwargs", [dict(shape=(4, 24, 24)), dict(exc_current_a=0.0), dict(bias_a=-1e-6),
                                    dict(method="rk4"), dict(shape=(24, 24)), dict(kernel="gpu")])
def test_bad_parameters(kwargs):
    with pytest.raises(ParameterError):
        PoseCellParams(**kwargs)


def _fused_and_reference(shape):
    nets = [PoseCellNetwork(PoseCellParams(shape=shape, kernel=k)) for k in ("reference", "fused")]
    for net in nets:
        net.inject_packet((4, 5, 6), 2.0)
    return nets


def _assert_same_state(ref: PoseCellNetwork, fused: PoseCellNetwork):
    assert np.array_equal(ref.spikes, fused.spikes)
    assert np.array_equal(ref.frame_counts, fused.frame_counts)
    assert np.array_equal(ref.pop.v_v, fused.pop.v_v) and np.array_equal(ref.pop.phi_v_s, fused.pop.phi_v_s)
    assert np.allclose(ref.expected_cells, fused.expected_cells, rtol=0, atol=1e-9)
    assert ref.gain == fused.gain and ref.shift_events == fused.shift_events
    assert ref.spike_total == fused.spike_total and ref.steps == fused.steps
    ca, cb = ref.crossbar.counters(), fused.crossbar.counters()
    assert ca.steps == cb.steps
    for name in ("row_activations", "cell_reads", "column_integrations", "synaptic_events", "output_spikes"):
        assert np.array_equal(getattr(ca, name), getattr(cb, name)), name
    assert np.allclose(ca.read_conductance_s, cb.read_conductance_s, rtol=1e-12, atol=0)
    for a, b in ((ref.pop.energy_total, fused.pop.energy_total), (ref.pop.energy, fused.pop.energy)):
        assert a.source_j == pytest.approx(b.source_j, rel=1e-12)
        assert a.memristor_j == pytest.approx(b.memristor_j, rel=1e-12)
        assert a.reset_j == pytest.approx(b.reset_j, rel=1e-12)


def test_fused_kernel_equals_the_reference_steps():
    """The compiled frame loop (slam._pose_cells_numba) against PoseCellNetwork.step: the
    heading network steering itself, a turn, a learnt view seen again, a packet jump."""
    ref, fused = _fused_and_reference((16, 16, 24))
    rng = np.random.default_rng(3)
    headings = []
    for frame in range(24):
        v = rng.normal(0.0, 2.0, 2)
        axis2 = rng.normal(0.0, 0.05)
        view = 5 if 16 <= frame < 19 else None  # view 5 was learnt at frame 3
        out = []
        for net in (ref, fused):
            net.start_frame()
            out.append(net.run_steps(100, v, 1e-3, axis2, heading_offset_rad=0.4, view_id=view,
                                     view_activity=1.0))
            net.end_frame()
            if frame == 3:
                net.learn_view(5)
        assert np.allclose(out[0], out[1], rtol=0, atol=1e-12)
        headings.append(out[1])
        _assert_same_state(ref, fused)
    assert ref.shift_events > 20  # the router moved the packet
    # the headings followed the third axis: they changed during the flight
    assert np.ptp(np.concatenate(headings)) > 0.5


def test_fused_kernel_equals_the_reference_with_given_headings():
    ref, fused = _fused_and_reference((16, 16, 16))
    rng = np.random.default_rng(4)
    for _ in range(10):
        h = np.cumsum(rng.normal(0.0, 0.01, 100)) + 1.0
        for net in (ref, fused):
            net.start_frame()
            net.run_steps(100, (2.5, -1.0), 1e-3, 1e-3, heading_rad=h)
            net.end_frame()
        _assert_same_state(ref, fused)
    assert ref.shift_events > 5


def test_run_steps_refuses_wrong_heading_count():
    net = PoseCellNetwork(PoseCellParams(shape=(8, 8, 8)))
    with pytest.raises(ParameterError, match="3 headings for 4 steps"):
        net.run_steps(4, (0.0, 0.0), 1e-3, 0.0, heading_rad=np.zeros(3))
