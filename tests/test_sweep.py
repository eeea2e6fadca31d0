"""Trial runner and sweep: valid records, fingerprinted resume, damage repair, concurrency, kills,
one-line errors, Hydra sweep syntax, launchers, determinism across thread counts."""
import json
import os
import random
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
import types
from pathlib import Path

import pytest
import torch

from conftest import REPO, compose, run_cli
from ssr.core.config import load_env, load_profile
from ssr.harness.runs import record_files
from ssr.harness.trial import run_trial, trial_path, trial_seed
from ssr.methods import build_method
from ssr.records import read_trial, read_trial_summary

SMOKE = ("profile=smoke", "progress_bar=false")


def sweep(*args, check=True, timeout=600):
    return run_cli("-m", "ssr.sweep", *args, check=check, timeout=timeout)


def index_rows(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "index.jsonl").read_text().splitlines() if line.strip()]


def errors(proc) -> list[str]:
    """stderr lines (of a CompletedProcess or a str) that are not Hydra's launch log."""
    text = proc if isinstance(proc, str) else proc.stderr
    return [line for line in text.splitlines() if line.strip() and "][HYDRA]" not in line]


@pytest.mark.slow
def test_smoke_sweep_writes_valid_records_and_resumes(tmp_path):
    out = tmp_path / "runs"
    proc = sweep("method=oracle,random", "fold=row,unstack", "trials=2", *SMOKE, f"out={out}")
    files = sorted(out.glob("*/*/s0/trial_*.mcap"))
    assert len(files) == 8
    rec = read_trial(files[0])
    assert rec.complete and rec.summary is not None and rec.steps and len(rec.steps) == rec.summary["n_actions"]
    assert rec.metadata["trial"]["seed"] == rec.summary["seed"]
    assert rec.metadata["provenance"]["git_commit"] and rec.metadata["provenance"]["torch_threads"] == 1
    env = rec.metadata["provenance"]["environment"]          # the noise floor's environment fields
    assert env["cpu"]["model"] and env["cpu"]["flags"] and env["threads"]["torch"] == 1
    assert env["torch_cpu_capability"] and rec.metadata["provenance"]["packages"]["pybullet"]
    fp = rec.metadata["fingerprint"]
    assert rec.summary["fingerprint"] == fp["sha256"] and fp["inputs"]["trial_seed"] == rec.summary["seed"]
    assert len(rec.images["/live/color"]) == rec.summary["n_actions"] + 1
    rows = index_rows(out)
    assert len(rows) == 8 and {r["method"] for r in rows} == {"oracle", "random"}
    assert {r["policy_seed"] for r in rows} == {0} and all(r["path"].count("/s0/") == 1 for r in rows)
    seeds = {}
    for r in rows:  # the same fold and trial index gives the same scene for every method
        seeds.setdefault((r["fold"], r["trial"]), set()).add(r["seed"])
    assert all(len(s) == 1 for s in seeds.values())
    # the closing table, and no pybullet banner / argv[0]= lines between the progress lines
    table = proc.stdout[proc.stdout.index("successes / complete trials"):].splitlines()
    # (the cells' counts are not checked: on smoke's 32 px grid the oracle need not finish a row
    # scene that starts at progress 2 or 3 within 8 actions; docs/original_protocol.md §2)
    cell = r"[0-2]/2 \[[01]\.\d\d, [01]\.\d\d\]"
    assert table[1].split() == ["method", "row", "unstack"]
    assert re.fullmatch(f"oracle +{cell} +{cell}", table[3].rstrip())
    closing = rf"8 trial\(s\) run in 4 job\(s\), \d+ s of job time\. Next: python analysis/tables.py {out} .*"
    assert re.fullmatch(closing, table[-1])
    assert "argv[0]" not in proc.stdout + proc.stderr and "pybullet build time" not in proc.stdout + proc.stderr

    # a killed sweep: one trial's file never got its final name; the index lacks it
    victim = trial_path(out, "oracle", "row", 1)
    victim.rename(victim.with_name(victim.name + ".tmp"))
    proc = sweep("method=oracle,random", "fold=row,unstack", "trials=3", *SMOKE, f"out={out}")
    keys = [(r["method"], r["fold"], r["trial"]) for r in index_rows(out)]
    assert len(keys) == len(set(keys)) == 12                  # 8 + the redone one + 3 new trials 2, no duplicates
    assert ("oracle", "row", 1) in keys and victim.exists() and not list(out.rglob("*.tmp"))
    assert "nothing to do" not in proc.stderr
    proc = sweep("method=oracle", "fold=row", "trials=3", *SMOKE, f"out={out}")
    assert "oracle/row/s0: all 3 trials complete" in proc.stderr


