"""One MCAP file per trial: the record of truth (DESIGN.md "Records").

Layout of a trial file (all channels log on the same clock, see *Time* below):

=========================  =========================================  ==========================
topic                      schema (encoding)                          content
=========================  =========================================  ==========================
/live/color                foxglove.RawImage (protobuf)               rgb8 (px, px, 3) heightmap
/live/depth                foxglove.RawImage (protobuf)               32FC1 (px, px) height, m
/live/candidates           foxglove.ImageAnnotations (protobuf)       a point per pair at a_l,
                                                                      plus decision "points"
/pairs/<k>/demo_color      foxglove.RawImage (protobuf)               pair k's demo heightmap
/pairs/<k>/rematch         foxglove.ImageAnnotations (protobuf)       a_d -> a_rematch line (a
                                                                      ring when CCD = 0)
/scene                     foxglove.SceneUpdate (protobuf)            block cubes + gripper,
                                                                      frame "world", per observation
/log                       foxglove.Log (protobuf)                    a line per step, one at the end
/decision                  ssr.Decision (jsonschema / json)           the whole decision dict
/step                      ssr.Step (jsonschema / json)               the step record
/summary                   ssr.Summary (jsonschema / json)            the per-trial row, LAST
=========================  =========================================  ==========================

All images use ``frame_id = ""`` so Rerun overlays the annotations on them; annotation pixel
coordinates are ``x = col + 0.5, y = row + 0.5`` (the centre of pixel (row, col)).

Metadata records: ``trial``, ``config`` (the resolved config as one JSON string under key
``json``) and ``provenance``; every other value that is not a ``str`` is JSON-encoded and its key
is listed in the record's ``_json_keys`` entry so that reading back is exact.

*Time*: ``log_time`` and ``publish_time`` are the wall clock (``time.time_ns()``, ns since the
epoch) when the message was written, clamped never to go backwards. Header timestamps equal the
message's log time, and every annotation's timestamp equals its image's (the observation's for
``/live/candidates``), so Foxglove's synchronised image panel pairs them. The step is the MCAP
message ``sequence``: each topic takes one message per step (the final ``/log`` line and the
summary at last step + 1), and every channel says so in its metadata (``ssr.step=sequence``).
Records written before this had ``log_time = step * STEP_NS + slot``; the reader takes the step
from there when a channel lacks that metadata.

Reading: ``read_trial`` (everything, sequential, CRC-checked), ``read_trial_summary`` (the
per-trial row through the summary section; a few ms per file), ``validate_trial`` (that row
after a CRC of every byte of the data section: what a resume trusts), ``recover_trial`` (what a
truncated file holds, chunk by chunk), ``read_trial_metadata`` (the metadata records through the
summary section). CLI: ``python -m ssr.record info FILE`` and ``python -m ssr.record recover FILE
[--out OUT]`` (default ``trial_NNN.recovered.mcap`` beside FILE, a name the tables never read).
"""
from __future__ import annotations

import argparse
import dataclasses
import importlib.metadata
import json
import math
import os
import platform
import socket
import struct
import sys
import time
import warnings
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import numpy as np
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.Point2_pb2 import Point2
from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, DataEnd, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer
from mcap_protobuf.decoder import DecoderFactory
from mcap_protobuf.schema import build_file_descriptor_set

from ssr.core.provenance import git_commit_cached, sha256_file

STEP_NS = 1_000_000_000   # old records (no STEP_IN_SEQUENCE channel metadata): step = log_time // STEP_NS
STEP_IN_SEQUENCE = {"ssr.step": "sequence"}   # channel metadata: each message's sequence is its step
MAGIC = b"\x89MCAP0\r\n"
PROFILE = "ssr"
ROW_FIELDS = ("method", "fold", "task", "env", "trial", "seed", "success", "n_actions", "ideal_actions",
              "max_progress", "progress_seq", "had_reversal", "train_steps", "annotated_actions")
PACKAGES = ("numpy", "torch", "pybullet", "mcap", "mcap-protobuf-support", "foxglove-schemas-protobuf",
            "protobuf", "rerun-sdk")

# RGBA in 0..1 for the foxglove annotations.
_NORMAL = Color(r=0.25, g=0.6, b=1.0, a=1.0)
_CHOSEN = Color(r=1.0, g=0.8, b=0.0, a=1.0)
_POINTS = Color(r=1.0, g=0.2, b=0.8, a=1.0)
_THICK = {False: 2.0, True: 4.0}

