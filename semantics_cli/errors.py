"""Typed errors raised by the library; only the CLI turns them into exit codes.

Every message is one line a user can act on: it names the file, prim or option
concerned and what is wrong with it.
"""


class ScenesemError(Exception):
    """Base class of every error scenesem reports to a user (exit code 1)."""


class SceneError(ScenesemError):
    """The USD stage cannot be read or lacks what the command needs."""


class SchemaError(ScenesemError):
    """The FrameBlockAPI schema is missing, unregistered or inconsistent."""


class CodecError(ScenesemError):
    """An impossible frameblock request (bits, layout, resolution)."""


class RenderError(ScenesemError):
    """Rendering failed or its output cannot be written."""


class DecodeError(ScenesemError):
    """A render or its masks cannot be decoded or verified."""


class ImageError(ScenesemError):
    """An image file is missing, truncated, foreign or of the wrong storage."""


class OutputError(ScenesemError):
    """An output file or folder cannot be written."""


class DatasetError(ScenesemError):
    """Semantics JSONs or their renders are missing, foreign or disagree (dataset reading and export)."""


class MemoryLimitError(ScenesemError):
    """The estimated peak memory of a command exceeds ``--max-memory`` (or its default)."""