@pytest.mark.slow
def test_fingerprint_mismatch_stops_and_overwrite_changed_redoes(tmp_path):
    out = tmp_path / "runs"
    base = ("method=oracle", "fold=stack", "trials=2", *SMOKE, f"out={out}")
    sweep(*base)
    before = {r["path"]: r["fingerprint"] for r in index_rows(out)}
    proc = sweep(*base, "profile.world.friction=0.7", "method.options={}", check=False)
    assert proc.returncode == 1 and errors(proc) == [
        f"error: oracle/stack/s0: 2 of 2 trials in {out}/oracle/stack/s0 were made with other inputs "
        "(oracle/stack/s0/trial_000.mcap: profile.world.friction 0.5 -> 0.7); use a new out= to keep both, "
        "or overwrite=changed to redo them"]
    assert {r["path"]: r["fingerprint"] for r in index_rows(out)} == before   # nothing touched
    sweep(*base, "profile.world.friction=0.7", "overwrite=changed")
    rows = index_rows(out)
    assert len(rows) == 2 and not set(r["fingerprint"] for r in rows) & set(before.values())
    assert read_trial(trial_path(out, "oracle", "stack", 0)).metadata["config"]["profile"]["world"]["friction"] == 0.7
    assert "nothing to do" in sweep(*base, "profile.world.friction=0.7").stderr
    proc = sweep(*base, "profile.world.friction=0.7", "threads=2", "trials=1", "profile.eval.trials=7")
    assert "nothing to do" in proc.stderr                          # threads and trial counts are not in it


