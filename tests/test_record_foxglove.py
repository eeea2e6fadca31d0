"""Foxglove-complete records: wall-clock log time, annotation timestamps equal to their image's,
foxglove.SceneUpdate after every step of a real (smoke) trial, foxglove.Log, the layout in docs/,
observers, and old records (step in log_time) still read."""
from __future__ import annotations

import json
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from conftest import REPO
from ssr import records as R

PX = 8
ROW = {k: 0 for k in R.ROW_FIELDS}


def small_trial(path: Path, n_steps: int = 3, observers=None) -> None:
    rng = np.random.default_rng(1)
    with R.TrialWriter(path, {"trial": {"method": "ssr_ccd", "fold": "row", "trial": 0}}, observers=observers) as w:
        for s in range(n_steps):
            w.log_observation(s, rng.integers(0, 256, (PX, PX, 3), dtype=np.uint8), np.zeros((PX, PX), np.float32))
            time.sleep(0.002)   # the decision comes later than the observation it annotates
            pairs = [{"policy": "stack", "demo": d, "demo_color": rng.integers(0, 256, (PX, PX, 3), dtype=np.uint8),
                      "a_d_px": [1, 2], "a_l_px": [3, 4], "a_rematch_px": [1, 2] if d == 0 else [5, 5],
                      "ccd": 0.0 if d == 0 else 0.02} for d in range(2)]
            w.log_decision(s, {"pairs": pairs, "chosen": 0, "points": [{"px": [2, 2], "label": "x"}]})
            w.log_step(s, {"action": {"primitive": "grasp", "rot": 0, "row": 3, "col": 4}, "progress_before": 1,
                           "progress_after": 1, "reversal": s == 1})
        w.log_observation(n_steps, rng.integers(0, 256, (PX, PX, 3), dtype=np.uint8), np.zeros((PX, PX), np.float32))
        w.log_summary({**ROW, "success": False, "n_actions": n_steps, "end_reason": "budget"})


def decoded(path: Path) -> list[tuple[str, object, object]]:
    """(topic, MCAP message, decoded protobuf) of every protobuf message, in file order."""
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        topics = [c.topic for c in reader.get_summary().channels.values() if c.message_encoding == "protobuf"]
        return [(ch.topic, msg, dec) for _, ch, msg, dec in
                reader.iter_decoded_messages(topics=topics, log_time_order=False)]


def ns(ts) -> int:
    return ts.seconds * 1_000_000_000 + ts.nanos


def test_annotation_timestamps_match_their_images(tmp_path):
    path = tmp_path / "t.mcap"
    small_trial(path)
    image_ts, ann = {}, []
    for topic, msg, dec in decoded(path):
        if topic in ("/live/color", "/live/depth") or topic.endswith("/demo_color"):
            assert ns(dec.timestamp) == msg.log_time            # header stamp = log time
            image_ts[(topic, msg.sequence)] = ns(dec.timestamp)
        elif topic == "/live/candidates" or topic.endswith("/rematch"):
            ann.append((topic, msg, dec))
    assert len(ann) == 3 * 3
    for topic, msg, dec in ann:
        img = "/live/color" if topic == "/live/candidates" else topic.replace("/rematch", "/demo_color")
        want = image_ts[(img, msg.sequence)]
        stamps = [ns(a.timestamp) for a in (*dec.points, *dec.texts)]
        assert stamps and set(stamps) == {want}, topic
        assert image_ts[("/live/depth", msg.sequence)] == image_ts[("/live/color", msg.sequence)]
        if topic == "/live/candidates":
            assert msg.log_time > want                           # logged after the observation it annotates
    rings = [p for t, _, d in ann if t == "/pairs/0/rematch" for p in d.points if p.type == p.LINE_LOOP]
    assert len(rings) == 3 and all(len(p.points) == 16 for p in rings)   # CCD 0: a ring, never a zero line


def test_log_time_is_the_wall_clock_and_sequence_the_step(tmp_path):
    t0 = time.time_ns()
    path = tmp_path / "t.mcap"
    small_trial(path)
    t1 = time.time_ns()
    with open(path, "rb") as f:
        msgs = [(ch.topic, m) for _, ch, m in make_reader(f).iter_messages(log_time_order=False)]
    times = [m.log_time for _, m in msgs]
    assert t0 <= times[0] and times[-1] <= t1 and times == sorted(times)
    assert all(m.publish_time == m.log_time for _, m in msgs)
    assert [m.sequence for t, m in msgs if t == "/live/color"] == [0, 1, 2, 3]
    assert ([json.loads(m.data)["step"] for t, m in msgs if t == "/step"]
            == [m.sequence for t, m in msgs if t == "/step"])
    assert msgs[-1][0] == "/summary" and msgs[-1][1].sequence == 4   # last step (the final observation) + 1
    rec = R.read_trial(path)
    assert sorted(rec.images["/live/color"]) == [0, 1, 2, 3] and rec.complete


