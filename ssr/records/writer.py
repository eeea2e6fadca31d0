"""TrialWriter: one trial to one MCAP file, message by message, on the step clock (``ssr.records``)."""
from __future__ import annotations

import json
import os
import time
import warnings
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

from ssr.records.annotations import (
    decision_point,
    log_line,
    pair_label,
    pair_mark,
    pixel_point,
    raw_image,
    rematch,
    scene_update,
    stamp,
    step_text,
)
from ssr.records.metadata import encode_metadata, provenance
from ssr.records.schema import JSON_SCHEMAS, PROFILE, ROW_FIELDS, STEP_IN_SEQUENCE, RecordError, json_bytes

# Observers: objects with any of open(path, metadata), log_observation, log_decision, log_step,
# log_scene, log_summary (the writer's signatures) and close(complete: bool). Every TrialWriter
# forwards its calls to its ``observers`` argument, or to OBSERVERS when that is None (how a
# sweep streams every trial to a live viewer, see ssr.viz.rerun.live_view). An observer that raises is
# dropped with a warning: it never fails the trial.
OBSERVERS: list[Any] = []


class TrialWriter:
    """Context manager writing one trial to ``<path>.tmp``, renamed to ``path`` on a clean exit.

    ``metadata``: {"trial": {...}, "config": dict or JSON str, "provenance": {...}, ...}; a missing
    ``provenance`` is filled in with :func:`provenance()`, a given one is merged over it.
    The MCAP writer is always finished (readable) in ``finally``. On an exception in the block
    the ``.tmp`` stays and the exception propagates; a clean exit without :meth:`log_summary`
    also keeps the ``.tmp`` and raises RecordError.

    chunk_size: bytes per MCAP chunk (a crash loses at most the open chunk); compression:
    "zstd" (default), "lz4" or "none". observers: see OBSERVERS (None: the module's list).
    step_clock: log times are the step in seconds since the epoch instead of the wall clock, so
    the same inputs write the same bytes (on one checkout and host: the provenance names both).
    Each topic takes at most one message per step (the step is the message's ``sequence``).
    """

    def __init__(self, path: str | os.PathLike, metadata: Mapping[str, Any], *, chunk_size: int = 1 << 20,
                 compression: str = "zstd", observers: Sequence[Any] | None = None, step_clock: bool = False):
        if "trial" not in metadata:
            raise ValueError("metadata needs a 'trial' record (method, fold, task, env, trial, seed ...)")
        self.path = Path(path)
        self.tmp_path = self.path.with_name(self.path.name + ".tmp")
        self._metadata = dict(metadata)
        self._metadata["provenance"] = {**provenance(), **dict(metadata.get("provenance", {}))}
        self._encoded = {k: encode_metadata(k, v) for k, v in self._metadata.items()}  # fail before opening
        self._chunk_size = chunk_size
        self._compression = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                             "none": CompressionType.NONE}[compression]
        self._file = None
        self._writer: Writer | None = None
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._topic_step: dict[str, int] = {}
        self._last_t = 0
        self._last_step = -1
        self._obs_t: tuple[int, int] = (-1, 0)       # (step, log_time) of the last observation
        self._chosen: tuple[int, str | None] = (-1, None)
        self._summary_written = False
        self._observers = list(OBSERVERS if observers is None else observers)
        self._step_clock = bool(step_clock)

    # -- context manager
    def __enter__(self) -> "TrialWriter":
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:  # never write through a symlink planted at the temporary name
            fd = os.open(self.tmp_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW, 0o644)
        except OSError:
            if self.tmp_path.is_symlink():
                raise RecordError(f"{self.tmp_path} is a symlink (to {os.readlink(self.tmp_path)}); refusing to "
                                  "write a record through it: remove it") from None
            raise
        self._file = os.fdopen(fd, "wb")
        self._writer = Writer(self._file, chunk_size=self._chunk_size, compression=self._compression,
                              enable_data_crcs=True)
        self._writer.start(profile=PROFILE, library="ssr.record")
        for name, data in self._encoded.items():
            self._writer.add_metadata(name, data)
        self._notify("open", self.path, self._metadata)
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            self._writer.finish()
        finally:
            self._file.close()
            self._writer = None
            self._notify("close", exc_type is None and self._summary_written)
        if exc_type is None:
            if not self._summary_written:
                raise RecordError("TrialWriter closed without log_summary(); "
                                  f"the partial record stays at {self.tmp_path}")
            os.replace(self.tmp_path, self.path)

    # -- plumbing
    def _notify(self, method: str, *args: Any) -> None:
        for obs in list(self._observers):
            fn = getattr(obs, method, None)
            if fn is None:
                continue
            try:
                fn(*args)
            except Exception as e:  # a viewer that fails must never fail the trial
                warnings.warn(f"trial observer {obs!r} raised in {method}() and was dropped: "
                              f"{type(e).__name__}: {e}", stacklevel=3)
                self._observers.remove(obs)

    def _channel(self, topic: str, cls: type | None) -> int:
        """Channel id for ``topic``: JSON (schema from JSON_SCHEMAS) when ``cls`` is None, else the
        protobuf class ``cls``. Channel metadata ``ssr.step=sequence`` says that each message's
        ``sequence`` is its step."""
        if topic in self._channels:
            return self._channels[topic]
        if cls is None:
            schema = JSON_SCHEMAS[topic]
            key, enc, data, msg_enc = schema["title"], "jsonschema", json.dumps(schema).encode(), "json"
        else:
            key, enc, msg_enc = cls.DESCRIPTOR.full_name, "protobuf", "protobuf"
            data = build_file_descriptor_set(cls).SerializeToString()
        if key not in self._schemas:
            self._schemas[key] = self._writer.register_schema(name=key, encoding=enc, data=data)
        self._channels[topic] = self._writer.register_channel(topic, msg_enc, self._schemas[key], STEP_IN_SEQUENCE)
        return self._channels[topic]

    def _time(self, step: int) -> int:
        """Check ``step`` and return the log time: the wall clock (ns since the epoch), clamped so
        that it never goes backwards, or the step in seconds (``step_clock``)."""
        if self._writer is None:
            raise RuntimeError("TrialWriter is not open: use it as `with TrialWriter(...) as w:`")
        if self._summary_written:
            raise RuntimeError("log_summary() was already called: the summary must be the last message")
        if not isinstance(step, (int, np.integer)) or step < 0:
            raise ValueError(f"step must be an int >= 0, got {step!r}")
        if step < self._last_step:
            raise ValueError(f"step {step} logged after step {self._last_step}: steps must not go backwards")
        self._last_step = int(step)
        self._last_t = int(step) * 1_000_000_000 if self._step_clock else max(self._last_t, time.time_ns())
        return self._last_t

    def _add(self, topic: str, step: int, t_ns: int, data: bytes, cls: type | None = None) -> None:
        if self._topic_step.get(topic, -1) >= step:
            raise ValueError(f"{topic} logged twice at step {step}: each topic takes one message per step")
        self._topic_step[topic] = int(step)
        self._writer.add_message(self._channel(topic, cls), log_time=t_ns, data=data, publish_time=t_ns,
                                 sequence=int(step))

    # -- public API
    def log_observation(self, step: int, color: np.ndarray, height: np.ndarray) -> None:
        """color: (px, px, 3) uint8 RGB heightmap; height: (px, px) float heights in metres."""
        color, height = np.asarray(color), np.asarray(height)
        if color.ndim != 3 or color.shape[2] != 3 or color.dtype != np.uint8:
            raise ValueError(f"color must be (px, px, 3) uint8, got {color.shape} {color.dtype}")
        if height.shape != color.shape[:2]:
            raise ValueError(f"height must be {color.shape[:2]} like color, got {height.shape}")
        t = self._time(step)
        self._add("/live/color", step, t, raw_image(color, "rgb8", t), RawImage)
        self._add("/live/depth", step, t, raw_image(height.astype("<f4"), "32FC1", t), RawImage)
        self._obs_t = (int(step), t)
        self._notify("log_observation", step, color, height)

    def log_decision(self, step: int, decision: Mapping[str, Any]) -> None:
        """The decision dict as JSON on /decision; ``pairs`` and ``points`` also as images and
        annotations (``ssr.records``'s layout). ``demo_color`` arrays are replaced in the JSON by
        ``demo_color_topic``. Annotation timestamps equal their image's: the live observation's
        for /live/candidates, the demo image's for /pairs/<k>/rematch."""
        t = self._time(step)
        if "step" in decision and decision["step"] != step:
            raise ValueError(f"decision['step']={decision['step']} disagrees with step={step}")
        live_t = self._obs_t[1] if self._obs_t[0] == step else t
        record = dict(decision)
        pairs = list(decision.get("pairs") or [])
        chosen = decision.get("chosen")
        if pairs and chosen is not None and not 0 <= int(chosen) < len(pairs):
            raise ValueError(f"decision['chosen']={chosen} is not an index into {len(pairs)} pairs")
        candidates = ImageAnnotations()
        json_pairs = []
        for k, pair in enumerate(pairs):
            where, hot = f"decision.pairs[{k}]", chosen is not None and k == int(chosen)
            missing = [key for key in ("policy", "demo", "demo_color", "a_d_px", "a_l_px") if key not in pair]
            if missing:
                raise ValueError(f"{where} lacks {', '.join(missing)}")
            demo = np.asarray(pair["demo_color"])
            if demo.ndim != 3 or demo.shape[2] != 3 or demo.dtype != np.uint8:
                raise ValueError(f"{where}.demo_color must be (px, px, 3) uint8, got {demo.shape} {demo.dtype}")
            topic = f"/pairs/{k}/demo_color"
            self._add(topic, step, t, raw_image(demo, "rgb8", t), RawImage)
            marks = stamp(rematch(pair, hot, where), t)
            self._add(f"/pairs/{k}/rematch", step, t, marks.SerializeToString(), ImageAnnotations)
            pair_mark(candidates, pixel_point(pair["a_l_px"], f"{where}.a_l_px"), hot)
            json_pairs.append({**{k2: v for k2, v in pair.items() if k2 != "demo_color"}, "demo_color_topic": topic})
        for i, point in enumerate(decision.get("points") or []):
            decision_point(candidates, point, f"decision.points[{i}].px")
        stamp(candidates, live_t)
        if pairs:
            record["pairs"] = json_pairs
        if len(candidates.points):
            self._add("/live/candidates", step, t, candidates.SerializeToString(), ImageAnnotations)
        self._add("/decision", step, t, json_bytes({**record, "step": int(step)}))
        self._chosen = (int(step), pair_label(pairs[int(chosen)]) if pairs and chosen is not None else None)
        self._notify("log_decision", step, decision)

    def log_step(self, step: int, record: Mapping[str, Any]) -> None:
        """The step record (action, primitive, progress before/after, grasp result, reversal,
        timings ...) as JSON on /step, with ``step`` added, and one line of it as foxglove.Log on /log."""
        t = self._time(step)
        if "step" in record and record["step"] != step:
            raise ValueError(f"record['step']={record['step']} disagrees with step={step}")
        self._add("/step", step, t, json_bytes({**record, "step": int(step)}))
        text, level = step_text(int(step), record, self._chosen[1] if self._chosen[0] == step else None)
        self._add("/log", step, t, log_line(text, level, t), Log)
        self._notify("log_step", step, record)

    def log_scene(self, step: int, entities: Mapping[str, Sequence[tuple[Any, Any, Any]]]) -> None:
        """The 3D scene as foxglove.SceneUpdate on /scene (frame "world", metres): one SceneEntity
        per key of ``entities`` ({id: [(pose [x, y, z, qx, qy, qz, qw], size [sx, sy, sz] full
        extents, rgba 0..1), ...]}, as from :func:`ssr.world.boxes.scene_boxes`), each box a cube.
        Log it with each observation, so that the scene after every step is in the record."""
        t = self._time(step)
        self._add("/scene", step, t, scene_update(entities, t), SceneUpdate)
        self._notify("log_scene", step, entities)

    def log_summary(self, summary: Mapping[str, Any]) -> None:
        """The per-trial row (ROW_FIELDS required, plus end_reason etc.: :class:`TrialRow`) as JSON
        on /summary, the last message of the file (a foxglove.Log line of it just before)."""
        missing = [k for k in ROW_FIELDS if k not in summary]
        if missing:
            raise ValueError(f"summary lacks row fields: {', '.join(missing)}")
        step = self._last_step + 1
        t = self._time(step)
        ok = bool(summary.get("success"))
        text = (f"trial {'succeeded' if ok else 'failed'}: {summary.get('n_actions')} actions, max progress "
                f"{summary.get('max_progress')}, end {summary.get('end_reason')}")
        self._add("/log", step, t, log_line(text, Log.INFO if ok else Log.WARNING, t), Log)
        self._add("/summary", step, t, json_bytes(summary))
        self._summary_written = True
        self._notify("log_summary", summary)