_INT_OR_NULL = {"type": ["integer", "null"]}
_PX = {"type": ["array", "null"], "items": {"type": "integer"}, "minItems": 2, "maxItems": 2}
JSON_SCHEMAS: dict[str, dict] = {
    "/step": {
        "title": "ssr.Step", "type": "object", "required": ["step"],
        "properties": {"step": {"type": "integer", "minimum": 0}, "action": {"type": ["object", "null"]},
                       "primitive": {"type": ["string", "null"]}, "progress_before": _INT_OR_NULL,
                       "progress_after": _INT_OR_NULL, "reversal": {"type": ["boolean", "null"]},
                       "timings": {"type": ["object", "null"]}},
    },
    "/decision": {
        "title": "ssr.Decision", "type": "object", "required": ["step"],
        "properties": {
            "step": {"type": "integer", "minimum": 0}, "chosen": _INT_OR_NULL,
            "pairs": {"type": "array", "items": {
                "type": "object", "required": ["policy", "demo", "a_d_px", "a_l_px"],
                "properties": {"policy": {"type": "string"}, "demo": {"type": "integer"}, "a_d_px": _PX,
                               "a_l_px": _PX, "a_rematch_px": _PX, "l2cd": {"type": ["number", "null"]},
                               "ccd": {"type": ["number", "null"]}, "demo_color_topic": {"type": "string"}}}},
            "points": {"type": "array", "items": {
                "type": "object", "required": ["px"],
                "properties": {"px": _PX, "label": {"type": ["string", "null"]},
                               "score": {"type": ["number", "null"]}}}},
        },
    },
    "/summary": {
        "title": "ssr.Summary", "type": "object", "required": list(ROW_FIELDS),
        "properties": {"success": {"type": "boolean"}, "n_actions": {"type": "integer"},
                       "max_progress": {"type": "integer"}, "progress_seq": {"type": "array"},
                       "had_reversal": {"type": "boolean"}, "end_reason": {"type": ["string", "null"]},
                       "policy_seed": {"type": "integer", "minimum": 0},
                       "fingerprint": {"type": ["string", "null"]}},
    },
}


class RecordError(RuntimeError):
    """A trial record is truncated, corrupt, or lacks what was asked for."""


# --------------------------------------------------------------------------------------- JSON


def to_jsonable(obj: Any, where: str = "$") -> Any:
    """Plain JSON value for ``obj``: numpy arrays -> lists, numpy scalars -> Python, NaN/inf -> None,
    tuples -> lists, objects with ``to_dict()`` and dataclasses -> dicts, paths -> str.

    Raises TypeError naming the JSON path (``where``) of a value that cannot be recorded."""
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, (int, np.integer)) and not isinstance(obj, np.bool_):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist(), where)
    if isinstance(obj, Mapping):
        out = {}
        for k, v in obj.items():
            if not isinstance(k, (str, int, np.integer)):
                raise TypeError(f"{where}: dict key {k!r} ({type(k).__name__}) is not a str or int")
            out[str(k)] = to_jsonable(v, f"{where}.{k}")
        return out
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v, f"{where}[{i}]") for i, v in enumerate(obj)]
    if hasattr(obj, "to_dict"):
        return to_jsonable(obj.to_dict(), where)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return to_jsonable(dataclasses.asdict(obj), where)
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    raise TypeError(f"{where}: cannot record a {type(obj).__name__} as JSON")


def _dumps(obj: Any) -> bytes:
    return json.dumps(to_jsonable(obj), allow_nan=False, separators=(",", ":")).encode()


# --------------------------------------------------------------------------------- provenance


def provenance(checkpoints: Mapping[str, str | os.PathLike] | None = None) -> dict[str, Any]:
    """The ``provenance`` metadata: git commit (``+dirty`` when the tree has changes), package
    versions, python, hostname, platform, and ``checkpoints`` {name: sha256} of the given files."""
    versions = {}
    for name in PACKAGES:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return {"git_commit": git_commit_cached(), "packages": versions, "python": platform.python_version(),
            "hostname": socket.gethostname(), "platform": platform.platform(),
            "checkpoints": {k: sha256_file(p) for k, p in (checkpoints or {}).items()}}


