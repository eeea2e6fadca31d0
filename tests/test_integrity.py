"""Fingerprints, claims, record validation, the index as a cache, demo checks (no sweeps here)."""
import hashlib
import json
import os
import re
import shutil
import subprocess
import time
from dataclasses import asdict
from pathlib import Path

import pytest

from conftest import REPO, run_cli
from ssr.core.config import TASKS, load_env, load_profile
from ssr.harness import claims, fingerprint as F, runs
from ssr.harness.trial import MAX_TRIALS, trial_path, trial_seed
from ssr.records import RecordError, TrialWriter, check_data_crc, read_trial_metadata, validate_trial
from ssr.records.demos import DEMO_DIR, DemoError, load_demos

# ------------------------------------------------------------------------------- fingerprints


def test_fingerprint_is_sha256_of_canonical_json():
    assert F.fingerprint({"b": [1, 2], "a": {"y": 0.5, "x": "s"}}) == \
        hashlib.sha256(b'{"a":{"x":"s","y":0.5},"b":[1,2]}').hexdigest()


def _inputs(profile=None, **kw):
    profile = profile or load_profile("smoke")
    args = dict(method="ssr_ccd", options={"smooth_sigma_px": 0.0, "cache_dir": "/tmp/c"}, policy_seed=0,
                profile=asdict(profile), env=asdict(load_env("sim")), fold="row", trial=3, trial_seed=101003,
                checkpoints={"spotq-stack": "ab" * 32}, demos={"demo-row-0": "cd" * 32})
    return F.trial_inputs(**{**args, **kw})


def test_fingerprint_covers_what_decides_a_trial_and_nothing_else():
    base = _inputs()
    assert "cache_dir" not in base["method"]["options"] and "trials" not in base["profile"]["eval"]
    same = [_inputs(options={"smooth_sigma_px": 0.0, "cache_dir": None}),
            _inputs(load_profile("smoke", {"eval": {"trials": 50}, "spotq": {"checkpoint_every_s": 9.0}}))]
    assert {F.fingerprint(i) for i in same} == {F.fingerprint(base)}
    differ = [_inputs(load_profile("smoke", {"world": {"friction": 0.7}})),
              _inputs(options={"smooth_sigma_px": 2.0}), _inputs(policy_seed=1), _inputs(trial_seed=101004),
              _inputs(fold="stack"), _inputs(checkpoints={"spotq-stack": "ef" * 32}), _inputs(demos={}),
              _inputs(env=asdict(load_env("shifted")))]
    assert len({F.fingerprint(i) for i in differ} | {F.fingerprint(base)}) == len(differ) + 1


def test_diff_names_the_keys():
    new = _inputs(load_profile("smoke", {"world": {"friction": 0.7}}), options={"smooth_sigma_px": 2.0})
    assert F.diff(_inputs(), new) == "method.options.smooth_sigma_px 0.0 -> 2.0, profile.world.friction 0.5 -> 0.7"
    assert F.diff(_inputs(), _inputs(checkpoints={"spotq-stack": "ef" * 32})) == \
        "checkpoints.spotq-stack abababababab... -> efefefefefef..."
    assert "before fingerprints" in F.diff(None, new)


def test_scene_seeds_never_collide_and_are_bounded():
    p = load_profile("cpu")
    seeds = {trial_seed(p, f, t) for f in TASKS for t in range(MAX_TRIALS)}
    assert len(seeds) == len(TASKS) * MAX_TRIALS
    assert trial_seed(p, "row", 7) == p.eval.seed_base + 1000 + 7  # unchanged for the shipped results
    for bad in (-1, MAX_TRIALS):
        with pytest.raises(ValueError, match="reuse another fold"):
            trial_seed(p, "stack", bad)


def test_trial_path_has_the_policy_seed():
    assert trial_path("O", "oracle", "row", 3) == Path("O/oracle/row/s0/trial_003.mcap")
    assert trial_path("O", "spot_q", "row", 3, "shifted", 2) == Path("O/spot_q/row/s2/shifted/trial_003.mcap")


# ------------------------------------------------------------------------------------- claims


def _dead_pid() -> int:
    proc = subprocess.Popen(["true"])
    proc.wait()
    return proc.pid


