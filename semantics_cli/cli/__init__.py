"""The command line: the click group, its commands and the exit codes (click only here)."""

from semantics_cli.cli.app import main

__all__ = ["main"]
