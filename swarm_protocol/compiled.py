"""Compiled per-tick loops (DESIGN.md section 7): numba, with explicit signatures, cached on
disk, compiled before the first tick.

``@kernel(signature)`` turns a function into a zero-argument one that returns it compiled
for exactly `signature`, once per process: the objects that step robots (`World`,
`VisitTracker`, `AgentBatch` ...) call it when they are made, so the machine code is loaded
from numba's on-disk cache (or compiled) before the first tick, never mid-run, and a call
with other types is an error rather than a silent second compilation. numba itself is
imported only then: a process that never steps a robot (the observer, the report) does not
pay for it. Where no cache directory is writable (a read-only install, no home) the kernel
is compiled without a cache, every process anew, instead of failing.

Memory: numba probes for scipy twice, at its import and (for BLAS, `numpy.dot`) when its
target is set up, and the probe imports scipy.linalg: 0.5 s and 8.5 MB of private memory in
every process that steps robots, 1 GB in a swarm of 128 one-robot agents (measured from
/proc/PID/smaps_rollup, Pss_Anon, after the first kernel loaded: 64.1 MB with the probe, 55.6
without). The first kernel of a process therefore loads with scipy hidden from numba
(`_scipy_hidden`), so numba finds no BLAS. The kernels need none: BLAS sums in whatever order
its SIMD code likes, which the numerics below rule out. The process can import scipy itself
afterwards, as the report does.

Numerics: numba's default (no ``fastmath``) lets LLVM neither reorder floating-point sums nor
fuse a multiply and an add, so every loop sums in the order it is written, whatever the
machine's SIMD width: an isolated robot's numbers do not depend on the batch, and the same
seed gives the same run on any machine. Kernels loop over robots one at a time (no threads).
"""

from __future__ import annotations

import contextlib
import functools
import importlib.abc
import logging
import sys
from collections.abc import Callable, Iterator

log = logging.getLogger(__name__)

_REGISTERED: list[Callable[[], Callable]] = []


def registered() -> tuple[Callable[[], Callable], ...]:
    """Every kernel factory made so far (by the modules imported), in definition order."""
    return tuple(_REGISTERED)


def kernel(
    signature: str, *, intrinsics: tuple[str, ...] = ()
) -> Callable[[Callable], Callable[[], Callable]]:
    """``fn`` -> a function that returns ``fn`` compiled for `signature` (once per process).

    `intrinsics`: names of `swarm_protocol.native` that ``fn`` calls (C functions by address),
    put into its module's namespace (where placeholders stand) when it is compiled: that module
    imports numba, so it is imported only then. Such a kernel has no plain-Python form
    (``compiled.python`` cannot run).
    """

    def wrap(fn: Callable) -> Callable[[], Callable]:
        @functools.cache
        def compiled() -> Callable:
            with _scipy_hidden():
                import numba

                if intrinsics:
                    from swarm_protocol import native

                    fn.__globals__.update({name: getattr(native, name) for name in intrinsics})

                options = {"error_model": "numpy"}  # x / 0 is inf or NaN, as in numpy
                try:
                    return numba.njit(signature, cache=True, **options)(fn)
                except RuntimeError as err:  # numba: "cannot cache ...: no locator available"
                    log.warning("compiling %s without a disk cache: %s", fn.__qualname__, err)
                    return numba.njit(signature, **options)(fn)

        compiled.python = fn  # the plain function, for tests and for reading
        _REGISTERED.append(compiled)
        return compiled

    return wrap


class _NoScipy(importlib.abc.MetaPathFinder):
    """An import of scipy, or of a part of it not imported yet, fails as if it were absent."""

    def find_spec(self, name, path=None, target=None):
        if name == "scipy" or name.startswith("scipy."):
            raise ModuleNotFoundError(f"{name} is hidden while numba sets up", name=name)
        return None


@contextlib.contextmanager
def _scipy_hidden() -> Iterator[None]:
    """While numba is imported and its first kernel is loaded (module docstring: Memory)."""
    finder = _NoScipy()
    sys.meta_path.insert(0, finder)
    try:
        yield
    finally:
        sys.meta_path.remove(finder)
