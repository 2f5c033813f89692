"""The kernels' on-disk cache goes stale with any module a kernel imports, not only with its own file.

numba stamps a cached kernel with its own source file: an inline helper edited in another module (compiled into
the kernel) would leave the old machine code in use. ``render/jit._jit`` stamps each kernel's cache with a digest
of its module and of the package's modules it imports, transitively. Real numba, real cache files, fresh
processes (what a developer editing a helper, or switching branches, runs next).
"""

import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from semantics_cli.render import jit

pytestmark = pytest.mark.skipif(jit.BACKEND != "numba", reason="numba not installed")

HELPER = """
from semantics_cli.render.jit import _jit


@_jit(inline=True)
def bump(x):
    return x + {step}
"""

KERNEL = """
from semantics_cli.render.jit import _jit
from pkgx.helper import bump


@_jit
def kernel(x):
    return bump(x) * 10
"""


def _run(root: Path) -> tuple[int, int]:
    """(kernel(1), cache hits) in a fresh process."""
    code = ("import sys; sys.path.insert(0, sys.argv[1]); from pkgx.kernel import kernel; "
            "r = kernel(1); print(r, sum(kernel.stats.cache_hits.values()))")
    env = {**os.environ, "SCENESEM_KERNELS": "numba"}
    env.pop("NUMBA_CACHE_DIR", None)
    out = subprocess.run([sys.executable, "-c", code, str(root)], capture_output=True, text=True, env=env,
                         check=True, timeout=300)
    value, hits = out.stdout.split()
    return int(value), int(hits)


def test_editing_an_inlined_helper_in_another_module_recompiles_the_kernel(tmp_path):
    pkg = tmp_path / "pkgx"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "kernel.py").write_text(textwrap.dedent(KERNEL))
    (pkg / "helper.py").write_text(textwrap.dedent(HELPER.format(step=1)))
    assert _run(tmp_path) == (20, 0)  # compiled, written to pkgx/__pycache__
    assert any(p.suffix == ".nbi" for p in (pkg / "__pycache__").iterdir())
    assert _run(tmp_path) == (20, 1)  # loaded from the cache: nothing changed
    (pkg / "helper.py").write_text(textwrap.dedent(HELPER.format(step=2)))  # kernel.py untouched
    assert _run(tmp_path) == (30, 0)  # numba's own stamp (kernel.py) would have loaded the stale 20
    assert _run(tmp_path) == (30, 1)


def test_the_digest_covers_the_imported_modules_of_the_package_only():
    from semantics_cli.render import fused_kernels

    path = Path(fused_kernels.__file__).resolve()
    root = jit._package_root(path)
    names = {str(p.relative_to(root)) for p in jit._closure_files(str(path))}
    # the inline helpers' and the constants' modules are in, the orchestration (fused.py) and numpy are not
    assert {"semantics_cli/render/fused_hits.py", "semantics_cli/render/bsdf_kernels.py",
            "semantics_cli/render/embree/library.py"} <= names
    assert "semantics_cli/render/fused.py" not in names
    assert all(n.startswith("semantics_cli/") for n in names)


HARNESS = """
from semantics_cli.render.fused_lanes import occluded_group
from semantics_cli.render.jit import _jit


@_jit
def harness(x):
    return x
"""


def test_a_kernel_outside_the_package_follows_the_renderer_modules_it_imports(tmp_path):
    """A test's compiled harness (a top-level module of a folder without ``__init__.py``, as ``tests/`` is) that
    inlines the renderer's helpers: its digest covers them, so an edited helper recompiles the harness too."""
    (tmp_path / "test_harness.py").write_text(textwrap.dedent(HARNESS))
    from semantics_cli.render import fused_lanes

    own = jit._package_root(Path(fused_lanes.__file__).resolve())
    files = jit._closure_files(str(tmp_path / "test_harness.py"))
    names = {str(p.relative_to(own)) for p in files[1:] if own in p.parents} | {p.name for p in files}
    assert {"test_harness.py", "semantics_cli/render/fused_lanes.py", "semantics_cli/render/fused_hits.py",
            "semantics_cli/render/embree/library.py", "semantics_cli/render/jit.py"} <= names
    assert not any("site-packages" in str(p) and "semantics_cli" not in str(p) for p in files)  # numpy: not followed


def _counted(x, n, flag, pair):
    return n + 1 + pair[0] + (1 if flag else 0), x


def _counting(x):
    n = 0  # bound to a literal, then to the called kernel's result
    for _ in range(3):
        n, x = _callee(x, n, True, (1, 2.0))
    return n


_callee = None  # the kernel _counting calls (a global: numba reads it when it compiles _counting)


