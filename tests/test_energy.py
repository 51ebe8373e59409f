"""Hardware profiles and the energy ledger (hwsim.energy).

Ledger values are sums of at most a handful of products of counts and prices, so they
agree with a hand computation to a few roundings whatever the order: ``LEDGER_REL``
(16 u, u = eps / 2). Sums over many terms get u per term. The analog terms are checked
against the neuron model's own integrals.
"""

from __future__ import annotations

import json
import math
import re
from importlib import resources

import numpy as np
import pytest

from hwsim.crossbar import Crossbar, CrossbarConfig, gaussian_kernel_3d, wraparound_weight_matrix
from hwsim.energy import (COMPONENTS, NetworkCounters, Profile, RunCounters, builtin_profiles,
                          counters_from_dict, energy_report, load_counters, load_profile,
                          network_counters, save_counters)
from hwsim.errors import MemslamError, ParameterError
from hwsim.neuron import MLIFPopulation

REQUIRED = ("memristive-paper", "memristive-scaled", "digital-loihi")
U = float(np.finfo(float).eps) / 2
LEDGER_REL = 16 * U  # a sum of <= 6 products, each rounded once, in any order


def test_required_profiles_ship_and_load():
    names = builtin_profiles()
    for name in REQUIRED:
        assert name in names
        p = load_profile(name)
        assert p.name == name and p.sources and p.description


@pytest.mark.parametrize("name", builtin_profiles())
def test_every_number_in_a_profile_has_its_source_in_a_comment(name):
    text = (resources.files("hwsim") / "profiles" / f"{name}.toml").read_text(encoding="utf-8")
    numeric = [ln for ln in text.splitlines() if re.match(r"^\w+\s*=\s*[-+0-9.]", ln)]
    assert numeric, "no numbers found: the pattern is broken"
    for line in numeric:
        assert "#" in line and len(line.split("#", 1)[1].strip()) > 5, f"{name}: no source for: {line}"


def test_loihi_profile_carries_the_design_anchors():
    p = load_profile("digital-loihi")
    assert p.synaptic_event_j == 23.6e-12  # Davies et al. 2018
    assert p.neuron_step_j == 52e-12
    assert p.routing_delivery_j == 1.7e-12
    assert p.routing_hop_j == pytest.approx((3.0e-12 + 4.0e-12) / 2, rel=4 * U)  # the file's 3.5e-12, as printed
    assert load_profile("digital-truenorth").synaptic_event_j == 26e-12  # Merolla et al. 2014


def test_scaled_profile_follows_its_scaling_rule():
    paper, scaled = load_profile("memristive-paper"), load_profile("memristive-scaled")
    s = scaled.neuron_c_f / paper.neuron_c_f
    assert scaled.t_pulse_s == pytest.approx(s * paper.t_pulse_s, rel=LEDGER_REL)
    assert scaled.v_read_v == paper.v_read_v  # voltages are kept
    assert paper.neuron_c_f == 9e-7  # the paper's C (Fig. 1)


def _counters(**kw):
    base = dict(n_tiles=3, tile_rows=64, tile_cols=64, steps=10, n_neurons=100, row_activations=40,
                cell_reads=2560, column_integrations=640, synaptic_events=700, output_spikes=40,
                spikes=72, read_conductance_s=2.5, neuron_c_f=9e-7, neuron_source_j=1e-8, neuron_memristor_j=9e-9,
                neuron_reset_j=5e-10)
    base.update(kw)
    return NetworkCounters(**base)