def _encode_metadata(name: str, record: Any) -> dict[str, str]:
    """One metadata record -> MCAP's dict[str, str] (see module docstring)."""
    if name == "config":
        text = record if isinstance(record, str) else json.dumps(to_jsonable(record, "config"), allow_nan=False)
        json.loads(text)  # a config given as a string must already be JSON
        return {"json": text}
    if not isinstance(record, Mapping):
        raise TypeError(f"metadata[{name!r}] must be a dict, got {type(record).__name__}")
    out, encoded = {}, []
    for k, v in record.items():
        if not isinstance(k, str) or k == "_json_keys":
            raise ValueError(f"metadata[{name!r}]: invalid key {k!r}")
        if isinstance(v, str):
            out[k] = v
        else:
            out[k] = json.dumps(to_jsonable(v, f"{name}.{k}"), allow_nan=False)
            encoded.append(k)
    if encoded:
        out["_json_keys"] = json.dumps(encoded)
    return out


def _decode_metadata(name: str, data: Mapping[str, str]) -> dict:
    if name == "config" and set(data) == {"json"}:
        return json.loads(data["json"])
    encoded = set(json.loads(data.get("_json_keys", "[]")))
    return {k: json.loads(v) if k in encoded else v for k, v in data.items() if k != "_json_keys"}


# ------------------------------------------------------------------------------------- writer


def _raw_image(array: np.ndarray, encoding: str, t_ns: int) -> bytes:
    h, w = array.shape[:2]
    msg = RawImage(frame_id="", width=w, height=h, encoding=encoding, step=array.nbytes // h,
                   data=np.ascontiguousarray(array).tobytes())
    msg.timestamp.FromNanoseconds(t_ns)
    return msg.SerializeToString()


def _pt(px: Any, where: str) -> Point2:
    """[row, col] -> the pixel centre as a foxglove Point2 (x = col + 0.5, y = row + 0.5)."""
    if px is None or len(px) != 2:
        raise ValueError(f"{where}: expected [row, col], got {px!r}")
    return Point2(x=float(px[1]) + 0.5, y=float(px[0]) + 0.5)


def _ring(centre: Point2, radius: float, n: int = 16) -> list[Point2]:
    """n points on a circle around ``centre`` (a LINE_LOOP ring: how a zero-length CCD is drawn)."""
    a = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return [Point2(x=centre.x + radius * float(np.cos(t)), y=centre.y + radius * float(np.sin(t))) for t in a]


def pair_label(pair: Mapping) -> str:
    """Short label for a policy-demo pair, e.g. ``row/demo1 CCD 0.031 m``."""
    ccd = pair.get("ccd")
    ccd_txt = "n/a" if ccd is None or not math.isfinite(ccd) else f"{ccd:.3f} m"
    return f"{pair['policy']}/demo{int(pair['demo'])} CCD {ccd_txt}"


def _action_text(action: Any) -> str:
    if isinstance(action, Mapping) and {"rot", "row", "col"} <= set(action):
        where = f"(row {action['row']}, col {action['col']})"
        return f"{action.get('primitive', '')} rot {action['rot']} at {where}".strip()
    return "no action"


def step_text(step: int, record: Mapping[str, Any], chosen: str | None = None) -> tuple[str, int]:
    """One line (and a foxglove.Log level) for a step record: what was done, progress before ->
    after, the transition, and the chosen pair when known. WARNING on a reversal or a failed end."""
    parts = [f"step {step}: {_action_text(record.get('action'))}"]
    if record.get("progress_before") is not None or record.get("progress_after") is not None:
        parts.append(f"progress {record.get('progress_before')} -> {record.get('progress_after')}")
    for key in ("grasp_success", "place_success"):
        if record.get(key) is not None:
            parts.append(f"{key.split('_')[0]} {'ok' if record[key] else 'failed'}")
    if record.get("transition"):
        parts.append(f"transition {record['transition']}")
    if chosen:
        parts.append(f"chose {chosen}")
    if record.get("end_reason"):
        parts.append(f"end: {record['end_reason']}")
    bad = bool(record.get("reversal")) or record.get("end_reason") not in (None, "success")
    return "; ".join(parts), (Log.WARNING if bad else Log.INFO)


