"""``--max-memory``: each command's estimated peak against its limit, before any work starts.

The estimates are :mod:`semantics_cli.model.memory`'s, from the counts of
:meth:`semantics_cli.usd.stage.StageScene.geometry_counts`. The limit is
``--max-memory`` when given, else :data:`~semantics_cli.model.memory.DEFAULT_LIMIT_SHARE`
of the machine's physical memory (divided among the local workers of ``run``, whose
tasks are checked per worker). A command over its limit stops with one line naming the
estimate and the limit; the estimate is printed with ``--verbose`` and kept in
``run.json``.
"""

from __future__ import annotations

from collections.abc import Callable

from semantics_cli.errors import MemoryLimitError
from semantics_cli.model import memory as memmodel


def resolve_limit(max_memory: int | None, share_of: int = 1, per: str = "") -> tuple[int, str]:
    """(limit in bytes, where it comes from) for ``--max-memory`` or its default."""
    if max_memory:
        return int(max_memory), f"--max-memory {memmodel.format_size(int(max_memory))}" + (f" {per}" if per else "")
    physical = memmodel.physical_memory()
    if not physical:
        return 1 << 62, "no limit: the machine's memory is not known"
    share = f", shared by {share_of} workers" if share_of > 1 else ""
    return (memmodel.default_limit(physical, share_of),
            f"default: {memmodel.DEFAULT_LIMIT_SHARE:.0%} of {memmodel.format_size(physical)} physical memory{share}")


def check_memory(what: str, estimate: memmodel.CommandEstimate, max_memory: int | None, share_of: int = 1,
                 per: str = "", announce: Callable[[str], None] | None = None) -> dict:
    """The estimate and its limit as a dict (for reports and run.json); raises when the estimate exceeds it.

    ``announce`` (``--verbose``) receives the :func:`describe` line as soon as the estimate is known, before
    any work.

    Raises
    ------
    MemoryLimitError
        One line naming the estimate (its terms) and the limit.
    """
    limit, source = resolve_limit(max_memory, share_of, per)
    record = {**estimate.to_dict(), "limit": int(limit), "limit_source": source}
    if estimate.total > limit:
        raise MemoryLimitError(memmodel.over_limit_message(what, estimate, limit, source))
    if announce is not None:
        announce(describe(record))
    return record


def describe(record: dict | None) -> str:
    """The ``--verbose`` line of a check's record."""
    if not record:
        return "memory: no estimate"
    procs = "; ".join(
        (f"{p['count']} x " if p["count"] > 1 else "") + f"{p['process']} {memmodel.format_size(p['bytes'])} ("
        + ", ".join(f"{k} {v / memmodel.GIB:.2f}" for k, v in p["terms"].items() if v) + " GiB)"
        for p in record["processes"])
    return (f"memory: estimated peak {memmodel.format_size(record['bytes'])} [{procs}], limit "
            f"{memmodel.format_size(record['limit'])} ({record['limit_source']})")
