"""``make corpus``: every stage of a folder through info, encode, render and decode.

Each stage is encoded with every coverage method (``bbox``, ``edges``, ``exact``,
``visible``) and each encoding is rendered and decoded: an honest render must
verify whichever method made its codes (a frame that fails verification is a
``crash``; one that ends in a one-line decode error, e.g. too many neighbours
within the cutoff, is ``refused``).

For each root stage (``.usda``, ``.usdc``, ``.usd``, ``.usdz``; files that are only
sublayered or referenced by others are still tried) the run records, per step,
``ok``, ``refused`` (a clear one-line ScenesemError: the stage is not usable for
that step, which is an acceptable outcome) or ``crash`` (anything else: a bug),
and what the pipeline approximated on the stage: the warnings of its encode and
render, each distinct one once, those many prims share folded into one line
(:func:`semantics_cli.model.warning_lines.summarize`). Stages without a camera
use ``--camera auto``. Writes ``report.md`` (a table with one row per stage and
a section listing each stage's approximations) and ``results.json`` into the
output folder; exits 1 if any step crashed.

Run as ``scenesem corpus CORPUS_DIR --out OUT_DIR [--spp 2] [--resolution 160x90]``.
"""

from __future__ import annotations

import json
import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path

from semantics_cli.errors import ScenesemError
from semantics_cli.model.warning_lines import summarize

METHODS = ("bbox", "edges", "exact", "visible")
STAGE_SUFFIXES = (".usda", ".usdc", ".usd", ".usdz")


@dataclass
class StepResult:
    step: str
    status: str  # ok | refused | crash | skipped
    detail: str = ""
    seconds: float = 0.0


@dataclass
class StageResult:
    path: str
    steps: list[StepResult] = field(default_factory=list)
    #: what the pipeline approximated on this stage (folded warning lines of its encode and render)
    approximated: list[str] = field(default_factory=list)

    @property
    def verdict(self) -> str:
        kinds = {s.status for s in self.steps}
        if "crash" in kinds:
            return "crash"
        if "skipped" in kinds and kinds <= {"ok", "skipped"} and len(self.steps) <= 2:
            return "no-geometry"
        if "refused" in kinds:
            return "refused" if "ok" not in kinds else "partial"
        return "ok"


def find_stages(root: Path) -> list[Path]:
    return sorted(p for p in root.rglob("*") if p.suffix.lower() in STAGE_SUFFIXES and p.is_file())


def _step(result: StageResult, name: str, fn):
    t0 = time.perf_counter()
    try:
        value = fn()
    except ScenesemError as exc:
        result.steps.append(StepResult(name, "refused", str(exc).splitlines()[0] if str(exc) else "", time.perf_counter() - t0))
        return None
    except Exception as exc:  # noqa: BLE001 - a crash is what this run looks for
        tb = traceback.format_exception_only(type(exc), exc)[-1].strip()
        result.steps.append(StepResult(name, "crash", tb, time.perf_counter() - t0))
        return None
    result.steps.append(StepResult(name, "ok", "", time.perf_counter() - t0))
    return value


def work_folder(path: Path, out: Path, root: Path | None = None) -> Path:
    """Where one stage's encodings, renders and semantics go: its path under ``root``, mirrored under ``out``.

    The folder is named after the file with its suffix (``Box_usda``, ``Box_usdz``), so two stages that differ
    only in their suffix (a ``.usda`` and the ``.usdz`` package made of it) or that share their last folders
    never write into one folder. Without ``root``, the stage's last three path parts.
    """
    path = Path(path)
    rel = path.relative_to(root) if root is not None else Path(*path.parts[-3:])
    return Path(out) / rel.parent / rel.name.replace(".", "_")


def run_stage(path: Path, out: Path, spp: int, resolution: tuple[int, int], root: Path | None = None) -> StageResult:
    """Every step on one stage; ``approximated`` gathers the warnings of the steps that ran.

    Its files go to :func:`work_folder` (``root``: the corpus folder the stage was found in).
    """
    from semantics_cli.usd.stage import StageScene

    res = StageResult(str(path))
    info = _step(res, "info", lambda: StageScene.open(path).info())
    if info is None:
        return res
    raised = list(info.warnings)
    try:
        _run_steps(res, path, work_folder(path, out, root), spp, resolution, info, raised)
    finally:
        res.approximated = summarize(raised)
    return res


