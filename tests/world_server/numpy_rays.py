"""The vectorised numpy ray cast the compiled one replaced, kept as the tests' oracle: the
compiled kernel must give the same readings to the last bit (same arithmetic, same order)."""

import numpy as np


def candidates(walls, xy):
    """Pairs (owner robot, wall) to test, grouped by robot, and each robot's first pair."""
    cr = ((xy - walls.origin) * walls.inv_cell).astype(np.int64)
    cell = cr @ np.array([1, walls.cols], dtype=np.int64)
    counts = walls.counts[cell]
    first = counts.cumsum() - counts
    owner = np.arange(len(xy)).repeat(counts)
    pos = np.arange(len(owner)) + (walls.starts[cell] - first).repeat(counts)
    return owner, walls.flat[pos], first


def cast_rays(xy, heading, layout, walls, *, robot_radius=None):
    start_c = walls.params[:, 0] + 1j * walls.params[:, 1]
    edge_c = walls.params[:, 2] + 1j * walls.params[:, 3]
    o = (layout.origin[:, 0] + 1j * layout.origin[:, 1])[:, None]
    d = (layout.direction[:, 0] + 1j * layout.direction[:, 1])[:, None]
    conj_o, conj_d = np.conj(o), np.conj(d)
    z = np.ascontiguousarray(xy).view(np.complex128)[:, 0]
    turn_back = np.conj(np.ascontiguousarray(heading).view(np.complex128)[:, 0])
    owner, wall, first = candidates(walls, xy)
    back = turn_back[owner]
    a = (start_c[wall] - z[owner]) * back
    e = edge_c[wall] * back
    x = np.conj(a) - conj_o
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = (conj_d * e).imag
        t = (x * e).imag / denom
        u = (x * d).imag / denom
        t[~(np.minimum(t, np.minimum(u, 1.0 - u)) >= 0.0)] = np.inf
        dist = np.minimum.reduceat(t, first, axis=1).T
        if robot_radius is not None and len(xy) > 1:
            dist = np.minimum(dist, _disc_distances(xy, heading, o, conj_d, layout, robot_radius))
    reading = (dist - layout.rim_units) * (1.0 / layout.range_units)
    return np.minimum(np.maximum(reading, 0.0, out=reading), 1.0, out=reading)


def _disc_distances(xy, heading, o, conj_d, layout, radius):
    n = len(xy)
    z = np.ascontiguousarray(xy).view(np.complex128)[:, 0]
    reach = 2 * radius + layout.range_units
    close = np.abs(z[:, None] - z[None, :]) <= reach
    np.fill_diagonal(close, False)
    dist = np.full((n, 8), np.inf)
    if not close.any():
        return dist
    owner, other = np.nonzero(close)
    turn_back = np.conj(np.ascontiguousarray(heading).view(np.complex128)[owner, 0])
    c = (z[other] - z[owner]) * turn_back
    f = c - o
    b = (conj_d * f).real
    disc = b * b - (f.real * f.real + f.imag * f.imag) + radius * radius
    with np.errstate(invalid="ignore"):
        t = b - np.sqrt(disc)
    t = np.where((disc >= 0.0) & (b >= 0.0), np.maximum(t, 0.0), np.inf)
    first = np.flatnonzero(np.r_[True, owner[1:] != owner[:-1]])
    dist[owner[first]] = np.minimum.reduceat(t, first, axis=1).T
    return dist
