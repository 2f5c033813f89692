"""Frames to worker processes as deltas: what a worker already holds is not sent again.

A frame of a production-size scene is tens of MB of arrays (861k triangles:
45 MB) and most of it does not change between frames (the topology, the
object of every triangle, the static objects' vertices and normals). The pool
(:mod:`semantics_cli.render.parallel`) pickles each frame once with a
:class:`FrameSender` and every worker unpickles it with its
:class:`FrameReceiver`:

* an array smaller than :data:`MIN_BYTES` (or of objects) is pickled as usual;
* every larger one gets a *slot*, its rank among the frame's large arrays in
  pickling order (the same object met twice in a frame is one slot);
* slot ``k`` is compared, in chunks of :data:`CHUNK_BYTES`, with slot ``k`` of
  the previous frame (same dtype and shape): an unchanged array is sent as its
  slot number and the worker reuses its own copy; a changed one as the chunks
  that changed; anything else in full.

The sender keeps its own copy of what the workers hold (never the caller's
arrays, which the caller may change in place before the next frame) and
compares bytes, so NaNs and signed zeros travel exactly: a received frame
equals the sent one element for element, bit for bit. Received arrays are
writable, as unpickled ones are (a read-only array is another type to the
compiled kernels); an unchanged one is the very object the worker received
before, so nothing may change a frame's arrays in place (nothing does: the
same holds for a frame rendered in the caller's process). Each message names the generation
it is a delta against; a receiver that does not hold that generation
refuses it, and :meth:`FrameSender.reset` makes the next message complete
(the pool resets after any failed frame).

Measured (glass table at ``detail=12``, 861,116 triangles, 41,472 moving,
640x360, 1 spp, 2 workers, frames in sequence): 45 MB pickled per frame
became 1.05 MB (a changed 256 KiB chunk or two of the vertices and of the
normals), 1.16x per frame against complete frames (README). The parent holds
a copy of the last frame's large arrays (as many bytes again), yet its peak
fell, as it pickles a frame once instead of once per worker (four frames:
475 -> 448 MiB; the largest worker 952 -> 753 MiB).
"""

from __future__ import annotations

import io
import pickle

import numpy as np

from semantics_cli.errors import RenderError

#: Arrays of at least this many bytes travel by slot (smaller ones are pickled inline).
MIN_BYTES = 1 << 16
#: Granularity of the comparison with the previous frame's array.
CHUNK_BYTES = 1 << 18


def _large(obj) -> bool:
    return type(obj) is np.ndarray and obj.nbytes >= MIN_BYTES and not obj.dtype.hasobject


def _bytes_view(a: np.ndarray) -> np.ndarray:
    return a.reshape(-1).view(np.uint8)


def _changed_chunks(new: np.ndarray, old: np.ndarray) -> np.ndarray:
    """Indices of the ``CHUNK_BYTES`` chunks in which the bytes of ``new`` and ``old`` differ."""
    a, b = _bytes_view(new), _bytes_view(old)
    starts = range(0, a.size, CHUNK_BYTES)
    # a loop over chunks (a few per MB): each comparison is one memcmp-speed numpy call
    return np.array([i for i, s in enumerate(starts) if not np.array_equal(a[s:s + CHUNK_BYTES], b[s:s + CHUNK_BYTES])],
                    dtype=np.int64)


