"""Calls from a kernel into C functions by address, and reads and writes of C memory.

A kernel that steps pymunk (`world_server.physics`) calls chipmunk's own functions
(``cpSpaceStep``, ``cpSpaceEachBody`` with pymunk's batched iterators) directly, instead of
returning to Python for each of them: through cffi each call costs a few microseconds of
argument conversion, which is most of a one-robot world's tick. The addresses come in as
int64 (a table the caller builds from pymunk's cffi objects), never as constants of the
machine code, so a kernel that uses these stays cacheable on disk: a process loads the same
code and hands it its own addresses.

These are numba intrinsics: usable only inside a kernel, where ``kernel(..., intrinsics=...)``
puts them (this module imports numba; nothing imports it but `compiled`, when it compiles).
Nothing here checks an address: the caller keeps the objects behind them alive.
"""

from __future__ import annotations

from llvmlite import ir
from numba import types
from numba.extending import intrinsic

__all__ = ["call_p_f8", "call_pp", "call_ppp", "load_i64", "store_i32"]

_VOID_P = ir.IntType(8).as_pointer()


def _pointer(builder, address):
    return builder.inttoptr(address, _VOID_P)


@intrinsic
def call_p_f8(typingctx, function, pointer, value):
    """``function(pointer, value)``: a ``void (*)(void *, double)`` at `function`."""
    if (function, pointer, value) != (types.int64, types.int64, types.float64):
        return None

    def codegen(context, builder, signature, args):
        fn, p, x = args
        fnty = ir.FunctionType(ir.VoidType(), [_VOID_P, ir.DoubleType()])
        builder.call(builder.inttoptr(fn, fnty.as_pointer()), [_pointer(builder, p), x])
        return context.get_dummy_value()

    return types.void(types.int64, types.int64, types.float64), codegen


def _call_pointers(count: int):
    """The code of a call to a ``(*)(void *, ...)`` of `count` pointers; what it returns (if
    anything) is dropped."""

    def codegen(context, builder, signature, args):
        fn, *pointers = args
        fnty = ir.FunctionType(ir.VoidType(), [_VOID_P] * count)
        builder.call(
            builder.inttoptr(fn, fnty.as_pointer()), [_pointer(builder, p) for p in pointers]
        )
        return context.get_dummy_value()

    return codegen


@intrinsic
def call_pp(typingctx, function, a, b):
    """``function(a, b)``: a ``(*)(void *, void *)`` at `function`."""
    if (function, a, b) != (types.int64,) * 3:
        return None
    return types.void(types.int64, types.int64, types.int64), _call_pointers(2)


@intrinsic
def call_ppp(typingctx, function, a, b, c):
    """``function(a, b, c)``: a ``void (*)(void *, void *, void *)`` at `function`."""
    if (function, a, b, c) != (types.int64,) * 4:
        return None
    return types.void(types.int64, types.int64, types.int64, types.int64), _call_pointers(3)


@intrinsic
def store_i32(typingctx, address, value):
    """``*(int32_t *) address = value``."""
    if (address, value) != (types.int64, types.int64):
        return None

    def codegen(context, builder, signature, args):
        at, v = args
        builder.store(
            builder.trunc(v, ir.IntType(32)), builder.inttoptr(at, ir.IntType(32).as_pointer())
        )
        return context.get_dummy_value()

    return types.void(types.int64, types.int64), codegen


@intrinsic
def load_i64(typingctx, address):
    """``*(int64_t *) address`` (a pointer's value, as an integer)."""
    if address != types.int64:
        return None

    def codegen(context, builder, signature, args):
        (at,) = args
        return builder.load(builder.inttoptr(at, ir.IntType(64).as_pointer()))

    return types.int64(types.int64), codegen
