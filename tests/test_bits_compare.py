"""``experiments.tools.bits_compare``'s array comparison, on hand-made arrays: no run,
no compile."""

from __future__ import annotations

import math

import numpy as np

from experiments.tools.bits_compare import Comparison, compare_arrays


def f32(*values) -> np.ndarray:
    return np.array(values, np.float32)


def test_the_same_arrays_are_equal():
    arrays = {"a": f32(1, 2), "b": np.arange(3), "labels": np.array(["x", "yz"])}
    copies = {name: array.copy() for name, array in arrays.items()}
    assert compare_arrays(arrays, copies) == Comparison(equal=("a", "b", "labels"))


def test_a_changed_value_differs_with_its_largest_difference():
    found = compare_arrays({"a": f32(1, 2, 3)}, {"a": f32(1, 2.5, 2)})
    assert found.equal == () and found.compared == 1
    (difference,) = found.differ
    assert (difference.name, difference.reason) == ("a", "values")
    assert difference.max_abs_diff == 1.0


def test_one_bit_differs():
    a = f32(1.0)
    b = np.nextafter(a, np.float32(2))
    found = compare_arrays({"a": a}, {"a": b})
    assert found.differ[0].max_abs_diff == float(b[0]) - 1.0 > 0


def test_nan_equals_nan_but_not_a_number():
    nan = np.float32(np.nan)
    negative_nan = np.copysign(nan, np.float32(-1))
    before = {"same": f32(nan, 1), "signed": f32(nan), "one_side": f32(nan, 1)}
    after = {
        "same": f32(nan, 1),
        "signed": np.array([negative_nan]),
        "one_side": f32(0, 1),
    }
    found = compare_arrays(before, after)
    assert found.equal == ("same", "signed")
    assert [d.name for d in found.differ] == ["one_side"]
    assert math.isinf(found.differ[0].max_abs_diff)


def test_negative_zero_is_not_zero():
    found = compare_arrays({"a": f32(0.0)}, {"a": f32(-0.0)})
    assert found.differ[0].max_abs_diff == 0.0


def test_the_same_values_in_another_dtype_differ():
    found = compare_arrays(
        {"a": np.array([1, 2], np.int32), "b": f32(1, 2)},
        {"a": np.array([1, 2], np.int64), "b": np.array([1, 2], np.float64)},
    )
    assert found.equal == ()
    assert [(d.name, d.reason) for d in found.differ] == [
        ("a", "dtype int32 -> int64"),
        ("b", "dtype float32 -> float64"),
    ]
    assert [d.max_abs_diff for d in found.differ] == [0.0, 0.0]


def test_another_shape_differs_without_a_difference():
    found = compare_arrays({"a": f32(1, 2)}, {"a": f32(1, 2).reshape(1, 2)})
    (difference,) = found.differ
    assert difference.reason == "shape (2,) -> (1, 2)"
    assert difference.max_abs_diff is None


def test_removed_added_and_moved():
    key = np.array([[7, 9], [3, 4]], np.uint32)
    before = {
        "kept": f32(1),
        "state/episode_key": key,
        "state/blr_failures": np.zeros(2, np.int32),
    }
    after = {
        "kept": f32(1),
        "state/agent/episode_key": key.copy(),
        "state/agent/new": f32(5, 6),
    }
    found = compare_arrays(before, after)
    assert found.equal == ("kept",)
    assert found.moved == (("state/episode_key", "state/agent/episode_key"),)
    assert found.removed == ("state/blr_failures",)
    assert found.added == ("state/agent/new",)
    assert found.differ == ()


def test_a_move_needs_the_same_bits_dtype_and_shape():
    before = {"old": np.array([1, 2], np.int32)}
    for changed in (
        np.array([1, 3], np.int32),
        np.array([1, 2], np.int64),
        np.array([[1, 2]], np.int32),
    ):
        found = compare_arrays(before, {"new": changed})
        assert (found.moved, found.removed, found.added) == ((), ("old",), ("new",))


def test_a_move_prefers_the_same_last_name_and_takes_each_target_once():
    nan = f32(np.nan)
    before = {"beta": nan, "trace": nan}
    after = {"head/alpha": nan.copy(), "head/trace": nan.copy()}
    found = compare_arrays(before, after)
    assert found.moved == (("beta", "head/alpha"), ("trace", "head/trace"))
    found = compare_arrays(before, {"head/trace": nan.copy()})
    assert found.moved == (("trace", "head/trace"),)
    assert found.removed == ("beta",)


def test_comparisons_add_and_take_a_prefix():
    one = compare_arrays({"a": f32(1), "b": f32(1)}, {"a": f32(1), "c": f32(2)})
    two = compare_arrays({"x": f32(1)}, {"x": f32(2)}).prefixed("checkpoint:")
    both = one.prefixed("metrics:") + two
    assert both.equal == ("metrics:a",)
    assert [d.name for d in both.differ] == ["checkpoint:x"]
    assert (both.removed, both.added) == (("metrics:b",), ("metrics:c",))
    assert both.compared == 2
