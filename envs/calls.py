"""Cheap calls of compiled kernels: compiled entries and tables of array addresses.

A call of a numba dispatcher from Python pays for each argument twice: the
dispatcher types it (some 0.03 us an argument) and the compiled wrapper unboxes
it (about 0.05 us an array). The single envs' hot calls (the formation env's
step, :meth:`mjrescue.envs.sensing.RaySensor.sense`) avoid both:

* :func:`compiled_entry` resolves the compiled code for the types of a call once,
  skipping the typing;
* the arrays that stay from call to call go over as one int64 *table* of
  ``(address, size, step)`` triples (:func:`address_table`), which a kernel reads as
  in-place views with :func:`f64s`, :func:`i32s`, :func:`i64s`, :func:`bools` and
  :func:`i32s_strided` (``numba.carray``): one argument for them all. Those views
  hold no reference count, so neither do the slices a kernel takes of them.

A table holds addresses, not references: whoever calls a kernel with it keeps the
arrays alive as long.
"""

from __future__ import annotations

import numba
import numpy as np
from numba.core import types as nbtypes
from numba.extending import intrinsic


def compiled_entry(kernel, args):
    """The compiled code of the numba dispatcher ``kernel`` for the types of ``args``
    (compiled, or loaded from numba's cache, here if not yet): a callable that
    skips the dispatcher's per-call typing of each argument (some 0.03 us an
    argument; about 0.2 us for each of the formation step's two kernels).

    The price is that it checks nothing: it reads every argument as the type it
    was compiled for (an array of another dimension would be read out of bounds).
    So it is only for calls whose every argument has the type of the ``args``
    given here; its callers resolve it once from their own arrays, whose types
    they fix, and hand it only those arrays and the floats and ints they
    converted (the formation env's ``_FastStep.resolve``,
    :meth:`~mjrescue.envs.sensing.RaySensor.sense`). Where numba lacks what this
    takes (its dispatcher's ``typeof_pyval``, ``overloads`` and ``compile``
    returning the entry), the dispatcher itself is returned.
    """
    try:
        sig = tuple(kernel.typeof_pyval(a) for a in args)
        cres = kernel.overloads.get(sig)
        fn = cres.entry_point if cres is not None else kernel.compile(sig)
    except Exception:  # another numba: the dispatcher, typing each call
        return kernel
    return fn if callable(fn) else kernel


def _pointer_at(dtype):
    """An intrinsic: the ``dtype`` pointer at an address (an int64)."""
    ptr = nbtypes.CPointer(dtype)

    def at(typingctx, address):
        if not isinstance(address, nbtypes.Integer):
            return None

        def codegen(context, builder, signature, args):
            return builder.inttoptr(args[0], context.get_value_type(ptr))
        return ptr(nbtypes.int64), codegen
    at.__name__ = f"_{dtype}_at"
    return intrinsic(at)


_f64_at = _pointer_at(nbtypes.float64)
_i32_at = _pointer_at(nbtypes.int32)
_i64_at = _pointer_at(nbtypes.int64)
_f32_at = _pointer_at(nbtypes.float32)
_b_at = _pointer_at(nbtypes.boolean)


@numba.njit(cache=True, inline="always")
def f64s(tab, k):
    """Array ``k`` of a table (C-contiguous float64: its (address, size, 1) at
    ``3 k``), flat."""
    return numba.carray(_f64_at(tab[3 * k]), (tab[3 * k + 1],))


@numba.njit(cache=True, inline="always")
def i32s(tab, k):
    """Array ``k`` of a table, C-contiguous int32, flat."""
    return numba.carray(_i32_at(tab[3 * k]), (tab[3 * k + 1],))


@numba.njit(cache=True, inline="always")
def i64s(tab, k):
    """Array ``k`` of a table, C-contiguous int64, flat."""
    return numba.carray(_i64_at(tab[3 * k]), (tab[3 * k + 1],))


@numba.njit(cache=True, inline="always")
def bools(tab, k):
    """Array ``k`` of a table, C-contiguous bool, flat."""
    return numba.carray(_b_at(tab[3 * k]), (tab[3 * k + 1],))


@numba.njit(cache=True, inline="always")
def i32s_strided(tab, k):
    """Array ``k`` of a table, a 1-d int32 array of any positive stride:
    ``(address, size, stride in items)``."""
    size, step = tab[3 * k + 1], tab[3 * k + 2]
    return numba.carray(_i32_at(tab[3 * k]), (max(size - 1, 0) * step + 1,))[::step][:size]


def address_table(arrays, dtypes, strided=(), name="address_table") -> np.ndarray:
    """The int64 table of ``(address, size, step)`` triples of ``arrays`` (see the
    module doc), each of its dtype in ``dtypes``, aligned and C-contiguous (step 1),
    but those whose positions are in ``strided``: one dimension, a positive stride
    that is a multiple of its item (step: the stride in items; read with
    :func:`i32s_strided`). Anything else raises ``TypeError`` (``name`` in the
    message)."""
    if len(arrays) != len(dtypes):
        raise TypeError(f"{name} takes {len(dtypes)} arrays, got {len(arrays)}")
    tab = np.empty(3 * len(arrays), dtype=np.int64)
    update_table(tab, arrays, dtypes, range(len(arrays)), strided, name)
    return tab


def update_table(tab: np.ndarray, arrays, dtypes, positions, strided=(),
                 name="address_table") -> None:
    """Write the triples of ``arrays[k]`` for each ``k`` in ``positions`` into the
    table ``tab`` in place, with :func:`address_table`'s checks: a table whose other
    arrays stay, given new ones at a few positions (the formation env's arrays of a
    new episode), without the checks of them all."""
    for k in positions:
        a, dt = arrays[k], dtypes[k]
        if type(a) is not np.ndarray or a.dtype != dt or not a.flags.aligned:
            raise TypeError(f"{name}: array {k} must be an aligned {dt} array")
        if k in strided and a.ndim == 1 and a.size and a.strides[0] > 0 and \
                a.strides[0] % a.itemsize == 0:
            step = a.strides[0] // a.itemsize
        elif k not in strided and a.flags.c_contiguous:
            step = 1
        else:
            raise TypeError(f"{name}: array {k} must be " + (
                "a 1-d array of positive stride" if k in strided else "C-contiguous"))
        tab[3 * k:3 * k + 3] = (_address(a), a.size, step)


@numba.njit(cache=True)
def _address(a):
    """The address of ``a``'s first element, compiled: ``a.__array_interface__`` builds a
    dict (about 1.5 us a call, and a reset updates two of a table's arrays), ``a.ctypes``
    an object (about 1.2 us); this call takes about 0.2 us."""
    return a.ctypes.data
