"""Sensori-motor states: online epsilon-means (the paper's Fig. 2) and k-means.

Epsilon-means is leader clustering. For each sensori-motor vector ``x_t``: find the nearest
centroid ``c_i``; if ``d(x_t, c_i) > epsilon`` then ``x_t`` becomes a new centroid with count 1,
else ``n_i += 1``. Centroids never move. Distances are Euclidean; ties go to the older
centroid; a point exactly at epsilon joins the cluster (a new one is made only past epsilon).

`EpsilonMeans` runs this online, tick by tick, for K robots at once (what each robot does on
board); its nearest-centroid search is one compiled loop (numba) over robots and centroids,
which measures the distance to every centroid.
`epsilon_means` is the end-of-evaluation form over a whole stream, vectorised over time with
numpy; it gives exactly the same centroids and counts. Both compute a distance the same way:
the squares of the d differences summed in index order, then the square root (`norms`), so
their float64 results agree bit for bit on any machine.

Cap: a robot holds at most ``max_clusters`` centroids. Once full, a vector farther than
epsilon from every centroid is counted in its nearest cluster, and the robot's ``overflow``
counter goes up, so a saturated table is visible in the reports.
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

log = logging.getLogger(__name__)

Algorithm = Literal["epsilon", "kmeans"]


@dataclass(frozen=True)
class ClusteringConfig:
    """``algorithm`` is the paper's epsilon-means or its k-means alternative (``k`` clusters)."""

    algorithm: Algorithm = "epsilon"
    max_clusters: int = 1024
    k: int = 100
    kmeans_iterations: int = 100

    def __post_init__(self) -> None:
        if self.max_clusters < 1:
            raise ValueError(f"max_clusters must be >= 1, got {self.max_clusters}")
        if self.k < 1:
            raise ValueError(f"k must be >= 1, got {self.k}")


def norms(diff: np.ndarray) -> np.ndarray:
    """Euclidean norms of the rows (..., d) of `diff`: the one distance formula of this module.

    ``sqrt(((0 + x_0^2) + x_1^2) + ... + x_{d-1}^2)``, summed in index order, as the compiled
    `_nearest_within` sums it (no fused multiply-add, no reordering: numba's default
    ``fastmath=False``), so online and vectorised epsilon-means agree to the last bit.
    """
    diff = np.asarray(diff, dtype=float)
    acc = diff[..., 0] * diff[..., 0]
    for j in range(1, diff.shape[-1]):
        acc = acc + diff[..., j] * diff[..., j]
    return np.sqrt(acc)


def distances(points: np.ndarray, centroids: np.ndarray) -> np.ndarray:
    """Euclidean distances from points (..., d) to centroids (..., m, d): shape (..., m)."""
    return norms(centroids - points[..., None, :])


_U32 = 2.0**-24  # float32 unit roundoff


