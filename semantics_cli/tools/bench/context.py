"""What every section reads and writes during one run: :class:`Context`.

The context holds the config and its plan, the source stage (opened once),
the work folder, the recorded :class:`~semantics_cli.tools.bench.report.Result`
rows and the render section's reference image (reused by ``peers``).
:func:`semantics_cli.pipeline.render.shaded_frame` reads a frame with its materials and lights, as
``scenesem render`` does.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from semantics_cli.model.frames import frame_label, parse_frames
from semantics_cli.model.info import choose_camera
from semantics_cli.model.scene import FrameScene
from semantics_cli.pipeline.render import shaded_frame
from semantics_cli.tools.bench.report import Result
from semantics_cli.usd.stage import StageScene

if TYPE_CHECKING:
    # types only: config imports the section registry, whose sections import this module
    from semantics_cli.tools.bench.config import BenchConfig, Plan


class Context:
    """Shared state of one run: config, plan, work folder, results, the source stage."""

    def __init__(self, cfg: BenchConfig, plan: Plan):
        self.cfg = cfg
        self.plan = plan
        self.work = Path(cfg.out) / "work"
        self.results: list[Result] = []
        self._stage: StageScene | None = None
        self.reference: dict | None = None  # the render section's converged image, reused by peers

    def record(self, section: str, variant: str, metric: str, value, unit: str = "") -> None:
        """Add one Result (numpy scalars made plain, NaN/inf recorded as None)."""
        if isinstance(value, np.generic):
            value = value.item()
        if isinstance(value, float) and not math.isfinite(value):
            value = None
        self.results.append(Result(section, str(variant), metric, value, unit))

    def stage(self) -> StageScene:
        """The source stage, opened on first use."""
        if self._stage is None:
            self._stage = StageScene.open(self.cfg.scene)
        return self._stage

    def camera_path(self) -> str:
        """The camera ``scenesem encode`` would pick on the source stage."""
        st = self.stage()
        return choose_camera(st.cameras(), None, st.render_settings())

    def times(self, spec: str | None) -> list[float]:
        """Frames of a spec on the source stage ('quick': first and middle; 'every15')."""
        st = self.stage()
        a, b = float(st.start_time), float(st.end_time)
        if spec == "quick":
            return sorted({a, float(math.floor((a + b) / 2))})
        if spec == "every15":
            return parse_frames(f"{frame_label(a)}-{frame_label(b)}x15", a, b)
        return parse_frames(spec, a, b)

    def frame_spec(self, spec: str | None) -> str | None:
        """A spec the encoder understands (the pseudo specs expanded)."""
        if spec in ("quick", "every15"):
            return ",".join(frame_label(t) for t in self.times(spec))
        return spec

    def render_time(self) -> float:
        """Time code of the render, decode and peers sections (``cfg.frame``, else 30, else the first)."""
        st = self.stage()
        if self.cfg.frame is not None:
            return float(self.cfg.frame)
        return 30.0 if st.start_time <= 30.0 <= st.end_time else float(st.start_time)

    def render_scene(self, size: tuple[int, int]) -> tuple[float, FrameScene, object]:
        """The render frame's time code, its shaded FrameScene and the camera at ``size`` (w, h)."""
        st = self.stage()
        t = self.render_time()
        return t, shaded_frame(st, t)[0], st.camera(self.camera_path(), t, *size)

    def dir(self, name: str) -> Path:
        """The work sub-folder ``name`` (created)."""
        d = self.work / name
        d.mkdir(parents=True, exist_ok=True)
        return d
