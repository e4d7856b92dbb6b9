"""Epsilon-means (online and vectorised agree exactly), its cap, and k-means."""

import copy

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robot_agent.clustering import EpsilonMeans, KMeans, epsilon_means, norms


def _online(stream, eps, **kw):
    em = EpsilonMeans(eps, stream.shape[1], n_robots=1, **kw)
    for x in stream:
        em.observe(x[None])
    c, n = em.table(0)
    return c, n, int(em.overflow[0])


def test_a_cluster_is_created_only_past_epsilon():
    eps = 0.2
    at = np.zeros(10)
    at[0] = 0.2
    assert norms(at) == eps  # exactly at epsilon
    c, n, _ = _online(np.stack([np.zeros(10), at]), eps)
    assert len(n) == 1 and n.tolist() == [2]  # joins
    past = at.copy()
    past[0] = np.nextafter(0.2, 1.0)
    assert norms(past) > eps
    c, n, _ = _online(np.stack([np.zeros(10), past]), eps)
    assert n.tolist() == [1, 1] and np.array_equal(c[1], past)


def test_the_nearest_centroid_wins_and_ties_go_to_the_older():
    e1 = np.eye(3)[0]
    stream = np.stack([-0.3 * e1, 0.3 * e1, 0 * e1, 0.25 * e1])
    c, n, _ = _online(stream, 0.35)
    # -0.3 and 0.3 are 0.6 apart: two clusters; 0 is at 0.3 from both (tie -> the first);
    # 0.25 is nearest to 0.3
    assert n.tolist() == [2, 2]
    assert np.array_equal(c, np.stack([-0.3 * e1, 0.3 * e1]))


def test_centroids_never_move():
    rng = np.random.default_rng(0)
    stream = rng.normal(0, 0.05, (200, 4))
    c, n, _ = _online(stream, 0.5)
    assert np.array_equal(c[0], stream[0])
    assert n.sum() == 200


def test_the_cap_counts_far_points_in_their_nearest_cluster():
    stream = np.array([[0.0], [10.0], [20.0], [30.0], [11.0]])
    c, n, overflow = _online(stream, 1.0, max_clusters=2)
    assert c.ravel().tolist() == [0.0, 10.0]
    assert n.tolist() == [1, 4] and overflow == 2  # 20 and 30 are over the cap
    c2, n2, o2 = epsilon_means(stream, 1.0, max_clusters=2)
    assert np.array_equal(c, c2) and np.array_equal(n, n2) and o2 == overflow


streams = st.integers(0, 2**31 - 1).flatmap(
    lambda seed: st.tuples(
        st.just(seed),
        st.sampled_from(["grid", "walk", "uniform"]),
        st.sampled_from([0.1, 0.2, 0.25, 0.4]),
        st.integers(1, 60),
    )
)


@settings(max_examples=40, deadline=None)
@given(case=streams)
def test_online_and_vectorised_epsilon_means_agree_exactly(case):
    seed, kind, eps, cap = case
    rng = np.random.default_rng(seed)
    t, d = 400, 10
    if kind == "grid":  # many exact ties and points exactly at epsilon
        stream = np.round(rng.random((t, d)) * 5) / 5 * eps * 2
    elif kind == "walk":
        stream = np.cumsum(rng.normal(0, eps / 4, (t, d)), axis=0)
    else:
        stream = rng.random((t, d))
    start = None
    if seed % 2:  # start from an inherited table, as discovery does
        start = epsilon_means(rng.random((50, d)), eps, max_clusters=cap)
    em = EpsilonMeans(eps, d, n_robots=2, max_clusters=cap)
    if start is not None:
        em.load(0, start[0], start[1])
    other = rng.random((t, d))  # a second robot with its own stream, batched alongside
    for x, y in zip(stream, other, strict=True):
        em.observe(np.stack([x, y]))
    c, n = em.table(0)
    c2, n2, o2 = epsilon_means(
        stream,
        eps,
        centroids=None if start is None else start[0],
        counts=None if start is None else start[1],
        max_clusters=cap,
    )
    assert np.array_equal(c, c2) and np.array_equal(n, n2) and int(em.overflow[0]) == o2
    alone = EpsilonMeans(eps, d, n_robots=1, max_clusters=cap)
    for y in other:
        alone.observe(y[None])
    assert all(np.array_equal(a, b) for a, b in zip(alone.table(0), em.table(1), strict=True))


def test_the_compiled_search_measures_distances_bit_for_bit_as_norms():
    """Epsilon set to a pair's exact `norms` distance: the point joins; one ulp less: it does not.

    Any other rounding of the online search (another summation order, a fused multiply-add)
    would flip some of these 500 random 10-d pairs.
    """
    rng = np.random.default_rng(7)
    for _ in range(500):
        a, b = rng.random(10), rng.random(10)
        _assert_joins_exactly_at(a, b)


@pytest.mark.parametrize("offset", [-7.5, 1e3, 1e6])
def test_the_float32_first_pass_keeps_every_pair_within_epsilon_far_from_zero(offset):
    """The float32 pass rounds coordinates by up to 2**-24 of their magnitude; its limit
    widens epsilon by that, so large coordinates still find their cluster."""
    rng = np.random.default_rng(8)
    for _ in range(200):
        a = offset + rng.random(10)
        _assert_joins_exactly_at(a, a + rng.normal(0, 0.1, 10))


