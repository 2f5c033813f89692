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

import functools
import hashlib
import os
import threading
from pathlib import Path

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
    around the sampler's integer hashing vectorise). Its cost is compile time: numba's own passes over a function
    (type inference, the variable liveness its rewrites recompute) grow faster than the function, so a large helper
    inlined into a large kernel is better called where it runs coarsely: the fused bounce with every helper inlined
    took 315 s to compile, with the cut-out rounds of a group and the material inputs called (``fused_cutouts``,
    ``fused_shading_kernels``) 166-178 s, at the same render speed. Not per ray with many tables: a call passes
    every array's fields by value (about 200 ns for twenty). A kernel called by another compiles once for its
    arguments' plain types (:func:`_unliteral_calls`). ``nrt=False``: compiled without numba's runtime, so no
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
        dispatcher = _numba.njit(cache=True, **options)(fn)
    except RuntimeError:  # no writable cache location: compile per process
        dispatcher = _numba.njit(cache=False, **options)(fn)
    else:
        dispatcher = _compiled_once_per_machine(_closure_cached(dispatcher))
    return dispatcher if inline else _unliteral_calls(dispatcher)


def _unliteral_calls(dispatcher):
    """``dispatcher`` compiled, when another kernel calls it, for its arguments' plain types only.

    numba types a call with the arguments' types as they stand at that point of its type inference: a literal
    (``0``, ``True``, ``np.inf``, a tuple of them) is its own type, and a variable first bound to ``0`` and later
    to a call's result is ``Literal[int](0)`` in the first round and ``int64`` in the next, so a called kernel
    would compile once per literal and once more per such variable (measured: the light paths' vertex kernel
    compiled twice, 160 s each). Typed with the literals' plain types it compiles once; the caller casts.
    """
    from numba.core import types

    typed = dispatcher.get_call_template

    def get_call_template(args, kws):
        return typed(tuple(types.unliteral(a) for a in args), {k: types.unliteral(v) for k, v in kws.items()})

    dispatcher.get_call_template = get_call_template
    return dispatcher


# ---------------------------------------------------------------------- the on-disk cache's staleness
# numba keeps a compiled kernel on disk under a stamp of its own source file only: an edited inline helper or
# constant in another module (fused_hits, bsdf_kernels, embree/library, ...) compiled into it would leave the
# cached machine code stale. Each kernel's cache here is stamped with a digest of its module and of every module
# of the same package it imports, transitively (their sources as they are now): any edit among them recompiles it.
# A kernel module outside the renderer's package (a test's compiled harness around its inline helpers) counts the
# renderer's modules it imports too, or an edited helper would leave the harness's cached code stale.

#: The renderer's top-level package (``semantics_cli``), whose modules every kernel's digest follows.
_OWN = __name__.split(".")[0]


def _package_root(path: Path) -> Path:
    """The directory holding the top-level package of the module at ``path``."""
    d = path.parent
    while (d / "__init__.py").exists() and d.parent != d:
        d = d.parent
    return d


def _module_file(root: Path, dotted: str) -> Path | None:
    """The source file of module ``dotted`` under ``root`` (a module, or a package's ``__init__.py``)."""
    base = root.joinpath(*dotted.split("."))
    for cand in (base.with_suffix(".py"), base / "__init__.py"):
        if cand.is_file():
            return cand
    return None


