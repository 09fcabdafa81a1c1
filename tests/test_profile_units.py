"""The unit factors a rig profile may name, against their definitions (not against a copy of
the table): an inch is 25.4 mm exactly, a psi a pound-force per square inch (pound 0.45359237
kg, standard gravity 9.80665 m/s^2), a millibar and a hectopascal 100 Pa."""
from __future__ import annotations

import math

from pipeline.formats.profile import (PROFILE_POSITION_UNITS, PROFILE_PRESSURE_UNITS,
                                      PROFILE_TIME_UNITS)


def test_position_units_are_their_definitions_in_metres():
    inch_m = 25.4 / 1000.0
    assert math.isclose(PROFILE_POSITION_UNITS["in"], inch_m, rel_tol=1e-15)
    assert math.isclose(PROFILE_POSITION_UNITS["cm"], 1 / 100, rel_tol=1e-15)
    assert math.isclose(PROFILE_POSITION_UNITS["um"], 1 / 1_000_000, rel_tol=1e-15)
    assert PROFILE_POSITION_UNITS["µm"] == PROFILE_POSITION_UNITS["um"]


def test_pressure_units_are_their_definitions_in_pascal():
    psi_pa = 0.45359237 * 9.80665 / (0.0254 ** 2)
    assert math.isclose(PROFILE_PRESSURE_UNITS["psi"], psi_pa, rel_tol=1e-12)
    assert PROFILE_PRESSURE_UNITS["mbar"] == PROFILE_PRESSURE_UNITS["hPa"] == 100.0


def test_time_units_are_their_definitions_in_seconds():
    assert math.isclose(PROFILE_TIME_UNITS["min"], 60.0)
    assert math.isclose(PROFILE_TIME_UNITS["us"], 1 / 1_000_000, rel_tol=1e-15)
    assert math.isclose(PROFILE_TIME_UNITS["ns"], 1 / 1_000_000_000, rel_tol=1e-15)