def _assign(x, centroids, filt, counts, n, overflow, scale, epsilon, max_clusters, acc, joined):
    """One tick of every robot's epsilon-means; see `EpsilonMeans`. Returns the largest ``n``.

    For robot r: float32 squared distances to its ``n[r]`` centroids, from their float32
    copies stored by coordinate (``filt[r, j, c]``), are summed coordinate by coordinate into
    ``acc`` (each inner loop runs over centroids, so the compiler vectorises it). Only the
    pairs within the float32 limit get their exact float64 distance (that of `norms`), and
    the nearest within ``epsilon[r]`` (the older on ties) gets one more count. With none,
    ``x[r]`` becomes centroid ``n[r]`` (the caller keeps a free slot); in a full table, it is
    counted in the nearest of all, found by the same two passes. ``joined[r]`` is the index
    of the cluster ``x[r]`` joined (or started).
    """
    k, d = x.shape
    largest = 0
    for r in range(k):
        m = n[r]
        big = scale[r]
        for j in range(d):
            if abs(x[r, j]) > big:
                big = abs(x[r, j])
        scale[r] = big
        slack = np.sqrt(d) * 4.01 * _U32 * big  # float32 rounding of coordinates, differences
        widen = 1.01 * (d + 2) * _U32  # and of the sum of squares (EpsilonMeans explains it)
        # the float32 squared distances, up to four coordinates a sweep over the centroids
        # (one load and store of ``acc`` a sweep), summed in coordinate order
        if d % 2:
            xa = np.float32(x[r, 0])
            for c in range(m):
                sa = filt[r, 0, c] - xa
                acc[c] = sa * sa
            j = 1
        else:
            xa, xb = np.float32(x[r, 0]), np.float32(x[r, 1])
            for c in range(m):
                sa = filt[r, 0, c] - xa
                sb = filt[r, 1, c] - xb
                acc[c] = sa * sa + sb * sb
            j = 2
        while j + 4 <= d:
            xa, xb = np.float32(x[r, j]), np.float32(x[r, j + 1])
            xc, xd = np.float32(x[r, j + 2]), np.float32(x[r, j + 3])
            for c in range(m):
                sa = filt[r, j, c] - xa
                sb = filt[r, j + 1, c] - xb
                sc = filt[r, j + 2, c] - xc
                sd = filt[r, j + 3, c] - xd
                acc[c] = (((acc[c] + sa * sa) + sb * sb) + sc * sc) + sd * sd
            j += 4
        while j < d:
            xa = np.float32(x[r, j])
            for c in range(m):
                sa = filt[r, j, c] - xa
                acc[c] = acc[c] + sa * sa
            j += 1
        best = -1
        best_dist = np.inf
        reach = epsilon[r]
        for _stage in range(2):  # 0: within epsilon; 1: a full table's nearest of all
            # every pair whose exact distance is within reach has a float32 sum within this
            limit = (reach * (1.0 + 1e-12) + slack) ** 2 * (1.0 + widen)
            limit32 = np.float32(limit * (1.0 + 4.0 * _U32))  # rounded to float32 upwards
            first, last = m, -1  # the pairs within it lie in [first, last]
            for c in range(m):  # (a loop without a branch, which the compiler vectorises)
                hit = acc[c] <= limit32
                first = min(first, c if hit else m)
                last = max(last, c if hit else -1)
            for c in range(first, last + 1):
                if acc[c] <= limit32:
                    exact = 0.0
                    for j in range(d):
                        step = centroids[r, c, j] - x[r, j]
                        exact += step * step
                    dist = np.sqrt(exact)
                    if dist <= reach and dist < best_dist:
                        best = c
                        best_dist = dist
            if best >= 0 or m < max_clusters:
                break
            # stage 1, a full table: the nearest of all, however far. It is no farther than
            # the centroid of the smallest float32 sum, whose distance this bounds from above.
            overflow[r] += 1
            low = np.inf
            for c in range(m):
                low = min(low, acc[c])
            reach = np.sqrt(low / (1.0 - widen)) * (1.0 + 1e-12) + slack
            best = 0  # stays so only for a NaN vector: np.argmin's answer
        if best >= 0:
            counts[r, best] += 1
            joined[r] = best
        else:
            for j in range(d):
                centroids[r, m, j] = x[r, j]
                filt[r, j, m] = x[r, j]
            counts[r, m] = 1
            joined[r] = m
            m += 1
            n[r] = m
        largest = max(largest, m)
    return largest


@functools.cache
def _compiled_search() -> Callable[..., int]:
    """`_assign` compiled by numba, or loaded from numba's on-disk cache.

    numba is imported here, not with the module: it costs each process about 50 MB and half a
    second, which only robots that cluster (curiosity, discovery) need to pay. Where numba
    finds no writable cache directory (a read-only install, no home), every process compiles
    it anew (about 1 s) instead of failing.
    """
    import numba

    try:
        return numba.njit(cache=True)(_assign)
    except RuntimeError as err:  # numba: "cannot cache function ...: no locator available"
        log.warning("compiling the clustering search without a disk cache: %s", err)
        return numba.njit(_assign)


