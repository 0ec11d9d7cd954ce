"""The argument checks: every refusal is one ValueError starting with the key's name."""

from __future__ import annotations

import math

import numpy as np
import pytest

from eant_torch.checks import (
    check_bool,
    check_choice,
    check_finite,
    check_in_range,
    check_int,
    check_positive,
    check_probability,
    check_rng,
    short_repr,
)


@pytest.mark.parametrize(("call", "expected"), [
    (lambda: check_int("k", 3, 1), 3),
    (lambda: check_int("k", np.int64(0), 0), 0),
    (lambda: check_int("k", None, 1, none_ok=True), None),
    (lambda: check_positive("k", 0, allow_zero=True), 0.0),
    (lambda: check_finite("k", -2.5), -2.5),
    (lambda: check_in_range("k", 1.0, 0.0, 1.0, low_open=True), 1.0),
    (lambda: check_probability("k", 0), 0.0),
    (lambda: check_choice("k", "b", ("a", "b")), "b"),
    (lambda: check_bool("k", False), False),
])
def test_accepted_values_come_back(call, expected) -> None:
    got = call()
    assert got == expected and type(got) is type(expected)


@pytest.mark.parametrize(("call", "message"), [
    (lambda: check_int("k", True, 0), "k must be an integer >= 0, got True"),
    (lambda: check_int("k", 2.0, 0), "k must be an integer >= 0, got 2.0"),
    (lambda: check_int("k", 0, 1), "k must be an integer >= 1, got 0"),
    (lambda: check_int("k", None, 1), "k must be an integer >= 1, got None"),
    (lambda: check_positive("k", 0), "k must be a finite number > 0, got 0"),
    (lambda: check_positive("k", math.inf), "k must be a finite number > 0, got inf"),
    (lambda: check_finite("k", math.nan, none_ok=True), "k must be a finite number or None, got nan"),
    (lambda: check_in_range("k", 1.0, 0.0, 1.0, high_open=True), "k must be a number in [0, 1), got 1.0"),
    (lambda: check_in_range("k", 0.0, 0.0, 1.0, low_open=True), "k must be a number in (0, 1], got 0.0"),
    (lambda: check_probability("k", False), "k must be a number in [0, 1], got False"),
    (lambda: check_probability("k", "0.5"), "k must be a number in [0, 1], got '0.5'"),
    (lambda: check_choice("k", ["a"], ("a", "b")), "k must be one of a, b, got ['a']"),
    (lambda: check_bool("k", 1), "k must be a bool, got 1"),
    (lambda: check_rng(np.random.RandomState(0)), "rng must be a numpy.random.Generator, got RandomState"),
])
def test_refusals_name_the_key_and_the_value(call, message) -> None:
    with pytest.raises(ValueError) as info:
        call()
    assert str(info.value) == message


def test_short_repr_cuts_long_values() -> None:
    assert short_repr("x" * 100) == repr("x" * 100)[:37] + "..." and short_repr(5) == "5"
