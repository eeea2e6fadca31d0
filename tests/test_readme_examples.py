"""The README's example commands run on a fresh clone (issue 19, "a first hour that works").

Every shell command in the README's code blocks is either run here or skipped by name in SKIPPED
below, with the reason; test_every_readme_command_is_run_or_skipped fails when a command is added
to the README (or changed) without being placed in one of the lists, so nothing is skipped
silently. The commands run as written, with three changes only: ``python`` is this interpreter,
every ``runs/...`` path is moved under the test's tmp_path (nothing is written into the checkout),
and the one command that opens a viewer writes an .rrd instead (``--save``). They read only
committed files (checkpoints/, demos/, results/).
"""
from __future__ import annotations

import os
import re
import shlex
from pathlib import Path

import pytest

from conftest import REPO, run_cli

README = REPO / "README.md"
PROGRAMS = {"python", "make", "pip", "rerun", "eval", "ssr-sweep", "ssr-tables", "ssr-view", "ssr-pretrain"}

# The quickstart, in its order (each needs the one before); run as one test.
QUICKSTART = [
    "python -m ssr.sweep method=ssr_ccd,spot_q fold=all profile=smoke out=runs/quickstart",
    "python analysis/tables.py runs/quickstart",
    "python analysis/report.py runs/quickstart --out runs/quickstart-report",
    "python -m ssr.view runs/quickstart/ssr_ccd/row/s0/trial_000.mcap --video runs/quickstart-row.mp4",
]
# Needs the quickstart's records and opens a viewer: run after it with --save instead.
AFTER_QUICKSTART_VIEWER = "python -m ssr.view runs/quickstart --method ssr_ccd --fold row --failed"

# Run alone, each under a minute of CPU time (the smoke sweep of every method is the longest, ~40 s).
ALONE = [
    "python -m ssr.sweep method=all fold=all profile=smoke trials=1 out=runs/smoke-all",
    "python -m ssr.sweep --cfg job method=oracle fold=row",
    "python analysis/tables.py results/cpu",
    "python analysis/tables.py results/cpu --compare ssr_ccd,transporter --format latex --columns count,rate,interval",
    "python analysis/report.py results/cpu --out runs/report",
    "python -m ssr.view results/cpu/examples --succeeded --save runs/examples.rrd",
    "python -m ssr.view results/cpu/examples/ssr_ccd-row-000.mcap --video runs/row.mp4",
    "python -m ssr.view results/cpu/examples/ssr_ccd-row-000.mcap --png runs/row-step3.png --step 3",
    "python -m ssr.pretrain task=row profile=smoke profile.spotq.train_actions=24 checkpoint_dir=runs/mine "
    "run_dir=runs/mine",
    "python -m ssr.demos task=all n=2 out=runs/demos",
    "python -m ssr.record info results/cpu/examples/ssr_ccd-row-000.mcap",
]

_LONG = "a cpu-profile run (minutes to hours); its smoke form is run here"
_TRAINS = ("on a fresh clone it finds the shipped, matching checkpoint and prints one line, else it trains for "
           "minutes; a test must not risk rewriting checkpoints/")
