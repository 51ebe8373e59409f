"""Cycle-accurate Python models of the digital periphery in ``rtl_models/``.

One class per Verilog module, with the same widths, reset values, arbitration order and
fixed-point rounding, stepped one clock cycle at a time (``cycle``) or over a whole
stimulus (``run``); the tests compare every output of every cycle with Icarus Verilog:

    AerEncoderModel    aer_encoder     spikes of a tile -> address events (round-robin, FIFO)
    EventRouterModel   event_router    path-integration router: rates, phases, torus wrap
    EventCounterModel  event_counter   per-tile saturating counters on a register port

:class:`RouterModel` is the router's arithmetic at the level of neuron steps (no clock,
no handshake), for the SLAM loop: ``RouterModel(shape).step(rates) -> shifts`` and
``.route(addresses, shifts)``. :func:`float_router_shifts` is the same phase rule in
float64, the reference the fixed-point router is checked against.

Fixed point: a rate or phase is a two's complement word of ``rate_w`` bits with ``frac``
fractional bits, value = word / 2^frac cells (per neuron step for a rate). Reset is
synchronous and active high in every module.

The router rule (per axis, per neuron step; ``rtl_models/README.md``)::

    s = p + r;  s >= 1/2: shift +1, p = s - 1;  s < -1/2: shift -1, p = s + 1;  else shift 0, p = s

so p stays in [-1/2, 1/2) and, with |r| < 1/2, one shift per axis per step suffices.
The router holds rates and phases only, never a position (docs/design.md#router-findings:
the pose is what the spikes say).
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import ParameterError

__all__ = [
    "RATE_W",
    "FRAC",
    "rate_words",
    "words_to_rates",
    "saturate_rate_words",
    "to_unsigned",
    "to_signed",
    "float_router_shifts",
    "phase_step",
    "RouterModel",
    "AerEncoderModel",
    "EventRouterModel",
    "EventCounterModel",
    "router_state_bits",
    "clog2",
    "stimulus_cycles",
]

RATE_W, FRAC = 26, 24  # the router's default word: 2 integer bits (sign and one), 24 fractional


def clog2(n: int) -> int:
    """Verilog's $clog2: the bits needed to count n values (0 for n <= 1)."""
    return max(int(n) - 1, 0).bit_length()


def _index_width(n: int) -> int:
    """Width of an index into n entries, as the RTL declares it: (n > 1) ? $clog2(n) : 1."""
    return clog2(n) if n > 1 else 1


def _check_int(name: str, v: Any, lo: int, hi: int | None = None) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo or (hi is not None and v > hi):
        bound = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise ParameterError(f"{name}: expected an integer {bound}, got {v!r}")
    return int(v)


def _check_word(rate_w: int, frac: int) -> tuple[int, int]:
    rate_w = _check_int("rate_w", rate_w, 4, 62)
    frac = _check_int("frac", frac, 2, 60)
    if rate_w < frac + 2:
        raise ParameterError(f"rate_w = {rate_w} must be at least frac + 2 = {frac + 2} (the sum p + r "
                             "reaches +-1)")
    return rate_w, frac


# ---------------------------------------------------------------------------------------
# Fixed point
# ---------------------------------------------------------------------------------------

def rate_words(rates: ArrayLike, rate_w: int = RATE_W, frac: int = FRAC) -> NDArray[np.int64]:
    """Float rates (cells per step) -> signed words: round to nearest (ties to even), then
    clip to the ``rate_w``-bit two's complement range. The router saturates further to
    |r| < 1/2 (:func:`saturate_rate_words`)."""
    rate_w, frac = _check_word(rate_w, frac)
    r = np.asarray(rates, dtype=np.float64)
    if not np.all(np.isfinite(r)):
        raise ParameterError("rates: contain NaN or infinite values")
    lo, hi = -(1 << (rate_w - 1)), (1 << (rate_w - 1)) - 1
    return np.clip(np.rint(np.ldexp(r, frac)), lo, hi).astype(np.int64)