def _assert_joins_exactly_at(a, b):
    """b joins a's cluster at epsilon = their `norms` distance, not one ulp below it."""
    dist = float(norms(b - a))
    for eps, joins in ((dist, True), (np.nextafter(dist, 0.0), False)):
        em = EpsilonMeans(eps, 10, n_robots=1)
        em.observe(a[None])
        em.observe(b[None])
        assert (em.n[0] == 1) == joins, (a, b, eps)


def test_per_robot_epsilon_in_one_batch():
    stream = np.linspace(0, 1, 101)[:, None]
    em = EpsilonMeans(np.array([0.05, 0.5]), 1, n_robots=2)
    for x in stream:
        em.observe(np.stack([x, x]))
    assert len(em.table(0)[1]) > len(em.table(1)[1]) == 1 + 1


def test_kmeans_finds_two_separated_blobs():
    rng = np.random.default_rng(0)
    stream = np.concatenate([rng.normal(0, 0.01, (300, 2)), rng.normal(5, 0.01, (100, 2))])
    cents, sizes = KMeans(2).fit(stream, np.random.default_rng(1))
    assert sorted(sizes.tolist()) == [100, 300]
    assert np.allclose(sorted(cents[:, 0]), [0, 5], atol=0.01)
    # fewer distinct points than k: one cluster per distinct point
    cents, sizes = KMeans(10).fit(
        np.repeat([[0.0, 0.0], [1.0, 1.0]], 5, axis=0), np.random.default_rng(2)
    )
    assert sorted(sizes.tolist()) == [5, 5]


def test_kmeans_same_rng_same_clusters():
    stream = np.random.default_rng(4).random((500, 10))
    a = KMeans(20).fit(stream, np.random.default_rng(7))
    b = KMeans(20).fit(stream, np.random.default_rng(7))
    assert np.array_equal(a[1], b[1]) and np.array_equal(a[0], b[0])


def test_bad_epsilon_is_rejected():
    with pytest.raises(ValueError):
        EpsilonMeans(0.0, 3, n_robots=1)


def test_without_a_writable_numba_cache_the_search_is_compiled_anyway(monkeypatch, caplog):
    """A read-only install: numba refuses ``cache=True``; the clusterer still works."""
    import numba

    import robot_agent.clustering as clustering

    real = numba.njit

    def njit(*args, **kwargs):
        if kwargs.get("cache"):
            raise RuntimeError("cannot cache function '_assign': no locator available")
        return real(*args, **kwargs)

    monkeypatch.setattr(numba, "njit", njit)
    clustering._compiled_search.cache_clear()
    try:
        _, n, _ = _online(np.array([[0.0], [0.1], [1.0]]), 0.5)
        assert n.tolist() == [2, 1]
        assert "without a disk cache" in caplog.text
    finally:
        clustering._compiled_search.cache_clear()  # the next clusterer uses the cached kernel


def test_vectors_of_the_wrong_shape_are_refused_before_the_compiled_search():
    """The compiled loop does not check bounds: a short batch would read past its arrays."""
    em = EpsilonMeans(0.2, 3, n_robots=2)
    for bad in (np.zeros((1, 3)), np.zeros((2, 4)), np.zeros(3)):
        with pytest.raises(ValueError, match="expected"):
            em.observe(bad)
    em.observe(np.zeros((2, 3)))
    assert em.n.tolist() == [1, 1]


@pytest.mark.parametrize(
    "layout",
    [
        lambda x: x.astype(np.float32),
        lambda x: np.asfortranarray(x),
        lambda x: np.frombuffer(x.tobytes()).reshape(x.shape),  # read-only
        lambda x: x.tolist(),
    ],
    ids=["float32", "fortran-order", "read-only", "list"],
)
def test_vectors_of_any_dtype_or_layout_cluster_as_c_float64_ones(layout):
    """The compiled search takes only writable C-contiguous float64 (K, d); others are copied
    to that first, with the same values (the float32 vectors are exact in float64)."""
    rng = np.random.default_rng(5)
    stream = rng.random((200, 2, 3)).astype(np.float32).astype(np.float64)
    a, b = EpsilonMeans(0.3, 3, n_robots=2), EpsilonMeans(0.3, 3, n_robots=2)
    for x in stream:
        a.observe(np.ascontiguousarray(x))
        b.observe(layout(x))
        assert np.array_equal(a.joined, b.joined)
    assert np.array_equal(a.counts, b.counts) and np.array_equal(a.centroids, b.centroids)
    assert a.n.min() > 1  # more than one state: the stream exercised the search


def test_a_reset_is_a_load_of_the_empty_table_and_then_clusters_the_same():
    """`reset` writes what `load` of no centroids writes, to every array, and the two then
    cluster a stream the same way, bit for bit."""
    rng = np.random.default_rng(3)
    em = EpsilonMeans(0.4, 5, n_robots=3, max_clusters=64)
    for x in rng.normal(size=(300, 3, 5)):
        em.observe(x)
    assert em.n.min() > 1
    loaded = copy.deepcopy(em)
    em.reset(1)
    loaded.load(1, np.zeros((0, 5)), np.zeros(0, dtype=np.int64))
    for name in ("centroids", "_filter", "counts", "n", "overflow", "_scale"):
        assert np.array_equal(getattr(em, name), getattr(loaded, name)), name
    assert em.n[1] == 0 and em.n[0] > 0
    for x in rng.normal(size=(200, 3, 5)):
        em.observe(x)
        loaded.observe(x)
        assert np.array_equal(em.joined, loaded.joined)
    assert np.array_equal(em.centroids.view(np.uint64), loaded.centroids.view(np.uint64))
