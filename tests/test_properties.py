"""Property-based tests of the distances, the filter, the index and the location update."""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from loopclosure import plugins
from loopclosure.bayes import BayesFilter, likelihood_from_scores
from loopclosure.distances import chi2, cosine, euclidean, minmax
from loopclosure.locations import LocationMap

histograms = arrays(np.float64, st.integers(1, 40), elements=st.floats(0, 1e3, allow_nan=False))
vectors = arrays(np.float64, 16, elements=st.floats(-1e3, 1e3, allow_nan=False))


@given(histograms, st.data())
def test_chi2_is_a_finite_symmetric_nonnegative_distance(a, data):
    b = data.draw(arrays(np.float64, a.shape, elements=st.floats(0, 1e3, allow_nan=False)))
    d_ab, d_ba = chi2(a, b[None])[0], chi2(b, a[None])[0]
    assert np.isfinite(d_ab) and d_ab >= 0
    assert np.isclose(d_ab, d_ba)
    assert chi2(a, a[None])[0] == 0


@given(vectors, vectors, vectors)
def test_euclidean_triangle_inequality(a, b, c):
    ab, bc, ac = euclidean(a, b[None])[0], euclidean(b, c[None])[0], euclidean(a, c[None])[0]
    assert ac <= ab + bc + 1e-6 * (1 + ab + bc)


@given(vectors, vectors)
def test_cosine_lies_in_0_2(a, b):
    d = cosine(a, b[None])[0]
    assert -1e-9 <= d <= 2 + 1e-9


@given(arrays(np.float64, st.integers(1, 30), elements=st.floats(-1e6, 1e6, allow_nan=False)))
def test_minmax_maps_to_unit_interval(d):
    n = minmax(d)
    assert np.all((n >= 0) & (n <= 1))
    if d.max() > d.min():
        assert n[d.argmin()] == 0 and n[d.argmax()] == 1


@given(st.integers(1, 60), st.floats(0.3, 4.0), st.lists(st.tuples(st.integers(0, 59), st.floats(0, 100)), max_size=20),
       st.booleans())
def test_filter_belief_stays_a_distribution(n, sigma, measured, corrected):
    filt = BayesFilter(sigma=sigma, corrected=corrected)
    for _ in range(n):
        filt.add_pose()
        filt.predict()
        assert np.isclose(filt.belief.sum(), 1.0) and np.all(filt.belief >= 0)
    scores = {i % n: s for i, s in measured}
    filt.update(likelihood_from_scores(n, scores))
    assert np.isclose(filt.belief.sum(), 1.0) and np.all(filt.belief >= 0)


@given(st.integers(2, 40), st.dictionaries(st.integers(0, 39), st.floats(0, 1e4), max_size=40))
def test_likelihood_never_below_one(n, scores):
    like = likelihood_from_scores(n, {k % n: v for k, v in scores.items()})
    assert like.shape == (n,) and np.all(like >= 1.0) and np.all(np.isfinite(like))


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(1, 8), st.integers(20, 120), st.integers(0, 2**31 - 1))
def test_index_ranks_an_image_first_for_its_own_descriptors(images, per_image, seed):
    rng = np.random.default_rng(seed)
    index = plugins.create("index", "obindex")
    stored = [rng.integers(0, 256, (per_image, 32), dtype=np.uint8) for _ in range(images)]
    for i, d in enumerate(stored):
        index.add(100 + i, d)
    target = int(rng.integers(0, images))
    scores = index.search(stored[target], ratio=0.8)
    if images > 1:  # with one image every word has idf 0: no evidence either way
        assert max(scores, key=scores.get) == 100 + target
    assert set(scores) <= {100 + i for i in range(images)}


@given(st.lists(vectors, min_size=1, max_size=12), st.sampled_from(["pairwise", "members"]))
def test_location_descriptor_stays_inside_its_members_box(members, rule):
    m = LocationMap("euclidean", lambda: plugins.create("index", "obindex"), rule)
    loc = m.open_location(members[0])
    for i, g in enumerate(members):
        m.add_image(loc, i, g, np.zeros((0, 32), np.uint8))
    stack = np.stack(members)
    d = m.locations[loc].descriptor
    assert np.all(d >= stack.min(0) - 1e-6) and np.all(d <= stack.max(0) + 1e-6)
    if rule == "members":
        assert np.allclose(d, stack.mean(0))
    assert np.array_equal(m.descriptors[loc], d)
