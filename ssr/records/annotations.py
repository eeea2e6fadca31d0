"""The Foxglove messages of a record: images, image annotations, the 3D scene and log lines.

Images use ``frame_id = ""`` so Rerun overlays the annotations on them. Annotation pixel
coordinates are ``x = col + 0.5, y = row + 0.5``: the centre of pixel (row, col). Colours are
RGBA in 0..1: a pair's marks blue, the chosen pair's gold and thicker, a decision's points pink.
"""
from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.Point2_pb2 import Point2
from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

NORMAL = Color(r=0.25, g=0.6, b=1.0, a=1.0)
CHOSEN = Color(r=1.0, g=0.8, b=0.0, a=1.0)
POINTS = Color(r=1.0, g=0.2, b=0.8, a=1.0)
THICK = {False: 2.0, True: 4.0}   # line thickness in pixels: other pairs, the chosen one


def raw_image(array: np.ndarray, encoding: str, t_ns: int) -> bytes:
    """A serialised foxglove.RawImage of ``array`` ((h, w, 3) uint8 for "rgb8", (h, w) little-endian
    float32 for "32FC1") stamped ``t_ns`` (ns since the epoch)."""
    h, w = array.shape[:2]
    msg = RawImage(frame_id="", width=w, height=h, encoding=encoding, step=array.nbytes // h,
                   data=np.ascontiguousarray(array).tobytes())
    msg.timestamp.FromNanoseconds(t_ns)
    return msg.SerializeToString()


def pixel_point(px: Any, where: str) -> Point2:
    """[row, col] -> the pixel centre as a foxglove Point2 (x = col + 0.5, y = row + 0.5);
    ValueError naming ``where`` for anything else."""
    if px is None or len(px) != 2:
        raise ValueError(f"{where}: expected [row, col], got {px!r}")
    return Point2(x=float(px[1]) + 0.5, y=float(px[0]) + 0.5)


def ring(centre: Point2, radius: float, n: int = 16) -> list[Point2]:
    """n points on a circle around ``centre`` (a LINE_LOOP ring: how a zero-length CCD is drawn)."""
    a = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return [Point2(x=centre.x + radius * float(np.cos(t)), y=centre.y + radius * float(np.sin(t))) for t in a]


def pair_label(pair: Mapping) -> str:
    """Short label for a policy-demo pair, e.g. ``row/demo1 CCD 0.031 m``."""
    ccd = pair.get("ccd")
    ccd_txt = "n/a" if ccd is None or not math.isfinite(ccd) else f"{ccd:.3f} m"
    return f"{pair['policy']}/demo{int(pair['demo'])} CCD {ccd_txt}"


def pair_mark(ann: ImageAnnotations, at: Point2, hot: bool) -> None:
    """Add a pair's dot at ``at`` (a_d on its rematch image, a_l among the candidates); ``hot``: the chosen pair."""
    ann.points.add(type=PointsAnnotation.POINTS, thickness=2 * THICK[hot], outline_color=CHOSEN if hot else NORMAL,
                   points=[at])


def rematch(pair: Mapping, hot: bool, where: str) -> ImageAnnotations:
    """A pair's marks on its demo image: the line a_d -> a_rematch (a ring when the CCD is 0, no
    line without a rematch), the dot at a_d and the :func:`pair_label`. Unstamped (:func:`stamp`)."""
    ann, a_d = ImageAnnotations(), pixel_point(pair["a_d_px"], f"{where}.a_d_px")
    colour = CHOSEN if hot else NORMAL
    if pair.get("a_rematch_px") is not None:
        a_r = pixel_point(pair["a_rematch_px"], f"{where}.a_rematch_px")
        if (a_r.x, a_r.y) == (a_d.x, a_d.y):   # CCD 0: a ring, not an invisible zero-length line
            ann.points.add(type=PointsAnnotation.LINE_LOOP, thickness=THICK[hot], outline_color=colour,
                           points=ring(a_d, 2.0))
        else:
            ann.points.add(type=PointsAnnotation.LINE_LIST, thickness=THICK[hot], outline_color=colour,
                           points=[a_d, a_r])
    pair_mark(ann, a_d, hot)
    ann.texts.add(position=a_d, text=pair_label(pair), font_size=8.0, text_color=colour)
    return ann


def decision_point(ann: ImageAnnotations, point: Mapping, where: str) -> None:
    """Add one of a decision's ``points`` ({"px": [row, col], "label": str or None}) with its label."""
    p = pixel_point(point.get("px"), where)
    ann.points.add(type=PointsAnnotation.POINTS, thickness=4.0, outline_color=POINTS, points=[p])
    if point.get("label"):
        ann.texts.add(position=p, text=str(point["label"]), font_size=8.0, text_color=POINTS)


def stamp(ann: ImageAnnotations, t_ns: int) -> ImageAnnotations:
    """Give every annotation of ``ann`` the timestamp ``t_ns`` (its image's, so Foxglove pairs them)."""
    for a in (*ann.points, *ann.texts):
        a.timestamp.FromNanoseconds(t_ns)
    return ann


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


def log_line(text: str, level: int, t_ns: int) -> bytes:
    """A serialised foxglove.Log line (``name`` "ssr.trial", a label) stamped ``t_ns``."""
    msg = Log(level=level, message=text, name="ssr.trial")
    msg.timestamp.FromNanoseconds(t_ns)
    return msg.SerializeToString()


def _finite(v: Any, n: int, where: str) -> np.ndarray:
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{where} must be {n} finite numbers, got {v!r}")
    return a


def scene_update(entities: Mapping[str, Sequence[tuple[Any, Any, Any]]], t_ns: int) -> bytes:
    """A serialised foxglove.SceneUpdate (frame "world", metres): one SceneEntity per key of
    ``entities`` ({id: [(pose [x, y, z, qx, qy, qz, qw], size [sx, sy, sz] full extents, rgba
    0..1), ...]}), each box a cube. ValueError naming the box whose numbers are not finite."""
    update = SceneUpdate()
    for name, boxes in entities.items():
        ent = update.entities.add(frame_id="world", id=str(name))
        ent.timestamp.FromNanoseconds(t_ns)
        for i, (pose, size, rgba) in enumerate(boxes):
            where = f"entities[{name!r}][{i}]"
            pose, size = _finite(pose, 7, f"{where} pose"), _finite(size, 3, f"{where} size")
            rgba = _finite(rgba, 4, f"{where} rgba")
            cube = ent.cubes.add()
            p, q = cube.pose.position, cube.pose.orientation
            p.x, p.y, p.z = pose[:3]
            q.x, q.y, q.z, q.w = pose[3:]
            cube.size.x, cube.size.y, cube.size.z = size
            cube.color.r, cube.color.g, cube.color.b, cube.color.a = rgba
    return update.SerializeToString()
