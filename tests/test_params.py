"""Parameter dataclasses: the paper's defaults, validation, TOML round trips."""

from __future__ import annotations

import dataclasses
import math

import pytest

from hwsim import MemristorParams, NeuronParams, load_params, save_params
from hwsim.errors import ParameterError


def test_defaults_are_the_papers():
    m, n = MemristorParams(), NeuronParams()
    assert (m.r_on_ohm, m.r_off_ohm, m.m0_ohm, m.mu_v_m2_per_v_s, m.d_m) == (100, 20e3, 16e3, 1e-14, 10e-9)
    assert (n.c_f, n.v_th_v, n.v_reset_v, n.dt_s) == (9e-7, 0.02, 0.0, 1e-3)


def _printed(value: float, digits: int = 3):
    """A value as printed with ``digits`` significant figures: within half a unit of the last."""
    half_unit = 0.5 * 10 ** (math.floor(math.log10(abs(value))) - digits + 1)
    return pytest.approx(value, rel=0, abs=half_unit)


def test_derived_constants_match_errata():
    m = MemristorParams()
    # docs/errata.md#memristor-constants prints k = -1.99e8 ohm/C, c1 = -2.01e-5 C,
    # c2 = +7.99e-5 C, c5 = -0.362 V s, c6 = +0.643 V s, each to three significant figures
    assert m.k_ohm_per_c == _printed(-1.99e8)
    assert m.c1_c == _printed(-2.01e-5)
    assert m.c2_c == _printed(7.99e-5)
    assert m.c5_v_s == _printed(-0.362)
    assert m.c6_v_s == _printed(0.643)


@pytest.mark.parametrize("kwargs, word", [
    (dict(r_on_ohm=200, m0_ohm=150), "r_on_ohm < m0_ohm < r_off_ohm"),
    (dict(m0_ohm=25e3), "r_on_ohm < m0_ohm < r_off_ohm"),
    (dict(d_m=0.0), "d_m"),
    (dict(mu_v_m2_per_v_s=-1e-14), "mu_v_m2_per_v_s"),
    (dict(r_on_ohm=float("nan")), "finite"),
    (dict(r_off_ohm="big"), "expected a number"),
])
def test_memristor_validation(kwargs, word):
    with pytest.raises(ParameterError, match=word.replace("<", ".")):
        MemristorParams(**kwargs)


@pytest.mark.parametrize("kwargs, word", [
    (dict(c_f=0.0), "c_f"),
    (dict(c_f=-1e-6), "c_f"),
    (dict(dt_s=0.0), "dt_s"),
    (dict(v_th_v=0.01, v_reset_v=0.01), "v_reset_v < v_th_v"),
    (dict(dt_s=float("inf")), "finite"),
])
def test_neuron_validation(kwargs, word):
    with pytest.raises(ParameterError, match=word):
        NeuronParams(**kwargs)


def test_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        NeuronParams().c_f = 1.0  # type: ignore[misc]


@pytest.mark.parametrize("obj, table", [
    (MemristorParams(m0_ohm=12e3), None),
    (NeuronParams(c_f=1e-9, dt_s=1e-4), "neuron"),
])
def test_toml_round_trip(tmp_path, obj, table):
    path = save_params(obj, tmp_path / "p.toml", table=table)
    assert load_params(type(obj), path, table=table) == obj


def test_unknown_key_is_named(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text("c_f = 1e-6\nv_thresh_v = 0.02\n")
    with pytest.raises(ParameterError, match=r"p\.toml: unknown key 'v_thresh_v' for NeuronParams"):
        load_params(NeuronParams, path)


def test_invalid_value_names_file_and_key(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text("[memristor]\nm0_ohm = 50.0\n")
    with pytest.raises(ParameterError, match=r"p\.toml \[memristor\].*m0_ohm"):
        load_params(MemristorParams, path, table="memristor")


@pytest.mark.parametrize("text, word", [("c_f = = 1", "invalid TOML"), (None, "file not found")])
def test_bad_files(tmp_path, text, word):
    path = tmp_path / "p.toml"
    if text is not None:
        path.write_text(text)
    with pytest.raises(ParameterError, match=word):
        load_params(NeuronParams, path)


@pytest.mark.parametrize("value, ok", [(math.inf, True), (3, True), (-math.inf, False), (math.nan, False),
                                       (0.0, False), (True, False)])
def test_check_number_takes_inf_only_when_allowed(value, ok):
    """``allow_inf`` takes +inf (a gate that is off, e.g. ``[ratslam] inject_max_cells``) and
    nothing else it would refuse; without it inf is refused as before."""
    from hwsim.params import check_number

    if ok:
        assert check_number(value, "x", positive=True, allow_inf=True) == float(value)
    else:
        with pytest.raises(ParameterError, match="x: "):
            check_number(value, "x", positive=True, allow_inf=True)
    with pytest.raises(ParameterError, match="must be finite"):
        check_number(math.inf, "x", positive=True)