@pytest.mark.slow
def test_resume_repairs_damage_and_a_kill_between_rename_and_index(tmp_path):
    from ssr.harness.claims import claim_path

    out = tmp_path / "runs"
    base = ("method=random", "fold=row", "trials=5", *SMOKE, f"out={out}")
    sweep(*base)
    good = {r["trial"]: r for r in index_rows(out)}
    paths = [trial_path(out, "random", "row", t) for t in range(5)]
    data = paths[0].read_bytes()
    paths[0].write_bytes(data[: len(data) // 2])                                 # truncated
    data = bytearray(paths[1].read_bytes())
    data[len(data) // 3] ^= 0x04                                                 # one byte flipped
    paths[1].write_bytes(bytes(data))
    paths[2].write_bytes(b"")                                                    # empty
    # trial 3: killed after the rename, before its index line (its claim left behind by a dead pid)
    dead = subprocess.Popen(["true"])
    dead.wait()
    claim_path(paths[3]).write_text(json.dumps({"pid": dead.pid, "host": socket.gethostname(),
                                                "boot_id": Path("/proc/sys/kernel/random/boot_id").read_text().strip(),
                                                "start": 1, "token": "x", "time": 0}))
    (out / "index.jsonl").write_text("".join(json.dumps(r) + "\n" for r in index_rows(out) if r["trial"] != 3))
    proc = sweep(*base)
    rows = index_rows(out)
    assert sorted(r["trial"] for r in rows) == [0, 1, 2, 3, 4]                  # one row per trial, none missing
    for t in range(5):
        assert {k: v for k, v in rows[[r["trial"] for r in rows].index(t)].items() if k != "wall_s"} == \
            {k: v for k, v in good[t].items() if k != "wall_s"}                 # redone identically
    damaged = sorted(p.name.split(".")[0] for p in (out / ".damaged").rglob("*.mcap.*") if not p.name.endswith(".why"))
    assert damaged == ["trial_000", "trial_001", "trial_002"]
    for t, why in ((0, "(no closing magic)"), (1, "CRC"), (2, "(empty)")):   # a flip fails a chunk or the data CRC
        line = next(x for x in errors(proc) if f"random/row/s0/trial_{t:03d}.mcap was damaged (" in x)
        assert why in line and line.endswith("redoing it")
    assert "rewrote" in proc.stderr and not claim_path(paths[3]).exists()
    from analysis.loading import load_trials

    assert len(load_trials([out])) == 5


@pytest.mark.slow
def test_two_concurrent_sweeps_split_the_work(tmp_path):
    out = tmp_path / "runs"
    args = [sys.executable, "-m", "ssr.sweep", "method=random", "fold=row", "trials=8", *SMOKE, f"out={out}"]
    procs = [subprocess.Popen(args, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    results = [p.communicate(timeout=600) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], results
    rows = index_rows(out)
    assert sorted(r["trial"] for r in rows) == list(range(8))                     # exactly one row per trial
    assert len(record_files(out)) == 8 and not list(out.rglob("*.tmp")) and not list(out.rglob("*.claim"))


@pytest.mark.slow
def test_concurrent_sweeps_with_other_inputs_never_mix_one_cell(tmp_path):
    """Issue 23 K3: friction 0.5 and 0.7 started together into one out= both exited 0 and the cell
    held trials of both. Now the cell's .inputs.json names one config: the other sweep stops."""
    out = tmp_path / "runs"
    base = [sys.executable, "-m", "ssr.sweep", "method=random", "fold=row", "trials=6", *SMOKE, f"out={out}",
            "progress_bar=false"]
    procs = [subprocess.Popen(base + [f"profile.world.friction={f}"], cwd=REPO, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for f in (0.5, 0.7)]
    results = [p.communicate(timeout=600) for p in procs]
    codes = sorted(p.returncode for p in procs)
    assert codes == [0, 1], results
    loser = results[[p.returncode for p in procs].index(1)][1]
    assert "other inputs" in loser and "Traceback" not in loser
    rows = index_rows(out)
    assert len({r["config"] for r in rows}) == 1 and sorted(r["trial"] for r in rows) == list(range(6))
    marker = json.loads((out / "random" / "row" / "s0" / ".inputs.json").read_text())
    assert marker["config"] == rows[0]["config"]


def _children(pid: int) -> set[int]:
    out = set()
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out |= {int(c) for c in (task / "children").read_text().split()}
        except OSError:
            pass
    return out


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


@pytest.mark.slow
def test_killing_a_joblib_sweep_leaves_no_workers(tmp_path):
    """Issue 23: kill -9 of the joblib parent left its workers running for good."""
    import signal
    import time

    out = tmp_path / "runs"
    proc = subprocess.Popen([sys.executable, "-m", "ssr.sweep", "method=random", "fold=row,stack", "trials=200",
                             *SMOKE, f"out={out}", "progress_bar=false", "hydra/launcher=joblib",
                             "hydra.launcher.n_jobs=2"], cwd=REPO, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    workers: set[int] = set()
    deadline = time.time() + 120
    while time.time() < deadline and not list(out.rglob("trial_*.mcap")):   # the workers are running jobs
        time.sleep(0.5)
    workers = {c for c in _children(proc.pid) if _alive(c)}
    assert workers, "no worker processes seen"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    deadline = time.time() + 20
    while time.time() < deadline and any(_alive(w) for w in workers):
        time.sleep(0.5)
    left = [w for w in workers if _alive(w)]
    for w in left:
        os.kill(w, signal.SIGKILL)
    assert not left, f"workers {left} outlived their parent"


@pytest.mark.slow
def test_an_interrupted_overwrite_changed_is_flagged_and_stops_a_plain_resume(tmp_path):
    """Issue 23 CF5: overwrite=changed killed part-way left half the cell at each config, and the
    tables reported all of it without a warning. (The kill is played by a range that ends early.)"""
    out = tmp_path / "runs"
    base = ("method=random", "fold=row", *SMOKE, f"out={out}")
    sweep(*base, "trials=4")
    sweep(*base, "trials=2", "profile.world.friction=0.7", "overwrite=changed")    # 2 of 4 redone
    rows = index_rows(out)
    assert len(rows) == 4 and len({r["config"] for r in rows}) == 2
    tables = run_cli("analysis/tables.py", out, "--format", "json")
    assert tables.returncode == 0 and "1 cell(s) hold trials made with different inputs" in tables.stderr
    proc = sweep(*base, "trials=4", "profile.world.friction=0.7", check=False)      # the resume, without overwrite
    assert proc.returncode == 1 and "2 of 4 trials" in proc.stderr and "made with other inputs" in proc.stderr


@pytest.mark.slow
def test_symlinked_tmp_is_refused(tmp_path):
    out = tmp_path / "runs"
    target = tmp_path / "precious.txt"
    target.write_text("keep")
    tmp = trial_path(out, "oracle", "row", 0)
    tmp = tmp.with_name(tmp.name + ".tmp")
    tmp.parent.mkdir(parents=True)
    tmp.symlink_to(target)
    proc = sweep("method=oracle", "fold=row", "trials=1", *SMOKE, f"out={out}", check=False)
    assert proc.returncode == 1 and target.read_text() == "keep"
    assert errors(proc) == [f"error: oracle/row/s0: {tmp} is a symlink (to {target}); refusing to write a record "
                            "through it: remove it and resume"]


@pytest.mark.slow
@pytest.mark.parametrize("args,want", [
    (["out={file}"], "error: out={file} is a file, not a folder; give a folder for the records"),
    (["profile.world.heightmap_px=12"], "error: profile.world.heightmap_px=12: must be a multiple of 8 and >= 16"),
    (["+foo=1"], "error: unknown key(s) foo; see `python -m ssr.sweep --help` for the keys"),
    (["+method.options.masks=false"], "error: method.options.masks: oracle has no such option; it takes none"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, args, want):
    file = tmp_path / "afile"
    file.write_text("")
    args = [a.format(file=file) for a in args]
    proc = sweep("method=oracle", "fold=row", "trials=1", f"out={tmp_path / 'runs'}", *SMOKE, *args, check=False)
    assert proc.returncode == 2 and proc.stderr.strip() == want.format(file=file), proc.stderr


@pytest.mark.parametrize("override,want", [
    ("first_trial=-5", "first_trial=-5: trial indices start at 0"),
    ("threads=-3", "threads=-3: give 1 or more torch threads per job, or 0 for auto"),
    ("trials=100000000", "first_trial + trials = 100000000 > 1000: trial indices are 0..999"),
    ("first_trial=999", "first_trial + trials = 1001 > 1000"),
    ("trials=0", "trials=0: need at least 1"),
    ("policy_seed=-1", "policy_seed=-1: training seeds are >= 0"),
    ("overwrite=all", "overwrite='all': the only value is overwrite=changed"),
    ("video=first3", "video='first3': expected video=first:N (N >= 1, e.g. first:3) or video=all"),
    ("video=first:2", "video=first:2 needs ssr.viz.video.no_such_writer, which this checkout's ssr.viz.video lacks"),
    ("view=window", "view='window': the only view is view=live"),
    ("profile.eval.val_seed_base=101000", "profile.eval.seed_base=100000 and profile.eval.val_seed_base=101000 are "
                                          "closer than 4000"),
    ("out=/proc/self/nope", "out=/proc/self/nope cannot be written"),
])
def test_bad_values_are_named(tmp_path, monkeypatch, override, want):
    from ssr.harness import hooks
    from ssr.sweep import BadInput, resolve

    monkeypatch.setattr(hooks, "VIDEO_HOOK", ("ssr.viz.video", "write_trial_video") if "first:2" not in override
                        else ("ssr.viz.video", "no_such_writer"))
    with pytest.raises(BadInput) as e:
        resolve(compose("sweep", "method=oracle", "fold=row", "profile=smoke", f"out={tmp_path}", "trials=2", override))
    assert want in str(e.value) and "\n" not in str(e.value)


def test_video_and_live_view_hooks(tmp_path, monkeypatch):
    """video=first:N writes trial_NNN.mp4 beside the first N records (and, on a resume, for complete
    trials that lack one); view=live hands every finished record to ssr.viz.rerun.stream_trial."""
    import ssr.viz.rerun
    from ssr.sweep import run_job

    streamed = []
    monkeypatch.setattr(ssr.viz.rerun, "stream_trial", streamed.append, raising=False)
    out = tmp_path / "runs"
    base = ("method=oracle", "fold=row", "profile=smoke", "progress_bar=false", f"out={out}", "trials=2")
    got = run_job(compose("sweep", *base, "video=first:1", "view=live"))
    assert got["ran"] == 2 and streamed == [trial_path(out, "oracle", "row", t) for t in (0, 1)]
    mp4 = [trial_path(out, "oracle", "row", t).with_suffix(".mp4") for t in (0, 1)]
    assert mp4[0].stat().st_size > 1000 and not mp4[1].exists()
    assert run_job(compose("sweep", *base, "video=first:2"))["ran"] == 0 and mp4[1].stat().st_size > 1000
    assert len(record_files(out)) == 2                               # the mp4s are not records


def test_unknown_names_list_the_valid_ones(capsys):
    from ssr.harness.sweeper import check_command_line
    from ssr.sweep import APP

    for argv, want in ((["method=ssr_cc", "fold=all"], "unknown method 'ssr_cc'; valid: ssr_ccd, ssr_l2cd"),
                       (["method=oracle", "fold=stacks"], "valid: stack, row, unstack, vertical_square, all"),
                       (["profile=laptop"],
                        "unknown profile 'laptop'; valid: cpu, grid48, grid64r16, grid96, paper, smoke"),
                       (["fold=glob(x*)"], "fold=glob(x*) matches no fold"),
                       (["--cfg", "job", "method=oracle,nope"], "unknown method 'nope'"),
                       (["fold=range(2)"], "not a range"),
                       (["profile.world.frction=0.7"],
                        "Could not override 'profile.world.frction': Key 'frction' not in 'WorldCfg'; "
                        "see `python -m ssr.sweep --help`")):
        with pytest.raises(SystemExit) as e:
            check_command_line(argv, APP)
        err = capsys.readouterr().err
        assert e.value.code == 2 and want in err and len(err.splitlines()) == 1, err
    check_command_line(["method=all", "fold=glob(*)", "env=choice(sim,shifted)", "policy_seed=0,1"], APP)


@pytest.mark.slow
def test_hydra_syntax_expands_to_jobs():
    from hydra.core.override_parser.overrides_parser import OverridesParser

    from ssr.harness.sweeper import group_values

    parse = OverridesParser.create().parse_override
    assert group_values(parse("fold=all")) == ["stack", "row", "unstack", "vertical_square"]
    assert group_values(parse("method=all"))[:2] == ["ssr_ccd", "ssr_l2cd"]
    assert group_values(parse("fold=row,all,row")) == ["row", "stack", "unstack", "vertical_square"]
    assert group_values(parse("fold=choice(unstack,row)")) == ["unstack", "row"]
    assert group_values(parse("fold=glob(*stack)")) == ["stack", "unstack"]
    cfg = compose("sweep", "fold=all", "method=all")
    assert cfg.fold == "all" and cfg.method.name == "all"   # --cfg job shows it unexpanded
    proc = run_cli("-m", "ssr.sweep", "--cfg", "job", "fold=all", "method=oracle", timeout=300)
    assert proc.returncode == 0 and "fold: all" in proc.stdout and "name: oracle" in proc.stdout, proc.stderr


def test_methods_without_learned_parts_run_once_over_policy_seeds(capsys):
    from ssr.harness.sweeper import job_list
    from ssr.sweep import APP

    jobs = [j for b in job_list(["method=oracle,spot_q", "fold=row", "policy_seed=0,1,2"], APP) for j in b]
    seeds = {m: sorted(j[-1] if m == "oracle" else j for j in jobs if f"method={m}" in j) for m in ("oracle", "spot_q")}
    assert [j for j in jobs if "method=oracle" in j] == [["method=oracle", "fold=row", "policy_seed=0"]]
    assert len(seeds["spot_q"]) == 3 and {j[-1] for j in seeds["spot_q"]} == {"policy_seed=0", "policy_seed=1",
                                                                               "policy_seed=2"}
    assert "oracle has no learned parts" in capsys.readouterr().err
    # A plain seed-0 sweep is unchanged and says nothing.
    assert job_list(["method=random", "fold=row"], APP) == [[["method=random", "fold=row"]]]
    assert capsys.readouterr().err == ""


def test_job_threads_follow_slurm_or_affinity(monkeypatch):
    from ssr.harness import jobs as S

    monkeypatch.delenv("SLURM_CPUS_PER_TASK", raising=False)
    cpus = len(os.sched_getaffinity(0))
    assert S.job_threads(3) == 3
    monkeypatch.setattr(S, "_launcher_cfg", lambda: {})
    assert S.job_threads(0) == cpus
    monkeypatch.setattr(S, "_launcher_cfg", lambda: {"n_jobs": 2})
    assert S.job_threads(0) == max(1, cpus // 2)
    monkeypatch.setattr(S, "_launcher_cfg", lambda: {"cpus_per_task": 1})
    assert S.job_threads(0) == 1
    monkeypatch.setenv("SLURM_CPUS_PER_TASK", "6")
    assert S.job_threads(0) == 6 and S.job_threads(1) == 1


@pytest.mark.slow
def test_one_failing_job_does_not_stop_the_others(tmp_path):
    out = tmp_path / "runs"
    proc = sweep("method=spot_q,oracle", "fold=stack", "policy_seed=1", "trials=1", *SMOKE, f"out={out}", check=False)
    assert proc.returncode == 1
    # oracle has no learned parts: it runs once, at policy_seed 0, and says so.
    assert read_trial_summary(trial_path(out, "oracle", "stack", 0, policy_seed=0))["policy_seed"] == 0
    assert "oracle    1/1 [0.21, 1.00]" in proc.stdout
    lines = errors(proc)
    assert lines[0].startswith("note: oracle has no learned parts")
    assert lines[1] == "1 of 2 jobs failed (the others ran to the end):"
    assert lines[2].startswith("  spot_q/stack/s1: checkpoint ") and "spotq-stack-s1.pt not found" in lines[2]
    assert lines[2].endswith("python -m ssr.pretrain task=stack profile=smoke seed=1") and len(lines) == 3


@pytest.mark.slow
def test_policy_seeds_sweep_into_their_own_folders(tmp_path):
    """spot_q on row has smoke checkpoints for seeds 0 and 1 (checkpoints/smoke/spotq-row-s{0,1}.pt);
    oracle has no learned parts and runs once."""
    from analysis import tables
    from analysis.loading import load_trials

    out = tmp_path / "runs"
    proc = sweep("method=choice(spot_q,oracle)", "fold=glob(r*)", "policy_seed=0,1", "trials=2", *SMOKE, f"out={out}")
    assert sorted(p.relative_to(out).as_posix() for p in record_files(out)) == [
        f"{m}/row/s{k}/trial_00{t}.mcap" for m, k in (("oracle", 0), ("spot_q", 0), ("spot_q", 1)) for t in (0, 1)]
    df = load_trials([out])
    assert len(df) == 6 and set(df["policy_seed"]) == {0, 1}
    assert df.groupby("trial")["seed"].nunique().eq(1).all()                # seeds never change the scene
    assert "spot_q s0" in proc.stdout and "spot_q s1" in proc.stdout
    t2 = tables.build_table2(df).set_index("method")
    assert t2.loc["spot_q", "seeds"] == 2 and t2.loc["oracle", "seeds"] == 1
    assert set(t2.loc["spot_q", "seed_values"]) == {"0", "1"}


@pytest.mark.slow
def test_ctrl_c_is_one_line_saying_how_to_resume(tmp_path):
    out = tmp_path / "runs"
    args = ["method=random", "fold=row", "trials=400", *SMOKE, f"out={out}"]
    # SIGINT back to its default in the child: a test run started in the background by a
    # non-interactive shell inherits SIGINT ignored, and Python keeps an ignored SIGINT ignored.
    proc = subprocess.Popen([sys.executable, "-m", "ssr.sweep", *args], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 300
    while len(record_files(out)) < 2 and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130 and "Traceback" not in err, err
    last = errors(err)
    assert len(last) == 1 and last[0].startswith("interrupted: ") and f"are kept in {out}" in last[0]
    n = int(last[0].split()[1])
    assert n == len(record_files(out)) >= 2
    assert last[0].endswith("resume with: python -m ssr.sweep " + " ".join(args))
    assert not list(out.rglob("*.claim"))                                    # its claim was released


@pytest.mark.slow
def test_kill_at_random_points_then_resume_equals_an_uninterrupted_run(tmp_path):
    """At least 10 kill -9 at random moments (start-up, mid-trial, around the rename and the index
    write), then a resume: the tables equal those of a run that was never killed."""
    from analysis.loading import load_trials
    from analysis.tables import build_all

    args = ["method=oracle,random", "fold=stack", "trials=8", *SMOKE]
    sweep(*args, f"out={tmp_path / 'ref'}")
    out, rng, kills = tmp_path / "killed", random.Random(20261215), 0
    cmd = [sys.executable, "-m", "ssr.sweep", *args, f"out={out}"]
    for _ in range(40):
        if kills >= 10:
            break
        have = len(record_files(out)) if out.exists() else 0
        proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                start_new_session=True)
        if kills % 3 == 0:                       # during start-up, the policy build or the first trial
            time.sleep(rng.uniform(0.2, 3.0))
        else:                                    # once this run has finished a trial: anywhere after it
            deadline = time.time() + 120
            while len(record_files(out) if out.exists() else []) <= have and time.time() < deadline \
                    and proc.poll() is None:
                time.sleep(0.01)
            time.sleep(rng.uniform(0.0, 0.5))
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            kills += 1
        proc.wait()
        if proc.returncode == 0 and len(record_files(out)) == 16:
            shutil.rmtree(out)                   # finished before a kill: start again so kills keep landing
    assert kills >= 10
    sweep(*args, f"out={out}")
    drop = ["wall_s", "source"]
    ref, got = (load_trials([d]).drop(columns=drop).sort_values(["method", "trial"]).reset_index(drop=True)
                for d in (tmp_path / "ref", out))
    assert ref.to_json() == got.to_json() and len(ref) == 16
    assert sorted(r["path"] for r in index_rows(out)) == sorted(r["path"] for r in index_rows(tmp_path / "ref"))
    a, b = build_all(ref), build_all(got)
    assert all(a[k].to_json() == b[k].to_json() for k in a)


@pytest.mark.slow
def test_submitit_local_launcher(tmp_path):
    out = tmp_path / "runs"
    sweep("method=oracle", "fold=stack", "trials=1", *SMOKE, f"out={out}", "hydra/launcher=submitit_local",
          "hydra.launcher.timeout_min=5")
    assert read_trial_summary(trial_path(out, "oracle", "stack", 0))["success"] in (True, False)


@pytest.mark.slow
def test_joblib_launcher_uses_the_same_threads_as_a_plain_run(tmp_path):
    out = tmp_path / "runs"
    sweep("method=random", "fold=stack,row", "trials=1", *SMOKE, f"out={out}", "hydra/launcher=joblib",
          "hydra.launcher.n_jobs=2")
    assert len(index_rows(out)) == 2
    for path in record_files(out):
        assert read_trial(path, images=False).metadata["provenance"]["torch_threads"] == 1


@pytest.mark.parametrize("method", ["oracle", "random"])
def test_trial_is_deterministic(tmp_path, method):
    profile, env = load_profile("smoke"), load_env("sim")
    rows, actions = [], []
    for k in range(2):
        policy = build_method(method, "vertical_square", profile, env)
        path = tmp_path / f"{k}.mcap"
        rows.append(run_trial(method, policy, "vertical_square", 3, profile, env, path))
        actions.append([s["action"] for s in read_trial(path).steps])
    assert rows[0]["seed"] == trial_seed(profile, "vertical_square", 3)
    assert rows[0]["progress_seq"] == rows[1]["progress_seq"] and actions[0] == actions[1]


# ssr_ccd: float64, quantised scores (correspond.py); it takes ~20 s
@pytest.mark.parametrize("method", ["spot_q", pytest.param("ssr_ccd", marks=pytest.mark.slow)])
def test_threads_1_and_2_give_identical_smoke_trials(tmp_path, method):
    profile, env = load_profile("smoke"), load_env("sim")
    before = torch.get_num_threads()
    got = []
    try:
        for threads in (1, 2):
            torch.set_num_threads(threads)
            policy = build_method(method, "unstack", profile, env)
            path = tmp_path / f"{threads}.mcap"
            row = run_trial(method, policy, "unstack", 1, profile, env, path)
            rec = read_trial(path, images=False)
            assert rec.metadata["provenance"]["torch_threads"] == threads
            got.append((row["progress_seq"], [s["action"] for s in rec.steps]))
    finally:
        torch.set_num_threads(before)
    assert got[0] == got[1]


@pytest.mark.slow
def test_missing_checkpoint_or_demos_name_the_command(tmp_path):
    proc = sweep("method=spot_q", "fold=row", "trials=1", "profile=paper", f"out={tmp_path}", check=False)
    assert proc.returncode == 1 and "python -m ssr.pretrain task=row profile=paper" in proc.stderr
    assert errors(proc)[0].startswith("error: spot_q/row/s0: checkpoint ") and len(errors(proc)) == 1
    proc = sweep("method=ssr_ccd", "fold=row", "trials=1", "profile=paper", f"out={tmp_path}", check=False)
    assert proc.returncode == 1 and ("python -m ssr.demos" in proc.stderr or "python -m ssr.pretrain" in proc.stderr)


def test_a_full_disk_or_read_only_folder_is_one_line(tmp_path, monkeypatch):
    """Issue 23: ENOSPC while writing a record gave a traceback (nothing was lost)."""
    import errno

    from ssr.harness import jobs
    from ssr.harness.sweeper import JobFailed

    def full(job):
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "x.mcap.tmp"))
    monkeypatch.setattr(jobs, "_run", full)
    job = types.SimpleNamespace(out=tmp_path)
    with pytest.raises(JobFailed, match=r"cannot write in .*No space left on device.*finished trials are kept"):
        jobs.run(job)

    def bug(job):
        raise OSError(errno.EBADF, "Bad file descriptor")
    monkeypatch.setattr(jobs, "_run", bug)
    with pytest.raises(OSError):   # other OS errors are bugs, with their traceback
        jobs.run(job)


@pytest.mark.slow
def test_a_log_gets_no_progress_bar_escapes_and_a_resume_no_empty_bar(tmp_path):
    out = tmp_path / "runs"
    for _ in range(2):   # the second run has nothing to do
        proc = sweep("method=random", "fold=row", "trials=1", *SMOKE, f"out={out}")
        assert "\r" not in proc.stderr and "\x1b[" not in proc.stderr and "trial/s" not in proc.stderr
    assert "nothing to do" in proc.stderr


def test_a_live_view_that_cannot_start_is_one_line(monkeypatch, tmp_path):
    from ssr.harness import hooks
    from ssr.viz.rerun import ViewError

    def no_display(path):
        raise ViewError("no display: run with view= left out, or save an .rrd with python -m ssr.view --save")
    monkeypatch.setattr(hooks, "_hook", lambda *a: no_display)
    with pytest.raises(hooks.HookError, match="view=live: no display"):
        hooks.stream(tmp_path / "trial_000.mcap")


def test_parallel_sweeps_start_the_longest_jobs_first(monkeypatch):
    from ssr.harness import sweeper as sw
    from ssr.sweep import _expected_cost

    jobs = [types.SimpleNamespace(method=m, fold=f, trials=range(3))
            for m, f in [("oracle", "row"), ("ssr_ccd", "unstack"), ("ssr_ccd", "vertical_square"),
                         ("spot_q", "stack"), ("my_own", "stack")]]
    batches = [[[f"job={i}"] for i in range(3)], [[f"job={i}"] for i in range(3, 5)]]
    ordered = sw.longest_first(batches, jobs, _expected_cost)
    # within each batch: SSR on vertical square (6.5 s x 1.5) before SSR on unstack (x 0.5) before the
    # oracle; a method the table does not know counts as the slowest
    assert ordered == [[["job=2"], ["job=1"], ["job=0"]], [["job=4"], ["job=3"]]]
    tie = [types.SimpleNamespace(method="oracle", fold="row", trials=range(3))] * 2
    assert sw.longest_first([[["a"], ["b"]]], tie, _expected_cost) == [[["a"], ["b"]]]   # ties keep their order
    monkeypatch.setattr(sw.os, "cpu_count", lambda: 2)
    assert [sw.parallel(n) for n in (None, 1, 2, -1, -2)] == [False, False, True, True, False]
