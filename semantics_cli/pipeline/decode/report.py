"""What a decode run did: one outcome per frame, the run's report, the lines the user reads.

Owns :class:`DecodeFrameResult` (a frame's status, one-line error or failures,
verification counts, timings, and its record in the sequence index) and
:class:`DecodeReport` (the run's exit code and summary lines).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from semantics_cli.model.frames import frame_label
from semantics_cli.pipeline.semantics.model import frame_number


@dataclass
class DecodeFrameResult:
    """What happened to one frame.

    Attributes
    ----------
    time : float
        Time code.
    render : str
        The image read.
    output : str or None
        The JSON written (None when the frame could not be decoded).
    status : str
        ``"verified"``, ``"failed"`` or ``"unverified"`` (stage-less).
    error : str or None
        One line when the frame could not be decoded at all.
    failures : list of str
        One line per failed verification check.
    summary : dict
        Verification counts (:meth:`semantics_cli.pipeline.semantics.model.Verification.summary`).
    seconds : dict of str to float
        ``read`` (image and header), ``scene`` (stage frame and camera), ``verify``
        (attribution and checks), ``semantics`` (per-object statistics and the
        document), ``write`` (JSON text and the atomic write).
    """

    time: float
    render: str
    output: str | None
    status: str
    error: str | None = None
    failures: list[str] = field(default_factory=list)
    summary: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=dict)

    @property
    def line(self) -> str:
        """One line for the user: the error, the failures, or the status."""
        label = f"frame {frame_label(self.time)}"
        if self.error:
            return f"{label}: {self.error}"
        if self.failures:
            return f"{label}: " + "; ".join(self.failures)
        return f"{label}: {self.status}"

    def index_record(self) -> dict:
        return {
            "frame": frame_number(self.time),
            "time_code": float(self.time),
            "render": self.render,
            "output": self.output,
            "status": self.status,
            "error": self.error,
            "failures": list(self.failures),
            "summary": dict(self.summary),
        }


@dataclass
class DecodeReport:
    """What a decode run did.

    Attributes
    ----------
    encoding : str or None
    grid : dict or None
        :meth:`semantics_cli.frameblock.codec.BlockGrid.describe` of the encoding (None stage-less).
    frames : list of DecodeFrameResult
    index : Path or None
    strict : bool
    warnings : list of str
    total_seconds : float
    """

    encoding: str | None
    grid: dict | None
    frames: list[DecodeFrameResult] = field(default_factory=list)
    index: Path | None = None
    strict: bool = False
    warnings: list[str] = field(default_factory=list)
    total_seconds: float = 0.0
    #: the memory estimate and its limit (:func:`semantics_cli.pipeline.limits.check_memory`)
    memory: dict | None = None

    @property
    def failed(self) -> list[DecodeFrameResult]:
        return [f for f in self.frames if f.status == "failed"]

    @property
    def exit_code(self) -> int:
        """0 when every frame decoded and verified (or was stage-less); 1 otherwise.

        With ``strict``, ghost blocks already mark their frame failed.
        """
        return 1 if self.failed else 0

    def summary_lines(self) -> list[str]:
        """What the CLI prints: warnings, one line per failed frame, then a total.

        Returns
        -------
        lines : list of str
        """
        lines = [f"warning: {w}" for w in self.warnings]
        lines.extend(f.line for f in self.failed)
        n = len(self.frames)
        verified = sum(f.status == "verified" for f in self.frames)
        unverified = sum(f.status == "unverified" for f in self.frames)
        ghosts = sum(f.summary.get("ghost_occluded", 0) + f.summary.get("ghost_ambiguity", 0) for f in self.frames)
        parts = [f"{verified} verified"]
        if unverified:
            parts.append(f"{unverified} decoded without verification (no stage)")
        parts.append(f"{len(self.failed)} failed")
        what = f"decoded {n} frame{'s' if n != 1 else ''}" + (f" of encoding {self.encoding!r}" if self.encoding else "")
        lines.append(f"{what}: {', '.join(parts)}; {ghosts} ghost blocks"
                     f"{' (failing under --strict)' if self.strict and ghosts else ''}; index {self.index}")
        return lines