def test_ledger_components_by_hand():
    p = Profile(name="t", kind="memristive", v_read_v=0.2, t_pulse_s=1e-6, analog_neuron=True,
                neuron_c_f=9e-9, neuron_step_j=1e-15, synaptic_event_j=0.0, driver_row_activation_j=2e-15,
                sensing_power_w=3e-6, routing_delivery_j=1e-12, routing_hop_j=2e-12, routing_mean_hops=1.5,
                static_tile_w=1e-7, static_neuron_w=1e-9)
    n = _counters()
    r = energy_report(RunCounters(duration_s=0.5, networks={"a": n}), p)
    c = r.components_j
    assert tuple(c) == COMPONENTS
    assert c["neurons"] == pytest.approx(1e-8 * (9e-9 / 9e-7) + 1000 * 1e-15, rel=LEDGER_REL)
    assert c["synaptic_reads"] == pytest.approx(0.2**2 * 1e-6 * 2.5, rel=LEDGER_REL)  # V^2 t sum G
    assert c["drivers"] == pytest.approx(40 * 2e-15, rel=LEDGER_REL)
    assert c["sensing"] == pytest.approx(640 * 3e-6 * 1e-6, rel=LEDGER_REL)
    assert c["routing"] == pytest.approx(40 * (1e-12 + 1.5 * 2e-12), rel=LEDGER_REL)
    assert c["static"] == pytest.approx((3 * 1e-7 + 100 * 1e-9) * 0.5, rel=LEDGER_REL)
    # six positive components summed (5 roundings); one quotient each (1 rounding)
    assert r.total_energy_j == pytest.approx(sum(c.values()), rel=2 * 5 * U)
    assert r.average_power_w == pytest.approx(r.total_energy_j / 0.5, rel=2 * U)
    # per spike: the neurons' 72 spikes, not the 40 row reads; 32 of 72 unseen by the synapses
    assert r.energy_per_spike_j == pytest.approx(r.total_energy_j / 72, rel=2 * U)
    assert (r.spikes, r.row_reads) == (72, 40)
    assert r.spikes_unseen_fraction == pytest.approx(32 / 72, rel=2 * U)
    assert r.energy_per_synaptic_event_j == pytest.approx(r.total_energy_j / 700, rel=2 * U)
    # two networks add up
    r2 = energy_report(RunCounters(duration_s=0.5, networks={"a": n, "b": n}), p)
    assert r2.total_energy_j == pytest.approx(2 * r.total_energy_j, rel=LEDGER_REL)


def test_digital_profile_prices_counts_not_analog_terms():
    p = load_profile("digital-loihi")
    n = _counters(neuron_source_j=123.0, read_conductance_s=1e6)  # must not matter
    r = energy_report(RunCounters(duration_s=1.0, networks={"a": n}), p)
    assert r.components_j["synaptic_reads"] == pytest.approx(700 * 23.6e-12, rel=LEDGER_REL)
    assert r.synaptic_read_energy_per_event_j == pytest.approx(23.6e-12, rel=LEDGER_REL)
    assert r.components_j["neurons"] == pytest.approx(1000 * 52e-12, rel=LEDGER_REL)
    assert r.components_j["static"] == 0.0


def _small_run(steps=40):
    grid = (8, 8, 8)
    w = wraparound_weight_matrix(grid, gaussian_kernel_3d(1.0, 1))
    xb = Crossbar.from_weights(w, CrossbarConfig(tile_rows=32, tile_cols=32))
    pop = MLIFPopulation(grid, backend="numpy")
    rng = np.random.default_rng(0)
    spikes = rng.random(w.shape[0]) < 0.1
    rows_read = []
    for _ in range(steps):
        rows_read.append(np.flatnonzero(spikes))
        i = 60e-6 * xb.read_weighted(spikes) + 2.0e-6  # above the 1.25 uA rheobase: spikes within 40 ms
        spikes = pop.step(i.reshape(grid)).ravel()
        xb.count_output_spikes(spikes)
    return xb, pop, rows_read


