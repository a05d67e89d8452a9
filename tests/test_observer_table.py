"""The observer table (``nsomo_cosim.observer_params.OBSERVER_TABLE``): one row per observer, from which the
registry, the FMU's gain parameters and numbers, the C headers' numbers and the gain layout are generated."""

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import pytest

from nsomo_cosim import observers
from nsomo_cosim.fmu import native, spec
from nsomo_cosim.fmu.cache import observer_parameters
from nsomo_cosim.observer_params import (
    DISCRETIZATION_NUMBER,
    GAIN_ROWS,
    OBSERVER_TABLE,
    PAPER_TABLE1,
    Gain,
    _check_gains,
)

#: what docs/fmu.md and the README say each observer accepts (the table must agree)
DOCUMENTED = {"GM": {"euler", "exact", "tustin"}, "SOMO": {"euler", "implicit"},
              "NSOMO": {"euler", "implicit", "exact"}}


@dataclass(frozen=True)
class XParams:
    """A made-up fourth observer: one gain, explicit only."""

    g: object = 3.0
    discretization: str = "euler"
    quadrature: str = "rectangle"
    name: ClassVar[str] = "X"
    number: ClassVar[int] = 4
    discretizations: ClassVar[tuple[str, ...]] = ("euler",)
    gains: ClassVar[tuple[Gain, ...]] = (Gain("g", "1/s", "positive", "X gain"),)

    def __post_init__(self):
        _check_gains(self)


def test_the_table_is_the_registry_and_the_documented_discretisations():
    assert observers.OBSERVERS == ("GM", "SOMO", "NSOMO") == tuple(r.name for r in OBSERVER_TABLE)
    for row in OBSERVER_TABLE:
        assert set(row.discretizations) == DOCUMENTED[row.name]
        assert type(observers.make_observer(row.name, 2)).params_type is row
    assert GAIN_ROWS == (("GM", "K"), ("SOMO", "T"), ("SOMO", "Q"), ("NSOMO", "k"), ("NSOMO", "k2"),
                         ("NSOMO", "mu"), ("NSOMO", "alpha"), ("NSOMO", "beta"))


def test_a_new_row_reaches_the_fmu_variables_and_the_c_header(monkeypatch):
    """One more row, and the FMU's variables, its ``observer`` range and the generated header have it."""
    monkeypatch.setattr(spec, "OBSERVER_TABLE", (*OBSERVER_TABLE, XParams))
    s = spec.observer_spec(2)
    v = s.by_name["x.g[2]"]
    assert (v.causality, v.rule, v.unit, v.start, v.group) == ("parameter", "positive", "1/s", 3.0, "X_G")
    assert s.by_name["observer"].max == 4 and "4 X" in s.by_name["observer"].description
    h = spec.c_header(s)
    assert "#define OBS_X 4" in h
    assert "static const int OBS_DISC_MASK[5] = {0, 13, 3, 7, 1};" in h
    assert "VR_NSOMO_BETA, VR_X_G}" in h and "#define N_GAIN_ROWS 9" in h
    assert "#define VR_X_G " in h
    with pytest.raises(Exception, match="x.g must be"):
        XParams(g=-1.0)


def test_fmu_parameters_come_from_the_row():
    got = observer_parameters("NSOMO", PAPER_TABLE1["NSOMO"])
    assert set(got) == {"observer", "discretization", "quadrature", "nsomo.k", "nsomo.k2", "nsomo.mu",
                        "nsomo.alpha", "nsomo.beta"}
    assert got["nsomo.mu"] == 0.6 and got["observer"] == 3
    assert observer_parameters("SOMO", observers.SOMOParams(residual="full"))["somo.full_residual"] == 1.0


@pytest.mark.skipif(not native.available(), reason="no C compiler")
@pytest.mark.parametrize("row", OBSERVER_TABLE, ids=lambda r: r.name)
def test_the_c_model_accepts_exactly_the_rows_discretisations(row):
    """The compiled update (the FMU's model.c, through the whole-log library) accepts each documented
    discretisation of the row and refuses the others with the row's list in its message."""
    lib = native.load(2)
    gains = native._gains(PAPER_TABLE1[row.name], (), 2)[0]
    for disc, number in DISCRETIZATION_NUMBER.items():
        err = native.ctypes.create_string_buffer(512)
        inst = lib.nsomo_observer_new(row.number, number, 0, 0, native._ptr(np.ascontiguousarray(gains)), err, 512)
        if disc in DOCUMENTED[row.name]:
            assert inst, (row.name, disc, err.value)
            lib.nsomo_observer_free(inst)
        else:
            assert not inst, (row.name, disc)
            text = ", ".join(f"{DISCRETIZATION_NUMBER[d]} {d}" for d in row.discretizations)
            assert f"discretization {number} is not one of {row.name}'s ({text})" in err.value.decode()
    err = native.ctypes.create_string_buffer(512)
    assert not lib.nsomo_observer_new(9, 0, 0, 0, native._ptr(np.ascontiguousarray(gains)), err, 512)
    assert "observer 9 is not one of the table's" in err.value.decode()