def _run_steps(res: StageResult, path: Path, work: Path, spp: int, resolution: tuple[int, int], info,
               raised: list[str]) -> None:
    """Encode (every method), render and decode one stage into ``res``; their warnings go to ``raised``."""
    from semantics_cli.pipeline.decode import DecodeConfig, decode_sequence
    from semantics_cli.pipeline.encode import EncodeConfig, encode_scene
    from semantics_cli.pipeline.render import RenderJobConfig, render_sequence

    if info.triangles == 0:
        res.steps.append(StepResult("encode", "skipped", "no renderable triangles"))
        return
    camera = None if info.cameras else "auto"
    if len(info.cameras) > 1:
        camera = info.cameras[0].path
    frames = f"{info.start_time:g}"
    encoded = {}
    for method in METHODS:
        enc_path = work / f"{method}.usda"
        rep = _step(res, f"encode:{method}", lambda m=method, p=enc_path: encode_scene(EncodeConfig(
            scene=path, output=p, camera=camera, method=m, frames=frames, resolution=resolution, bits=8)))
        if rep is not None:
            raised.extend(rep.warnings)
            encoded[method] = enc_path
    # every encoding is rendered and decoded: an honest render verifies whatever method made its codes
    for method, enc_path in encoded.items():
        pattern = str(work / f"{method}.####.exr")
        rendered = _step(res, f"render:{method}", lambda p=enc_path, o=pattern: render_sequence(RenderJobConfig(
            scene=p, output=o, spp=spp, max_depth=4, workers=1)))
        if rendered is None:
            continue
        raised.extend(rendered.warnings)
        dec = _step(res, f"decode:{method}", lambda p=enc_path, o=pattern, m=method: decode_sequence(DecodeConfig(
            encoded=p, renders=o, output=str(work / f"{m}.####.json"))))
        if dec is not None and dec.exit_code != 0:
            res.steps[-1] = decode_verdict(res.steps[-1], dec)


def decode_verdict(step: StepResult, dec) -> StepResult:
    """A decode that did not verify every frame: ``crash`` when a frame failed verification (an honest render
    must verify), ``refused`` when frames ended in a one-line error only (e.g. too many neighbours)."""
    summary = "; ".join(dec.summary_lines())[:300]
    if any(f.status == "failed" and not f.error for f in dec.frames):
        return StepResult(step.step, "crash", "verification failed: " + summary, step.seconds)
    return StepResult(step.step, "refused", summary, step.seconds)


def write_report(results: list[StageResult], out: Path, root: Path) -> None:
    lines = ["# scenesem corpus run", "", f"Corpus: `{root}`", "",
             "| stage | verdict | steps | approximated | details |", "|---|---|---|---|---|"]
    for r in results:
        steps = ", ".join(f"{s.step}={s.status}" for s in r.steps)
        details = "; ".join(f"{s.step}: {s.detail}" for s in r.steps if s.detail)[:400].replace("|", "/")
        approx = f"{len(r.approximated)} warning(s)" if r.approximated else "nothing"
        lines.append(f"| `{Path(r.path).relative_to(root)}` | {r.verdict} | {steps} | {approx} | {details} |")
    counts: dict[str, int] = {}
    for r in results:
        counts[r.verdict] = counts.get(r.verdict, 0) + 1
    lines += ["", "Verdicts: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())), ""]
    approximated = [r for r in results if r.approximated]
    lines += ["## What was approximated", "",
              f"{len(approximated)} of {len(results)} stage(s) rendered with approximations, each said once:", ""]
    for r in approximated:  # loop over stages
        lines.append(f"- `{Path(r.path).relative_to(root)}`")
        lines.extend(f"  - {w}" for w in r.approximated)
    lines.append("")
    out.mkdir(parents=True, exist_ok=True)
    (out / "report.md").write_text("\n".join(lines))
    (out / "results.json").write_text(json.dumps([asdict(r) | {"verdict": r.verdict} for r in results], indent=2))


def run_corpus(root: Path, out: Path, spp: int = 2, resolution: tuple[int, int] = (160, 90), progress=None):
    """Run every stage under ``root``; returns the list of StageResult and writes the report."""
    root, out = Path(root), Path(out)
    if not root.is_dir():
        raise ScenesemError(f"corpus folder not found: {root}")
    stages = find_stages(root)
    if progress:
        progress(0, total=len(stages))
    results = []
    for path in stages:
        results.append(run_stage(path, out, spp, resolution, root))
        if progress:
            progress(1, info=str(path.relative_to(root)))
    write_report(results, out, root)
    return results
