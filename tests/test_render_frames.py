"""Frames in sequence: what the renderer keeps from one frame to the next changes no bit of the next.

The references are built from scratch for every frame (``SurfaceTable.from_frame``, a fresh accelerator,
a plain pickle of the frame); the sequence paths (``surface_frames.SurfaceBuilder``, ``transfer``, the pool)
must reproduce them exactly, including when a frame breaks what they assume.
"""

from __future__ import annotations

import dataclasses
import pickle

import numpy as np
import pytest

from semantics_cli.errors import RenderError
from semantics_cli.render import RenderConfig, RenderPool, kernels, make_accelerator, render_frame
from semantics_cli.render import testscenes as ts
from semantics_cli.render.surface import SurfaceTable
from semantics_cli.render.surface_frames import SurfaceBuilder, pack_rows
from semantics_cli.render.transfer import CHUNK_BYTES, FrameReceiver, FrameSender
from tests.test_render_fused_instances import _instanced_stage

TABLE_FIELDS = ("p0", "e1", "e2", "ng", "tri_object", "n0", "dn1", "dn2", "offset", "centre")


def _same_table(got: SurfaceTable, ref: SurfaceTable) -> None:
    for name in TABLE_FIELDS:
        a, b = getattr(got, name), getattr(ref, name)
        assert (a is None) == (b is None), name
        if a is not None:
            assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes(), name
    assert got.radius == ref.radius
    assert (got.instances is None) == (ref.instances is None)
    if ref.instances is not None:
        for name, value in vars(ref.instances).items():
            if isinstance(value, np.ndarray):
                assert getattr(got.instances, name).tobytes() == value.tobytes(), name


def _packed(table: SurfaceTable) -> np.ndarray:
    return kernels.pack_surfaces(table.p0, table.e1, table.e2, table.ng, table.n0, table.dn1, table.dn2,
                                 table.offset)


def _moved_static(frame, shift):
    """``frame`` with its table top (a static object) moved by ``shift``: the dynamic flags now lie."""
    verts = frame.vertices.copy()
    top = np.unique(frame.triangles[frame.tri_object == frame.paths.index("/World/table/top")])
    verts[top, 2] += shift
    return dataclasses.replace(frame, vertices=verts)


def test_surface_builder_equals_the_table_built_from_scratch():
    """Moving rings (their rows recomputed, the rest copied), a static object that moved anyway, one far away
    (the extent and so every offset changes), a new topology: each table and its packed rows bit for bit."""
    frames = [ts.table_frame(float(t)) for t in range(3)]
    far = dataclasses.replace(frames[2], vertices=frames[2].vertices.copy())
    ring = np.unique(far.triangles[far.tri_object == far.paths.index("/World/ring_0")])
    far.vertices[ring] += 50.0
    sequence = [*frames, _moved_static(frames[2], 0.25), far, ts.table_frame(3.0, detail=2), ts.table_frame(4.0, 2)]
    builder = SurfaceBuilder()
    rows = None
    seen = []
    for frame in sequence:
        table = builder.build(frame)
        ref = SurfaceTable.from_frame(frame)
        _same_table(table, ref)
        before = rows
        rows = pack_rows(table, builder.changes, rows, kernels.pack_surfaces)
        assert rows.tobytes() == _packed(ref).tobytes()
        if builder.changes is not None and not builder.changes.offsets:
            assert rows is before  # patched in place
        ch = builder.changes
        seen.append(None if ch is None else (ch.rows.size, ch.offsets))
    t = frames[0].triangles.shape[0]
    rings = int(np.isin(frames[0].tri_object, [frames[0].paths.index(f"/World/ring_{i}") for i in range(3)]).sum())
    top = int((frames[0].tri_object == frames[0].paths.index("/World/table/top")).sum())
    assert seen[0] is None and seen[5] is None  # the first frame, the new topology: from scratch
    assert seen[1] == (rings, False) and seen[2] == (rings, False)  # only the rings' rows
    assert seen[3] == (top, False)  # the "static" top moved: found from the values, not the flags
    assert seen[4][1] and 0 < seen[4][0] < t  # the extent changed: every offset (rows packed anew)
    assert seen[6] is not None and 0 < seen[6][0] < sequence[6].triangles.shape[0]


def test_surface_builder_with_instanced_copies(tmp_path):
    """Copies' prototype rows follow the soup's; a moving instancer changes its copies' table, not the rows."""
    a = _instanced_stage(tmp_path, glass=False, moving=True)
    b = dataclasses.replace(a, world_from_object=a.world_from_object.copy())
    b.world_from_object[a.instances[0].copy_object, 0, 3] += 0.3
    builder = SurfaceBuilder()
    for frame in (a, b, _moved_static(ts.table_frame(0.0), 0.1), ts.table_frame(0.0)):
        _same_table(builder.build(frame), SurfaceTable.from_frame(frame))
    builder = SurfaceBuilder()
    builder.build(a)
    _same_table(builder.build(b), SurfaceTable.from_frame(b))
    assert builder.changes is not None and builder.changes.rows.size == 0