def _frozen(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


def _patched(base: np.ndarray, chunks: np.ndarray, payload: bytes) -> np.ndarray:
    """``base`` (copied, writable) with the bytes of ``chunks`` replaced by ``payload`` (those chunks' bytes in
    order)."""
    out = base.copy()
    flat = _bytes_view(out)
    src = np.frombuffer(payload, dtype=np.uint8)
    at = 0
    for i in chunks.tolist():  # loop over changed chunks
        s = i * CHUNK_BYTES
        n = min(CHUNK_BYTES, flat.size - s)
        flat[s:s + n] = src[at:at + n]
        at += n
    return out


class _Pickler(pickle.Pickler):
    def __init__(self, file, previous: list[np.ndarray]) -> None:
        super().__init__(file, protocol=pickle.HIGHEST_PROTOCOL)
        self.previous = previous
        self.current: list[np.ndarray] = []  # what the receiver will hold, slot by slot
        self.slots: dict[int, tuple[int, np.ndarray]] = {}  # id(obj) -> (slot, obj): one slot per object
        self.sent = 0  # array bytes put into the stream

    def persistent_id(self, obj):
        if not _large(obj):
            return None
        seen = self.slots.get(id(obj))
        if seen is not None and seen[1] is obj:
            return ("ref", seen[0])
        k = len(self.current)
        self.slots[id(obj)] = (k, obj)
        a = np.ascontiguousarray(obj)
        old = self.previous[k] if k < len(self.previous) else None
        if old is not None and old.dtype == a.dtype and old.shape == a.shape:
            chunks = _changed_chunks(a, old)
            if chunks.size == 0:
                self.current.append(old)
                return ("same", k)
            flat = _bytes_view(a)
            payload = b"".join(flat[i * CHUNK_BYTES:(i + 1) * CHUNK_BYTES].tobytes() for i in chunks.tolist())
            self.current.append(_frozen(_patched(old, chunks, payload)))  # the sender's own copy
            self.sent += len(payload)
            return ("delta", k, chunks, payload)
        payload = bytearray(a.tobytes())  # unpickled as a bytearray: the worker's array over it is writable
        self.current.append(_frozen(np.frombuffer(payload, dtype=a.dtype).reshape(a.shape)))  # the sender's copy
        self.sent += len(payload)
        return ("new", a.dtype.str if a.dtype.isbuiltin else a.dtype, a.shape, payload)  # builtin: numpy's own


class FrameSender:
    """The parent's side: pickles objects (a frame and its camera and config) as deltas against the last one."""

    def __init__(self) -> None:
        self._previous: list[np.ndarray] = []
        self._generation = 0
        self._base: int | None = None
        #: Array bytes the last message carried (its size is ``len`` of the blob plus small change).
        self.sent_bytes = 0
        #: Bytes of all slot arrays of the last message (what a complete message would have carried).
        self.slot_bytes = 0

    def dumps(self, obj) -> tuple[int, int | None, bytes]:
        """``(generation, base, blob)``: ``blob`` restores ``obj`` in a receiver that holds generation ``base``
        (None: in any receiver)."""
        buf = io.BytesIO()
        pickler = _Pickler(buf, self._previous if self._base is not None else [])
        pickler.dump(obj)
        self._generation += 1
        message = (self._generation, self._base, buf.getvalue())
        self._previous = pickler.current
        self._base = self._generation
        self.sent_bytes = pickler.sent
        self.slot_bytes = sum(a.nbytes for a in pickler.current)
        return message

    def reset(self) -> None:
        """Make the next message complete (after a receiver may have missed one)."""
        self._previous = []
        self._base = None


class _Unpickler(pickle.Unpickler):
    def __init__(self, file, previous: list[np.ndarray]) -> None:
        super().__init__(file)
        self.previous = previous
        self.current: list[np.ndarray] = []

    def persistent_load(self, pid):
        tag = pid[0]
        if tag == "ref":
            return self.current[pid[1]]
        if tag == "same":
            out = self.previous[pid[1]]
        elif tag == "delta":
            out = _patched(self.previous[pid[1]], pid[2], pid[3])
        elif tag == "new":
            out = np.frombuffer(pid[3], dtype=pid[1]).reshape(pid[2])  # over the unpickled bytearray: writable
        else:
            raise pickle.UnpicklingError(f"unknown frame transfer record {tag!r}")
        self.current.append(out)
        return out


class FrameReceiver:
    """A worker's side: restores what a :class:`FrameSender` pickled, keeping the arrays for the next delta."""

    def __init__(self) -> None:
        self._previous: list[np.ndarray] = []
        self._generation: int | None = None

    def loads(self, generation: int, base: int | None, blob: bytes):
        """The object of a ``FrameSender.dumps`` message ``(generation, base, blob)``."""
        if base is not None and base != self._generation:
            raise RenderError(f"frame transfer out of step: a delta against frame {base}, the worker holds "
                              f"{self._generation}")
        unpickler = _Unpickler(io.BytesIO(blob), self._previous if base is not None else [])
        obj = unpickler.load()
        self._previous = unpickler.current
        self._generation = generation
        return obj
