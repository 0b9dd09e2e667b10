"""The shared checks behind the scenario, platform and floor files: one rule, each caller's
own exception and wording."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from mecanum_mpc.floor import FloorError
from mecanum_mpc.platform import PlatformError
from mecanum_mpc.toml_files import KeyProblem, check_keys
from mecanum_mpc.validation import non_negative_number, positive_number, real_number


def _value_error(name: str, problem: str) -> ValueError:
    return ValueError(f"{name}: {problem}")


def test_unknown_key_comes_before_missing_and_lists_what_is_allowed():
    with pytest.raises(ValueError, match=r"^unknown key 'body\.mas' \(allowed here: a, b\)$"):
        check_keys({"mas": 1}, ("a",), ("b",), "body")
    with pytest.raises(ValueError, match=r"^missing key 'a'$"):
        check_keys({"b": 1}, ("a",), ("b",))
    check_keys({"a": 1}, ("a",), ("b",))  # optional keys may be left out


def test_key_error_factory_and_hint():
    def floor_style(problem: KeyProblem, key: str, detail: str) -> FloorError:
        return FloorError(key, f"is {problem.value}{detail}")

    with pytest.raises(FloorError) as info:
        check_keys({}, ("shape",), (), "patches[0]", error=floor_style)
    assert (info.value.field, info.value.problem) == ("patches[0].shape", "is missing")
    with pytest.raises(ValueError, match=r"missing key 'x': look in \[y\]"):
        check_keys({}, ("x",), missing_hint=lambda table, key: ": look in [y]")


@given(st.floats(allow_nan=True, allow_infinity=True))
def test_number_checks_agree_with_their_definitions(value):
    finite = math.isfinite(value)
    for check, ok in (
        (real_number, finite),
        (positive_number, finite and value > 0.0),
        (non_negative_number, finite and value >= 0.0),
    ):
        if ok:
            assert check("x", value, _value_error) == value
        else:
            with pytest.raises(ValueError, match=r"^x: must be "):
                check("x", value, _value_error)
    if math.isnan(value):
        with pytest.raises(ValueError, match=r"^x: must be finite, got nan$"):
            real_number("x", value, _value_error, allow_infinite=True)
    else:
        assert real_number("x", value, _value_error, allow_infinite=True) == value


def test_bools_and_text_are_not_numbers_and_the_factory_picks_the_type():
    for bad in (True, "1.0", None):
        with pytest.raises(PlatformError) as info:
            positive_number("mass_kg", bad, PlatformError, kind="a real number")
        assert info.value.field == "mass_kg"
        assert info.value.problem == f"must be a real number, got {bad!r}"
    with pytest.raises(ValueError, match=r"^x: must be finite, got nan$"):
        real_number("x", math.nan, _value_error, allow_infinite=True)
    assert real_number("x", -math.inf, _value_error, allow_infinite=True) == -math.inf
    with pytest.raises(ValueError, match=r"^x: must be > 0, got 0$"):
        positive_number("x", 0, _value_error, show=lambda v: f"{v:g}")
