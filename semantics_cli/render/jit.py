"""How the renderer's kernels are compiled: the backend chosen once per process, numba's ``njit`` with its cache.

:mod:`semantics_cli.render.kernels` and its sibling kernel modules (``bsdf_kernels``,
``light_kernels``, ``caustic_kernels``, ``texture_kernels``, ``motion``), the fused bounce's
modules and ``embree/kernels`` compile through :func:`_jit` (and :func:`_entry` for kernels
called with views); this is the one module of the renderer's kernels that imports numba
(besides ``embree/kernels``' pointer-call intrinsics). ``SCENESEM_KERNELS`` (:data:`ENV`) selects
the implementation when it is first imported (see :mod:`semantics_cli.render.kernels`,
whose ``BACKEND``, ``ACTIVE`` and ``COMPILED`` the stages read). Kept apart from the
kernels so the sibling modules import it and :mod:`~semantics_cli.render.kernels`
imports them, without an import loop.
"""

from __future__ import annotations

import os
import threading

from semantics_cli.errors import RenderError

__all__ = ["BACKEND", "CHOICES", "ENV"]

#: Environment variable choosing the kernels: ``auto``, ``numba`` or ``numpy``.
ENV = "SCENESEM_KERNELS"
CHOICES = ("auto", "numba", "numpy")


def _select() -> tuple[str, object]:
    """(backend name, the numba module or None); numba is imported whenever it can be (the tests compare both)."""
    choice = os.environ.get(ENV, "auto").strip().lower() or "auto"
    if choice not in CHOICES:
        raise RenderError(f"{ENV}={choice!r}: expected one of {', '.join(CHOICES)}")
    try:
        import numba
    except ImportError as exc:
        if choice == "numba":
            raise RenderError(f"{ENV}=numba but numba cannot be imported ({exc}): pip install 'scenesem[jit]'") from exc
        return "numpy", None
    return ("numpy" if choice == "numpy" else "numba"), numba


#: ``"numba"`` or ``"numpy"``: the implementation this process uses.
BACKEND, _numba = _select()


def _jit(fn=None, *, inline: bool = False, nrt: bool = True):
    """``numba.njit`` with the on-disk cache when some cache directory is writable.

    ``inline``: numba inlines the function into its callers' code before LLVM sees it (what lets a loop
    around the sampler's integer hashing vectorise). ``nrt=False``: compiled without numba's runtime, so no
    array is reference-counted (every array is its caller's, none is made); for the per-ray loops, where the
    counts numba cannot prove away are atomic operations per ray and per view (measured: a fifth of the fused
    bounce's time).
    """
    if fn is None:
        return lambda f: _jit(f, inline=inline, nrt=nrt)
    if _numba is None:
        return fn
    options = {"nogil": True, "error_model": "numpy", "inline": "always" if inline else "never"}
    if not nrt:
        options["_nrt"] = False
    try:
        return _numba.njit(cache=True, **options)(fn)
    except RuntimeError:  # no writable cache location: compile per process
        return _numba.njit(cache=False, **options)(fn)


def _entry(dispatcher):
    """A kernel called from Python with views as well as whole arrays, compiled once for any memory layout.

    numba compiles one version per argument type, and a C-contiguous array and a strided view of one are
    different types: a kernel meeting both (the material kinds' column slices) would compile twice, the second
    time in the middle of some render. The first call compiles it with every array argument typed as any
    layout, then compiling stops and later calls convert to that signature (one that cannot, a read-only
    array say, compiles its own version).
    """
    if _numba is None:
        return dispatcher
    from numba.core import types

    lock = threading.Lock()  # threads of a pool may make the first call at the same time

    def call(*args):
        if not dispatcher.signatures:
            with lock:
                if not dispatcher.signatures:
                    sig = tuple(t.copy(layout="A") if isinstance(t, types.Array) else t
                                for t in (_numba.typeof(a) for a in args))
                    dispatcher.compile(sig)
                    dispatcher.disable_compile()
        try:
            return dispatcher(*args)
        except TypeError:  # no conversion to the compiled signature: compile this one too
            with lock:
                dispatcher.disable_compile(False)
                return dispatcher(*args)

    call.__name__ = call.__qualname__ = dispatcher.py_func.__name__
    call.__doc__ = dispatcher.py_func.__doc__
    call.dispatcher = dispatcher
    return call


def _make_unowned():
    """:func:`_unowned` for the selected backend."""
    if _numba is None:
        return lambda a: a
    from numba.core import cgutils
    from numba.extending import intrinsic

    @intrinsic
    def unowned(typingctx, arr):
        def codegen(context, builder, signature, args):
            src = context.make_array(signature.args[0])(context, builder, value=args[0])
            out = context.make_array(signature.return_type)(context, builder)
            for name in ("nitems", "itemsize", "data", "shape", "strides"):
                setattr(out, name, getattr(src, name))
            out.meminfo = cgutils.get_null_value(out.meminfo.type)
            out.parent = cgutils.get_null_value(out.parent.type)
            return out._getvalue()

        return arr(arr), codegen

    return unowned


#: In compiled code: the same array without its owner (no reference counts), for a view that code called per
#: hit passes around (every owned array a compiled helper binds costs two atomic counts per call, which numba
#: does not always prune). Only while the array it views is alive (a kernel's own arguments); without numba,
#: the array itself.
_unowned = _make_unowned()
