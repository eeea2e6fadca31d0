"""Trial runner and sweep: valid MCAP records, resume without duplicates, determinism, launchers."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

from ssr.config import load_env, load_profile
from ssr.methods import build_method
from ssr.record import read_trial, read_trial_summary
from ssr.trial import run_trial, trial_path, trial_seed

REPO = Path(__file__).resolve().parent.parent


def sweep(*args, check=True):
    proc = subprocess.run([sys.executable, "-m", "ssr.sweep", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=600)
    if check and proc.returncode != 0:
        raise AssertionError(f"sweep failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    return proc


def index_rows(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "index.jsonl").read_text().splitlines() if line.strip()]


def test_smoke_sweep_writes_valid_records_and_resumes(tmp_path):
    out = tmp_path / "runs"
    sweep("method=oracle,random", "fold=row,unstack", "trials=2", "profile=smoke", f"out={out}", "progress_bar=false")
    files = sorted(out.glob("*/*/trial_*.mcap"))
    assert len(files) == 8
    rec = read_trial(files[0])
    assert rec.complete and rec.summary is not None and rec.steps and len(rec.steps) == rec.summary["n_actions"]
    assert rec.metadata["trial"]["seed"] == rec.summary["seed"]
    assert "git_commit" in json.dumps(rec.metadata["provenance"]) or "commit" in json.dumps(rec.metadata["provenance"])
    assert len(rec.images["/live/color"]) == rec.summary["n_actions"] + 1
    rows = index_rows(out)
    assert len(rows) == 8 and {r["method"] for r in rows} == {"oracle", "random"}
    # the same fold and trial index gives the same scene (seed) for every method
    seeds = {(r["fold"], r["trial"]): set() for r in rows}
    for r in rows:
        seeds[(r["fold"], r["trial"])].add(r["seed"])
    assert all(len(s) == 1 for s in seeds.values())

    # a killed sweep: one trial's file never got its final name; the index lacks it
    victim = trial_path(out, "oracle", "row", 1)
    victim.rename(victim.with_name(victim.name + ".tmp"))
    lines = [line for line in (out / "index.jsonl").read_text().splitlines()
             if json.loads(line)["path"] != "oracle/row/trial_001.mcap"]
    (out / "index.jsonl").write_text("\n".join(lines) + "\n")
    proc = sweep("method=oracle,random", "fold=row,unstack", "trials=3", "profile=smoke", f"out={out}",
                 "progress_bar=false")
    rows = index_rows(out)
    keys = [(r["method"], r["fold"], r["trial"]) for r in rows]
    assert len(keys) == len(set(keys)) == 12                  # 8 + the redone one + 3 new trials 2, no duplicates
    assert ("oracle", "row", 1) in keys and victim.exists()
    assert "nothing to do" not in proc.stderr


def test_unknown_names_list_the_valid_ones(tmp_path):
    proc = sweep("method=ssr_cc", "fold=all", f"out={tmp_path}", check=False)
    assert proc.returncode == 2 and "valid: ssr_ccd, ssr_l2cd" in proc.stderr
    proc = sweep("method=oracle", "fold=stacks", f"out={tmp_path}", check=False)
    assert proc.returncode == 2 and "valid: stack, row, unstack, vertical_square, all" in proc.stderr
    proc = sweep("method=oracle", "profile=laptop", f"out={tmp_path}", check=False)
    assert proc.returncode == 2 and "valid: cpu, paper, smoke" in proc.stderr


def test_impossible_override_is_rejected(tmp_path):
    proc = sweep("method=oracle", "fold=row", "profile.world.heightmap_px=30", "profile=smoke",
                 f"out={tmp_path}", check=False)
    assert proc.returncode != 0 and "heightmap_px" in proc.stderr
    proc = sweep("method=oracle", "fold=row", "profile.world.heightmp_px=32", f"out={tmp_path}", check=False)
    assert proc.returncode != 0 and "heightmp_px" in proc.stderr


def test_submitit_local_launcher(tmp_path):
    out = tmp_path / "runs"
    sweep("method=oracle", "fold=stack", "trials=1", "profile=smoke", f"out={out}", "progress_bar=false",
          "hydra/launcher=submitit_local", "hydra.launcher.timeout_min=5")
    assert read_trial_summary(trial_path(out, "oracle", "stack", 0))["success"] in (True, False)


def test_joblib_launcher(tmp_path):
    out = tmp_path / "runs"
    sweep("method=random", "fold=stack,row", "trials=1", "profile=smoke", f"out={out}", "progress_bar=false",
          "hydra/launcher=joblib", "hydra.launcher.n_jobs=2")
    assert len(index_rows(out)) == 2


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


def test_missing_checkpoint_or_demos_name_the_command(tmp_path):
    proc = sweep("method=spot_q", "fold=row", "trials=1", "profile=paper", f"out={tmp_path}", check=False)
    assert proc.returncode != 0 and "python -m ssr.pretrain task=row profile=paper" in proc.stderr
    proc = sweep("method=ssr_ccd", "fold=row", "trials=1", "profile=paper", f"out={tmp_path}", check=False)
    assert proc.returncode != 0 and ("python -m ssr.demos" in proc.stderr or "python -m ssr.pretrain" in proc.stderr)
