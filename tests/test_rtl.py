"""The RTL of the digital periphery (rtl_models/) against its Python models (hwsim.rtl).

Three kinds of test:

- fixed point and invariants of the Python models alone (no simulator): the router's
  word arithmetic against the float64 reference and a closed form, the router's state,
  the encoder's conservation of events, the counters' saturation;
- bit-for-bit, cycle-for-cycle equality of every output port of each Verilog module
  (Icarus Verilog, ``iverilog -g2005``) with its cycle model, on seeded random stimuli
  of 12,000 cycles per configuration that are built to reach the corners (back-pressure,
  FIFO full, drops, counter saturation, wrap-around both ways, rate saturation); each
  test also asserts that its stimulus reached those corners;
- Yosys synthesis to generic cells: no latch, non-zero cells, and the router's flip-flops
  are exactly its rates, phases and pipeline (no position register).
"""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

from hwsim import rtl, rtl_tools
from hwsim.errors import ParameterError, RtlToolError

N_CYCLES = 12_000  # per configuration; the acceptance asks for at least 10,000


def _mismatches(expected: dict, got: dict) -> str:
    """'' when equal; otherwise the first differing cycle of each port that differs."""
    msgs = []
    for name, e in expected.items():
        bad = np.flatnonzero(e != got[name])
        if bad.size:
            t = int(bad[0])
            msgs.append(f"{name}: {bad.size} cycles differ, first at cycle {t}: model {e[t]:#x}, RTL {got[name][t]:#x}")
    return "; ".join(msgs)


def _assert_rtl_matches(m, stim: dict, tmp_path, exp: dict | None = None) -> dict:
    """The RTL of model ``m``, compiled without a warning, gives on ``stim`` every output of
    every cycle that ``exp`` holds (the model's own run by default); returns ``exp``."""
    exp = m.run(stim) if exp is None else exp
    exe, warnings = rtl_tools.compile_testbench(m.module, m.verilog_params(), *m.ports(), tmp_path)
    assert warnings == ""
    got = rtl_tools.run_testbench(exe, *m.ports(), stim, tmp_path)
    assert _mismatches(exp, got) == ""
    return exp


def _bits(rng, n, p):
    return (rng.random(n) < p).astype(np.int64)


