import numpy as np
import pytest

from loopclosure.bayes import BayesFilter, gaussian_kernel, likelihood_from_scores


def grow(filt: BayesFilter, steps: int) -> None:
    """Add poses one by one with predictions and no measurements, as a map without loops does."""
    for _ in range(steps):
        filt.add_pose()
        filt.predict()


def test_kernel_carries_the_diffused_mass():
    k = gaussian_kernel(1.5, 0.9)
    assert k.sum() == pytest.approx(0.9)
    assert np.allclose(k, k[::-1]) and k.argmax() == k.size // 2


def test_corrected_filter_converges_to_uniform_without_measurements():
    filt = BayesFilter(sigma=1.0)
    grow(filt, 300)
    b = filt.belief
    assert b.sum() == pytest.approx(1.0)
    assert b.max() / b.min() < 1.05  # flat: no pose favoured


def test_uncorrected_filter_keeps_a_peak_near_the_first_poses():
    filt = BayesFilter(sigma=1.0, corrected=False)
    grow(filt, 300)
    b = filt.belief
    assert b.argmax() < 30
    assert b[:30].sum() > 0.5  # most mass still on the first tenth of the map
    assert b[-30:].sum() < 1e-3  # recent poses, which entered at 0, barely get any


def test_new_pose_enters_with_one_over_n():
    filt = BayesFilter()
    for _ in range(4):
        filt.add_pose()
    before = filt.belief.copy()
    filt.add_pose()
    expected = np.append(before, 1 / 4)
    assert np.allclose(filt.belief, expected / expected.sum())


def test_reflect_padding_keeps_mass_at_the_ends():
    filt = BayesFilter(sigma=1.0)
    for _ in range(10):
        filt.add_pose()
    filt.belief = np.zeros(10)
    filt.belief[0] = 1.0
    filt.predict()
    # 90% diffused around pose 0 (reflected back in), 10% spread uniformly
    assert filt.belief.sum() == pytest.approx(1.0)
    assert filt.belief[0] > filt.belief[1] > filt.belief[2] > filt.belief[5]
    assert filt.belief[9] == pytest.approx(0.1 / 10, rel=1e-6)


def test_update_moves_belief_to_the_measured_pose():
    filt = BayesFilter()
    grow(filt, 50)
    like = likelihood_from_scores(50, {10: 5.0, 11: 1.0, 12: 1.0, 30: 0.5})
    filt.update(like)
    assert filt.belief.argmax() == 10


def test_likelihood_is_one_where_nothing_stands_out():
    like = likelihood_from_scores(5, {0: 1.0, 1: 1.0, 2: 1.0})
    assert np.all(like == 1.0)
    assert np.all(likelihood_from_scores(3, {}) == 1.0)


def test_likelihood_length_mismatch_is_an_error():
    filt = BayesFilter()
    grow(filt, 3)
    with pytest.raises(ValueError):
        filt.update(np.ones(4))
