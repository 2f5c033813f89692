"""The progress callback every long-running library call takes (the CLI draws it as a bar)."""

from collections.abc import Callable

#: ``progress(n=1, total=None, info=None)``: ``n`` more units done; ``total`` once, before
#: the first unit; ``info`` an optional label for the bar. Library code never prints.
Progress = Callable[..., None]
