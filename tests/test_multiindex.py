import itertools

import numpy as np
import pytest
import scipy.special as sp

import vehpc as vp
from vehpc._multiindex import n_terms, total_degree

DIMS = [1, 2, 3, 4, 5]
ORDERS = [0, 1, 2, 3, 4, 5]


@pytest.mark.parametrize("order", ORDERS)
@pytest.mark.parametrize("dim", DIMS)
def test_counts(dim, order):
    expected = sp.comb(dim + order, order, exact=True)
    indices = total_degree(dim, order)
    assert indices.shape == (expected, dim)
    assert n_terms(dim, order) == expected
    assert isinstance(n_terms(dim, order), int)
    assert np.issubdtype(indices.dtype, np.integer)


@pytest.mark.parametrize("order", ORDERS)
@pytest.mark.parametrize("dim", DIMS)
def test_structure(dim, order):
    indices = total_degree(dim, order)
    np.testing.assert_array_equal(indices[0], np.zeros(dim))
    assert np.all(indices >= 0)
    degrees = indices.sum(axis=1)
    assert np.all(degrees <= order)
    assert np.all(np.diff(degrees) >= 0)
    assert len({tuple(row) for row in indices}) == len(indices)


@pytest.mark.parametrize("order", ORDERS)
@pytest.mark.parametrize("dim", DIMS)
def test_matches_brute_force(dim, order):
    # Independent reference: filter the full grid, then sort by degree and, within
    # a degree, by descending powers of the first, second, ... variable.
    grid = [
        m for m in itertools.product(range(order + 1), repeat=dim) if sum(m) <= order
    ]
    expected = sorted(grid, key=lambda m: (sum(m), *(-p for p in m)))
    np.testing.assert_array_equal(total_degree(dim, order), np.array(expected))


def test_documented_order_dim2():
    expected = [(0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2)]
    np.testing.assert_array_equal(total_degree(2, 2), expected)
    expected_3 = expected + [(3, 0), (2, 1), (1, 2), (0, 3)]
    np.testing.assert_array_equal(total_degree(2, 3), expected_3)


def test_documented_order_dim3():
    expected = [
        (0, 0, 0),
        (1, 0, 0),
        (0, 1, 0),
        (0, 0, 1),
        (2, 0, 0),
        (1, 1, 0),
        (1, 0, 1),
        (0, 2, 0),
        (0, 1, 1),
        (0, 0, 2),
    ]
    np.testing.assert_array_equal(total_degree(3, 2), expected)


def test_dim1_and_order0():
    np.testing.assert_array_equal(total_degree(1, 4), np.arange(5)[:, None])
    np.testing.assert_array_equal(total_degree(4, 0), np.zeros((1, 4)))


def test_numpy_integers_accepted():
    np.testing.assert_array_equal(
        total_degree(np.int64(2), np.int32(2)), total_degree(2, 2)
    )
    assert n_terms(np.int64(3), np.int64(2)) == 10


@pytest.mark.parametrize("func", [total_degree, n_terms])
@pytest.mark.parametrize(
    "dim,order,error,match",
    [
        (0, 2, ValueError, "dim"),
        (-1, 2, ValueError, "dim"),
        (2, -1, ValueError, "order"),
        (2.0, 2, TypeError, "dim"),
        (2, 1.5, TypeError, "order"),
        ("2", 2, TypeError, "dim"),
        (True, 2, TypeError, "dim"),
        (2, None, TypeError, "order"),
    ],
)
def test_bad_input(func, dim, order, error, match):
    with pytest.raises(error, match=match):
        func(dim, order)


@pytest.mark.parametrize(
    "dim, order, q, r",
    [
        (2, 4, 0.5, None),
        (3, 5, 0.75, None),
        (4, 4, 1.0, 2),
        (5, 3, 0.6, 1),
        (6, 4, 0.4, 3),
    ],
)
def test_hyperbolic_against_brute_force(dim, order, q, r):
    """Every alpha in {0..order}^dim with (sum alpha_i^q)^(1/q) <= order and at
    most r nonzero entries, in total_degree's order."""
    brute = [
        a
        for a in itertools.product(range(order + 1), repeat=dim)
        if sum(x**q for x in a) ** (1 / q) <= order + 1e-9
        and (r is None or sum(x > 0 for x in a) <= r)
    ]
    rows = vp.Hyperbolic(order, q, r).indices(dim)
    assert sorted(map(tuple, rows.tolist())) == sorted(brute)
    full = [tuple(a) for a in total_degree(dim, order).tolist()]
    positions = [full.index(tuple(a)) for a in rows.tolist()]
    assert positions == sorted(positions) and positions[0] == 0


def test_truncation_counts():
    assert vp.Hyperbolic(5, 1.0).n_terms(10) == n_terms(10, 5) == 3003
    assert vp.Hyperbolic(5, 0.5).n_terms(10) == 96
    assert vp.Hyperbolic(4, max_interaction=1).n_terms(7) == 1 + 7 * 4
    np.testing.assert_array_equal(vp.TotalDegree(3).indices(4), total_degree(4, 3))


@pytest.mark.parametrize(
    "make, error, match",
    [
        (lambda: vp.Hyperbolic(3, 0.0), ValueError, r"`q` must be in \(0, 1\]"),
        (lambda: vp.Hyperbolic(3, 1.5), ValueError, r"`q` must be in \(0, 1\]"),
        (lambda: vp.Hyperbolic(3, "a"), TypeError, "`q` must be a number"),
        (lambda: vp.Hyperbolic(3, 0.5, 0), ValueError, "max_interaction"),
        (lambda: vp.Hyperbolic(-1, 0.5), ValueError, "order"),
        (lambda: vp.TotalDegree(2.5), TypeError, "order"),
    ],
)
def test_bad_truncations(make, error, match):
    with pytest.raises(error, match=match):
        make()