def words_to_rates(words: ArrayLike, frac: int = FRAC) -> NDArray[np.float64]:
    """Signed words -> float cells (exact for words below 2^53)."""
    return np.ldexp(np.asarray(words, dtype=np.int64).astype(np.float64), -int(frac))


def saturate_rate_words(words: ArrayLike, frac: int = FRAC) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """The router's write saturation: words beyond +-(2^(frac-1) - 1), i.e. |r| >= 1/2,
    become that bound; returns (words, saturated per entry)."""
    w = np.asarray(words, dtype=np.int64)
    lim = (1 << (int(frac) - 1)) - 1
    return np.clip(w, -lim, lim), np.abs(w) > lim


def to_unsigned(value: int, width: int) -> int:
    """A signed integer as the ``width``-bit pattern a port carries."""
    return int(value) & ((1 << width) - 1)


def to_signed(value: int, width: int) -> int:
    """A ``width``-bit pattern as a two's complement integer."""
    v = int(value) & ((1 << width) - 1)
    return v - (1 << width) if v >> (width - 1) else v


def phase_step(phase: NDArray[np.int64], rate: NDArray[np.int64], frac: int = FRAC
               ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """One neuron step of the phase rule on integer words: (new phase, shift in {-1, 0, 1})."""
    half, one = 1 << (frac - 1), 1 << frac
    s = phase + rate
    up, down = s >= half, s < -half
    shift = up.astype(np.int64) - down.astype(np.int64)
    return s - shift * one, shift


def float_router_shifts(rates: ArrayLike, n_steps: int, phase: ArrayLike | None = None
                        ) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """The router's phase rule in float64: ``shifts`` (n_steps, 3) and the final phase (3,).

    ``rates`` (cells per step) is (3,) for a constant rate or (n_steps, 3); ``phase`` is
    the starting phase (0 by default). No saturation: |rate| < 1/2 is the caller's duty.
    """
    n_steps = _check_int("n_steps", n_steps, 0)
    r = np.broadcast_to(np.asarray(rates, dtype=np.float64), (n_steps, 3))
    p = np.zeros(3) if phase is None else np.array(phase, dtype=np.float64).reshape(3)
    shifts = np.zeros((n_steps, 3), dtype=np.int64)
    for k in range(n_steps):
        s = p + r[k]
        up, down = s >= 0.5, s < -0.5
        shifts[k] = up.astype(np.int64) - down.astype(np.int64)
        p = s - shifts[k]
    return shifts, p


# ---------------------------------------------------------------------------------------
# The router at the level of neuron steps
# ---------------------------------------------------------------------------------------


def stimulus_cycles(stimulus: Mapping[str, Sequence[Any]], inputs: Sequence[str], where: str = "") -> int:
    """The cycles of a stimulus (input port -> one value a cycle): every port named must be
    an input and all must be as long; else a ParameterError (``where`` prefixes it)."""
    unknown = sorted(set(stimulus) - set(inputs))
    if unknown:
        raise ParameterError(f"{where}stimulus for unknown input {unknown[0]!r} (inputs: {', '.join(inputs)})")
    lengths = {len(v) for v in stimulus.values()}
    if len(lengths) != 1:
        raise ParameterError(f"{where}stimulus ports of different lengths {sorted(lengths)}")
    return lengths.pop()


class RouterModel:
    """The event router of one network per neuron step: rates and phases, nothing else.

    Parameters
    ----------
    shape : cells per axis (n_x, n_y, n_3), each >= 1; the router wraps addresses on this
        torus. (24, 24, 36), the heading network's grid (docs/design.md#pose-cell-parameters).
    rate_w, frac : word width and fractional bits (rate_w >= frac + 2); 26 and 24: a rate in
        steps of 2^-24 cells, fine enough that the RTL loop ends where the float router does
        (docs/design.md#rtl-router-in-the-loop).

    Attributes
    ----------
    rate_word, phase_word : int64 arrays (3,), the registers (signed words).
    rate_saturated : sticky flag, a rate was saturated to |r| < 1/2 (cleared by reset).
    """

    def __init__(self, shape: Sequence[int] = (24, 24, 36), rate_w: int = RATE_W, frac: int = FRAC) -> None:
        shp = tuple(int(n) for n in shape)
        if len(shp) != 3 or any(n < 1 for n in shp):
            raise ParameterError(f"router shape: need 3 axes of >= 1 cells, got {tuple(shape)}")
        self.shape = shp
        self.rate_w, self.frac = _check_word(rate_w, frac)
        self._n = np.array(shp, dtype=np.int64)
        self.reset()

    def reset(self) -> None:
        """The RTL's reset: rates, phases and the flag to 0."""
        self.rate_word = np.zeros(3, dtype=np.int64)
        self.phase_word = np.zeros(3, dtype=np.int64)
        self.rate_saturated = False

    # --- registers --------------------------------------------------------------------
    def _words(self, rates: ArrayLike) -> NDArray[np.int64]:
        a = np.asarray(rates)
        if a.dtype.kind in "iu":
            return a.astype(np.int64)
        return rate_words(a, self.rate_w, self.frac)

    def set_rates(self, rates: ArrayLike) -> bool:
        """Write the three rates: floats (cells per step) are rounded to words, integers
        are words. Returns whether any was saturated (the flag is sticky)."""
        w = np.broadcast_to(self._words(rates), (3,))
        w, sat = saturate_rate_words(w, self.frac)
        self.rate_word = w.copy()
        self.rate_saturated |= bool(sat.any())
        return bool(sat.any())

    def state(self) -> dict[str, NDArray[np.int64]]:
        """Everything the router holds: its rate and phase words."""
        return {"rate_word": self.rate_word.copy(), "phase_word": self.phase_word.copy()}

    @property
    def rate_cells(self) -> NDArray[np.float64]:
        return words_to_rates(self.rate_word, self.frac)

    @property
    def phase_cells(self) -> NDArray[np.float64]:
        """The sub-cell remainder per axis, in [-1/2, 1/2) cells."""
        return words_to_rates(self.phase_word, self.frac)

    # --- stepping ---------------------------------------------------------------------
    def step(self, rates: ArrayLike | None = None) -> NDArray[np.int64]:
        """One neuron step (with new rates first, if given): the shifts (3,) in {-1, 0, 1}."""
        if rates is not None:
            self.set_rates(rates)
        self.phase_word, shift = phase_step(self.phase_word, self.rate_word, self.frac)
        return shift

    def step_many(self, rates: ArrayLike, n_steps: int | None = None) -> NDArray[np.int64]:
        """``n_steps`` steps with a rate per step ((n_steps, 3), or (3,) held): shifts (n_steps, 3).

        Vectorised and equal to calling :meth:`step` per row: with the phase in
        [-1/2, 1/2) the cumulative shift after k steps is floor((p_0 + sum_k r + 1/2) / 1),
        which the rule reaches one shift at a time because |r| < 1/2.
        """
        a = np.asarray(rates)
        if a.ndim == 1:
            if n_steps is None:
                raise ParameterError("step_many: a constant rate needs n_steps")
            a = np.broadcast_to(a, (int(n_steps), 3))
        if a.ndim != 2 or a.shape[1] != 3 or (n_steps is not None and a.shape[0] != n_steps):
            raise ParameterError(f"step_many: rates of shape {a.shape}, expected (n_steps, 3)")
        w = self._words(a)
        w, sat = saturate_rate_words(w, self.frac)
        self.rate_saturated |= bool(sat.any())
        if w.shape[0] == 0:
            return np.zeros((0, 3), dtype=np.int64)
        half = 1 << (self.frac - 1)
        total = self.phase_word[None, :] + np.cumsum(w, axis=0) + half  # |total| < 2^62 for < 2^38 steps
        cum = total >> self.frac                                        # floor division by 2^frac
        shifts = np.diff(np.vstack([np.zeros((1, 3), dtype=np.int64), cum]), axis=0)
        self.phase_word = total[-1] - half - (cum[-1] << self.frac)
        self.rate_word = w[-1].copy()
        return shifts

    def route(self, addresses: ArrayLike, shifts: ArrayLike) -> NDArray[np.int64]:
        """Target addresses ((..., 3) cell indices) of a step's events: (a + shift) mod n per axis."""
        a = np.asarray(addresses, dtype=np.int64)
        if a.shape[-1:] != (3,):
            raise ParameterError(f"route: addresses of shape {a.shape}, expected (..., 3)")
        return (a + np.asarray(shifts, dtype=np.int64)) % self._n

    def route_rows(self, rows: ArrayLike, shifts: ArrayLike) -> NDArray[np.int64]:
        """:meth:`route` for flat cell indices (C order over ``shape``), as the networks keep spikes."""
        coords = np.stack(np.unravel_index(np.asarray(rows, dtype=np.int64), self.shape), axis=-1)
        return np.ravel_multi_index(tuple(np.moveaxis(self.route(coords, shifts), -1, 0)), self.shape)


# ---------------------------------------------------------------------------------------
# Cycle-accurate models
# ---------------------------------------------------------------------------------------

def _popcount(x: int) -> int:
    return bin(x).count("1")


def _as_int_vector(v: Any, width: int) -> int:
    """A port value given as an int, or as a bool/int array of bits (index 0 = bit 0)."""
    if isinstance(v, (int, np.integer)):
        return int(v) & ((1 << width) - 1)
    bits = np.asarray(v).astype(bool).ravel()
    if bits.size != width:
        raise ParameterError(f"bit vector of {bits.size} entries for a {width}-bit port")
    return int.from_bytes(np.packbits(bits, bitorder="little").tobytes(), "little")


class _CycleModel:
    """Common ``run`` over a stimulus: one output row per cycle, all before the edge."""

    module = ""

    def ports(self) -> tuple[list[tuple[str, int]], list[tuple[str, int]]]:
        raise NotImplementedError

    def verilog_params(self) -> dict[str, int]:
        raise NotImplementedError

    def cycle(self, **inputs: Any) -> dict[str, int]:
        raise NotImplementedError

    def run(self, stimulus: Mapping[str, ArrayLike]) -> dict[str, NDArray[np.int64]]:
        """Step ``n`` cycles; ``stimulus`` maps each input port to n values (missing ports
        are 0). Returns each output port as an int64 array of n values."""
        ins, outs = self.ports()
        names = [n for n, _ in ins]
        n = stimulus_cycles(stimulus, names, f"{self.module}: ")
        cols = {k: stimulus[k] for k in names if k in stimulus}
        result = {name: np.zeros(n, dtype=np.int64) for name, _ in outs}
        for t in range(n):
            o = self.cycle(**{k: v[t] for k, v in cols.items()})
            for name, _ in outs:
                result[name][t] = o[name]
        return result


class AerEncoderModel(_CycleModel):
    """Cycle model of ``aer_encoder``: round-robin arbiter, FIFO, drop counting.

    Parameters
    ----------
    n : spike inputs, the neurons of the tile (1..4096); 64, a tile's column count.
    depth : FIFO entries (1..4096); 8.
    cnt_w : width of the saturating dropped-event counter (bits, 1..62); 16.
    """

    module = "aer_encoder"

    def __init__(self, n: int = 64, depth: int = 8, cnt_w: int = 16) -> None:
        self.n = _check_int("n", n, 1, 4096)
        self.depth = _check_int("depth", depth, 1, 4096)
        self.cnt_w = _check_int("cnt_w", cnt_w, 1, 62)
        self.addr_w = _index_width(self.n)
        self.drop_w = clog2(self.n + 1)
        self.reset()

    def verilog_params(self) -> dict[str, int]:
        return {"N": self.n, "DEPTH": self.depth, "CNT_W": self.cnt_w}

    def ports(self):
        return ([("rst", 1), ("step", 1), ("spikes", self.n), ("clear", 1), ("out_ready", 1)],
                [("out_valid", 1), ("out_addr", self.addr_w), ("overflow", 1), ("dropped", self.cnt_w),
                 ("drop_inc", self.drop_w), ("busy", 1)])

    def reset(self) -> None:
        self.pending = 0
        self.rr_ptr = 0
        self.mem = [0] * self.depth  # contents are not reset in the RTL; out_addr masks them
        self.wr_ptr = self.rd_ptr = self.count = 0
        self.overflow = 0
        self.dropped = 0

    def _grant(self) -> int:
        """Round-robin: the lowest pending index >= rr_ptr, else the lowest pending index."""
        hi = (self.pending >> self.rr_ptr) << self.rr_ptr
        src = hi if hi else self.pending
        return (src & -src).bit_length() - 1

    def cycle(self, rst: int = 0, step: int = 0, spikes: Any = 0, clear: int = 0, out_ready: int = 0
              ) -> dict[str, int]:
        spikes = _as_int_vector(spikes, self.n)
        out_valid = int(self.count != 0)
        out_addr = self.mem[self.rd_ptr] if out_valid else 0
        grant_any = self.pending != 0
        g = self._grant() if grant_any else 0
        pop = bool(out_valid and out_ready)
        push = grant_any and (self.count != self.depth or pop)
        lost = int(grant_any and not push)
        keep = self.pending & ~(1 << g) if grant_any else self.pending
        collide = keep & spikes if step else 0
        drop_inc = _popcount(collide) + lost
        out = {"out_valid": out_valid, "out_addr": out_addr, "overflow": self.overflow,
               "dropped": self.dropped, "drop_inc": drop_inc, "busy": int(grant_any or out_valid)}
        if rst:
            self.reset()
            return out
        self.pending = keep | (spikes if step else 0)
        if grant_any:
            self.rr_ptr = (g + 1) % self.n
        if push:
            self.mem[self.wr_ptr] = g
            self.wr_ptr = (self.wr_ptr + 1) % self.depth
        if pop:
            self.rd_ptr = (self.rd_ptr + 1) % self.depth
        self.count += int(push) - int(pop)
        self.overflow = int((self.overflow and not clear) or drop_inc > 0)
        self.dropped = min((0 if clear else self.dropped) + drop_inc, (1 << self.cnt_w) - 1)
        return out


class EventRouterModel(_CycleModel):
    """Cycle model of ``event_router``: register port, phase rule per strobe, one pipeline
    stage with valid/ready, torus wrap. Its arithmetic is :class:`RouterModel`'s.

    Register map (``reg_addr``): 0-2 rate x, y, z (write, read); 3 status (bit 0 rate_sat;
    write 1 to clear); 4-6 phase x, y, z (read only); 7 reads 0.
    """

    module = "event_router"

    def __init__(self, shape: Sequence[int] = (24, 24, 36), rate_w: int = RATE_W, frac: int = FRAC) -> None:
        self.router = RouterModel(shape, rate_w, frac)
        self.shape = self.router.shape
        self.rate_w, self.frac = self.router.rate_w, self.router.frac
        self.widths = tuple(_index_width(n) for n in self.shape)
        self.reset()

    def verilog_params(self) -> dict[str, int]:
        nx, ny, nz = self.shape
        return {"NX": nx, "NY": ny, "NZ": nz, "RATE_W": self.rate_w, "FRAC": self.frac}

    def ports(self):
        xw, yw, zw = self.widths
        return ([("rst", 1), ("step", 1), ("reg_we", 1), ("reg_re", 1), ("reg_addr", 3),
                 ("reg_wdata", self.rate_w), ("in_valid", 1), ("in_x", xw), ("in_y", yw), ("in_z", zw),
                 ("out_ready", 1)],
                [("in_ready", 1), ("out_valid", 1), ("out_x", xw), ("out_y", yw), ("out_z", zw),
                 ("reg_rdata", self.rate_w), ("rate_sat", 1), ("shift_x", 2), ("shift_y", 2), ("shift_z", 2)])

    def reset(self) -> None:
        self.router.reset()
        self.shift = np.zeros(3, dtype=np.int64)
        self.out_valid = 0
        self.out_addr = [0, 0, 0]
        self.reg_rdata = 0
        self.rate_sat = 0

    def _wrap(self, a: int, s: int, axis: int) -> int:
        """event_router_wrap: (a + s) mod n for a < n; other addresses a + s truncated."""
        n, w = self.shape[axis], self.widths[axis]
        if s == 1:
            return 0 if a == n - 1 else (a + 1) & ((1 << w) - 1)
        if s == -1:
            return n - 1 if a == 0 else a - 1
        return a

    def cycle(self, rst: int = 0, step: int = 0, reg_we: int = 0, reg_re: int = 0, reg_addr: int = 0,
              reg_wdata: int = 0, in_valid: int = 0, in_x: int = 0, in_y: int = 0, in_z: int = 0,
              out_ready: int = 0) -> dict[str, int]:
        r = self.router
        in_ready = int((not self.out_valid) or bool(out_ready))
        out = {"in_ready": in_ready, "out_valid": self.out_valid, "out_x": self.out_addr[0],
               "out_y": self.out_addr[1], "out_z": self.out_addr[2], "reg_rdata": self.reg_rdata,
               "rate_sat": self.rate_sat, "shift_x": to_unsigned(self.shift[0], 2),
               "shift_y": to_unsigned(self.shift[1], 2), "shift_z": to_unsigned(self.shift[2], 2)}
        if rst:
            self.reset()
            return out
        reg_addr = int(reg_addr) & 7
        # the read sees the registers before this edge
        if reg_re:
            if reg_addr < 3:
                self.reg_rdata = to_unsigned(r.rate_word[reg_addr], self.rate_w)
            elif reg_addr == 3:
                self.reg_rdata = self.rate_sat
            elif reg_addr < 7:
                self.reg_rdata = to_unsigned(r.phase_word[reg_addr - 4], self.rate_w)
            else:
                self.reg_rdata = 0
        # events take the shift of the current step
        if in_ready:
            self.out_valid = int(bool(in_valid))
            if in_valid:
                self.out_addr = [self._wrap(int(a), int(s), ax)
                                 for ax, (a, s) in enumerate(zip((in_x, in_y, in_z), self.shift))]
        # the strobe uses the rates before this cycle's write
        if step:
            r.phase_word, self.shift = phase_step(r.phase_word, r.rate_word, self.frac)
        sat_now = False
        if reg_we and reg_addr < 3:
            w, sat = saturate_rate_words(np.array([to_signed(reg_wdata, self.rate_w)]), self.frac)
            r.rate_word[reg_addr] = w[0]
            sat_now = bool(sat[0])
            r.rate_saturated |= sat_now
        clear_sat = bool(reg_we and reg_addr == 3 and (int(reg_wdata) & 1))
        self.rate_sat = int((self.rate_sat and not clear_sat) or sat_now)
        return out


class EventCounterModel(_CycleModel):
    """Cycle model of ``event_counter``: three saturating counters per tile.

    Counter ``3 t + k`` counts kind k (0 row activations, 1 spikes, 2 dropped) of tile t;
    read address ``(t << 2) | k``. :meth:`add` adds whole per-tile counts at once, which
    equals that many cycles of unit increments because saturation is monotone.

    Parameters
    ----------
    n_tiles : tiles counted (1..65536); 4.
    cnt_w : width of each saturating counter (bits, 1..62); 32: it saturates at 4.3e9 events.
    inc_w : width of an increment (bits, 1..cnt_w); 1: one event a cycle.
    """

    module = "event_counter"
    KINDS = ("row_activations", "spikes", "dropped")

    def __init__(self, n_tiles: int = 4, cnt_w: int = 32, inc_w: int = 1) -> None:
        self.n_tiles = _check_int("n_tiles", n_tiles, 1, 1 << 16)
        self.cnt_w = _check_int("cnt_w", cnt_w, 1, 62)
        self.inc_w = _check_int("inc_w", inc_w, 1, self.cnt_w)
        self.tile_w = _index_width(self.n_tiles)
        self.addr_w = self.tile_w + 2
        self.max_count = (1 << self.cnt_w) - 1
        self.reset()

    def verilog_params(self) -> dict[str, int]:
        return {"N_TILES": self.n_tiles, "CNT_W": self.cnt_w, "INC_W": self.inc_w}

    def ports(self):
        w = self.n_tiles * self.inc_w
        return ([("rst", 1), ("clear", 1), ("row_inc", w), ("spike_inc", w), ("drop_inc", w),
                 ("rd_en", 1), ("rd_addr", self.addr_w)],
                [("rd_valid", 1), ("rd_data", self.cnt_w)])

    def reset(self) -> None:
        self.counts = np.zeros((self.n_tiles, 3), dtype=np.int64)
        self.rd_valid = 0
        self.rd_data = 0

    def unpack(self, packed: int) -> NDArray[np.int64]:
        """A packed increment port -> per-tile increments (tile t at bits [t INC_W +: INC_W])."""
        m = (1 << self.inc_w) - 1
        return np.array([(int(packed) >> (t * self.inc_w)) & m for t in range(self.n_tiles)], dtype=np.int64)

    def pack(self, increments: ArrayLike) -> int:
        """Per-tile increments (each < 2^INC_W) -> the packed port value."""
        inc = np.asarray(increments, dtype=np.int64).reshape(self.n_tiles)
        if np.any(inc < 0) or np.any(inc >= 1 << self.inc_w):
            raise ParameterError(f"increments must be in [0, {(1 << self.inc_w) - 1}]")
        return sum(int(v) << (t * self.inc_w) for t, v in enumerate(inc))

    def read(self, tile: int, kind: int) -> int:
        """The register at {tile, kind} as the RTL returns it (0 off the map)."""
        if 0 <= tile < self.n_tiles and 0 <= kind < 3:
            return int(self.counts[tile, kind])
        return 0

    def add(self, row_activations: ArrayLike = 0, spikes: ArrayLike = 0, dropped: ArrayLike = 0) -> None:
        """Add per-tile counts (any size >= 0), saturating: the SLAM loop's bulk update."""
        inc = np.stack([np.broadcast_to(np.asarray(v, dtype=np.int64), (self.n_tiles,))
                        for v in (row_activations, spikes, dropped)], axis=1)
        if np.any(inc < 0):
            raise ParameterError("counter increments must be >= 0")
        self.counts = np.minimum(self.counts + np.minimum(inc, self.max_count), self.max_count)

    def totals(self) -> dict[str, int]:
        return {k: int(self.counts[:, i].sum()) for i, k in enumerate(self.KINDS)}

    def cycle(self, rst: int = 0, clear: int = 0, row_inc: int = 0, spike_inc: int = 0, drop_inc: int = 0,
              rd_en: int = 0, rd_addr: int = 0) -> dict[str, int]:
        out = {"rd_valid": self.rd_valid, "rd_data": self.rd_data}
        if rst:
            self.reset()
            return out
        rd_addr = int(rd_addr) & ((1 << self.addr_w) - 1)
        self.rd_valid = int(bool(rd_en))
        if rd_en:
            self.rd_data = self.read(rd_addr >> 2, rd_addr & 3)
        inc = np.stack([self.unpack(v) for v in (row_inc, spike_inc, drop_inc)], axis=1)
        base = np.zeros_like(self.counts) if clear else self.counts
        self.counts = np.minimum(base + inc, self.max_count)
        return out


def router_state_bits(shape: Sequence[int], rate_w: int = RATE_W) -> dict[str, int]:
    """Flip-flops ``event_router`` must have, by register: what the synthesis test counts."""
    widths = [_index_width(int(n)) for n in shape]
    return {"rates": 3 * rate_w, "phases": 3 * rate_w, "shifts": 3 * 2, "out_valid": 1,
            "out_address": sum(widths), "reg_rdata": rate_w, "rate_sat": 1}
