"""common.values: the one JSON-safe conversion (the spec's hash and the store's manifest use it)
and the one equality of parameter values (the report finds episodes by it)."""

import json
import math
from types import MappingProxyType

import numpy as np

from vsexp.common import values
from vsexp.common.values import canonical_json, jsonable, same_value
from vsexp.config import spec
from vsexp.report import data


def test_jsonable_gives_strict_json_of_numpy_tuples_mappings_and_non_finite_floats():
    v = {"a": (np.float64(0.1), np.int64(3), np.bool_(True)), 2: np.array([[1.0, np.inf]]),
         "m": MappingProxyType({"z": -math.inf, "n": float("nan")})}
    out = jsonable(v)
    assert out == {"a": [0.1, 3, True], "2": [[1.0, "inf"]], "m": {"z": "-inf", "n": "nan"}}
    assert json.loads(json.dumps(out, allow_nan=False)) == out
    assert canonical_json({"b": 1, "a": (2.5,)}) == '{"a":[2.5],"b":1}'
    assert spec.canonical_json is canonical_json and spec.jsonable is jsonable  # one of each


def test_same_value_compares_numbers_with_a_tolerance_and_the_rest_as_json():
    assert same_value(1, 1.0) and same_value([0.008, 2], np.array([0.008, 2.0]))
    assert same_value(0.1 + 0.2, 0.3)  # round-off is the same value
    assert same_value(1.0, 1.0 + 0.5 * values.SAME_RTOL)
    assert not same_value(1.0, 1.0 + 3 * values.SAME_RTOL)
    assert not same_value(0.0, 2 * values.SAME_ATOL) and same_value(0.0, values.SAME_ATOL / 2)
    assert not same_value([1.0, 2.0], [1.0, 2.0, 3.0]) and not same_value([1.0], 1.0)
    assert not same_value(float("nan"), float("nan"))  # a missing value matches nothing
    assert same_value("SE3(0,0,1)", "SE3(0,0,1)") and not same_value("SE3(0,0,1)", "SE3()")
    assert not same_value("0.5", 0.5) and not same_value(True, 1) and not same_value(None, "None")
    assert same_value({"y": 1, "x": [2]}, {"x": (2,), "y": 1})  # key order does not matter
    assert data.same_value is same_value  # the report's episode lookup uses this one


def test_same_value_ignores_key_order_and_keeps_booleans_apart_from_numbers():
    assert same_value({"a": 1.0, "b": [1, 2]}, {"b": [1, 2], "a": 1.0})
    assert not same_value({"a": 1.0}, {"a": 2.0})
    assert not same_value(True, 1) and not same_value(False, 0.0) and same_value(True, True)
    assert same_value("true", "true") and not same_value("true", 1.0)