def test_foxglove_log_lines(tmp_path):
    path = tmp_path / "t.mcap"
    small_trial(path)
    logs = [(msg.sequence, dec) for topic, msg, dec in decoded(path) if topic == "/log"]
    assert [s for s, _ in logs] == [0, 1, 2, 4]
    assert logs[0][1].message == ("step 0: grasp rot 0 at (row 3, col 4); progress 1 -> 1; "
                                  "chose stack/demo0 CCD 0.000 m")
    # the warnings: a reversal; a failed trial
    assert [d.level for _, d in logs] == [R.Log.INFO, R.Log.WARNING, R.Log.INFO, R.Log.WARNING]
    assert logs[-1][1].message.startswith("trial failed: 3 actions") and logs[-1][1].name == "ssr.trial"


def test_one_message_per_topic_and_step(tmp_path):
    with pytest.raises(ValueError, match="/live/color logged twice at step 0"):
        with R.TrialWriter(tmp_path / "t.mcap", {"trial": {}}) as w:
            w.log_observation(0, np.zeros((PX, PX, 3), np.uint8), np.zeros((PX, PX)))
            w.log_observation(0, np.zeros((PX, PX, 3), np.uint8), np.zeros((PX, PX)))


def test_scene_update_after_every_step_of_a_smoke_trial(tmp_path):
    from ssr.core.config import load_env, load_profile
    from ssr.harness.trial import run_trial
    from ssr.methods import build_method

    profile, env = load_profile("smoke"), load_env("sim")
    path = tmp_path / "trial_000.mcap"
    row = run_trial("oracle", build_method("oracle", "row", profile, env), "row", 0, profile, env, path)
    scenes = [(msg.sequence, msg.log_time, dec) for topic, msg, dec in decoded(path) if topic == "/scene"]
    obs = {msg.sequence: msg.log_time for topic, msg, _ in decoded(path) if topic == "/live/color"}
    assert [s for s, _, _ in scenes] == list(range(row["n_actions"] + 1))      # the start and after every step
    ids = ["block_red", "block_blue", "block_green", "block_yellow", "gripper"]
    for s, t, upd in scenes:
        assert [e.id for e in upd.entities] == ids and t >= obs[s]
        assert all(e.frame_id == "world" and ns(e.timestamp) == t for e in upd.entities)
        assert [len(e.cubes) for e in upd.entities] == [1, 1, 1, 1, 3]         # the palm and two fingers
    rec = R.read_trial(path)
    initial = np.array(rec.metadata["trial"]["initial_poses"])
    first = scenes[0][2]
    for i, e in enumerate(first.entities[:4]):
        c = e.cubes[0]
        got = [c.pose.position.x, c.pose.position.y, c.pose.position.z,
               c.pose.orientation.x, c.pose.orientation.y, c.pose.orientation.z, c.pose.orientation.w]
        assert np.allclose(got, initial[i]) and np.allclose([c.size.x, c.size.y, c.size.z], 0.05)
    assert sorted(rec.annotations["/scene"]) == list(range(row["n_actions"] + 1))


def test_foxglove_layout_names_only_recorded_topics(tmp_path):
    layout = json.loads((REPO / "docs" / "foxglove_layout.json").read_text())
    cfg = layout["configById"]

    def panels(node):
        if isinstance(node, str):
            yield node
        else:
            yield from panels(node["first"])
            yield from panels(node["second"])

    used = list(panels(layout["layout"]))
    used += [t["layout"] for p in used if p.startswith("Tab!") for t in cfg[p]["tabs"]]
    assert set(used) == set(cfg)
    topics = set()
    for c in cfg.values():
        mode = c.get("imageMode") or {}
        topics |= {mode["imageTopic"], *mode.get("annotations", {})} if mode.get("imageTopic") else set()
        topics |= set(c.get("topics", {})) | {c[k] for k in ("topicToRender", "topicPath") if k in c}
        topics |= {p["value"].split(".")[0] for p in c.get("paths", [])}
    path = tmp_path / "t.mcap"
    small_trial(path)
    with open(path, "rb") as f:
        written = {c.topic for c in make_reader(f).get_summary().channels.values()}
    written |= {"/scene"} | {f"/pairs/{k}/{x}" for k in range(6) for x in ("demo_color", "rematch")}  # 6 pairs, a scene
    assert topics <= written and {"/live/color", "/live/candidates", "/scene", "/log", "/pairs/0/rematch"} <= topics
    assert all(c["imageMode"]["synchronize"] for c in cfg.values() if c.get("imageMode", {}).get("imageTopic"))


def test_observer_errors_never_fail_the_trial(tmp_path):
    class Broken:
        def __init__(self):
            self.calls = []

        def open(self, path, metadata):
            self.calls.append("open")

        def log_decision(self, step, decision):
            raise RuntimeError("viewer went away")

    b = Broken()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        small_trial(tmp_path / "t.mcap", observers=[b])
    assert b.calls == ["open"] and R.read_trial(tmp_path / "t.mcap").complete
    assert sum("viewer went away" in str(w.message) for w in caught) == 1      # dropped after the first failure


def test_old_records_read_steps_from_log_time():
    example = REPO / "results" / "cpu-v1" / "examples" / "ssr_ccd-row-000.mcap"
    if not example.exists():
        pytest.skip("no committed example record")
    rec = R.read_trial(example)
    assert sorted(rec.images["/live/color"]) == list(range(20)) and rec.complete
    assert sorted(rec.annotations["/pairs/0/rematch"]) == list(range(19))