def _plant(record: Path, **info) -> Path:
    path = claims.claim_path(record)
    path.parent.mkdir(parents=True, exist_ok=True)
    me = claims._me()
    path.write_text(json.dumps({**me, **info}))
    return path


def test_claim_is_exclusive_until_released(tmp_path):
    rec = tmp_path / "m" / "trial_000.mcap"
    first = claims.try_claim(rec, tmp_path)
    assert first is not None and claims.claim_path(rec).exists()
    assert claims.try_claim(rec, tmp_path) is None          # held by a live process (this one)
    first.release()
    assert not claims.claim_path(rec).exists()
    with claims.try_claim(rec, tmp_path) as again:
        assert json.loads(claims.claim_path(rec).read_text())["token"] == again.info["token"]
    assert not claims.claim_path(rec).exists()


@pytest.mark.parametrize("case", ["dead_pid", "reused_pid", "other_host_silent", "unreadable_old"])
def test_stale_claims_are_taken_over(tmp_path, case):
    rec = tmp_path / "trial_000.mcap"
    if case == "dead_pid":
        path = _plant(rec, pid=_dead_pid())
    elif case == "reused_pid":
        path = _plant(rec, start=-1)                          # this pid, but not this process
    elif case == "other_host_silent":
        path = _plant(rec, host="elsewhere")
        os.utime(path, (time.time() - claims.STALE_S - 5,) * 2)
    else:
        path = claims.claim_path(rec)
        path.write_text("")
        os.utime(path, (time.time() - 120,) * 2)
    got = claims.try_claim(rec, tmp_path)
    assert got is not None and json.loads(path.read_text())["pid"] == os.getpid()
    got.release()


@pytest.mark.parametrize("case", ["other_host_fresh", "unreadable_fresh", "other_user_pid"])
def test_live_claims_are_respected(tmp_path, case):
    rec = tmp_path / "trial_000.mcap"
    if case == "other_host_fresh":
        _plant(rec, host="elsewhere")
    elif case == "unreadable_fresh":
        claims.claim_path(rec).write_text("{")
    else:
        _plant(rec, pid=1, start=claims._start_ticks(1))     # init: alive
    assert claims.try_claim(rec, tmp_path) is None
    assert claims.clear_if_stale(rec, tmp_path) is False


def test_claim_never_follows_a_symlink(tmp_path):
    target = tmp_path / "precious.txt"
    target.write_text("keep me")
    rec = tmp_path / "trial_000.mcap"
    claims.claim_path(rec).symlink_to(target)
    got = claims.try_claim(rec, tmp_path)
    assert got is not None and target.read_text() == "keep me" and not claims.claim_path(rec).is_symlink()
    got.release()


# ----------------------------------------------------------------------------------- records

IDENT = {"method": "oracle", "fold": "row", "env": "sim", "trial": 0, "policy_seed": 0}


def _summary(trial=0, fp="f" * 64, **kw):
    return {"method": "oracle", "fold": "row", "task": "row", "env": "sim", "trial": trial, "seed": 101000 + trial,
            "policy_seed": 0, "success": True, "n_actions": 2, "ideal_actions": 4, "max_progress": 4,
            "progress_seq": [2, 4], "had_reversal": False, "train_steps": 0, "annotated_actions": 0,
            "fingerprint": fp, "path": f"oracle/row/s0/trial_{trial:03d}.mcap", **kw}


def write_record(out: Path, trial=0, fp="f" * 64, chunk_size=1 << 20, **kw) -> Path:
    import numpy as np

    path = trial_path(out, "oracle", "row", trial)
    rng = np.random.default_rng(trial)
    with TrialWriter(path, {"trial": {"trial": trial}, "fingerprint": {"sha256": fp, "inputs": {"x": 1}}},
                     chunk_size=chunk_size) as w:
        for step in range(3):
            w.log_observation(step, rng.integers(0, 256, (16, 16, 3), dtype=np.uint8), rng.random((16, 16)))
        w.log_summary(_summary(trial, fp, **kw))
    return path