def test_a_kernel_called_by_another_compiles_once_for_its_arguments_plain_types():
    """numba types a call with the arguments as they stand in each round of the caller's type inference: a variable
    first bound to ``0`` is ``Literal[int](0)`` before it is ``int64``, and each literal argument is a type of its
    own, so a called kernel compiled once per round and per literal (the light paths' vertex kernel: twice, 160 s
    each). Through ``jit._unliteral_calls`` it compiles once, for int64 and bool; the results are the same."""
    global _callee
    numba = jit._numba
    outcomes = {}
    for name, wrap in (("plain", lambda d: d), ("unliteral", jit._unliteral_calls)):
        _callee = callee = wrap(numba.njit(cache=False)(_counted))
        caller = numba.njit(cache=False)(_counting)
        outcomes[name] = (caller(np.zeros(2)), [tuple(str(t) for t in sig) for sig in callee.signatures])
    value, plain_sigs = outcomes["plain"]
    assert value == 9
    assert len(plain_sigs) >= 2  # numba on its own: the literal round too (what the wrapper is for)
    value, sigs = outcomes["unliteral"]
    assert value == 9
    assert len(sigs) == 1
    assert "Literal" not in " ".join(sigs[0]) and sigs[0][1] == "int64" and sigs[0][2] == "bool"


SMALL = """
from semantics_cli.render.jit import _jit


@_jit
def small(x):
    return x * 3
"""


def test_cached_here_tells_a_compiled_kernel_from_one_still_to_compile(tmp_path):
    """``jit.cached_here``: False for a kernel that this machine's cache does not hold fresh (the first call will
    compile it), True once a process compiled it, False again after its source changed; and the fused bounce's
    ``fused.compile_pending`` (the first-render note of ``render`` and ``run``) says the same of an empty cache."""
    (tmp_path / "smallk.py").write_text(textwrap.dedent(SMALL))
    env = {**os.environ, "SCENESEM_KERNELS": "numba", "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    probe = ("import sys; sys.path.insert(0, sys.argv[1]); from semantics_cli.render import jit; import smallk; "
             "before = jit.cached_here(smallk.small); smallk.small(2); print(before, jit.cached_here(smallk.small))")

    def run(code):
        return subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True, env=env,
                              check=True, timeout=300).stdout.split()

    assert run(probe) == ["False", "True"]  # compiled by this process, written to the cache
    assert run(probe) == ["True", "True"]  # the next process loads it
    (tmp_path / "smallk.py").write_text(textwrap.dedent(SMALL).replace("x * 3", "x * 4"))
    assert run(probe) == ["False", "True"]  # stale: compiled again
    pending = ("from semantics_cli.render import fused; from semantics_cli.pipeline.render import first_compile_note; "
               "print(fused.compile_pending(), first_compile_note(('beauty', 'id')) is not None, "
               "first_compile_note(('mask', 'id')))")
    assert run(pending) == ["True", "True", "None"]  # an empty cache: the fused bounce is still to compile
    env["SCENESEM_KERNELS"] = "numpy"
    assert run(pending)[0] == "False"  # the numpy reference compiles nothing


#: A kernel numba takes a few seconds to compile (type inference over a long chain of branches).
SLOW_STEPS = 120
SLOW = ("from semantics_cli.render.jit import _jit\n\n\n@_jit\ndef slow(x):\n"
        + "".join(f"    x = x * 0.5 + {i}.0 if x > {i} else x + 1.0\n" for i in range(SLOW_STEPS))
        + "    return x\n")


def test_processes_compiling_the_same_kernel_at_once_compile_it_once(tmp_path):
    """Two fresh processes call a kernel the cache does not hold at the same moment (a pool's workers on their first
    render): one compiles it, the other waits for it and loads it from the cache (``jit._compiled_once_per_machine``)
    instead of compiling it too. Both get the kernel's value."""
    (tmp_path / "slowk.py").write_text(SLOW)
    env = {**os.environ, "SCENESEM_KERNELS": "numba", "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    code = ("import os, sys, time; sys.path.insert(0, sys.argv[1]); import slowk; "
            "open(os.path.join(sys.argv[1], 'ready-' + sys.argv[2]), 'w').close(); "
            "go = os.path.join(sys.argv[1], 'go'); t0 = time.time(); "
            "exec('while not os.path.exists(go) and time.time() - t0 < 120: time.sleep(0.002)'); "
            "r = slowk.slow(1.0); s = slowk.slow.stats; "
            "print(repr(r), sum(s.cache_misses.values()), sum(s.cache_hits.values()))")
    procs = [subprocess.Popen([sys.executable, "-c", code, str(tmp_path), str(i)], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, env=env) for i in range(2)]
    try:
        deadline = time.time() + 120
        while not all((tmp_path / f"ready-{i}").exists() for i in range(2)):  # both imported, neither compiled
            assert time.time() < deadline and all(p.poll() is None for p in procs), "a process did not start"
            time.sleep(0.01)
        (tmp_path / "go").touch()
        outs = [p.communicate(timeout=300) for p in procs]
    finally:
        for p in procs:
            p.kill()
    assert all(p.returncode == 0 for p in procs), [err for _, err in outs]
    x = 1.0
    for i in range(SLOW_STEPS):  # the kernel's value, in Python
        x = x * 0.5 + i if x > i else x + 1.0
    results = sorted(tuple(out.split()) for out, _ in outs)
    assert [float(r[0]) for r in results] == [x, x]
    # (compiles, cache loads) per process: one compiled, the other loaded what it wrote
    assert [(int(r[1]), int(r[2])) for r in results] in ([(0, 1), (1, 0)], [(1, 0), (0, 1)])
