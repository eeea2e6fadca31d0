"""Reading trial records: the whole file (sequential, CRC-checked), what a truncated one holds, and
the summary row or metadata through the summary section (a few ms per file)."""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import numpy as np
from mcap.reader import make_reader
from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap_protobuf.decoder import DecoderFactory

from ssr.records.metadata import decode_metadata
from ssr.records.schema import MAGIC, STEP_NS, RecordError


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


def iter_records(path: Path) -> Iterator[Any]:
    """Every MCAP record of ``path`` in file order, CRC-checked; raises RecordError where it breaks."""
    with open(path, "rb") as f:
        it = StreamReader(f, validate_crcs=True).records
        while True:
            try:
                record = next(it)
            except StopIteration:
                return
            except Exception as e:  # corrupt data raises struct.error, EOFError, McapError, zstd errors ...
                raise RecordError.corrupt(path, f"{type(e).__name__}: {e}") from e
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
        for rec in iter_records(path):
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Metadata):
                out.metadata[rec.name] = decode_metadata(rec.name, rec.metadata)
            elif isinstance(rec, Footer):
                finished = True
            elif isinstance(rec, Message):
                ch = channels.get(rec.channel_id)
                if ch is None:
                    raise RecordError.corrupt(path, f"message on unknown channel {rec.channel_id}")
                try:
                    _take_message(out, ch, rec, schemas, decoders, factory, images)
                except Exception as e:  # undecodable payload: bad JSON, protobuf, image encoding ...
                    raise RecordError.corrupt(path, f"{ch.topic} at log_time {rec.log_time}: "
                                                    f"{type(e).__name__}: {e}") from e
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
            raise RecordError.corrupt(path, f"{f.tell()} bytes")
        f.seek(-len(MAGIC), os.SEEK_END)
        if f.read(len(MAGIC)) != MAGIC:
            raise RecordError.corrupt(path, "no closing magic")
        f.seek(0)
        try:
            reader = make_reader(f, validate_crcs=True)
            summary = reader.get_summary()
            if summary is None or summary.statistics is None:
                raise RecordError.corrupt(path, "no summary section")
            if "/summary" not in {c.topic for c in summary.channels.values()}:
                raise RecordError(f"{path}: no /summary message: the trial did not finish "
                                  f"(`python -m ssr.record info {path}` shows what it holds)")
            found = list(reader.iter_messages(topics=["/summary"]))
            end = summary.statistics.message_end_time
        except RecordError:
            raise
        except Exception as e:  # corrupt index or chunk: McapError, struct.error, zstd errors ...
            raise RecordError.corrupt(path, f"{type(e).__name__}: {e}") from e
    if len(found) != 1 or found[0][2].log_time != end:
        raise RecordError.corrupt(path, f"{len(found)} /summary messages, expected one as the last message")
    try:
        return json.loads(found[0][2].data)
    except ValueError as e:
        raise RecordError.corrupt(path, f"undecodable /summary: {e}") from e


def read_trial_metadata(path: str | os.PathLike) -> dict[str, dict]:
    """The decoded metadata records of a finished file, through its summary section's metadata
    index (it reads the footer, the index and the metadata records only). Raises RecordError when
    the file is truncated or corrupt."""
    path = Path(path)
    with open(path, "rb") as f:
        try:
            reader = make_reader(f, validate_crcs=True)
            if reader.get_summary() is None:
                raise RecordError.corrupt(path, "no summary section")
            return {m.name: decode_metadata(m.name, m.metadata) for m in reader.iter_metadata()}
        except RecordError:
            raise
        except Exception as e:  # McapError, struct.error, JSON errors ...
            raise RecordError.corrupt(path, f"{type(e).__name__}: {e}") from e