def _damage(path: Path, how: str) -> None:
    data = bytearray(path.read_bytes())
    if how == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif how == "byte_flipped":
        data[len(data) // 3] ^= 0x01  # inside an image chunk: the summary alone still reads
        path.write_bytes(bytes(data))
    elif how == "empty":
        path.write_bytes(b"")
    elif how == "symlink":
        other = path.with_name("elsewhere.mcap")
        path.rename(other)
        path.symlink_to(other)


def test_validate_trial_finds_any_flipped_byte(tmp_path):
    path = write_record(tmp_path, chunk_size=600)
    assert validate_trial(path)["trial"] == 0
    clean = path.read_bytes()
    summary_start = int.from_bytes(clean[-8 - 29 + 9:-8 - 29 + 17], "little")
    for offset in range(8, summary_start - 13, 97):  # every region of the data section
        data = bytearray(clean)
        data[offset] ^= 0x10
        path.write_bytes(bytes(data))
        with pytest.raises(RecordError):
            validate_trial(path)
    path.write_bytes(clean)
    check_data_crc(path)
    assert read_trial_metadata(path)["fingerprint"] == {"sha256": "f" * 64, "inputs": {"x": 1}}


@pytest.mark.parametrize("how", ["truncated", "byte_flipped", "empty", "symlink"])
def test_inspect_damaged(tmp_path, how):
    path = write_record(tmp_path)
    _damage(path, how)
    state = runs.inspect(path, IDENT, "f" * 64)
    assert state.kind == "damaged" and state.detail
    dest = runs.quarantine(tmp_path, path, state.detail)
    assert not os.path.lexists(path) and dest.parent == tmp_path / ".damaged" / "oracle" / "row" / "s0"
    assert dest.with_name(dest.name + ".why").read_text().strip() == state.detail
    assert runs.record_files(tmp_path) == [] or how == "symlink"


def test_inspect_classifies(tmp_path):
    path = write_record(tmp_path)
    assert runs.inspect(path, IDENT, "f" * 64).kind == "done"
    assert runs.inspect(path, IDENT, "e" * 64).kind == "changed"
    assert runs.inspect(tmp_path / "none.mcap", IDENT, "f" * 64).kind == "missing"
    other = runs.inspect(path, {**IDENT, "trial": 1}, "f" * 64)   # a record copied from another trial
    assert other.kind == "damaged" and "another trial's (trial=0)" in other.detail


def test_record_files_skip_what_is_not_a_record(tmp_path):
    good = write_record(tmp_path)
    for name in ("trial_000.recovered.mcap", "trial_000.mcap.tmp", "trial_000.mcap.claim", "trial_x.mcap"):
        shutil.copy(good, good.with_name(name))
    (tmp_path / ".damaged" / "a").mkdir(parents=True)
    shutil.copy(good, tmp_path / ".damaged" / "a" / "trial_001.mcap")
    assert runs.record_files(tmp_path) == [good]
    from analysis.loading import load_runs_dir

    assert [r["path"] for r in load_runs_dir(tmp_path)] == ["oracle/row/s0/trial_000.mcap"]


def _index(out):
    return [json.loads(line) for line in (out / "index.jsonl").read_text().splitlines() if line.strip()]


def test_index_is_a_cache_of_the_records(tmp_path):
    paths = [write_record(tmp_path, t) for t in range(3)]
    assert runs.sync_index(tmp_path) == "3 record(s) without a row, 0 row(s) without a record"
    assert [r["trial"] for r in _index(tmp_path)] == [0, 1, 2] and runs.sync_index(tmp_path) is None
    row = runs.row_of(_summary(1, success=False), "oracle/row/s0/trial_001.mcap")
    runs.upsert_row(tmp_path, row)                      # replaces trial 1's row, never adds a second
    assert len(_index(tmp_path)) == 3 and [r["success"] for r in _index(tmp_path)] == [True, True, False]
    assert runs.sync_index(tmp_path, {"oracle/row/s0/trial_001.mcap": _summary(1)}) == \
        "rows that differ from their records"
    with open(tmp_path / "index.jsonl", "a") as f:      # a duplicate, an orphan and garbage
        f.write(json.dumps(_index(tmp_path)[0]) + "\n")
    assert runs.sync_index(tmp_path) == "rows for the same record twice"
    paths[2].unlink()
    assert "1 row(s) without a record" in runs.sync_index(tmp_path)
    with open(tmp_path / "index.jsonl", "a") as f:
        f.write("{not json\n")
    assert runs.sync_index(tmp_path) == "1 unreadable line(s)"
    assert [r["trial"] for r in _index(tmp_path)] == [0, 1]


def test_writer_refuses_a_symlinked_tmp(tmp_path):
    target = tmp_path / "victim.txt"
    target.write_text("precious")
    path = tmp_path / "trial_000.mcap"
    path.with_name("trial_000.mcap.tmp").symlink_to(target)
    with pytest.raises(RecordError, match="is a symlink"):
        with TrialWriter(path, {"trial": {}}):
            pass
    assert target.read_text() == "precious" and not path.exists()


# -------------------------------------------------------------------------------------- demos


@pytest.fixture
def demo_root(tmp_path):
    root = tmp_path / "demos"
    shutil.copytree(DEMO_DIR / "smoke", root / "smoke")
    return root


def test_shipped_demos_have_matching_sidecars():
    """demos/<profile>/<task>/, or demos/<profile>-v<k>/<task>/ for a profile's older kept set (cpu-v2)."""
    for path in sorted(DEMO_DIR.glob("*/*/demo_*.mcap")):
        side = json.loads(path.with_suffix(".json").read_text())
        profile = re.sub(r"-v\d+$", "", path.parent.parent.name)
        assert side["task"] == path.parent.name and side["profile"] == profile
        assert side["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    demos = load_demos("row", "smoke", 2)
    assert all(d.sha256 and len(d.sha256) == 64 for d in demos)


def test_wrong_task_demo_is_refused(demo_root):
    stack = demo_root / "smoke" / "stack"
    shutil.copy(demo_root / "smoke" / "row" / "demo_0.mcap", stack / "demo_0.mcap")   # the file only
    with pytest.raises(DemoError) as e:
        load_demos("stack", "smoke", 2, root=demo_root)
    msg = str(e.value)
    assert "\n" not in msg and str(stack / "demo_0.mcap") in msg and "corrupt or was replaced" in msg
    assert msg.endswith("make it again with: python -m ssr.demos task=stack n=2 profile=smoke")
    shutil.copy(demo_root / "smoke" / "row" / "demo_0.json", stack / "demo_0.json")   # and its sidecar
    with pytest.raises(DemoError, match=r"is a demo of 'row' .*, not of 'stack'; make it again with: "
                                        r"python -m ssr.demos task=stack"):
        load_demos("stack", "smoke", 2, root=demo_root)


def test_corrupt_or_unsidecarred_demo_is_one_line(demo_root):
    path = demo_root / "smoke" / "row" / "demo_1.mcap"
    path.write_bytes(path.read_bytes()[:-100])
    side = path.with_suffix(".json")
    side.write_text(json.dumps({**json.loads(side.read_text()),
                                "sha256": hashlib.sha256(path.read_bytes()).hexdigest()}))
    with pytest.raises(DemoError, match=r"demo_1.mcap is unreadable \(.*\); make it again with") as e:
        load_demos("row", "smoke", 2, root=demo_root)
    assert "\n" not in str(e.value) and e.value.__cause__ is None and e.value.__suppress_context__
    side.unlink()
    with pytest.raises(DemoError, match="has no sidecar demo_1.json"):
        load_demos("row", "smoke", 2, root=demo_root)


@pytest.mark.parametrize("args,want", [
    (["task=nope"], "error: unknown task 'nope'; valid: stack, row, unstack, vertical_square, all"),
    (["profile=laptop"], "error: unknown profile 'laptop'; valid: cpu, grid48, grid64r16, grid96, paper, smoke"),
    (["n=two"], "error: n='two' is not an integer"),
    (["tsk=row"], "error: unknown option(s) ['tsk']; valid: task=, n=, profile=, seed=, out=, demo_noise_mm=, "
                  "demo_noise_deg=, set=, redo=")])
def test_demos_cli_bad_input_is_one_line(args, want):
    from ssr.demos import main

    with pytest.raises(SystemExit) as e:   # a str SystemExit: Python prints it on stderr, exit status 1
        main(args)
    assert str(e.value.code) == want


# --------------------------------------------------------------------------------- record CLI


def test_record_cli_bad_paths_are_one_line(tmp_path, capsys):
    from ssr.records import main

    (tmp_path / "notes.txt").write_text("hello")
    for arg, want in ((tmp_path / "none.mcap", "no such file"), (tmp_path, "is a folder"),
                      (tmp_path / "notes.txt", "is not an MCAP file")):
        for cmd in ("info", "recover"):
            assert main([cmd, str(arg)]) == 2
            err = capsys.readouterr().err
            assert want in err and err.startswith("error: ") and len(err.splitlines()) == 1, err


def test_recovered_copy_is_never_read_by_the_tables(tmp_path, capsys):
    from ssr.records import main

    path = write_record(tmp_path)
    assert main(["recover", str(path)]) == 0
    copy = path.with_name("trial_000.recovered.mcap")
    assert copy.exists() and validate_trial(copy)["trial"] == 0
    from analysis.loading import load_trials

    assert len(load_trials([tmp_path])) == 1
    assert main(["recover", str(path), "--out", str(path)]) == 2


def test_entry_points_resolve():
    import ast
    import importlib.util
    import tomllib

    scripts = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["scripts"]
    assert set(scripts) == {"ssr-sweep", "ssr-tables", "ssr-view", "ssr-pretrain"}
    for target in scripts.values():   # each names a top-level function of a module of this checkout
        module, func = target.split(":")
        origin = Path(importlib.util.find_spec(module).origin)
        assert origin.is_relative_to(REPO), origin
        tree = ast.parse(origin.read_text())
        defined = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)} | {
            e.id for n in tree.body if isinstance(n, ast.Assign) for t in n.targets
            for e in (t.elts if isinstance(t, ast.Tuple) else [t]) if isinstance(e, ast.Name)}  # main, cli = ...
        assert func in defined, target


