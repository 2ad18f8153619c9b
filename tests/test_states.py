"""StateSet: unique names, index look-ups, subsets and truth-to-filter maps."""

import numpy as np
import pytest

from enrs.models.base import CompositeModel, ConstantModel
from enrs.models.states import State, StateSet


def _set(label, names):
    return StateSet(label, tuple(State(n, n, "ft", f"state {n}") for n in names))


def test_index_and_map_by_name():
    truth = _set("T", ["a", "b", "c", "d"])
    filt = _set("F", ["d", "b"])
    m = truth.map_to(filt)
    x = np.array([[10.0, 20.0, 30.0, 40.0]])
    np.testing.assert_array_equal(x[:, m], [[40.0, 20.0]])
    assert truth.index("c") == 2
    assert list(truth.slice_of("b")) == [1]


def test_errors_name_the_bad_value():
    with pytest.raises(ValueError, match="'a'"):
        _set("T", ["a", "a"])
    with pytest.raises(KeyError, match="'z'"):
        _set("T", ["a"]).index("z")
    with pytest.raises(KeyError, match="'q'"):
        _set("T", ["a"]).map_to(_set("F", ["q"]))
    with pytest.raises(ValueError, match="1x"):
        State("1x", "", "", "")


def test_table_numbers_from_one():
    t = _set("T", ["a", "b"]).table()
    assert list(t["number"]) == [1, 2] and list(t["name"]) == ["a", "b"]


def test_composite_is_block_diagonal():
    a = ConstantModel(_set("A", ["a1", "a2"]), -np.eye(2), np.eye(2), 2 * np.eye(2))
    b = ConstantModel(_set("B", ["b1"]), np.zeros((1, 1)), np.zeros((1, 1)), np.ones((1, 1)))
    c = CompositeModel("AB", (a, b))
    assert c.states.names == ("a1", "a2", "b1")
    F = c.F(None, 0)
    np.testing.assert_array_equal(F[:2, :2], -np.eye(2))
    assert F[2, 0] == 0 and F[0, 2] == 0
    np.testing.assert_array_equal(np.diag(c.P0()), [2, 2, 1])
    assert c.time_invariant
    with pytest.raises(ValueError, match="F_matrix"):
        ConstantModel(_set("A", ["a1", "a2"]), np.eye(3), np.eye(2), np.eye(2))
