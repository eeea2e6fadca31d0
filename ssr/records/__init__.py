"""One MCAP file per trial: the record of truth (docs/architecture.md, "Records").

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

The summary is a :class:`TrialRow`; a sweep keeps its records where :class:`RunLayout` says
(``OUT/<method>/<fold>/s<k>/[<env>/]trial_NNN.mcap``).

Modules, each re-exported here:

=================  ==============================================================================
``schema``         constants, RecordError, to_jsonable, JSON schemas, TrialRow, RunLayout, read_index
``metadata``       the metadata records' encoding and ``provenance()``
``annotations``    the Foxglove messages: images, pair and point annotations, scene, log lines
``writer``         TrialWriter and its OBSERVERS
``reader``         TrialRecord, read_trial, recover_trial, read_trial_summary, read_trial_metadata
``integrity``      check_data_crc, validate_trial, write_recovered, recovered_path
``cli``            ``main``: the ``python -m ssr.record`` commands
``demos``          the demo dataset, in this format (imported on its own: ``ssr.records.demos``)
=================  ==============================================================================
"""
from foxglove_schemas_protobuf.Log_pb2 import Log  # the /log levels (Log.INFO, Log.WARNING) of step_text

from ssr.records.annotations import pair_label, step_text
from ssr.records.cli import main
from ssr.records.integrity import check_data_crc, recovered_path, validate_trial, write_recovered
from ssr.records.metadata import PACKAGES, provenance
from ssr.records.reader import TrialRecord, read_trial, read_trial_metadata, read_trial_summary, recover_trial
from ssr.records.schema import (
    INDEX,
    JSON_SCHEMAS,
    MAGIC,
    NOMINAL_ENV,
    PROFILE,
    ROW_FIELDS,
    STEP_IN_SEQUENCE,
    STEP_NS,
    RecordError,
    RunLayout,
    TrialRow,
    read_index,
    to_jsonable,
)
from ssr.records.writer import OBSERVERS, TrialWriter

__all__ = ["INDEX", "JSON_SCHEMAS", "MAGIC", "NOMINAL_ENV", "OBSERVERS", "PACKAGES", "PROFILE", "ROW_FIELDS",
           "STEP_IN_SEQUENCE", "STEP_NS", "Log", "RecordError", "RunLayout", "TrialRecord", "TrialRow", "TrialWriter",
           "check_data_crc", "main", "pair_label", "provenance", "read_index", "read_trial", "read_trial_metadata",
           "read_trial_summary", "recover_trial", "recovered_path", "step_text", "to_jsonable", "validate_trial",
           "write_recovered"]