@pytest.mark.slow
def test_tab_completion_lists_the_choices():
    env = {**os.environ, "COMP_LINE": "ssr-sweep fold=", "COMP_POINT": "15"}
    proc = run_cli("-m", "ssr.sweep", "-sc", "query=bash", timeout=120, env=env)
    assert set(proc.stdout.split()) == {f"fold={f}" for f in (*TASKS, "all")}, proc.stderr


def test_ctrl_c_is_held_back_until_pybullet_has_connected():
    import signal

    from ssr.harness.quiet import sigint_deferred

    # Python's own Ctrl-C handler whatever this process inherited: pytest started in the background
    # by a non-interactive shell (`make test &`) has SIGINT ignored, and sigint_deferred keeps an
    # ignored SIGINT ignored.
    inherited = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        reached_end = False
        with pytest.raises(KeyboardInterrupt):
            with sigint_deferred():
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.05)       # a Python handler would have raised here
                reached_end = True
        assert reached_end and signal.getsignal(signal.SIGINT) is signal.default_int_handler
    finally:
        signal.signal(signal.SIGINT, inherited)


# ------------------------------------------------------------------- the folder's own files (issue 23)
@pytest.mark.parametrize("name", ["index.jsonl", ".lock", ".damaged"])
def test_a_planted_symlink_in_out_is_refused_in_one_line(tmp_path, name):
    from ssr.harness import runs
    from ssr.harness.sweeper import JobFailed

    outside = tmp_path / "outside"
    outside.mkdir()
    out = tmp_path / "out"
    rec = write_record(out)
    (out / name).symlink_to(outside / ("x" if name != ".damaged" else ""))
    with pytest.raises(JobFailed, match="symlink"):
        if name == ".damaged":
            runs.quarantine(out, rec, "test")
        else:
            runs.upsert_row(out, runs.row_of(_summary(), "oracle/row/s0/trial_000.mcap"))
    assert list(outside.iterdir()) == [] and rec.exists()


def test_a_dead_writer_s_index_temporary_is_cleaned(tmp_path):
    from ssr.harness import runs

    out = tmp_path / "out"
    write_record(out)
    dead = out / ".index.jsonl.999999999.tmp"
    dead.write_text("half")
    mine = out / f".index.jsonl.{os.getpid()}.abcd1234.tmp"
    mine.write_text("in flight")
    assert runs.sync_index(out) is not None
    assert not dead.exists() and mine.exists() and (out / "index.jsonl").exists()