SKIPPED = {
    # set-up: these are the suite itself, or a 200-trial cpu sweep
    "make sweep": "the cpu comparison, ~20 min",
    "make test": "runs this suite",
    "make test-fast": "runs this suite",
    "make comparison": "the committed comparison, hours",
    # cpu-profile sweeps (the default profile: 50 trials per fold)
    "python -m ssr.sweep method=ssr_ccd fold=all": _LONG,
    "python -m ssr.sweep method=all fold=all trials=10": _LONG,
    "python -m ssr.sweep method=all fold=all policy_seed=0,1,2": _LONG,
    "python -m ssr.sweep method=ssr_ccd fold=all env=shifted": _LONG,
    "python -m ssr.sweep method=all fold=all hydra/launcher=joblib hydra.launcher.n_jobs=2":
        _LONG + " (joblib: tests/test_sweep.py, tests/test_own_method.py)",
    "python -m ssr.sweep method=ssr_ccd,ssr_l2cd,spot_q,transporter fold=all policy_seed=0,1,2 "
    "hydra/launcher=joblib hydra.launcher.n_jobs=2": _LONG,
    "python -m ssr.sweep method=oracle,ssr_ccd_ft fold=all": _LONG,
    "python -m ssr.sweep method=ssr_ccd fold=all env=shifted trials=25": _LONG,
    "python analysis/tables.py runs/cpu --out results/cpu":
        "needs runs/cpu from the sweeps above, and rewrites results/",
    # SLURM: no cluster here
    "python -m ssr.sweep method=all fold=all hydra/launcher=slurm hydra.launcher.partition=P": "SLURM",
    "python -m ssr.pretrain task=all hydra/launcher=slurm hydra.launcher.partition=P": "SLURM",
    "python -m ssr.finetune fold=all hydra/launcher=slurm hydra.launcher.partition=P": "SLURM",
    # viewers: no display in a test (ssr.view's own viewer command is run above with --save)
    "rerun results/cpu/examples/ssr_ccd-row-000.mcap": "opens the Rerun viewer",
    # training: hours, or writes into checkpoints/
    "python -m ssr.pretrain task=stack profile=cpu seed=0": "SPOT-Q cpu training, ~2 h; replaces a shipped checkpoint",
    "python -m ssr.pretrain task=all seed=0,1,2 hydra/launcher=joblib hydra.launcher.n_jobs=2": "12 cpu trainings",
    "python -m baselines.transporter.train fold=row profile=cpu seed=0": _TRAINS,
    "python -m baselines.transporter.train fold=all seed=0,1,2 hydra/launcher=joblib hydra.launcher.n_jobs=2": _TRAINS,
    "python -m ssr.finetune fold=row profile=cpu seed=0": _TRAINS,
    "python -m ssr.finetune fold=all seed=0,1,2 hydra/launcher=joblib hydra.launcher.n_jobs=2": _TRAINS,
    "python -m ssr.bench world": "a benchmark (minutes); tests/test_bench.py runs each one at a small size",
    # your own method: installs into the environment, or names your own files
    "pip install -e examples/patch_match":
        "installs into the venv; tests/test_own_method.py installs it in a scratch place",
    "python -m ssr.sweep method=patch_match,ssr_ccd fold=all profile=smoke trials=5 out=runs/mine":
        "needs the pip install above (tests/test_own_method.py sweeps it)",
    "python analysis/tables.py runs/mine": "needs the patch_match sweep above",
    "python -m ssr.sweep method=my_method fold=all 'hydra.searchpath=[file:///home/me/conf]'": "a placeholder folder",
    "python -m ssr.sweep method=spot_q fold=row method.options.checkpoint=/data/spotq-row-s7.pt":
        "a placeholder checkpoint (tests/test_checkpoint_paths.py)",
}


def readme_commands() -> list[str]:
    """Each shell command of the README's fenced code blocks (first word a program), without its
    trailing ``# comment``."""
    out = []
    for block in re.findall(r"^```[^\n]*\n(.*?)^```", README.read_text(), re.S | re.M):
        for line in block.splitlines():
            cmd = re.split(r"\s+#(?:\s|$)", line, maxsplit=1)[0].strip()
            if cmd.split(" ", 1)[0] in PROGRAMS:
                out.append(cmd)
    return out


def run_readme(cmd: str, tmp: Path, *extra: str):
    """Run one README command as the module docstring says; returns the finished process."""
    moved = re.sub(r"(?<![\w./-])runs/", f"{tmp}/runs/", cmd)
    argv = shlex.split(moved) + list(extra)
    assert argv[0] == "python", cmd
    proc = run_cli(*argv[1:], timeout=600, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert proc.returncode == 0, f"{cmd}\nexit {proc.returncode}\n{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}"
    return proc


def test_every_readme_command_is_run_or_skipped():
    cmds = readme_commands()
    placed = [*QUICKSTART, AFTER_QUICKSTART_VIEWER, *ALONE, *SKIPPED]
    unplaced = [c for c in cmds if c not in placed]
    assert not unplaced, f"README commands that are neither run nor skipped (add each to a list here): {unplaced}"
    stale = [c for c in placed if c not in cmds]
    assert not stale, f"commands listed here that the README no longer has: {stale}"
    assert len(placed) == len(set(placed))
    quick = README.read_text().split("## Quickstart", 1)[1].split("```")[1]
    assert [c for c in cmds if c in quick] == QUICKSTART          # in the README's order: sweep, tables, report, video


@pytest.mark.slow
def test_quickstart_then_the_failed_trials_view(tmp_path):
    for cmd in QUICKSTART:
        run_readme(cmd, tmp_path)
    assert (tmp_path / "runs/quickstart-report/index.html").stat().st_size > 0
    assert (tmp_path / "runs/quickstart-row.mp4").stat().st_size > 0
    rrd = tmp_path / "failed.rrd"
    proc = run_readme(AFTER_QUICKSTART_VIEWER, tmp_path, "--save", str(rrd))   # finds the smoke row trials: all fail
    assert proc.stdout.strip() == str(rrd) and rrd.stat().st_size > 0


@pytest.mark.slow
@pytest.mark.parametrize("cmd", ALONE, ids=lambda c: " ".join(c.split()[:4])[:60])
def test_readme_command_runs(cmd, tmp_path):
    run_readme(cmd, tmp_path)   # exit 0: for a sweep, no job failed
    if "method=all fold=all profile=smoke" in cmd:   # every method works out of the box on smoke: 8 x 4 jobs
        assert len(list((tmp_path / "runs/smoke-all").glob("*/*/s0/trial_000.mcap"))) == 32