def _regimes(rng, n, block, k):
    """A regime index per cycle, drawn per block of ``block`` cycles from ``k`` regimes."""
    return np.repeat(rng.integers(0, k, -(-n // block)), block)[:n]


# ---------------------------------------------------------------------------------------
# Fixed point: rates, phases, the float reference
# ---------------------------------------------------------------------------------------

def test_rate_words_round_to_nearest_and_clip():
    lsb = 2.0**-24
    w = rtl.rate_words([0.1, -0.1, 0.0, 2.5 * lsb, 3.5 * lsb, -2.5 * lsb, 0.3 * lsb, 0.7 * lsb])
    assert w.tolist() == [1677722, -1677722, 0, 2, 4, -2, 0, 1]  # 0.1 * 2^24 = 1677721.6; ties to even
    assert rtl.rate_words([5.0, -5.0]).tolist() == [2**25 - 1, -(2**25)]  # the 26-bit word's range
    assert np.allclose(rtl.words_to_rates(rtl.rate_words([0.123456])), 0.123456, atol=lsb / 2)
    with pytest.raises(ParameterError, match="NaN"):
        rtl.rate_words([math.nan])
    with pytest.raises(ParameterError, match="frac"):
        rtl.RouterModel((4, 4, 4), rate_w=20, frac=19)


def test_rate_saturation_is_symmetric_below_one_half():
    lim = 2**23 - 1  # 1/2 - 2^-24
    w, sat = rtl.saturate_rate_words([lim, -lim, lim + 1, -lim - 1, 2**25 - 1, 0])
    assert w.tolist() == [lim, -lim, lim, -lim, lim, 0]
    assert sat.tolist() == [False, False, True, True, True, False]
    r = rtl.RouterModel()
    assert r.set_rates([0.5, 0.0, -0.5]) and r.rate_saturated
    assert r.rate_word.tolist() == [lim, 0, -lim]
    assert not r.set_rates([0.1, 0.2, 0.3]) and r.rate_saturated  # sticky


def test_router_matches_float_reference_with_quantised_rates():
    """Bound: with the rate quantised to its word q, every partial sum p + q of the float
    reference is an integer multiple of 2^-24 of magnitude below 2, i.e. at most 26
    significant bits, which float64's 53-bit significand holds exactly; subtracting 1 is
    exact too. So float64 computes the same numbers as the integer datapath, and the
    acceptance's one LSB of phase is met with zero: shifts equal, phases equal."""
    rng = np.random.default_rng(7)
    n = 20_000
    rates = rng.uniform(-0.4999, 0.4999, (n, 3)) * rng.choice([1.0, 0.01, 1e-4], (n, 1))
    q = rtl.words_to_rates(rtl.rate_words(rates))
    router = rtl.RouterModel()
    fixed = np.array([router.step(w) for w in rtl.rate_words(rates)])
    ref, phase = rtl.float_router_shifts(q, n)
    assert np.array_equal(fixed, ref)
    assert np.array_equal(router.phase_cells, phase)  # |difference| = 0 <= one LSB (2^-24)
    assert np.all(np.abs(fixed).sum(axis=0) > 100)  # both directions were exercised


def test_router_drift_against_unquantised_float_rates():
    """With unquantised float rates r the fixed-point router moves by sum q instead of
    sum r. |r - q| <= 2^-25 (half an LSB), and each float64 step p + r (|p + r| < 1) rounds
    by at most 2^-54 (subtracting 1 is exact), so after k steps the cumulative
    displacements D = shifts + phase differ by at most k (2^-25 + 2^-54). The cumulative
    shift count is floor(D + 1/2) in both, so it differs by at most one while that is
    below 1 (k < 3.4e7 steps, 9 h at 1 ms)."""
    rng = np.random.default_rng(3)
    n = 50_000
    rates = rng.uniform(-0.49, 0.49, (n, 3))
    router = rtl.RouterModel()
    fixed = router.step_many(rates)
    ref, phase = rtl.float_router_shifts(rates, n)
    s_fixed, s_ref = np.cumsum(fixed, axis=0), np.cumsum(ref, axis=0)
    assert np.abs(s_fixed - s_ref).max() <= 1
    d_fixed, d_ref = s_fixed[-1] + router.phase_cells, s_ref[-1] + phase
    # the fixed-point displacement is the sum of the words, exactly
    assert np.array_equal(d_fixed, rtl.words_to_rates(rtl.rate_words(rates).sum(axis=0)))
    assert np.abs(d_fixed - d_ref).max() <= n * (2.0**-25 + 2.0**-54)
    assert np.abs(d_ref - rates.sum(axis=0)).max() <= n * 2.0**-54 + 1e-9  # 1e-9: the sum's own rounding


def test_router_shifts_have_a_closed_form():
    """With a constant word q and phase 0, the cumulative shift after k steps is
    floor((k q + 2^23) / 2^24): the phase rule keeps k q - S_k 2^24 in [-2^23, 2^23)."""
    for q in (1, 2**23 - 1, -(2**23 - 1), 1677722, -123457, 0):
        router = rtl.RouterModel()
        router.set_rates(np.array([q, -q, q // 3], dtype=np.int64))
        s = np.array([router.step() for _ in range(3000)])
        k = np.arange(1, 3001)
        for ax, qa in enumerate((q, -q, q // 3)):
            assert np.array_equal(np.cumsum(s[:, ax]), (k * qa + 2**23) >> 24), (q, ax)


def test_step_many_equals_step():
    rng = np.random.default_rng(11)
    words = rng.integers(-(2**23) + 1, 2**23, (5000, 3))
    words[::97] = rng.choice([2**23, -(2**23), 2**25 - 1, -(2**25)], (len(words[::97]), 3))  # these saturate
    a, b = rtl.RouterModel(), rtl.RouterModel()
    one = np.array([a.step(w) for w in words])
    many = b.step_many(words)
    assert np.array_equal(one, many)
    assert a.state()["phase_word"].tolist() == b.state()["phase_word"].tolist()
    assert a.rate_saturated and b.rate_saturated
    c = rtl.RouterModel()
    assert np.array_equal(c.step_many(np.array([0.3, -0.2, 0.01]), n_steps=100),
                          rtl.float_router_shifts(rtl.words_to_rates(rtl.rate_words([0.3, -0.2, 0.01])), 100)[0])


def test_route_wraps_on_the_torus():
    r = rtl.RouterModel((24, 24, 36))
    addr = np.array([[23, 0, 35], [0, 23, 0], [5, 6, 7]])
    assert r.route(addr, [1, -1, 1]).tolist() == [[0, 23, 0], [1, 22, 1], [6, 5, 8]]
    assert r.route(addr, [-1, 1, -1]).tolist() == [[22, 1, 34], [23, 0, 35], [4, 7, 6]]
    assert r.route(addr, [0, 0, 0]).tolist() == addr.tolist()
    rows = np.ravel_multi_index(tuple(addr.T), (24, 24, 36))
    assert np.array_equal(r.route_rows(rows, [1, -1, 1]),
                          np.ravel_multi_index(tuple(r.route(addr, [1, -1, 1]).T), (24, 24, 36)))
    with pytest.raises(ParameterError):
        r.route([1, 2], [0, 0, 0])


def test_router_holds_no_position():
    """The router's state is exactly three rates and three phases, 0 at reset; a phase
    stays in [-1/2, 1/2) whatever the history; and at zero rate it never shifts again,
    which a router that kept an expected position (and steered towards it) would."""
    r = rtl.RouterModel((24, 24, 36))
    assert set(vars(r)) == {"shape", "rate_w", "frac", "_n", "rate_word", "phase_word", "rate_saturated"}
    assert {k: v.tolist() for k, v in r.state().items()} == {"rate_word": [0, 0, 0], "phase_word": [0, 0, 0]}
    rng = np.random.default_rng(5)
    r.step_many(rng.uniform(-0.49, 0.49, (20_000, 3)))
    p = r.state()["phase_word"]
    assert np.all((p >= -(2**23)) & (p < 2**23))
    held = p.copy()
    assert not r.step_many(np.zeros(3), n_steps=10_000).any()
    assert np.array_equal(r.state()["phase_word"], held)
    r.reset()
    assert not any(v.any() for v in r.state().values())


# ---------------------------------------------------------------------------------------
# Cycle models alone
# ---------------------------------------------------------------------------------------

def test_encoder_model_round_robin_order():
    m = rtl.AerEncoderModel(n=8, depth=16)
    m.cycle(step=1, spikes=0b00110110)
    got = [o["out_addr"] for o in (m.cycle(out_ready=1) for _ in range(12)) if o["out_valid"]]
    assert got == [1, 2, 4, 5]
    # the pointer continues after the last grant (5 -> 6): the next step starts at 6
    m.cycle(step=1, spikes=0b01001001)
    got = [o["out_addr"] for o in (m.cycle(out_ready=1) for _ in range(6)) if o["out_valid"]]
    assert got == [6, 0, 3]
    m2 = rtl.AerEncoderModel(n=8, depth=16)
    m2.cycle(step=1, spikes=0b00000110)
    m2.cycle(step=1, spikes=0b00000001)  # granted 1 in this cycle; 0 joins
    got = [o["out_addr"] for o in (m2.cycle(out_ready=1) for _ in range(6)) if o["out_valid"]]
    assert got == [1, 2, 0]  # search continues upwards from 2, wraps to 0


def test_encoder_model_conserves_events():
    """Every spike that enters leaves once or is counted in `dropped` (below saturation)."""
    rng = np.random.default_rng(2)
    m = rtl.AerEncoderModel(n=16, depth=3, cnt_w=20)
    n_in = n_out = 0
    for t in range(20_000):
        step = rng.random() < 0.15
        spikes = int(rng.integers(0, 1 << 16)) if step else 0
        n_in += bin(spikes).count("1")
        ready = rng.random() < 0.4
        o = m.cycle(step=int(step), spikes=spikes, out_ready=int(ready))
        n_out += int(o["out_valid"] and ready)
    for _ in range(200):
        o = m.cycle(out_ready=1)
        n_out += o["out_valid"]
    assert not m.cycle()["busy"]
    assert m.dropped > 1000 and n_out > 1000
    assert n_in == n_out + m.dropped


def test_counter_bulk_add_equals_unit_cycles():
    m_cyc, m_add = rtl.EventCounterModel(3, cnt_w=6), rtl.EventCounterModel(3, cnt_w=6)
    rng = np.random.default_rng(4)
    for _ in range(20):
        k = rng.integers(0, 12, (3, 3))
        m_add.add(*k.T)
        for i in range(int(k.max())):
            packs = [m_cyc.pack((k[:, j] > i).astype(int)) for j in range(3)]
            m_cyc.cycle(row_inc=packs[0], spike_inc=packs[1], drop_inc=packs[2])
    assert np.array_equal(m_add.counts, m_cyc.counts)
    assert m_add.counts.max() == 63  # saturated, not wrapped
    assert m_add.totals()["spikes"] == int(m_add.counts[:, 1].sum())


# ---------------------------------------------------------------------------------------
# RTL against the models, cycle by cycle
# ---------------------------------------------------------------------------------------

def encoder_stimulus(m: rtl.AerEncoderModel, n: int, seed: int) -> dict:
    """Blocks of 400 cycles in one of four regimes: sparse steps and a ready sink (no
    loss), dense steps against a slow sink (FIFO full, drops, collisions), a stalled sink
    (out_ready low) and bursts of every neuron at once; rare clears and resets."""
    rng = np.random.default_rng(seed)
    reg = _regimes(rng, n, 400, 4)
    p_step = np.choose(reg, [3.0 / (4 * m.n + 8), 0.25, 0.05, 0.02])
    p_ready = np.choose(reg, [0.95, 0.3, 0.0, 0.7])
    density = np.choose(reg, [0.3, 0.5, 0.5, 1.0])
    step = (rng.random(n) < p_step).astype(np.int64)
    spike_bits = rng.random((n, m.n)) < density[:, None]
    spikes = [int.from_bytes(np.packbits(b, bitorder="little").tobytes(), "little") if s else
              int(rng.integers(0, 2)) for b, s in zip(spike_bits, step)]  # noise while step is low
    return {"rst": _bits(rng, n, 2e-4), "step": step, "spikes": spikes, "clear": _bits(rng, n, 2e-3),
            "out_ready": (rng.random(n) < p_ready).astype(np.int64)}


def _encoder_probe(m: rtl.AerEncoderModel, stim: dict) -> dict:
    """Run the model and record the corners it went through."""
    n = len(stim["step"])
    full = np.zeros(n, dtype=bool)
    exp = {name: np.zeros(n, dtype=np.int64) for name, _ in m.ports()[1]}
    for t in range(n):
        full[t] = m.count == m.depth
        o = m.cycle(**{k: v[t] for k, v in stim.items()})
        for k in exp:
            exp[k][t] = o[k]
    return {"expected": exp, "fifo_full": full}


@pytest.mark.rtl
@pytest.mark.parametrize("n,depth,cnt_w,seed", [(64, 4, 10, 0), (13, 3, 6, 1), (1, 1, 3, 2)])
def test_aer_encoder_rtl_matches_model(tmp_path, n, depth, cnt_w, seed):
    m = rtl.AerEncoderModel(n=n, depth=depth, cnt_w=cnt_w)
    stim = encoder_stimulus(m, N_CYCLES, seed)
    probe = _encoder_probe(rtl.AerEncoderModel(n=n, depth=depth, cnt_w=cnt_w), stim)
    exp = _assert_rtl_matches(m, stim, tmp_path, probe["expected"])
    # the corners were reached
    stalled = (exp["out_valid"] == 1) & (stim["out_ready"] == 0)
    assert stalled.sum() > 1000, "back-pressure"
    assert probe["fifo_full"].sum() > 500, "FIFO full"
    assert (exp["drop_inc"] > 0).sum() > 100, "drops"
    assert (exp["dropped"] == (1 << cnt_w) - 1).sum() > 10, "dropped counter saturated"
    assert ((stim["clear"] == 1) & (exp["overflow"] == 1)).sum() > 0, "overflow cleared"
    assert (exp["out_valid"] & stim["out_ready"]).sum() > 500, "events delivered"


@pytest.mark.rtl
def test_aer_encoder_comparison_sees_the_arbitration_order(tmp_path):
    """The cycle comparison would catch a fixed-priority arbiter: the check can fail."""

    class PriorityModel(rtl.AerEncoderModel):
        def _grant(self):
            return (self.pending & -self.pending).bit_length() - 1

    m = rtl.AerEncoderModel(n=13, depth=3, cnt_w=6)
    stim = encoder_stimulus(m, 3000, 1)
    got = rtl_tools.simulate_model(m, stim, tmp_path)
    assert _mismatches(m.run(stim), got) == ""
    wrong = PriorityModel(n=13, depth=3, cnt_w=6).run(stim)
    assert "out_addr" in _mismatches(wrong, got)


def router_stimulus(m: rtl.EventRouterModel, n: int, seed: int) -> dict:
    """Rates written from a mix of legal words (near 0, near +-1/2, anywhere), the exact
    bounds and words that saturate; steps every 1-8 cycles; addresses weighted to the
    faces of the torus (0 and n-1), some beyond n when the width allows; random
    back-pressure; register reads of every address; status clears; rare resets."""
    rng = np.random.default_rng(seed)
    lim, rate_w = (1 << (m.frac - 1)) - 1, m.rate_w
    kind = rng.integers(0, 6, n)
    word = np.choose(kind, [rng.integers(-lim, lim + 1, n), rng.integers(-8, 9, n),
                            lim - rng.integers(0, 4, n), -lim + rng.integers(0, 4, n),
                            rng.integers(-(1 << (rate_w - 1)), 1 << (rate_w - 1), n),
                            rng.choice([lim + 1, -lim - 1, 1 << (m.frac - 1), -(1 << (m.frac - 1))], n)])
    addr = rng.integers(0, 8, n)
    addr = np.where(rng.random(n) < 0.6, rng.integers(0, 3, n), addr)  # mostly rate writes
    wdata = [rtl.to_unsigned(int(w), rate_w) for w in word]
    wdata = [w | 1 if a == 3 and rng.random() < 0.5 else w for w, a in zip(wdata, addr)]
    ins = {}
    for ax, name in enumerate(("in_x", "in_y", "in_z")):
        size, w = m.shape[ax], m.widths[ax]
        face = rng.choice([0, size - 1], n)
        inside = rng.integers(0, size, n)
        beyond = rng.integers(0, 1 << w, n)
        pick = rng.random(n)
        ins[name] = np.where(pick < 0.4, face, np.where(pick < 0.97, inside, beyond))
    step_gap = rng.integers(1, 9, n)
    step = np.zeros(n, dtype=np.int64)
    step[np.cumsum(step_gap)[np.cumsum(step_gap) < n]] = 1
    reg = _regimes(rng, n, 300, 3)
    return {"rst": _bits(rng, n, 2e-4), "step": step, "reg_we": _bits(rng, n, 0.08),
            "reg_re": _bits(rng, n, 0.3), "reg_addr": addr, "reg_wdata": wdata,
            "in_valid": (rng.random(n) < np.choose(reg, [0.9, 0.5, 1.0])).astype(np.int64), **ins,
            "out_ready": (rng.random(n) < np.choose(reg, [0.9, 0.5, 0.1])).astype(np.int64)}


@pytest.mark.rtl
@pytest.mark.parametrize("shape,rate_w,frac,seed", [((24, 24, 36), 26, 24, 0), ((5, 3, 7), 8, 5, 1),
                                                    ((1, 2, 3), 4, 2, 2)])
def test_event_router_rtl_matches_model(tmp_path, shape, rate_w, frac, seed):
    m = rtl.EventRouterModel(shape, rate_w, frac)
    stim = router_stimulus(m, N_CYCLES, seed)
    exp = _assert_rtl_matches(m, stim, tmp_path)
    # the corners were reached
    accepted = (stim["in_valid"] == 1) & (exp["in_ready"] == 1)
    for ax, (a, s) in enumerate((("in_x", "shift_x"), ("in_y", "shift_y"), ("in_z", "shift_z"))):
        last = shape[ax] - 1
        up = accepted & (stim[a] == last) & (exp[s] == 1)
        down = accepted & (stim[a] == 0) & (exp[s] == 3)
        assert up.sum() > 10 and down.sum() > 10, f"wrap-around on axis {ax}"
    assert ((exp["out_valid"] == 1) & (stim["out_ready"] == 0)).sum() > 500, "back-pressure"
    assert ((stim["in_valid"] == 1) & (exp["in_ready"] == 0)).sum() > 500, "back-pressure at the input"
    assert np.diff(exp["rate_sat"]).min() == -1 and np.diff(exp["rate_sat"]).max() == 1, "saturation set and cleared"
    assert ((stim["step"] == 1) & (stim["reg_we"] == 1) & (stim["reg_addr"] < 3)).sum() > 20, "write at a strobe"


@pytest.mark.rtl
def test_event_router_rtl_phase_is_the_reference(tmp_path):
    """Rates written once, 10,000 strobes: the phases read back over the register port and
    the shifts equal RouterModel's and, the rates being words, the float64 reference."""
    m = rtl.EventRouterModel((24, 24, 36))
    rates = np.array([0.3141592, -0.0271828, 0.4999])
    words = rtl.rate_words(rates)
    n_steps = 10_000
    n = n_steps + 7
    stim = {k: np.zeros(n, dtype=np.int64) for k, _ in m.ports()[0]}
    stim["reg_wdata"] = [0] * n
    for ax in range(3):  # cycles 0-2: write the rates
        stim["reg_we"][ax], stim["reg_addr"][ax] = 1, ax
        stim["reg_wdata"][ax] = rtl.to_unsigned(int(words[ax]), 26)
    stim["step"][3:3 + n_steps] = 1
    for ax in range(3):  # the last three cycles but one: read the phases
        t = n - 4 + ax
        stim["reg_re"][t], stim["reg_addr"][t] = 1, 4 + ax
    got = rtl_tools.simulate_model(m, stim, tmp_path)
    assert _mismatches(m.run(stim), got) == ""
    shifts = np.stack([got[f"shift_{a}"] for a in "xyz"], axis=1)[4:4 + n_steps]  # a strobe's shift shows next cycle
    shifts = np.where(shifts == 3, -1, shifts)
    ref, phase = rtl.float_router_shifts(rtl.words_to_rates(words), n_steps)
    assert np.array_equal(shifts, ref)
    assert np.array_equal(shifts, rtl.RouterModel().step_many(words, n_steps=n_steps))
    phase_words = [rtl.to_signed(int(v), 26) for v in got["reg_rdata"][n - 3:]]
    assert np.array_equal(np.array(phase_words) * 2.0**-24, phase)  # 0 LSB: the derivation above


def counter_stimulus(m: rtl.EventCounterModel, n: int, seed: int) -> dict:
    """Increments of varying density (a tile may be quiet), reads of every address (also
    kind 3 and tiles past N_TILES), clears (also with a read in the same cycle), resets."""
    rng = np.random.default_rng(seed)
    reg = _regimes(rng, n, 500, 3)
    dens = np.choose(reg, [0.1, 0.6, 1.0])
    top = (1 << m.inc_w) - 1

    def port():
        inc = rng.integers(0, top + 1, (n, m.n_tiles)) * (rng.random((n, m.n_tiles)) < dens[:, None])
        return [m.pack(row) for row in inc]

    return {"rst": _bits(rng, n, 1e-4), "clear": _bits(rng, n, 5e-4), "row_inc": port(), "spike_inc": port(),
            "drop_inc": port(), "rd_en": _bits(rng, n, 0.5), "rd_addr": rng.integers(0, 1 << m.addr_w, n)}


@pytest.mark.rtl
@pytest.mark.parametrize("n_tiles,cnt_w,inc_w,seed", [(4, 32, 1, 0), (3, 9, 2, 1), (1, 3, 3, 2), (5, 12, 4, 3)])
def test_event_counter_rtl_matches_model(tmp_path, n_tiles, cnt_w, inc_w, seed):
    m = rtl.EventCounterModel(n_tiles, cnt_w, inc_w)
    stim = counter_stimulus(m, N_CYCLES, seed)
    exp = _assert_rtl_matches(m, stim, tmp_path)
    valid = exp["rd_valid"] == 1
    assert (valid & (exp["rd_data"] > 0)).sum() > 1000, "counts read"
    if cnt_w < 16:
        assert (valid & (exp["rd_data"] == (1 << cnt_w) - 1)).sum() > 20, "saturation read back"
    else:
        assert exp["rd_data"].max() > 1000
    assert ((stim["clear"] == 1) & (stim["rd_en"] == 1)).sum() > 0, "read and clear in one cycle"


# ---------------------------------------------------------------------------------------
# Sources and synthesis
# ---------------------------------------------------------------------------------------

def test_rtl_sources_have_no_initial_blocks():
    for module in rtl_tools.MODULES:
        text = rtl_tools.source_path(module).read_text(encoding="ascii")
        code = re.sub(r"//.*", "", text)
        assert not re.search(r"\binitial\b", code), module
        assert re.search(rf"^module {module} #\(", code, re.MULTILINE), module


@pytest.mark.rtl
@pytest.mark.parametrize("module", rtl_tools.MODULES)
def test_synthesis_has_cells_and_no_latch(module):
    r = rtl_tools.synthesise(module)
    assert r.latches == 0 and not r.latch_log_lines
    assert r.cells > 100 and r.flip_flops > 0 and r.transistors_cmos > 0
    assert sum(r.cells_by_type.values()) == r.cells


@pytest.mark.rtl
@pytest.mark.parametrize("shape,rate_w,frac", [((24, 24, 36), 26, 24), ((5, 3, 7), 12, 9)])
def test_router_flip_flops_are_rates_phases_and_pipeline(shape, rate_w, frac):
    """The router's flip-flops are exactly its registers (rates, phases, shifts, output
    stage, read data, flag): no position register. Yosys keeps every one of them (a
    constant or duplicate flip-flop would be removed and show as a smaller count)."""
    nx, ny, nz = shape
    r = rtl_tools.synthesise("event_router", {"NX": nx, "NY": ny, "NZ": nz, "RATE_W": rate_w, "FRAC": frac})
    assert r.flip_flops == sum(rtl.router_state_bits(shape, rate_w).values())


@pytest.mark.rtl
def test_latch_check_can_fail(tmp_path):
    src = tmp_path / "latchy.v"
    src.write_text("module latchy(input wire en, input wire d, output reg q);\n"
                   "    always @* if (en) q = d;\nendmodule\n", encoding="ascii")
    with pytest.raises(RtlToolError, match="latch"):
        rtl_tools.synthesise("latchy", {}, source=src)


@pytest.mark.rtl
def test_hwsim_rtl_synth_writes_the_counts(tmp_path, capsys):
    from hwsim.cli import main

    out = tmp_path / "reports" / "rtl_cells.json"
    assert main(["rtl", "synth", "--out", str(out), "--module", "event_router"]) == 2   # no folder reports/
    assert not out.parent.exists()
    out.parent.mkdir()
    assert main(["rtl", "synth", "--out", str(out), "--module", "event_router"]) == 0
    doc = json.loads(out.read_text())
    assert doc["format"] == "memslam-rtl-cells"
    assert doc["modules"]["event_router"]["cells"] > 0
    assert "event_router" in capsys.readouterr().out


def test_missing_tool_is_one_line(monkeypatch):
    monkeypatch.setattr(rtl_tools.shutil, "which", lambda name: None)
    with pytest.raises(RtlToolError, match="make system"):
        rtl_tools.find_tool("iverilog")