class EpsilonMeans:
    """Online epsilon-means for K robots, each with its own epsilon and its own table.

    Only centroids within epsilon of ``x_t`` matter: if there are none, ``x_t`` starts a new
    cluster whichever centroid is nearest. The search measures every centroid, in two passes:

    1. float32 squared distances from float32 copies of the centroids stored by coordinate,
       ``(K, d, capacity)``, so that the compiler vectorises the loop over centroids (8
       centroids an AVX2 instruction on this project's machine, half the memory of float64);
    2. the exact float64 distance of `epsilon_means` (`norms`) for the pairs that pass, and
       only those can join.

    The first pass never drops a pair within epsilon. With every coordinate of the robot's
    vectors and centroids at most ``s`` in magnitude (``scale``, tracked per robot) and
    ``u = 2**-24``, rounding to float32 moves each coordinate difference by at most
    ``4.01 u s``, hence the distance by at most ``sqrt(d) 4.01 u s``; summing d squares in
    float32 adds a relative ``(d + 2) u`` at most. The limit is epsilon widened by both, and
    rounded up to float32.

    Why every centroid: a sensori-motor vector moves about 0.5 a tick in a maze (the mean
    over the robots of the paper protocol's last evaluations: the rays sweep the walls as a
    robot turns), more than epsilon. Lower bounds from the triangle inequality
    (``d(x_t, c) >= d(x_{t-1}, c) - d(x_t, x_{t-1})``), the search before this one, still
    needed the exact distance for 43% of the pairs there. On 500 ticks recorded at that
    point (22 robots, 12,600 centroids in all), `observe` took 122 us a tick with those
    bounds, 34 us with a single float64 pass over every centroid, and 21 us with these two
    passes (160, 60 and 46 us with the caches flushed between ticks, as a world's step does
    in a run), all three with the same counts.
    """

    def __init__(
        self, epsilon: np.ndarray | float, dim: int, *, n_robots: int, max_clusters: int = 1024
    ) -> None:
        self.epsilon = np.broadcast_to(np.asarray(epsilon, dtype=float), (n_robots,)).copy()
        if np.any(self.epsilon <= 0):
            raise ValueError("epsilon must be > 0")
        self.dim = dim
        self.max_clusters = max_clusters
        cap = min(16, max_clusters)
        self.centroids = np.zeros((n_robots, cap, dim))
        self.counts = np.zeros((n_robots, cap), dtype=np.int64)
        self.n = np.zeros(n_robots, dtype=np.int64)
        self.overflow = np.zeros(n_robots, dtype=np.int64)
        self._filter = np.zeros((n_robots, dim, cap), dtype=np.float32)  # [robot, j, cluster]
        self._scale = np.zeros(n_robots)  # the largest |coordinate| a robot has seen
        self._acc = np.empty(cap, dtype=np.float32)
        self.joined = np.zeros(n_robots, dtype=np.int64)  # the cluster each robot's last x joined
        self._kernel = _compiled_search()
        self._shape = (n_robots, dim)
        # compiled (or loaded from numba's cache) now, not mid-run: a call on zero robots
        args = self._args(np.zeros((n_robots, dim)))
        self._kernel(*(a[:0] if isinstance(a, np.ndarray) else a for a in args))

    def _args(self, x: np.ndarray) -> tuple:
        return (
            x, self.centroids, self._filter, self.counts, self.n, self.overflow, self._scale,
            self.epsilon, self.max_clusters, self._acc, self.joined,
        )  # fmt: skip

    @property
    def n_robots(self) -> int:
        return len(self.n)

    def reset(self, row: int) -> None:
        """Robot `row` from an empty table: `load` of no centroids, without its copies of
        nothing (once an evaluation per robot)."""
        self._ensure(1)
        self._scale[row] = 0.0
        self.counts[row] = 0
        self.n[row] = 0
        self.overflow[row] = 0

    def load(self, row: int, centroids: np.ndarray, counts: np.ndarray) -> None:
        """Start robot `row` from a table (the inherited sms of the discovery fitness)."""
        p = len(counts)
        if p > self.max_clusters:
            raise ValueError(f"table of {p} clusters exceeds max_clusters={self.max_clusters}")
        self._ensure(p + 1)  # the kernel writes a new centroid into a free slot
        table = np.asarray(centroids, dtype=float).reshape(p, self.dim)
        self.centroids[row, :p] = table
        self._filter[row, :, :p] = table.T
        self._scale[row] = np.abs(table).max(initial=0.0)
        self.counts[row] = 0
        self.counts[row, :p] = counts
        self.n[row] = p
        self.overflow[row] = 0

    def table(self, row: int) -> tuple[np.ndarray, np.ndarray]:
        """Copies of robot `row`'s centroids (p, d) and counts (p,)."""
        p = int(self.n[row])
        return self.centroids[row, :p].copy(), self.counts[row, :p].copy()

    def observe(self, x: np.ndarray) -> None:
        """Assign one sensori-motor vector per robot, x (K, d); ``joined`` says to which."""
        if getattr(x, "shape", None) != self._shape:
            x = np.asarray(x)
            if x.shape != self._shape:
                raise ValueError(f"expected ({self.n_robots}, {self.dim}) vectors, got {x.shape}")
        try:  # the kernel refuses anything but a writable C-contiguous float64 array; the
            # agent's rows are one, and every check made here first would cost a swarm's agent
            # a few us a tick (its caches are cold)
            largest = self._kernel(
                x, self.centroids, self._filter, self.counts, self.n, self.overflow, self._scale,
                self.epsilon, self.max_clusters, self._acc, self.joined,
            )  # fmt: skip
        except TypeError:  # another dtype or layout, or read-only: a copy that is one
            largest = self._kernel(
                np.array(x, dtype=np.float64, order="C"), self.centroids, self._filter,
                self.counts, self.n, self.overflow, self._scale, self.epsilon,
                self.max_clusters, self._acc, self.joined,
            )  # fmt: skip
        if largest >= self.centroids.shape[1]:
            self._ensure(largest + 1)

    def _ensure(self, size: int) -> None:
        """Room for `size` centroids a robot (never more than max_clusters)."""
        cap = self.centroids.shape[1]
        size = min(size, self.max_clusters)
        if size <= cap:
            return
        new = min(self.max_clusters, max(size, 2 * cap))
        grow = new - cap
        k = self.n_robots
        self.centroids = np.concatenate([self.centroids, np.zeros((k, grow, self.dim))], 1)
        self._filter = np.concatenate(
            [self._filter, np.zeros((k, self.dim, grow), dtype=np.float32)], 2
        )
        self.counts = np.concatenate([self.counts, np.zeros((k, grow), dtype=np.int64)], 1)
        self._acc = np.empty(new, dtype=np.float32)


