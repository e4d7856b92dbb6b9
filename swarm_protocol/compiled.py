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
(`_hidden_from_numba`), so numba finds no BLAS. The kernels need none: BLAS sums in whatever
order its SIMD code likes, which the numerics below rule out. The process can import scipy
itself afterwards, as the report does. cffi is hidden the same way: numba's cffi support builds
a ``cffi.FFI`` at its import, which imports pycparser, 2.2 MB of private memory in a process
that has no other use for cffi (an agent: measured as above). The kernels call C through
llvmlite intrinsics (`swarm_protocol.native`), never through cffi; a process that imports cffi
itself before numba (the world, through pymunk) keeps numba's cffi support. And yaml, which
numba imports to read a ``.numba_config.yaml`` in the working directory: 0.8 MB. Such a file
is then ignored, with numba's warning that yaml is missing; numba's ``NUMBA_*`` environment
variables set the same options.

Numerics: numba's default (no ``fastmath``) lets LLVM neither reorder floating-point sums nor
fuse a multiply and an add, so every loop sums in the order it is written, whatever the
machine's SIMD width: an isolated robot's numbers do not depend on the batch, and the same
seed gives the same run on any machine. Kernels loop over robots one at a time (no threads).
"""

from __future__ import annotations

import contextlib
import functools
import importlib.abc
import inspect
import logging
import os
import sys
from collections.abc import Callable, Iterator

log = logging.getLogger(__name__)

_REGISTERED: list[Callable[[], Callable]] = []


def registered() -> tuple[Callable[[], Callable], ...]:
    """Every kernel factory made so far (by the modules imported), in definition order."""
    return tuple(_REGISTERED)


def kernel(
    signature: str,
    *,
    intrinsics: tuple[str, ...] = (),
    calls: dict[str, Callable[[], Callable]] | None = None,
) -> Callable[[Callable], Callable[[], Callable]]:
    """``fn`` -> a function that returns ``fn`` compiled for `signature` (once per process).

    `intrinsics`: names of `swarm_protocol.native` that ``fn`` calls (C functions by address),
    put into its module's namespace (where placeholders stand) when it is compiled: that module
    imports numba, so it is imported only then. `calls`: name -> the factory of another
    compiled function (a kernel, or any function returning a numba dispatcher) that ``fn``
    calls under that name, put into its namespace the same way; numba compiles the callee's
    code into ``fn``'s. Such a kernel has no plain-Python form (``compiled.python`` cannot run).

    numba's disk cache knows only the file of the function it caches: a change to a callee in
    another file would leave ``fn``'s cached code calling the old one (numba's documentation,
    "Cache invalidation fails to recognize changes in functions defined in a different file";
    numba issue 1833). A kernel with `calls` therefore adds its callees' source files, and
    theirs, down to the last callee (their modification time and size), to the stamp its
    cache entry is checked against: ``compiled.sources`` lists them.
    """

    def wrap(fn: Callable) -> Callable[[], Callable]:
        @functools.cache
        def compiled() -> Callable:
            with _hidden_from_numba():
                import numba

                if intrinsics:
                    from swarm_protocol import native

                    fn.__globals__.update({name: getattr(native, name) for name in intrinsics})
                if calls:
                    fn.__globals__.update({name: make() for name, make in calls.items()})

                options = {"error_model": "numpy"}  # x / 0 is inf or NaN, as in numpy
                try:
                    if calls:
                        return _compile_stamped(numba, fn, signature, calls.values(), options)
                    return numba.njit(signature, cache=True, **options)(fn)
                except RuntimeError as err:  # numba: "cannot cache ...: no locator available"
                    log.warning("compiling %s without a disk cache: %s", fn.__qualname__, err)
                    return numba.njit(signature, **options)(fn)

        compiled.python = fn  # the plain function, for tests and for reading
        compiled.sources = lambda: _sources(fn, (calls or {}).values())
        _REGISTERED.append(compiled)
        return compiled

    return wrap


def direct(dispatcher: Callable) -> Callable:
    """`dispatcher`'s machine code for its one signature, called without numba's dispatch:
    the arguments' types are neither resolved nor checked. numba's dispatcher works out the
    type of every argument and looks its overload up, about 70 ns an array here: a call with
    20 arrays and 3 scalars takes 2.9 us through it and 1.5 us direct (`taskset -c 1`, an
    empty kernel), and `World.step`'s kernel takes 35 arguments. Only for a call whose
    arguments the caller makes itself with exactly the signature's types and layouts: an
    array of another dtype or layout would not be refused but read as the signature's."""
    (signature,) = dispatcher.signatures  # `kernel` compiles exactly one
    return dispatcher.overloads[signature].entry_point


def _compile_stamped(numba, fn: Callable, signature: str, callees, options: dict) -> Callable:
    """``numba.njit(signature, cache=True)(fn)``, its cache entry stamped with its callees'
    source files as well as its own (`kernel`)."""
    stamps = []
    for source in _sources(None, callees):
        st = os.stat(source)
        stamps.append((source, st.st_mtime, st.st_size))
    dispatcher = numba.njit(cache=True, **options)(fn)  # lazy: nothing loaded or compiled yet
    try:
        index = dispatcher._cache._cache_file  # numba's IndexDataCacheFile (numba 0.6x)
        index._source_stamp = (index._source_stamp, tuple(stamps))
    except AttributeError:  # another numba's internals: no cache rather than a stale one
        log.warning("compiling %s without a disk cache: cannot stamp it", fn.__qualname__)
        return numba.njit(signature, **options)(fn)
    dispatcher.compile(signature)
    dispatcher.disable_compile()  # as numba.njit(signature) does: other types are an error
    return dispatcher


def _sources(fn: Callable | None, callees) -> tuple[str, ...]:
    """The source files of `fn` (if given) and of its `callees` (kernel factories, or any
    function returning a dispatcher), theirs included, each once, in order."""
    files = [] if fn is None else [inspect.getsourcefile(fn)]
    for make in callees:
        sources = getattr(make, "sources", None)
        if sources is None:
            files.append(inspect.getsourcefile(inspect.unwrap(make)))
        else:
            files.extend(sources())
    return tuple(dict.fromkeys(files))


_HIDDEN = ("scipy", "cffi", "yaml")  # from numba while it sets up (module docstring: Memory)


class _Hidden(importlib.abc.MetaPathFinder):
    """An import of a `_HIDDEN` package, or of a part of it not imported yet, fails as if it
    were absent."""

    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in _HIDDEN:
            raise ModuleNotFoundError(f"{name} is hidden while numba sets up", name=name)
        return None


@contextlib.contextmanager
def _hidden_from_numba() -> Iterator[None]:
    """While numba is imported and its first kernel is loaded (module docstring: Memory)."""
    finder = _Hidden()
    sys.meta_path.insert(0, finder)
    try:
        yield
    finally:
        sys.meta_path.remove(finder)