def _imports(path: Path, root: Path) -> set[Path]:
    """The source files of the package's own modules that ``path`` imports (at any depth of its code)."""
    import ast

    top = path.relative_to(root).parts[0]
    own_root = _package_root(Path(__file__).resolve())

    def where(name: str) -> Path | None:  # the directory to find module ``name`` under, if it is followed
        first = name.split(".")[0]
        return root if first == top else (own_root if first == _OWN else None)

    package = ".".join(path.relative_to(root).with_suffix("").parts[:-1])
    if path.name == "__init__.py":
        package = ".".join(path.relative_to(root).parts[:-1])
    out = set()
    for node in ast.walk(ast.parse(path.read_bytes())):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parent = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(parent + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            names = []
            base = where(mod)
            for a in node.names:  # a submodule imported by name, else a name of the module itself
                names.append(f"{mod}.{a.name}" if base is not None and _module_file(base, f"{mod}.{a.name}") else mod)
        else:
            continue
        for name in names:
            base = where(name)
            f = _module_file(base, name) if base is not None else None
            if f is not None:
                out.add(f)
    return out


def _closure_files(py_file: str) -> list[Path]:
    """The module at ``py_file`` and every module of its package, or of the renderer's, it imports, transitively."""
    path = Path(py_file).resolve()
    seen, todo = set(), [path]
    while todo:  # the import graph of one package: a few dozen files
        f = todo.pop()
        if f not in seen:
            seen.add(f)
            todo.extend(_imports(f, _package_root(f)) - seen)
    return sorted(seen)


@functools.cache
def _closure_digest(py_file: str) -> bytes:
    """sha256 over :func:`_closure_files` of the module at ``py_file`` (their paths and contents)."""
    root = _package_root(Path(py_file).resolve())
    h = hashlib.sha256()
    for f in _closure_files(py_file):
        h.update(os.path.relpath(f, root).encode())
        h.update(f.read_bytes())
    return h.digest()


def _closure_cached(dispatcher):
    """``dispatcher`` with its on-disk cache stamped by :func:`_closure_digest` (numba's own cache if the
    installed numba lays out its caching classes differently)."""
    try:
        dispatcher._cache = _ClosureCache(dispatcher.py_func)
    except (AttributeError, NameError, RuntimeError, OSError):  # pragma: no cover - another numba
        pass
    return dispatcher


def _compiled_once_per_machine(dispatcher):
    """``dispatcher`` whose compilation holds a lock file beside its on-disk cache, so that of the processes
    compiling the same kernel at the same time (a pool's workers, Dask's, a test runner's, all making their first
    render on a machine with an empty cache) one compiles it and the others wait, then load what it wrote.

    Each would otherwise compile the kernel itself: minutes of CPU and 1.5-2 GB of memory per process for the
    fused bounce (README, "What the kernels cost to compile"), which on a machine of many cores and workers is
    many times the memory of one compilation. numba looks in the cache before it compiles, so a process that
    waited finds the kernel there. The lock is ``fcntl.flock`` on ``<index>.lock`` (released by the kernel if the
    holder dies); taken inside numba's own compiler lock, so threads of one process take the two in one order; a
    kernel's callees compile under their own locks while the caller's is held (calls form no cycle). Without a
    writable cache location, or on a system without ``fcntl``, compiling is as numba does it.
    """
    try:
        import fcntl

        from numba.core import sigutils
        from numba.core.compiler_lock import global_compiler_lock

        lock_path = dispatcher._cache._cache_file._index_path + ".lock"
    except (ImportError, AttributeError, TypeError):
        return dispatcher
    compile_ = dispatcher.compile
    held = threading.local()  # this thread's depth inside the lock (a kernel that recompiles while it compiles)

    def compile(sig):
        if getattr(held, "depth", 0) or tuple(sigutils.normalize_signature(sig)[0]) in dispatcher.overloads:
            return compile_(sig)  # (compiled here already: what the typing of every call to it asks)
        with global_compiler_lock:
            try:
                fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o666)
            except OSError:  # a cache directory that became read-only: compile unlocked
                return compile_(sig)
            held.depth = 1
            try:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX)
                except OSError:  # a file system without locks (some network mounts): compile unlocked
                    pass
                return compile_(sig)
            finally:
                held.depth = 0
                os.close(fd)  # (releases the lock)

    dispatcher.compile = compile
    return dispatcher


def _closure_cache_classes():
    if _numba is None:
        return None
    from numba.core import caching

    class Stamp:
        def get_source_stamp(self):
            return _closure_digest(self._py_file)

    class UserProvided(Stamp, caching.UserProvidedCacheLocator):
        pass

    class InTree(Stamp, caching.InTreeCacheLocator):
        pass

    class UserWide(Stamp, caching.UserWideCacheLocator):
        pass

    class Impl(caching.CompileResultCacheImpl):
        _locator_classes = [UserProvided, InTree, UserWide]

    class Cache(caching.FunctionCache):
        _impl_class = Impl

    return Cache


_ClosureCache = _closure_cache_classes()


def cached_here(dispatcher) -> bool | None:
    """Whether ``dispatcher``'s on-disk cache holds a fresh compiled copy for this machine (its CPU and the
    sources as they are now: :func:`_closure_digest`), so its first call loads rather than compiles. None when
    that cannot be told (no numba, no cache, another numba's cache layout)."""
    try:
        cache = dispatcher._cache
        index = cache._cache_file._load_index()  # {} when absent or stale
        magic = dispatcher.targetctx.codegen().magic_tuple()
    except (AttributeError, OSError, EOFError, ValueError, TypeError):
        return None
    return any(isinstance(key, tuple) and len(key) >= 2 and key[1] == magic for key in index)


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