def epsilon_means(
    stream: np.ndarray,
    epsilon: float,
    *,
    centroids: np.ndarray | None = None,
    counts: np.ndarray | None = None,
    max_clusters: int = 1024,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Epsilon-means over a whole stream (T, d), from an optional initial table.

    Vectorised over time: the distances of all remaining points to the current centroids are
    kept; the first point farther than epsilon from all of them becomes the next centroid,
    every point before it has its final nearest centroid, and only the distances to the new
    centroid are computed for the rest. Returns (centroids, counts, overflow), identical to
    feeding the stream to `EpsilonMeans` one vector at a time.
    """
    cents, cnt, overflow, _ = _epsilon_means(stream, epsilon, centroids, counts, max_clusters)
    return cents, cnt, overflow


def epsilon_labels(
    stream: np.ndarray,
    epsilon: float,
    *,
    centroids: np.ndarray | None = None,
    counts: np.ndarray | None = None,
    max_clusters: int = 1024,
) -> np.ndarray:
    """The index of the cluster each point of `stream` joined (or started), as `epsilon_means`
    assigns them: what `EpsilonMeans.joined` says tick by tick."""
    return _epsilon_means(stream, epsilon, centroids, counts, max_clusters)[3]


def _epsilon_means(
    stream: np.ndarray,
    epsilon: float,
    centroids: np.ndarray | None,
    counts: np.ndarray | None,
    max_clusters: int,
) -> tuple[np.ndarray, np.ndarray, int, np.ndarray]:
    x = np.asarray(stream, dtype=float)
    d = x.shape[1]
    cents = [] if centroids is None else list(np.asarray(centroids, dtype=float))
    cnt = [] if counts is None else [int(c) for c in counts]
    t_len = len(x)
    best = np.full(t_len, np.inf)
    arg = np.zeros(t_len, dtype=np.int64)
    if cents:
        dist = distances(x, np.broadcast_to(np.array(cents), (t_len, len(cents), d)))
        arg = dist.argmin(axis=1)
        best = dist[np.arange(t_len), arg]
    assigned = np.zeros(t_len, dtype=np.int64) - 1
    overflow = 0
    start = 0
    while start < t_len:
        far = np.flatnonzero(best[start:] > epsilon)
        stop = t_len if len(far) == 0 else start + int(far[0])
        for j in arg[start:stop]:
            cnt[j] += 1
        assigned[start:stop] = arg[start:stop]
        if stop == t_len:
            break
        if len(cents) >= max_clusters:
            cnt[arg[stop]] += 1  # full: counted in the nearest, as EpsilonMeans does
            assigned[stop] = arg[stop]
            overflow += 1
            start = stop + 1
            continue
        cents.append(x[stop].copy())
        cnt.append(1)
        new = len(cents) - 1
        assigned[stop] = new
        rest = x[stop + 1 :]
        dn = distances(rest, np.broadcast_to(x[stop], (len(rest), 1, d)))[:, 0]
        closer = dn < best[stop + 1 :]
        arg[stop + 1 :][closer] = new
        best[stop + 1 :][closer] = dn[closer]
        start = stop + 1
    out_c = np.array(cents).reshape(-1, d)
    return out_c, np.array(cnt, dtype=np.int64), overflow, assigned


class KMeans:
    """The paper's k-means alternative (its Fig. 2, left), run on an evaluation's stream.

    ``C`` starts as k random points of the stream (without replacement, from the robot's RNG);
    then points are assigned to their nearest centroid and centroids moved to the mean of
    their points, until the assignment no longer changes (or ``iterations`` rounds). The
    cluster sizes are the visit counts. Fewer distinct points than k give fewer clusters.
    """

    def __init__(self, k: int, *, iterations: int = 100) -> None:
        self.k = k
        self.iterations = iterations

    def fit(self, stream: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        x = np.asarray(stream, dtype=float)
        uniq = np.unique(x, axis=0)
        k = min(self.k, len(uniq))
        cents = uniq[np.sort(rng.choice(len(uniq), size=k, replace=False))]
        assign = np.full(len(x), -1)
        for _ in range(self.iterations):
            new = distances(x, np.broadcast_to(cents, (len(x), k, x.shape[1]))).argmin(axis=1)
            if np.array_equal(new, assign):
                break
            assign = new
            sums = np.zeros_like(cents)
            np.add.at(sums, assign, x)
            sizes = np.bincount(assign, minlength=k)
            keep = sizes > 0
            cents[keep] = sums[keep] / sizes[keep, None]
        sizes = np.bincount(assign, minlength=k)
        return cents[sizes > 0], sizes[sizes > 0].astype(np.int64)