def test_ledger_on_a_real_run_uses_the_models_own_terms():
    xb, pop, rows_read = _small_run()
    n = network_counters(xb, pop)
    assert n.output_spikes > 0 and n.steps == 40 and n.n_neurons == 512
    assert n.spikes == pop.spike_total >= n.output_spikes  # spikes: the population's own count
    assert network_counters(xb).spikes is None              # no population: not counted
    run = RunCounters(duration_s=pop.t_s, networks={"position": n})
    paper = energy_report(run, load_profile("memristive-paper"))
    scaled = energy_report(run, load_profile("memristive-scaled"))
    assert paper.components_j["neurons"] == pytest.approx(pop.energy_total.source_j, rel=LEDGER_REL)
    assert scaled.components_j["neurons"] == pytest.approx(pop.energy_total.source_j * 1e-11 / 9e-7, rel=LEDGER_REL)
    # the read energy is V^2 t sum(G+ + G-) over every cell of every driven segment,
    # recomputed here from the tiles' dense conductances
    p = load_profile("memristive-paper")
    tile_of = {tuple(rc): k for k, rc in enumerate(xb.tiles.tolist())}
    dense = {k: xb.tile_conductances(k) for k in range(xb.n_tiles)}
    w = xb.effective_weights()
    g_sum, n_terms = 0.0, 0
    for rows in rows_read:
        for r in rows:
            for tc in np.unique(w.indices[w.indptr[r]:w.indptr[r + 1]] // 32):
                gp, gm = dense[tile_of[(r // 32, tc)]]
                g_sum += gp[r % 32].sum() + gm[r % 32].sum()
                n_terms += gp.shape[1] + gm.shape[1]
    # two sums of the same n_terms conductances in different orders: n_terms u each
    assert paper.components_j["synaptic_reads"] == pytest.approx(p.v_read_v**2 * p.t_pulse_s * g_sum,
                                                                 rel=2 * n_terms * U + LEDGER_REL)
    assert scaled.total_energy_j < paper.total_energy_j


def test_counters_json_round_trip(tmp_path):
    xb, pop, _ = _small_run(steps=5)
    run = RunCounters(duration_s=pop.t_s, networks={"position": network_counters(xb, pop, per_tile=True),
                                                    "heading": _counters()})
    path = save_counters(tmp_path / "c.json", run)
    back = load_counters(path)
    assert back == run
    assert back.networks["position"].per_tile["row_activations"] == xb.counters().row_activations.tolist()
    for name in builtin_profiles():
        assert energy_report(back, load_profile(name)).to_dict() == energy_report(run, load_profile(name)).to_dict()


def _doc(**over):
    whole = dict.fromkeys(("n_tiles", "tile_rows", "tile_cols", "row_activations", "cell_reads",
                           "column_integrations", "polarity_toggles", "read_conductance_s", "neuron_c_f",
                           "neuron_source_j", "neuron_memristor_j", "neuron_reset_j"), 0)
    whole.update(steps=10, n_neurons=5, synaptic_events=3, output_spikes=2)
    d = {"format": "memslam-counters", "version": 1, "duration_s": 1.0,   # a whole version-1 file
         "networks": {"a": dict(whole)}}
    if isinstance(over.get("networks"), dict):   # a network's bad counter, in a file that holds every other one
        over["networks"] = {k: {**whole, **v} if isinstance(v, dict) else v for k, v in over["networks"].items()}
    d.update(over)
    return d


@pytest.mark.parametrize("doc, match", [
    ([], "JSON object"),
    (_doc(format="other"), "not a memslam counters file"),
    (_doc(version=7), "unsupported counters version"),
    (_doc(version=True), "unsupported counters version"),
    ({k: v for k, v in _doc().items() if k != "duration_s"}, "missing key 'duration_s'"),
    (_doc(duration_s=0), "duration_s: must be > 0"),
    (_doc(networks={}), "no networks"),
    (_doc(networks={"a": {"steps": -1}}), "counter steps"),
    (_doc(networks={"a": {"stepz": 1}}), "unknown counter 'stepz'"),
    (_doc(networks={"a": {"read_conductance_s": float("nan")}}), "read_conductance_s"),
    (_doc(networks={"a": [1]}), "expected an object"),
])
def test_bad_counters_are_one_line_errors(doc, match):
    with pytest.raises(ParameterError, match=match) as exc:
        counters_from_dict(doc, "f.json")
    assert "\n" not in str(exc.value) and str(exc.value).startswith("f.json")


def test_counters_file_errors(tmp_path):
    with pytest.raises(MemslamError, match="counters file not found"):
        load_counters(tmp_path / "none.json")
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": ')
    with pytest.raises(MemslamError, match="invalid JSON.*line 1"):
        load_counters(bad)
    with pytest.raises(MemslamError, match="Parquet"):
        load_counters(tmp_path / "c.parquet")
    good = tmp_path / "good.json"
    good.write_text(json.dumps(_doc()))
    assert load_counters(good).networks["a"].synaptic_events == 3


def test_profile_errors(tmp_path):
    with pytest.raises(ParameterError, match=r"unknown profile 'nope' \(known: .*digital-loihi"):
        load_profile("nope")
    f = tmp_path / "mine.toml"
    f.write_text('name = "mine"\nkind = "digital"\nsynaptic_event_j = 1e-12\n')
    assert load_profile(str(f)).synaptic_event_j == 1e-12
    f.write_text('name = "mine"\nsynaptic_evnt_j = 1e-12\n')
    with pytest.raises(ParameterError, match="unknown key 'synaptic_evnt_j'"):
        load_profile(str(f))
    f.write_text('name = "mine"\nv_read_v = -1\n')
    with pytest.raises(ParameterError, match="v_read_v: must be >= 0"):
        load_profile(str(f))
    f.write_text('name = "mine"\nkind = "optical"\n')
    with pytest.raises(ParameterError, match="kind"):
        load_profile(str(f))
    with pytest.raises(ParameterError, match="not found"):
        load_profile(str(tmp_path / "missing.toml"))
    f.write_text("name = ")
    with pytest.raises(ParameterError, match="invalid TOML"):
        load_profile(str(f))


def test_report_without_events_has_no_per_event_figures():
    n = NetworkCounters(n_tiles=1, steps=1, n_neurons=1)
    r = energy_report(RunCounters(duration_s=1.0, networks={"a": n}), load_profile("digital-loihi"))
    assert math.isnan(r.energy_per_spike_j)
    assert r.to_dict()["energy_per_synaptic_event_j"] is None
    assert r.total_energy_j == pytest.approx(52e-12, rel=LEDGER_REL)


def test_a_cell_firing_twice_in_a_step_is_two_spikes_and_one_row_read():
    grid = (4, 4, 4)
    xb = Crossbar.from_weights(wraparound_weight_matrix(grid, gaussian_kernel_3d(1.0, 1)),
                               CrossbarConfig(tile_rows=32, tile_cols=32))
    pop = MLIFPopulation(grid, backend="numpy")
    rows = 0
    for _ in range(20):
        spikes = pop.step(np.full(grid, 3e-5)).ravel()   # 30 uA: some steps fire a cell twice
        xb.count_output_spikes(spikes)
        rows += int(np.count_nonzero(spikes))
    n = network_counters(xb, pop)
    assert n.output_spikes == rows and n.spikes == pop.spike_total > rows
    r = energy_report(RunCounters(duration_s=pop.t_s, networks={"a": n}), load_profile("digital-loihi"))
    assert r.spikes_unseen_fraction == pytest.approx(1 - rows / pop.spike_total, rel=2 * U)
    assert r.energy_per_spike_j == pytest.approx(r.total_energy_j / pop.spike_total, rel=2 * U)


def _as_version_1(doc):
    """A counters document as memslam wrote it before the neurons' spikes were counted."""
    old = json.loads(json.dumps(doc))
    old["version"] = 1
    for d in old["networks"].values():
        del d["spikes"]
    return old


def test_energy_is_unchanged_against_the_previous_naming():
    xb, pop, _ = _small_run()
    doc = RunCounters(duration_s=pop.t_s, networks={"position": network_counters(xb, pop), "heading": _counters()}).to_dict()
    assert doc["version"] == 2
    new, old = counters_from_dict(doc), counters_from_dict(_as_version_1(doc))
    assert old.spikes() is None and new.spikes() == pop.spike_total + 72
    for name in builtin_profiles():
        a, b = energy_report(old, load_profile(name)), energy_report(new, load_profile(name))
        assert dict(a.components_j) == dict(b.components_j)      # the same events, the same prices
        assert a.total_energy_j == b.total_energy_j
        assert a.row_reads == b.row_reads == new.row_reads()    # version 1's "spikes" were these
        assert math.isnan(a.energy_per_spike_j) and a.to_dict()["spikes_unseen_fraction"] is None
        assert b.energy_per_spike_j == b.total_energy_j / new.spikes()


def test_version_2_counters_missing_a_count_are_refused():
    doc = RunCounters(duration_s=1.0, networks={"a": _counters()}).to_dict()
    for key in doc["networks"]["a"]:
        bad = json.loads(json.dumps(doc))
        del bad["networks"]["a"][key]
        with pytest.raises(ParameterError, match=f"missing counter {key!r}") as exc:
            counters_from_dict(bad, "f.json")
        assert "\n" not in str(exc.value) and str(exc.value).startswith("f.json: network 'a'")
    doc["networks"]["a"]["spikes"] = None   # explicitly not counted: read, priced, no per-spike figure
    assert counters_from_dict(doc).spikes() is None
    with pytest.raises(ParameterError, match="unknown counter 'spikes'"):   # version 1 had none
        counters_from_dict(dict(doc, version=1))
