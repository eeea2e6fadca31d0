"""Is a record as written: the CRC of its whole data section (what a sweep's resume trusts), a
recovered copy of a truncated one, and the one-line check that a file is a record at all."""
from __future__ import annotations

import os
import struct
import zlib
from pathlib import Path

from mcap.records import Attachment, Channel, DataEnd, Footer, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from ssr.records.reader import iter_records, read_trial_summary
from ssr.records.schema import MAGIC, PROFILE, RecordError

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
            raise RecordError.corrupt(path, f"{size} bytes")
        f.seek(size - len(MAGIC) - _FOOTER.size)
        op, length, summary_start, _, _ = _FOOTER.unpack(f.read(_FOOTER.size))
        if op != 0x02 or length != 20 or not _DATA_END.size + len(MAGIC) <= summary_start <= size:
            raise RecordError.corrupt(path, "no footer")
        f.seek(summary_start - _DATA_END.size)
        op, length, stored = _DATA_END.unpack(f.read(_DATA_END.size))
        if op != 0x0F or length != 4:
            raise RecordError.corrupt(path, "no DataEnd record before the summary section")
        if stored == 0:
            return
        f.seek(0)
        crc, left = 0, summary_start - _DATA_END.size
        while left > 0:
            block = f.read(min(left, 1 << 20))
            if not block:
                raise RecordError.corrupt(path, "data section shorter than its footer says")
            crc, left = zlib.crc32(block, crc), left - len(block)
    if crc != stored:
        raise RecordError.corrupt(path, f"data section CRC {crc:08x} != {stored:08x} stored in DataEnd")


def validate_trial(path: str | os.PathLike) -> dict:
    """:func:`read_trial_summary` plus :func:`check_data_crc`: the per-trial row of a record whose
    every byte is as written. What a sweep's resume trusts; RecordError otherwise."""
    summary = read_trial_summary(path)
    check_data_crc(path)
    return summary


def write_recovered(path: str | os.PathLike, out_path: str | os.PathLike) -> tuple[int, bool]:
    """Copy every record in the complete chunks of ``path`` into a new, finished MCAP ``out_path``.

    Returns (messages copied, whether the source was complete). The copy has no /summary when
    the trial did not finish."""
    ids_schema, ids_channel, n, complete = {0: 0}, {}, 0, False
    with open(out_path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD, enable_data_crcs=True)
        w.start(profile=PROFILE, library="ssr.record recover")
        try:
            for rec in iter_records(Path(path)):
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


def recovered_path(path: str | os.PathLike) -> Path:
    """Where ``recover`` writes by default: ``trial_003.mcap`` -> ``trial_003.recovered.mcap`` beside
    it. Only ``trial_<digits>.mcap`` names count as trial records (``RunLayout.is_record``), so the
    tables never read a recovered copy as a second trial."""
    path = Path(path)
    return path.with_name(f"{path.stem if path.suffix == '.mcap' else path.name}.recovered.mcap")


def file_problem(name: str) -> str | None:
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
