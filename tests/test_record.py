"""ssr.records: a synthetic 3-step, 2-pair trial of 16x16 heightmaps written and read back."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import breakup_chunk

from conftest import run_cli
from ssr import records as R

PX, N_STEPS, N_PAIRS = 16, 3, 2
METADATA = {"trial": {"method": "ssr_ccd", "fold": 1, "task": "row", "env": "sim", "trial": 3, "seed": 42,
                      "note": "7"},
            "config": {"world": {"px": PX, "dt": 0.25}, "eval": {"budget": [12, 24]}},
            "provenance": {"checkpoints": {"row": "ab" * 32}}}
SUMMARY = {"method": "ssr_ccd", "fold": 1, "task": "row", "env": "sim", "trial": 3, "seed": 42, "success": True,
           "n_actions": 3, "ideal_actions": 6, "max_progress": 2, "progress_seq": [1, 1, 2, 2],
           "had_reversal": False, "train_steps": 0, "annotated_actions": 0, "end_reason": "budget"}


def make_trial(seed: int = 0) -> dict:
    """Inputs of a synthetic trial: per step an observation, a decision with 2 pairs and a step."""
    rng = np.random.default_rng(seed)
    steps = []
    for s in range(N_STEPS):
        pairs = [{"policy": "row", "demo": d, "demo_color": rng.integers(0, 256, (PX, PX, 3), dtype=np.uint8),
                  "a_d_px": [int(v) for v in rng.integers(0, PX, 2)],
                  "a_l_px": [int(v) for v in rng.integers(0, PX, 2)],
                  "a_rematch_px": None if (s, d) == (1, 0) else [int(v) for v in rng.integers(0, PX, 2)],
                  "l2cd": float(rng.random()), "ccd": None if (s, d) == (1, 0) else np.float64(rng.random() / 10)}
                 for d in range(N_PAIRS)]
        steps.append({
            "color": rng.integers(0, 256, (PX, PX, 3), dtype=np.uint8),
            "height": (rng.random((PX, PX)) * 0.2).astype(np.float32),
            "decision": {"pairs": pairs, "chosen": s % N_PAIRS, "q_max": np.float32(0.5), "bad": float("nan"),
                         "embed": np.arange(4, dtype=np.int64).reshape(2, 2),
                         "points": [{"px": [s, s + 1], "label": "top", "score": 0.75}] if s == 2 else []},
            "step": {"action": {"primitive": "grasp", "rot": s, "row": 4, "col": 5}, "primitive": "grasp",
                     "progress_before": 1 + s // 2, "progress_after": 1 + (s + 1) // 2, "grasp_success": bool(s % 2),
                     "reversal": False, "timings": {"act_s": np.float64(0.01), "inf": float("inf")}},
        })
    return {"steps": steps}


def write_trial(path: Path, trial: dict, chunk_size: int = 1 << 20, metadata=METADATA) -> None:
    with R.TrialWriter(path, metadata, chunk_size=chunk_size) as w:
        for s, st in enumerate(trial["steps"]):
            w.log_observation(s, st["color"], st["height"])
            w.log_decision(s, st["decision"])
            w.log_step(s, st["step"])
        w.log_summary(SUMMARY)


@pytest.fixture
def trial():
    return make_trial()


@pytest.fixture
def trial_file(tmp_path, trial) -> Path:
    path = tmp_path / "trial_003.mcap"
    write_trial(path, trial, chunk_size=1500)
    return path


def test_roundtrip_everything(trial_file, trial):
    rec = R.read_trial(trial_file)
    assert rec.complete and rec.error is None
    assert rec.metadata["trial"] == METADATA["trial"]  # the str "7" stays a str, ints stay ints
    assert rec.metadata["config"] == METADATA["config"]
    prov = rec.metadata["provenance"]
    assert prov["checkpoints"] == {"row": "ab" * 32} and prov["git_commit"]
    assert {"numpy", "torch", "pybullet", "mcap", "rerun-sdk"} <= set(prov["packages"]) and prov["python"]
    env = prov["environment"]
    assert env["cpu"]["model"] and env["cpu"]["machine"] and env["cpu"]["cores"] >= 1
    assert set(env["threads"]) >= {"OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"}
    assert rec.n_messages == N_STEPS * (2 + 2 * N_PAIRS + 4) + 2   # + a /log line per step and at the end
    assert rec.summary == SUMMARY
    for s, (st, got_step, got_dec) in enumerate(zip(trial["steps"], rec.steps, rec.decisions, strict=True)):
        assert got_step["step"] == s and got_step["action"] == st["step"]["action"]
        assert got_step["timings"] == {"act_s": 0.01, "inf": None}
        assert got_dec["step"] == s and got_dec["chosen"] == s % N_PAIRS
        assert got_dec["q_max"] == 0.5 and got_dec["bad"] is None and got_dec["embed"] == [[0, 1], [2, 3]]
        for k, (pin, pout) in enumerate(zip(st["decision"]["pairs"], got_dec["pairs"], strict=True)):
            assert "demo_color" not in pout and pout["demo_color_topic"] == f"/pairs/{k}/demo_color"
            assert pout["a_d_px"] == pin["a_d_px"] and pout["a_rematch_px"] == pin["a_rematch_px"]
            assert pout["ccd"] == (None if pin["ccd"] is None else float(pin["ccd"]))
            demo = rec.images[f"/pairs/{k}/demo_color"][s]
            assert demo.dtype == np.uint8 and np.array_equal(demo, pin["demo_color"])
        assert rec.images["/live/color"][s].dtype == np.uint8
        assert np.array_equal(rec.images["/live/color"][s], st["color"])
        assert rec.images["/live/depth"][s].dtype == np.float32
        assert np.array_equal(rec.images["/live/depth"][s], st["height"])


def test_annotations_use_pixel_centres(trial_file, trial):
    rec = R.read_trial(trial_file)
    for s, st in enumerate(trial["steps"]):
        pairs, chosen = st["decision"]["pairs"], st["decision"]["chosen"]
        for k, pair in enumerate(pairs):
            ann = rec.annotations[f"/pairs/{k}/rematch"][s]
            lines = [p for p in ann.points if p.type == p.LINE_LIST]
            dots = [p for p in ann.points if p.type == p.POINTS]
            (r, c) = pair["a_d_px"]
            assert [(q.x, q.y) for q in dots[0].points] == [(c + 0.5, r + 0.5)]
            if pair["a_rematch_px"] is None:
                assert lines == []
            else:
                (r2, c2) = pair["a_rematch_px"]
                assert [(q.x, q.y) for q in lines[0].points] == [(c + 0.5, r + 0.5), (c2 + 0.5, r2 + 0.5)]
                assert (lines[0].thickness > 2.0) == (k == chosen)
            assert ann.texts[0].text.startswith(f"row/demo{k} CCD ")
        cand = rec.annotations["/live/candidates"][s]
        got = [(p.points[0].x, p.points[0].y) for p in cand.points]
        want = [(q["a_l_px"][1] + 0.5, q["a_l_px"][0] + 0.5) for q in pairs]
        want += [(q["px"][1] + 0.5, q["px"][0] + 0.5) for q in st["decision"]["points"]]
        assert got == want
        colours = [(p.outline_color.r, p.outline_color.g, p.outline_color.b) for p in cand.points[:N_PAIRS]]
        assert colours[chosen] != colours[1 - chosen]


def test_channels_schemas_and_summary_last(trial_file):
    with open(trial_file, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schemas = summary.schemas
        for ch in summary.channels.values():
            schema = schemas[ch.schema_id]
            if ch.topic in ("/step", "/decision", "/summary"):
                assert (ch.message_encoding, schema.encoding) == ("json", "jsonschema")
                js = json.loads(schema.data)
                assert js["type"] == "object" and "step" in js["properties"] or ch.topic == "/summary"
            else:
                assert (ch.message_encoding, schema.encoding) == ("protobuf", "protobuf")
        msgs = list(reader.iter_messages(log_time_order=False))
        times = [m.log_time for _, _, m in msgs]
        assert times == sorted(times)
        assert msgs[-1][1].topic == "/summary" and msgs[-1][2].sequence == N_STEPS
        assert all(m.sequence == json.loads(m.data)["step"] for _, c, m in msgs if c.topic in ("/step", "/decision"))
        assert all(c.metadata == {"ssr.step": "sequence"} for _, c, _ in msgs)
    images = R.read_trial(trial_file).images
    assert set(images) == {"/live/color", "/live/depth", "/pairs/0/demo_color", "/pairs/1/demo_color"}
    from mcap_protobuf.decoder import DecoderFactory
    with open(trial_file, "rb") as f:
        for _, ch, _, msg in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                topics=["/live/color", "/live/depth"]):
            assert msg.frame_id == "" and msg.encoding == {"/live/color": "rgb8", "/live/depth": "32FC1"}[ch.topic]


def test_read_trial_summary(trial_file):
    assert R.read_trial_summary(trial_file) == SUMMARY


def test_tmp_then_rename(tmp_path, trial):
    path = tmp_path / "trial_000.mcap"
    with R.TrialWriter(path, METADATA) as w:
        w.log_observation(0, trial["steps"][0]["color"], trial["steps"][0]["height"])
        assert w.tmp_path == tmp_path / "trial_000.mcap.tmp" and w.tmp_path.exists() and not path.exists()
        w.log_summary(SUMMARY)
    assert path.exists() and not (tmp_path / "trial_000.mcap.tmp").exists()
    assert R.read_trial(path).complete


def test_exception_keeps_finished_tmp(tmp_path, trial):
    path = tmp_path / "trial_001.mcap"
    with pytest.raises(ZeroDivisionError):
        with R.TrialWriter(path, METADATA) as w:
            w.log_observation(0, trial["steps"][0]["color"], trial["steps"][0]["height"])
            w.log_step(0, trial["steps"][0]["step"])
            1 / 0
    tmp = tmp_path / "trial_001.mcap.tmp"
    assert tmp.exists() and not path.exists()
    rec = R.read_trial(tmp)  # finished, so readable without recovery
    assert rec.summary is None and not rec.complete and len(rec.steps) == 1 and rec.error is None
    with pytest.raises(R.RecordError, match="did not finish"):
        R.read_trial_summary(tmp)


def test_clean_exit_without_summary_raises(tmp_path):
    path = tmp_path / "t.mcap"
    with pytest.raises(R.RecordError, match="without log_summary"):
        with R.TrialWriter(path, METADATA):
            pass
    assert (tmp_path / "t.mcap.tmp").exists() and not path.exists()


def test_writer_rejects_bad_input(tmp_path, trial):
    st = trial["steps"][0]
    with pytest.raises(ValueError, match="row fields: success"):
        with R.TrialWriter(tmp_path / "a.mcap", METADATA) as w:
            w.log_summary({k: v for k, v in SUMMARY.items() if k != "success"})
    with pytest.raises(ValueError, match="uint8"):
        with R.TrialWriter(tmp_path / "b.mcap", METADATA) as w:
            w.log_observation(0, st["color"].astype(np.float32), st["height"])
    with pytest.raises(ValueError, match="backwards"):
        with R.TrialWriter(tmp_path / "c.mcap", METADATA) as w:
            w.log_step(2, {})
            w.log_step(1, {})
    with pytest.raises(ValueError, match="not an index"):
        with R.TrialWriter(tmp_path / "d.mcap", METADATA) as w:
            w.log_decision(0, {**st["decision"], "chosen": 2})
    with pytest.raises(RuntimeError, match="last message"):
        with R.TrialWriter(tmp_path / "e.mcap", METADATA) as w:
            w.log_summary(SUMMARY)
            w.log_step(5, {})
    with pytest.raises(ValueError, match="'trial' record"):
        R.TrialWriter(tmp_path / "f.mcap", {"config": {}})


def test_to_jsonable():
    got = R.to_jsonable({"a": np.array([1.5, np.nan, np.inf]), "b": (np.int32(2), np.bool_(True)), 3: None})
    assert got == {"a": [1.5, None, None], "b": [2, True], "3": None}
    assert type(got["b"][0]) is int and type(got["b"][1]) is bool
    with pytest.raises(TypeError, match=r"\$\.x\[1\]: cannot record a set"):
        R.to_jsonable({"x": [0, {1}]})


def _complete_chunk_messages(path: Path, cut: int) -> int:
    """Messages in the chunks of ``path`` that end before byte ``cut`` (read with mcap directly)."""
    n = 0
    with open(path, "rb") as f:
        for ci in make_reader(f).get_summary().chunk_indexes:
            if ci.chunk_start_offset + ci.chunk_length <= cut:
                f.seek(ci.chunk_start_offset + 1 + 8)
                n += sum(isinstance(r, Message) for r in breakup_chunk(Chunk.read(ReadDataStream(f))))
    return n


@pytest.fixture
def truncated(trial_file, tmp_path) -> tuple[Path, int]:
    data = trial_file.read_bytes()
    cut = int(len(data) * 0.6)
    out = tmp_path / "cut.mcap"
    out.write_bytes(data[:cut])
    return out, cut


def test_truncated_file(trial_file, truncated, trial):
    cut_path, cut = truncated
    with open(trial_file, "rb") as f:
        assert len(make_reader(f).get_summary().chunk_indexes) >= 6
    with pytest.raises(R.RecordError, match="truncated"):
        R.read_trial_summary(cut_path)
    with pytest.raises(R.RecordError, match=r"recover=True.*python -m ssr.record recover"):
        R.read_trial(cut_path)
    rec = R.recover_trial(cut_path)
    expected = _complete_chunk_messages(trial_file, cut)
    full = R.read_trial(trial_file)
    assert 0 < expected < full.n_messages
    assert rec.n_messages == expected and not rec.complete and rec.summary is None and "truncated" in rec.error
    assert rec.steps == full.steps[:len(rec.steps)] and rec.decisions == full.decisions[:len(rec.decisions)]
    for s, img in rec.images["/live/color"].items():
        assert np.array_equal(img, trial["steps"][s]["color"])


def test_corrupt_chunk_detected(trial_file, tmp_path):
    data = bytearray(trial_file.read_bytes())
    with open(trial_file, "rb") as f:
        ci = make_reader(f).get_summary().chunk_indexes[2]
    data[ci.chunk_start_offset + ci.chunk_length - 5] ^= 0xFF  # inside the compressed records
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(R.RecordError, match="corrupt"):
        R.read_trial(bad)
    assert 0 < R.read_trial(bad, recover=True).n_messages < R.read_trial(trial_file).n_messages


def test_cli_recover_and_info(trial_file, truncated, capsys):
    cut_path, cut = truncated
    assert R.main(["recover", str(cut_path)]) == 3
    out = cut_path.with_name("cut.recovered.mcap")   # a name the tables never read as a trial
    rec = R.read_trial(out)  # a finished file: no recovery needed
    assert rec.n_messages == _complete_chunk_messages(trial_file, cut) and rec.metadata["trial"] == METADATA["trial"]
    assert R.main(["info", str(trial_file)]) == 0
    assert '"end_reason": "budget"' in capsys.readouterr().out
    assert R.main(["info", str(cut_path)]) == 3
    assert "INCOMPLETE" in capsys.readouterr().out


@pytest.mark.slow
def test_module_cli_runs(trial_file):
    res = run_cli("-m", "ssr.record", "info", trial_file, timeout=60)
    assert res.returncode == 0, res.stderr
    assert "complete; 32 messages" in res.stdout


@pytest.mark.slow
def test_rerun_mcap_check(trial_file, truncated):
    rerun = shutil.which("rerun", path=os.path.dirname(sys.executable))
    if rerun is None:
        pytest.skip("no rerun CLI next to the interpreter")
    try:
        res = subprocess.run([rerun, "mcap", "check", str(trial_file)], capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired) as e:
        pytest.skip(f"rerun CLI unusable here: {e}")
    if "unrecognized subcommand" in res.stderr:
        pytest.skip("this rerun CLI has no `mcap check`")
    assert res.returncode == 0, res.stdout + res.stderr
    for topic in ("/live/color", "/pairs/1/rematch", "/decision", "/summary"):
        assert topic in res.stdout
    bad = subprocess.run([rerun, "mcap", "check", str(truncated[0])], capture_output=True, text=True, timeout=60)
    assert bad.returncode != 0
