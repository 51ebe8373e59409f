"""The digital-loihi-sanafe profile against SANA-FE (sanafe 2.2.9) and its bundled loihi.yaml.

sanafe is a dependency (pyproject.toml): without it these tests skip, and under `make test`
(MEMSLAM_REQUIRE_ALL=1) they fail, naming it (conftest.py).

The agreement bound, 5 %, is the acceptance bound of the issue that asked for this profile,
not a property of either model. On the same counts memslam's ledger and SANA-FE price the
same events at the same prices except one: SANA-FE charges its soma's energy_spike_out for
every neuron that fires, and memslam's ledger has no per-spike price (docs/design.md#energy-ledger).
test_the_difference_is_the_spike_out_energy checks that this is all of the difference.
"""

from __future__ import annotations

import sys
from importlib import resources

import numpy as np
import pytest

from conftest import REQUIRE_ALL
from hwsim.energy import load_profile
from hwsim.errors import MemslamError

U = float(np.finfo(float).eps) / 2
BOUND = 0.05  # the acceptance bound (see the module docstring)


def _require_sanafe():
    try:
        import sanafe  # noqa: F401
    except ImportError as exc:
        if REQUIRE_ALL:
            pytest.fail(f"`make test` runs every test, and this one needs sanafe (pip install sanafe==2.2.9), "
                        f"which is missing: {exc}", pytrace=False)
        pytest.skip(f"sanafe is missing: {exc} (pip install sanafe==2.2.9)")


@pytest.fixture(scope="module")
def loihi_yaml():
    """The units of SANA-FE's bundled loihi.yaml, by name -> attributes."""
    _require_sanafe()
    import yaml

    doc = yaml.safe_load((resources.files("sanafe.examples") / "loihi.yaml").read_text(encoding="utf-8"))
    (tile,) = doc["architecture"]["tile"]
    (core,) = tile["core"]
    units = {"tile": tile["attributes"]}
    for kind in ("axon_in", "soma", "dendrite", "synapse", "axon_out"):
        for unit in core[kind]:
            units[unit["name"]] = unit["attributes"]
    return units


@pytest.fixture(scope="module")
def check():
    _require_sanafe()
    from hwsim.sanafe_check import sanafe_check

    r = sanafe_check()
    print(f"\nSANA-FE {r['sanafe_energy_j']:.6e} J; {r['profile']} {r['memslam_energy_j']:.6e} J "
          f"({r['relative_difference']:+.2%}); {r['baseline_profile']} {r['baseline_energy_j']:.6e} J "
          f"({r['baseline_relative_difference']:+.2%})")
    return r


def test_profile_prices_are_those_of_the_bundled_loihi_yaml(loihi_yaml):
    p = load_profile("digital-loihi-sanafe")
    y = loihi_yaml
    assert p.kind == "digital" and not p.analog_neuron
    assert any("SANA-FE 2.2.9, bundled loihi.yaml" in s for s in p.sources)
    lif = y["loihi_lif"]
    assert p.neuron_step_j == pytest.approx(lif["energy_access_neuron"] + lif["energy_update_neuron"], rel=4 * U)
    assert p.synaptic_event_j == y["loihi_dense_synapse"]["energy_process_spike"]
    assert p.driver_row_activation_j == y["loihi_dendrites"]["energy_update"]
    assert p.routing_delivery_j == pytest.approx(y["loihi_out"]["energy_message_out"]
                                                 + y["loihi_in"]["energy_message_in"], rel=4 * U)
    t = y["tile"]
    hops = [t[f"energy_{d}_hop"] for d in ("north", "east", "south", "west")]
    assert p.routing_hop_j == pytest.approx(sum(hops) / 4, rel=4 * U)
    assert p.static_tile_w == p.static_neuron_w == 0.0  # loihi.yaml has no static power


def test_the_check_network_meets_the_premises_of_the_mapping(check):
    s = check["sanafe"]
    p = load_profile("digital-loihi-sanafe")
    assert s["neuron_updates"] == s["n_neurons"] * s["timesteps"]  # forced updates = memslam's neuron steps
    assert s["east_west_hops"] == s["north_south_hops"] == s["messages"] > 0
    assert s["mean_hops"] == p.routing_mean_hops
    assert s["energy_j"]["dendrite"] == 0.0
    assert 0.1 * s["n_neurons"] * s["timesteps"] < s["neurons_fired"]  # a good fraction spikes


def test_memslam_agrees_with_sanafe_within_the_bound(check):
    assert check["sanafe_energy_j"] > 0
    assert abs(check["relative_difference"]) <= BOUND, check["relative_difference"]


def test_the_difference_is_the_spike_out_energy(check, loihi_yaml):
    s, m = check["sanafe"], check["memslam_breakdown_j"]
    e = s["energy_j"]
    tol = 1e-9 * e["total"]  # SANA-FE sums its events one at a time
    assert m["synaptic_reads"] == pytest.approx(e["synapse"], abs=tol)
    assert m["routing"] == pytest.approx(e["network"], abs=tol)
    spike_out_j = s["neurons_fired"] * loihi_yaml["loihi_lif"]["energy_spike_out"]
    assert m["neurons"] == pytest.approx(e["soma"] - spike_out_j, abs=tol)
    assert check["sanafe_energy_j"] - check["memslam_energy_j"] == pytest.approx(spike_out_j, abs=tol)


def test_ablation_the_davies_profile_misses_the_bound(check):
    # the same counts priced with digital-loihi (Davies et al. 2018 minimums): the check can fail
    assert abs(check["baseline_relative_difference"]) > BOUND, check["baseline_relative_difference"]


def test_a_missing_sanafe_is_a_one_line_error(monkeypatch):
    from hwsim import sanafe_check

    monkeypatch.setitem(sys.modules, "sanafe", None)
    with pytest.raises(MemslamError, match=r"^SANA-FE is missing \(the Python package sanafe") as info:
        sanafe_check.sanafe_check()
    assert "\n" not in str(info.value)