def _vec3(v: Any, n: int, where: str) -> np.ndarray:
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{where} must be {n} finite numbers, got {v!r}")
    return a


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
    Each topic takes at most one message per step (the step is the message's ``sequence``).
    """

    def __init__(self, path: str | os.PathLike, metadata: Mapping[str, Any], *, chunk_size: int = 1 << 20,
                 compression: str = "zstd", observers: Sequence[Any] | None = None):
        if "trial" not in metadata:
            raise ValueError("metadata needs a 'trial' record (method, fold, task, env, trial, seed ...)")
        self.path = Path(path)
        self.tmp_path = self.path.with_name(self.path.name + ".tmp")
        self._metadata = dict(metadata)
        self._metadata["provenance"] = {**provenance(), **dict(metadata.get("provenance", {}))}
        self._encoded = {k: _encode_metadata(k, v) for k, v in self._metadata.items()}  # fail before opening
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

    # -- context manager
    def __enter__(self) -> "TrialWriter":
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:  # never write through a symlink planted at the temporary name
            fd = os.open(self.tmp_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW, 0o644)
        except OSError as e:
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
                raise RecordError(f"TrialWriter closed without log_summary(); the partial record stays at {self.tmp_path}")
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
        that it never goes backwards."""
        if self._writer is None:
            raise RuntimeError("TrialWriter is not open: use it as `with TrialWriter(...) as w:`")
        if self._summary_written:
            raise RuntimeError("log_summary() was already called: the summary must be the last message")
        if not isinstance(step, (int, np.integer)) or step < 0:
            raise ValueError(f"step must be an int >= 0, got {step!r}")
        if step < self._last_step:
            raise ValueError(f"step {step} logged after step {self._last_step}: steps must not go backwards")
        self._last_step = int(step)
        self._last_t = max(self._last_t, time.time_ns())
        return self._last_t

    def _add(self, topic: str, step: int, t_ns: int, data: bytes, cls: type | None = None) -> None:
        if self._topic_step.get(topic, -1) >= step:
            raise ValueError(f"{topic} logged twice at step {step}: each topic takes one message per step")
        self._topic_step[topic] = int(step)
        self._writer.add_message(self._channel(topic, cls), log_time=t_ns, data=data, publish_time=t_ns,
                                 sequence=int(step))

    def _log(self, step: int, t_ns: int, text: str, level: int) -> None:
        msg = Log(level=level, message=text, name="ssr.trial")
        msg.timestamp.FromNanoseconds(t_ns)
        self._add("/log", step, t_ns, msg.SerializeToString(), Log)

    # -- public API
    def log_observation(self, step: int, color: np.ndarray, height: np.ndarray) -> None:
        """color: (px, px, 3) uint8 RGB heightmap; height: (px, px) float heights in metres."""
        color, height = np.asarray(color), np.asarray(height)
        if color.ndim != 3 or color.shape[2] != 3 or color.dtype != np.uint8:
            raise ValueError(f"color must be (px, px, 3) uint8, got {color.shape} {color.dtype}")
        if height.shape != color.shape[:2]:
            raise ValueError(f"height must be {color.shape[:2]} like color, got {height.shape}")
        t = self._time(step)
        self._add("/live/color", step, t, _raw_image(color, "rgb8", t), RawImage)
        self._add("/live/depth", step, t, _raw_image(height.astype("<f4"), "32FC1", t), RawImage)
        self._obs_t = (int(step), t)
        self._notify("log_observation", step, color, height)

    def log_decision(self, step: int, decision: Mapping[str, Any]) -> None:
        """The decision dict as JSON on /decision; ``pairs`` and ``points`` also as images and
        annotations (module docstring). ``demo_color`` arrays are replaced in the JSON by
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
            self._add(topic, step, t, _raw_image(demo, "rgb8", t), RawImage)
            rematch, a_d = ImageAnnotations(), _pt(pair["a_d_px"], f"{where}.a_d_px")
            colour = _CHOSEN if hot else _NORMAL
            if pair.get("a_rematch_px") is not None:
                a_r = _pt(pair["a_rematch_px"], f"{where}.a_rematch_px")
                if (a_r.x, a_r.y) == (a_d.x, a_d.y):   # CCD 0: a ring, not an invisible zero-length line
                    rematch.points.add(type=PointsAnnotation.LINE_LOOP, thickness=_THICK[hot], outline_color=colour,
                                       points=_ring(a_d, 2.0))
                else:
                    rematch.points.add(type=PointsAnnotation.LINE_LIST, thickness=_THICK[hot], outline_color=colour,
                                       points=[a_d, a_r])
            rematch.points.add(type=PointsAnnotation.POINTS, thickness=2 * _THICK[hot], outline_color=colour,
                               points=[a_d])
            rematch.texts.add(position=a_d, text=pair_label(pair), font_size=8.0, text_color=colour)
            for ann in (*rematch.points, *rematch.texts):
                ann.timestamp.FromNanoseconds(t)
            self._add(f"/pairs/{k}/rematch", step, t, rematch.SerializeToString(), ImageAnnotations)
            candidates.points.add(type=PointsAnnotation.POINTS, thickness=2 * _THICK[hot], outline_color=colour,
                                  points=[_pt(pair["a_l_px"], f"{where}.a_l_px")])
            json_pairs.append({**{k2: v for k2, v in pair.items() if k2 != "demo_color"}, "demo_color_topic": topic})
        for i, point in enumerate(decision.get("points") or []):
            p = _pt(point.get("px"), f"decision.points[{i}].px")
            candidates.points.add(type=PointsAnnotation.POINTS, thickness=4.0, outline_color=_POINTS, points=[p])
            if point.get("label"):
                candidates.texts.add(position=p, text=str(point["label"]), font_size=8.0, text_color=_POINTS)
        for ann in (*candidates.points, *candidates.texts):
            ann.timestamp.FromNanoseconds(live_t)
        if pairs:
            record["pairs"] = json_pairs
        if len(candidates.points):
            self._add("/live/candidates", step, t, candidates.SerializeToString(), ImageAnnotations)
        self._add("/decision", step, t, _dumps({**record, "step": int(step)}))
        self._chosen = (int(step), pair_label(pairs[int(chosen)]) if pairs and chosen is not None else None)
        self._notify("log_decision", step, decision)

    def log_step(self, step: int, record: Mapping[str, Any]) -> None:
        """The step record (action, primitive, progress before/after, grasp result, reversal,
        timings ...) as JSON on /step, with ``step`` added, and one line of it as foxglove.Log on /log."""
        t = self._time(step)
        if "step" in record and record["step"] != step:
            raise ValueError(f"record['step']={record['step']} disagrees with step={step}")
        self._add("/step", step, t, _dumps({**record, "step": int(step)}))
        text, level = step_text(int(step), record, self._chosen[1] if self._chosen[0] == step else None)
        self._log(step, t, text, level)
        self._notify("log_step", step, record)

    def log_scene(self, step: int, entities: Mapping[str, Sequence[tuple[Any, Any, Any]]]) -> None:
        """The 3D scene as foxglove.SceneUpdate on /scene (frame "world", metres): one SceneEntity
        per key of ``entities`` ({id: [(pose [x, y, z, qx, qy, qz, qw], size [sx, sy, sz] full
        extents, rgba 0..1), ...]}, as from :func:`ssr.world.boxes.scene_boxes`), each box a cube.
        Log it with each observation, so that the scene after every step is in the record."""
        t = self._time(step)
        update = SceneUpdate()
        for name, boxes in entities.items():
            ent = update.entities.add(frame_id="world", id=str(name))
            ent.timestamp.FromNanoseconds(t)
            for i, (pose, size, rgba) in enumerate(boxes):
                where = f"entities[{name!r}][{i}]"
                pose, size = _vec3(pose, 7, f"{where} pose"), _vec3(size, 3, f"{where} size")
                rgba = _vec3(rgba, 4, f"{where} rgba")
                cube = ent.cubes.add()
                p, q = cube.pose.position, cube.pose.orientation
                p.x, p.y, p.z = pose[:3]
                q.x, q.y, q.z, q.w = pose[3:]
                cube.size.x, cube.size.y, cube.size.z = size
                cube.color.r, cube.color.g, cube.color.b, cube.color.a = rgba
        self._add("/scene", step, t, update.SerializeToString(), SceneUpdate)
        self._notify("log_scene", step, entities)

    def log_summary(self, summary: Mapping[str, Any]) -> None:
        """The per-trial row (ROW_FIELDS required, plus end_reason etc.) as JSON on /summary, the
        last message of the file (a foxglove.Log line of it just before)."""
        missing = [k for k in ROW_FIELDS if k not in summary]
        if missing:
            raise ValueError(f"summary lacks row fields: {', '.join(missing)}")
        step = self._last_step + 1
        t = self._time(step)
        ok = bool(summary.get("success"))
        text = (f"trial {'succeeded' if ok else 'failed'}: {summary.get('n_actions')} actions, max progress "
                f"{summary.get('max_progress')}, end {summary.get('end_reason')}")
        self._log(step, t, text, Log.INFO if ok else Log.WARNING)
        self._add("/summary", step, t, _dumps(summary))
        self._summary_written = True
        self._notify("log_summary", summary)


# ------------------------------------------------------------------------------------- reader


@dataclass
class TrialRecord:
    """Everything in one trial file.

    metadata: {record name: decoded dict}; steps / decisions: JSON dicts in log order (each with
    "step"); summary: the per-trial row or None; images: {topic: {step: array}} with
    (px, px, 3) uint8 for rgb8 and (px, px) float32 metres for 32FC1 (empty when not asked for);
    annotations: {topic: {step: decoded protobuf}} for the other protobuf channels
    (ImageAnnotations; SceneUpdate on /scene; Log on /log); complete: the file was finished and
    its last message is the summary; n_messages: messages read; error: why reading stopped early.
    """

    path: Path
    metadata: dict[str, dict] = field(default_factory=dict)
    steps: list[dict] = field(default_factory=list)
    decisions: list[dict] = field(default_factory=list)
    summary: dict | None = None
    images: dict[str, dict[int, np.ndarray]] = field(default_factory=dict)
    annotations: dict[str, dict[int, Any]] = field(default_factory=dict)
    complete: bool = False
    n_messages: int = 0
    error: str | None = None


def _decode_image(msg: Any) -> np.ndarray:
    dtype, channels = {"rgb8": (np.uint8, 3), "32FC1": (np.dtype("<f4"), 1)}[msg.encoding]
    row_bytes = msg.width * channels * np.dtype(dtype).itemsize
    rows = np.frombuffer(msg.data, np.uint8).reshape(msg.height, msg.step)[:, :row_bytes]
    img = rows.copy().view(dtype).reshape(msg.height, msg.width, channels)
    return img[..., 0].astype(np.float32) if channels == 1 else img


def _bad(path: Path, what: str) -> RecordError:
    err = RecordError(f"{path}: MCAP file is truncated or corrupt ({what}); read_trial(path, recover=True) or "
                      f"`python -m ssr.record recover {path}` gets what it holds")
    err.what = what  # the short reason, for one-line reports
    return err


def _records(path: Path) -> Iterator[Any]:
    """Every record of ``path`` in file order, CRC-checked; raises RecordError where it breaks."""
    with open(path, "rb") as f:
        it = StreamReader(f, validate_crcs=True).records
        while True:
            try:
                record = next(it)
            except StopIteration:
                return
            except Exception as e:  # corrupt data raises struct.error, EOFError, McapError, zstd errors ...
                raise _bad(path, f"{type(e).__name__}: {e}") from e
            yield record


def read_trial(path: str | os.PathLike, recover: bool = False, images: bool = True) -> TrialRecord:
    """Read a whole trial file. A truncated or corrupt file raises RecordError unless ``recover``,
    which returns what the complete chunks hold (``complete=False``, ``error`` set).
    ``images=False`` skips decoding the image and annotation channels."""
    path = Path(path)
    out = TrialRecord(path=path)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    decoders: dict[int, Any] = {}
    factory = DecoderFactory()
    last_topic, finished = None, False
    try:
        for rec in _records(path):
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Metadata):
                out.metadata[rec.name] = _decode_metadata(rec.name, rec.metadata)
            elif isinstance(rec, Footer):
                finished = True
            elif isinstance(rec, Message):
                ch = channels.get(rec.channel_id)
                if ch is None:
                    raise _bad(path, f"message on unknown channel {rec.channel_id}")
                try:
                    _take_message(out, ch, rec, schemas, decoders, factory, images)
                except Exception as e:  # undecodable payload: bad JSON, protobuf, image encoding ...
                    raise _bad(path, f"{ch.topic} at log_time {rec.log_time}: {type(e).__name__}: {e}") from e
                out.n_messages += 1
                last_topic = ch.topic
    except RecordError as e:
        if not recover:
            raise
        out.error = str(e)
    out.complete = finished and out.error is None and last_topic == "/summary"
    return out


def _take_message(out: TrialRecord, ch: Channel, rec: Message, schemas: dict[int, Schema],
                  decoders: dict[int, Any], factory: DecoderFactory, images: bool) -> None:
    """Decode one message into ``out`` (JSON lists / summary, images, annotations)."""
    step = rec.sequence if ch.metadata.get("ssr.step") == "sequence" else rec.log_time // STEP_NS
    if ch.message_encoding == "json":
        value = json.loads(rec.data)
        if ch.topic == "/step":
            out.steps.append(value)
        elif ch.topic == "/decision":
            out.decisions.append(value)
        elif ch.topic == "/summary":
            out.summary = value
        return
    if not images or ch.message_encoding != "protobuf":
        return
    if rec.channel_id not in decoders:
        decoder = factory.decoder_for("protobuf", schemas.get(ch.schema_id))
        if decoder is None:
            raise ValueError(f"no protobuf schema for channel {ch.topic}")
        decoders[rec.channel_id] = decoder
    msg = decoders[rec.channel_id](rec.data)
    if msg.DESCRIPTOR.full_name == "foxglove.RawImage":
        out.images.setdefault(ch.topic, {})[step] = _decode_image(msg)
    else:
        out.annotations.setdefault(ch.topic, {})[step] = msg


def recover_trial(path: str | os.PathLike, images: bool = True) -> TrialRecord:
    """What a (possibly truncated) trial file holds: every record in its complete chunks."""
    return read_trial(path, recover=True, images=images)


def read_trial_summary(path: str | os.PathLike) -> dict:
    """The per-trial row (the /summary message) read through the summary section: it reads the
    footer, the index and the last chunk only. Raises RecordError when the file is truncated,
    corrupt, or has no summary (the trial did not finish)."""
    path = Path(path)
    with open(path, "rb") as f:
        f.seek(0, os.SEEK_END)
        if f.tell() < 2 * len(MAGIC):
            raise _bad(path, f"{f.tell()} bytes")
        f.seek(-len(MAGIC), os.SEEK_END)
        if f.read(len(MAGIC)) != MAGIC:
            raise _bad(path, "no closing magic")
        f.seek(0)
        try:
            reader = make_reader(f, validate_crcs=True)
            summary = reader.get_summary()
            if summary is None or summary.statistics is None:
                raise _bad(path, "no summary section")
            if "/summary" not in {c.topic for c in summary.channels.values()}:
                raise RecordError(f"{path}: no /summary message: the trial did not finish "
                                  f"(`python -m ssr.record info {path}` shows what it holds)")
            found = list(reader.iter_messages(topics=["/summary"]))
            end = summary.statistics.message_end_time
        except RecordError:
            raise
        except Exception as e:  # corrupt index or chunk: McapError, struct.error, zstd errors ...
            raise _bad(path, f"{type(e).__name__}: {e}") from e
    if len(found) != 1 or found[0][2].log_time != end:
        raise _bad(path, f"{len(found)} /summary messages, expected one as the last message")
    try:
        return json.loads(found[0][2].data)
    except ValueError as e:
        raise _bad(path, f"undecodable /summary: {e}") from e


_DATA_END = struct.Struct("<BQI")   # opcode 0x0F, record length 4, data_section_crc
_FOOTER = struct.Struct("<BQQQI")   # opcode 0x02, record length 20, summary_start, summary_offset_start, summary_crc


def check_data_crc(path: str | os.PathLike) -> None:
    """Compare the CRC-32 of the whole data section (every byte from the leading magic up to the
    DataEnd record) with the one the writer stored in DataEnd, so that a flipped byte in any chunk
    is found without decompressing anything. Raises RecordError on a mismatch or a file that
    lacks the footer/DataEnd layout (a file written without CRCs, crc 0, passes)."""
    path = Path(path)
    with open(path, "rb") as f:
        f.seek(0, os.SEEK_END)
        size = f.tell()
        if size < len(MAGIC) * 2 + _FOOTER.size + _DATA_END.size:
            raise _bad(path, f"{size} bytes")
        f.seek(size - len(MAGIC) - _FOOTER.size)
        op, length, summary_start, _, _ = _FOOTER.unpack(f.read(_FOOTER.size))
        if op != 0x02 or length != 20 or not _DATA_END.size + len(MAGIC) <= summary_start <= size:
            raise _bad(path, "no footer")
        f.seek(summary_start - _DATA_END.size)
        op, length, stored = _DATA_END.unpack(f.read(_DATA_END.size))
        if op != 0x0F or length != 4:
            raise _bad(path, "no DataEnd record before the summary section")
        if stored == 0:
            return
        f.seek(0)
        crc, left = 0, summary_start - _DATA_END.size
        while left > 0:
            block = f.read(min(left, 1 << 20))
            if not block:
                raise _bad(path, "data section shorter than its footer says")
            crc, left = zlib.crc32(block, crc), left - len(block)
    if crc != stored:
        raise _bad(path, f"data section CRC {crc:08x} != {stored:08x} stored in DataEnd")


def validate_trial(path: str | os.PathLike) -> dict:
    """:func:`read_trial_summary` plus :func:`check_data_crc`: the per-trial row of a record whose
    every byte is as written. What a sweep's resume trusts; RecordError otherwise."""
    summary = read_trial_summary(path)
    check_data_crc(path)
    return summary


def read_trial_metadata(path: str | os.PathLike) -> dict[str, dict]:
    """The decoded metadata records of a finished file, through its summary section's metadata
    index (it reads the footer, the index and the metadata records only). Raises RecordError when
    the file is truncated or corrupt."""
    path = Path(path)
    with open(path, "rb") as f:
        try:
            reader = make_reader(f, validate_crcs=True)
            if reader.get_summary() is None:
                raise _bad(path, "no summary section")
            return {m.name: _decode_metadata(m.name, m.metadata) for m in reader.iter_metadata()}
        except RecordError:
            raise
        except Exception as e:  # McapError, struct.error, JSON errors ...
            raise _bad(path, f"{type(e).__name__}: {e}") from e


def write_recovered(path: str | os.PathLike, out_path: str | os.PathLike) -> tuple[int, bool]:
    """Copy every record in the complete chunks of ``path`` into a new, finished MCAP ``out_path``.

    Returns (messages copied, whether the source was complete). The copy has no /summary when
    the trial did not finish."""
    ids_schema, ids_channel, n, complete = {0: 0}, {}, 0, False
    with open(out_path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD, enable_data_crcs=True)
        w.start(profile=PROFILE, library="ssr.record recover")
        try:
            for rec in _records(Path(path)):
                if isinstance(rec, Schema) and rec.id not in ids_schema:
                    ids_schema[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
                elif isinstance(rec, Channel) and rec.id not in ids_channel:
                    ids_channel[rec.id] = w.register_channel(rec.topic, rec.message_encoding,
                                                             ids_schema[rec.schema_id], rec.metadata)
                elif isinstance(rec, Message):
                    w.add_message(ids_channel[rec.channel_id], rec.log_time, rec.data, rec.publish_time, rec.sequence)
                    n += 1
                elif isinstance(rec, Metadata):
                    w.add_metadata(rec.name, rec.metadata)
                elif isinstance(rec, Attachment):
                    w.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)
                elif isinstance(rec, (DataEnd, Footer)):
                    complete = True
        except RecordError:
            complete = False
        finally:
            w.finish()
    return n, complete


# ---------------------------------------------------------------------------------------- CLI


def recovered_path(path: str | os.PathLike) -> Path:
    """Where ``recover`` writes by default: ``trial_003.mcap`` -> ``trial_003.recovered.mcap`` beside
    it. Only ``trial_<digits>.mcap`` names count as trial records (``ssr.harness.runs``), so the tables never
    read a recovered copy as a second trial."""
    path = Path(path)
    return path.with_name(f"{path.stem if path.suffix == '.mcap' else path.name}.recovered.mcap")


def _check_file(name: str) -> str | None:
    """One line saying why ``name`` cannot be read as a record, or None."""
    p = Path(name)
    if p.is_dir():
        return f"{name} is a folder; give one trial record (a .mcap file)"
    if not p.exists():
        return f"{name}: no such file"
    try:
        with open(p, "rb") as f:
            head = f.read(len(MAGIC))
    except OSError as e:
        return f"{name}: cannot read it ({e.strerror})"
    if head != MAGIC:
        return f"{name} is not an MCAP file (it does not start with the MCAP magic bytes)"
    return None


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m ssr.record", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    sub.add_parser("info", help="print metadata and summary").add_argument("file")
    rec_p = sub.add_parser("recover", help="write the complete chunks of FILE to a new, finished MCAP")
    rec_p.add_argument("file")
    rec_p.add_argument("--out", help="output file (default: FILE's name with .recovered.mcap, beside it)")
    args = p.parse_args(argv)
    problem = _check_file(args.file)
    if problem:
        print(f"error: {problem}", file=sys.stderr)
        return 2
    if args.cmd == "info":
        rec = read_trial(args.file, recover=True, images=False)
        status = "complete" if rec.complete else f"INCOMPLETE ({rec.error or 'no summary as last message'})"
        print(f"{args.file}: {status}; {rec.n_messages} messages, {len(rec.steps)} steps, "
              f"{len(rec.decisions)} decisions")
        print(json.dumps({"metadata": rec.metadata, "summary": rec.summary}, indent=2))
        return 0 if rec.complete else 3
    out = Path(args.out) if args.out else recovered_path(args.file)
    if out.exists() and out.resolve() == Path(args.file).resolve():
        print(f"error: --out {out} is the file being recovered; give another name", file=sys.stderr)
        return 2
    if out.is_dir():
        print(f"error: --out {out} is a folder; give a file name", file=sys.stderr)
        return 2
    n, complete = write_recovered(args.file, out)
    print(f"{out}: {n} messages recovered ({'source was complete' if complete else 'source was truncated'})")
    return 0 if complete else (3 if n else 1)


if __name__ == "__main__":
    sys.exit(main())