def test_accelerator_kept_across_frames_renders_each_frame_as_a_fresh_one():
    """One accelerator through a sequence (static part kept, its triangles not gathered again, rows patched)
    against a new accelerator per frame: the same beauty and ids, bit for bit."""
    cam = ts.table_camera(64, 36)
    cfg = RenderConfig(spp=4, max_depth=6, aovs=frozenset({"beauty", "object_id", "depth"}))
    frames = [ts.table_frame(float(t)) for t in range(3)]
    frames.append(_moved_static(frames[2], 0.05))
    kept = make_accelerator(None, "embree")
    sources = []
    for frame in frames:
        got = render_frame(frame, cam, cfg, accel=kept)
        sources.append((kept.inner if hasattr(kept, "inner") else kept)._static.source.soup)
        ref = render_frame(frame, cam, cfg, accel=make_accelerator(frame, "embree"))
        assert got.beauty.tobytes() == ref.beauty.tobytes()
        assert got.object_id.tobytes() == ref.object_id.tobytes()
        assert got.depth.tobytes() == ref.depth.tobytes()
    assert sources[1] is sources[0] and sources[2] is sources[0]  # the rings moved: the static part kept as is
    assert sources[3] is not sources[0]  # the static top moved: its triangles gathered (and the part rebuilt)
    assert kept.static_builds == 2


def _frames_equal(got, ref, where="frame") -> None:
    """Every array of ``got`` has the dtype, shape and bytes of ``ref``'s; everything else compares equal."""
    if isinstance(ref, np.ndarray):
        assert isinstance(got, np.ndarray) and got.dtype == ref.dtype and got.shape == ref.shape, where
        assert got.tobytes() == ref.tobytes(), where
    elif dataclasses.is_dataclass(ref):
        assert type(got) is type(ref), where
        for f in dataclasses.fields(ref):
            _frames_equal(getattr(got, f.name), getattr(ref, f.name), f"{where}.{f.name}")
    elif isinstance(ref, (tuple, list)):
        assert type(got) is type(ref) and len(got) == len(ref), where
        for i, (a, b) in enumerate(zip(got, ref, strict=True)):
            _frames_equal(a, b, f"{where}[{i}]")
    elif isinstance(ref, dict):
        assert got.keys() == ref.keys(), where
        for k in ref:
            _frames_equal(got[k], ref[k], f"{where}[{k!r}]")
    else:
        assert got == ref, where


def _changed_bytes(new, old) -> int:
    """Brute force: the bytes of the CHUNK_BYTES chunks in which two arrays differ."""
    a, b = new.tobytes(), old.tobytes()
    return sum(len(a[s:s + CHUNK_BYTES]) for s in range(0, len(a), CHUNK_BYTES)
               if a[s:s + CHUNK_BYTES] != b[s:s + CHUNK_BYTES])


def test_frame_transfer_sends_only_what_changed_and_restores_every_bit():
    frames = [ts.table_frame(float(t), detail=6) for t in range(3)]
    sender, receiver = FrameSender(), FrameReceiver()
    full = len(pickle.dumps(frames[0], protocol=5))
    for k, frame in enumerate(frames):
        message = sender.dumps(frame)
        got = receiver.loads(*message)
        _frames_equal(got, frame)
        if k == 0:
            assert len(message[2]) >= 0.95 * full
            continue
        # what changed: the rings' vertices and normals (the big arrays' chunks that differ, by brute force)
        expect = sum(_changed_bytes(getattr(frame, name), getattr(frames[k - 1], name))
                     for name in ("vertices", "triangles", "tri_object", "normals"))
        assert 0 < sender.sent_bytes == expect < 0.25 * full
        assert len(message[2]) < expect + (64 << 10)
    # unchanged arrays are the worker's own objects from the frame before; received arrays are writable (as
    # unpickled ones are: a read-only array would be another type to the compiled kernels)
    again = receiver.loads(*sender.dumps(frames[2]))
    assert again.triangles is got.triangles and again.vertices is got.vertices
    assert again.vertices.flags.writeable and again.triangles.flags.writeable
    changed = receiver.loads(*sender.dumps(frames[0]))
    assert changed.vertices is not got.vertices and changed.vertices.flags.writeable


