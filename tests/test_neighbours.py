"""Neighbour schemes of the Wolpertinger agent (k, clamping, each scheme, k=1 and k=2^n)."""
from __future__ import annotations

import numpy as np
import pytest

from era_controller.learning.neighbours import (HammingNeighbours, IntegerNeighbours,
                                                TorqueNeighbours, make_neighbours)
from era_sim.params import load_params


def _popcount(v):
    return bin(int(v)).count("1")


@pytest.mark.parametrize("scheme", ["integer", "hamming", "torque"])
@pytest.mark.parametrize("n,k", [(3, 1), (3, 3), (5, 4), (5, 32), (8, 25)])
def test_shape_range_unique(scheme, n, k):
    nb = make_neighbours(scheme, n, k)
    rng = np.random.default_rng(0)
    p = rng.uniform(nb.proto_low - 3, nb.proto_high + 3, size=200)
    out = nb(p)
    assert out.shape == (200, k)
    assert out.dtype == np.int64
    assert out.min() >= 0 and out.max() < (1 << n)
    for row in out:
        assert len(set(row.tolist())) == k


def test_integer_report_example_and_clamping():
    nb = IntegerNeighbours(5, 3)
    assert sorted(nb([9.0])[0].tolist()) == [8, 9, 10]          # report section 3.3
    assert sorted(nb([9.4])[0].tolist()) == [8, 9, 10]
    assert nb([9.4])[0, 0] == 9                                  # nearest first
    assert sorted(nb([0.2])[0].tolist()) == [0, 1, 2]            # low end: window shifted
    assert sorted(nb([-7.0])[0].tolist()) == [0, 1, 2]
    assert sorted(nb([31.0])[0].tolist()) == [29, 30, 31]        # high end
    assert sorted(nb([40.0])[0].tolist()) == [29, 30, 31]
    nb4 = IntegerNeighbours(3, 4)                                # even k: low = round(p) - 2
    assert sorted(nb4([4.0])[0].tolist()) == [2, 3, 4, 5]
    assert sorted(nb4([7.0])[0].tolist()) == [4, 5, 6, 7]


@pytest.mark.parametrize("scheme", ["integer", "hamming", "torque"])
def test_k1_is_nearest_and_kA_is_exhaustive(scheme):
    n = 5
    A = 1 << n
    one = make_neighbours(scheme, n, 1)
    full = make_neighbours(scheme, n, A)
    # k=1 on an action's own proto position returns that action
    a = np.arange(A)
    assert np.array_equal(one(one.proto_of_actions(a))[:, 0], a)
    p = np.linspace(full.proto_low, full.proto_high, 37)
    out = full(p)
    for row in out:
        assert sorted(row.tolist()) == list(range(A))
    # first column of the exhaustive lookup is the k=1 answer
    assert np.array_equal(out[:, 0], one(p)[:, 0])


def test_hamming_distance_order():
    n, k = 5, 6
    nb = HammingNeighbours(n, k)
    for c in (0, 15, 16, 31, 9):
        row = nb([float(c)])[0]
        assert row[0] == c
        d = [_popcount(c ^ v) for v in row]
        assert d == sorted(d)
        assert d[:1] == [0] and all(x == 1 for x in d[1:6])     # n=5: 5 actions at distance 1
    # report's example: 31 is Hamming-adjacent to 15, 16 is not
    row15 = HammingNeighbours(5, 6)([15.0])[0].tolist()
    assert 31 in row15 and 16 not in row15


def test_torque_nearest_by_embedding():
    p = load_params(5)
    nb = TorqueNeighbours(5, 4, params=p)
    emb = nb.embedding
    x_mid = 0.5 * (p.x_min + p.x_max)
    assert np.allclose(emb[0b00011], p.r[0] * (p.k[0] * x_mid + p.b[0]) + p.r[1] * (p.k[1] * x_mid + p.b[1]))
    rng = np.random.default_rng(1)
    for q in rng.uniform(nb.proto_low, nb.proto_high, 50):
        row = nb([q])[0]
        brute = np.argsort(np.abs(emb - q), kind="stable")[:4]
        assert np.allclose(np.sort(np.abs(emb[row] - q)), np.sort(np.abs(emb[brute] - q)))
        assert abs(emb[row[0]] - q) == np.min(np.abs(emb - q))
    # ends: below/above the embedding range -> the k lowest / highest torques
    lo = nb([nb.proto_low - 100.0])[0]
    hi = nb([nb.proto_high + 100.0])[0]
    assert set(lo.tolist()) == set(np.argsort(emb)[:4].tolist())
    assert set(hi.tolist()) == set(np.argsort(emb)[-4:].tolist())


def test_bad_arguments():
    with pytest.raises(ValueError, match="k must be"):
        IntegerNeighbours(3, 9)
    with pytest.raises(ValueError, match="k must be"):
        IntegerNeighbours(3, 0)
    with pytest.raises(ValueError, match="unknown neighbour scheme"):
        make_neighbours("euclid", 3, 2)
    with pytest.raises(ValueError, match="finite"):
        IntegerNeighbours(3, 2)([np.nan])


def test_normalise_round_trip():
    for scheme in ("integer", "torque"):
        nb = make_neighbours(scheme, 5, 3)
        z = np.linspace(-1, 1, 11)
        assert np.allclose(nb.normalise(nb.denormalise(z)), z)
        assert nb.denormalise(-1.0) == pytest.approx(nb.proto_low)
        assert nb.denormalise(1.0) == pytest.approx(nb.proto_high)
