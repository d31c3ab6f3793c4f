import numpy as np
import pytest

from loopclosure.distances import chi2, cosine, distance, euclidean, minmax


def test_chi2_is_nan_free_on_empty_bins():
    a = np.array([0.5, 0.5, 0.0, 0.0])
    rows = np.array([[0.5, 0.5, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
    d = chi2(a, rows)
    assert np.all(np.isfinite(d))
    assert d[0] == 0.0
    assert d[1] == pytest.approx(1.0)  # sum a^2 / a over the non-empty bins
    assert d[2] == pytest.approx(2.0)  # disjoint L1-normalised histograms: the maximum


def test_chi2_of_two_blank_images_is_zero():
    assert chi2(np.zeros(8), np.zeros((1, 8)))[0] == 0.0


def test_euclidean_and_cosine():
    q = np.array([3.0, 4.0])
    rows = np.array([[0.0, 0.0], [3.0, 4.0], [-3.0, -4.0]])
    assert np.allclose(euclidean(q, rows), [5.0, 0.0, 10.0])
    assert np.allclose(cosine(q, rows), [1.0, 0.0, 2.0])
    assert np.allclose(distance("euclidean", q, rows), euclidean(q, rows))


def test_minmax():
    assert np.allclose(minmax(np.array([2.0, 4.0, 3.0])), [0.0, 1.0, 0.5])
    assert np.all(minmax(np.array([1.0, 1.0])) == 0.0)
    assert minmax(np.array([])).size == 0