def test_frame_transfer_after_changes_in_place_nans_and_new_shapes():
    """The sender compares with its own copy, never the caller's arrays: a frame changed in place between two
    messages arrives changed; NaNs and signed zeros travel as bits; a different shape goes in full; an array
    met twice in a frame is one object on arrival."""
    frame = ts.table_frame(0.0, detail=2)
    frame = dataclasses.replace(frame, vertices=frame.vertices.copy(), normals=frame.normals.copy())
    sender, receiver = FrameSender(), FrameReceiver()
    receiver.loads(*sender.dumps(frame))
    frame.vertices[5] = [np.nan, -0.0, np.inf]  # in place: the same array object as the frame before
    got = receiver.loads(*sender.dumps(frame))
    assert got.vertices.tobytes() == frame.vertices.tobytes()
    assert sender.sent_bytes == CHUNK_BYTES
    bigger = dataclasses.replace(frame, vertices=np.concatenate([frame.vertices, frame.vertices]))
    _frames_equal(receiver.loads(*sender.dumps(bigger)), bigger)
    pair = (frame.vertices, frame.vertices)
    a, b = receiver.loads(*sender.dumps(pair))
    assert a is b and a.tobytes() == frame.vertices.tobytes()


def test_frame_transfer_out_of_step_is_refused_and_reset_recovers():
    frames = [ts.table_frame(float(t), detail=2) for t in range(3)]
    sender, receiver = FrameSender(), FrameReceiver()
    receiver.loads(*sender.dumps(frames[0]))
    sender.dumps(frames[1])  # a message the receiver never gets
    with pytest.raises(RenderError, match="out of step"):
        receiver.loads(*sender.dumps(frames[2]))
    sender.reset()
    message = sender.dumps(frames[2])
    assert message[1] is None  # complete: any receiver restores it
    _frames_equal(FrameReceiver().loads(*message), frames[2])
    _frames_equal(receiver.loads(*message), frames[2])


def test_pool_sequence_equals_one_worker_frame_by_frame():
    """Two worker processes fed deltas (the rings move; then a static object too; then a new topology) render
    each frame as one worker does."""
    cam = ts.table_camera(64, 36)
    cfg = RenderConfig(spp=2, max_depth=6, aovs=frozenset({"beauty", "object_id"}))
    frames = [ts.table_frame(float(t), detail=2) for t in range(2)]
    frames += [_moved_static(frames[1], 0.05), ts.table_frame(2.0)]
    with RenderPool(2) as pool:
        for frame in frames:
            got = render_frame(frame, cam, dataclasses.replace(cfg, workers=2), pool=pool)
            ref = render_frame(frame, cam, cfg)
            assert got.beauty.tobytes() == ref.beauty.tobytes()
            assert got.object_id.tobytes() == ref.object_id.tobytes()
        assert pool._sender.slot_bytes > 0


def test_an_update_that_failed_keeps_nothing_stale(monkeypatch):
    """An update that fails after the frame's table was built (here: the Embree parts' split, made to fail once)
    leaves the builder a frame ahead of the static part and the packed rows: the next frame must not apply its
    changes (against the failed frame) to those of the frame before it."""
    from semantics_cli.render.embree import engine

    cam = ts.table_camera(64, 36)
    cfg = RenderConfig(spp=2, max_depth=4, aovs=frozenset({"beauty", "object_id"}))
    a, b = ts.table_frame(0.0), ts.table_frame(1.0)
    failed = _moved_static(b, 0.3)  # the top moves in the frame that fails ...
    after = dataclasses.replace(failed, vertices=failed.vertices.copy())  # ... and stays there after it
    kept = make_accelerator(None, "embree")
    render_frame(a, cam, cfg, accel=kept)
    split = engine.split_sources

    def fail_once(frame, *args, **kwargs):
        if frame is failed:
            raise RenderError("injected")
        return split(frame, *args, **kwargs)

    monkeypatch.setattr(engine, "split_sources", fail_once)
    with pytest.raises(RenderError, match="injected"):
        kept.update(failed)
    got = render_frame(after, cam, cfg, accel=kept)
    ref = render_frame(after, cam, cfg, accel=make_accelerator(after, "embree"))
    assert got.beauty.tobytes() == ref.beauty.tobytes()
    assert got.object_id.tobytes() == ref.object_id.tobytes()


def test_the_builder_does_not_hold_the_previous_frames_table():
    """What a sequence keeps is its own copies of the inputs: the table of the frame before is freed once its
    holder lets go (it is 7 float32 rows per triangle: 72 MB at 861k triangles)."""
    import gc
    import weakref

    builder = SurfaceBuilder()
    first = builder.build(ts.table_frame(0.0))
    gone = weakref.ref(first)
    del first
    builder.build(ts.table_frame(1.0))
    gc.collect()
    assert gone() is None
    assert builder.changes is not None and builder.changes.previous is None
