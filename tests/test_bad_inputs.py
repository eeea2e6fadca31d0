"""Every bad input is one line (issue 23): the inputs that crashed with a traceback or were
accepted silently in the fault-injection run, each now refused with one line naming the key."""
from __future__ import annotations

import pytest

from conftest import REPO, run_cli

EXAMPLE = REPO / "results" / "cpu" / "examples" / "ssr_ccd-row-000.mcap"


def _cases(tmp):
    s = ["-m", "ssr.sweep", "profile=smoke", "trials=1", f"out={tmp}/out", "progress_bar=false"]
    p = ["-m", "ssr.pretrain", "task=row", "profile=smoke", f"checkpoint_dir={tmp}/ck", f"run_dir={tmp}/runs",
         "progress_bar=false"]
    f = ["-m", "ssr.finetune", "fold=row", "profile=smoke", "progress_bar=false", f"out={tmp}/ft"]
    return [  # (argv, exit status, text the one line must hold)
        (s + ["fold=row", "method=ssr_ccd", "method.options.tie_break=bogus"], 2, "valid: first, l2cd"),
        (s + ["fold=row", "method=oracle", "env.friction_spread=-3"], 2, "env.friction_spread=-3.0: must be >= 0"),
        (s + ["fold=row", "method=ssr_ccd", "method.options.smooth_sigma_px=-2"], 2, "smooth_sigma_px=-2.0: must be"),
        (s + ["fold=stack", "method=oracle", "profile.eval.seed_base=-5"], 2, "profile.eval.seed_base=-5: must be"),
        (s + ["fold=row", "method=ssr_ccd", "profile.world.heightmap_px=48"], 1, "recorded at 32 px"),
        (s + ["fold=row", "method=oracle", "profile.world.heightmap_px=99999992"], 2, "heightmap_px=99999992"),
        (s + ["fold=row", "method=oracle", "env.depth_dropout=2"], 2, "env.depth_dropout=2.0: must be"),
        (s + ["fold=row", "method=oracle", "env.depth_noise_m=-1"], 2, "env.depth_noise_m=-1.0: must be"),
        (s + ["fold=row", "method=oracle", "hydra/launcher=joblib", "hydra.launcher.n_jobs=-5"], 2,
         "hydra.launcher.n_jobs=-5"),
        (s + ["fold=row", "method=oracle", "env.name=bogus"], 2, "env.name='bogus', but env=sim was chosen"),
        (s + ["fold=row", "method=oracle", "profile.name=../../etc"], 2, "but profile=smoke was chosen"),
        (s + ["fold=row", "method=oracle", "+method.options.foo=1"], 2, "oracle has no such option"),
        (["-m", "ssr.sweep", "profile=smoke", "out=", "method=oracle", "fold=row"], 2, "out= is empty"),
        (p + ["profile.spotq.lr=-1"], 2, "profile.spotq.lr=-1.0: must be > 0"),
        (p + ["profile.spotq.discount=5"], 2, "profile.spotq.discount=5.0: must be >= 0 and < 1"),
        (p + ["profile.spotq.train_actions=0"], 2, "train_actions=0: must be >= 1"),
        (p + ["profile.spotq.trial_actions=0"], 2, "trial_actions=0: must be >= 1"),
        (p + ["profile.spotq.eval_trials=-1"], 2, "eval_trials=-1: must be >= 1"),
        (p[:4] + ["checkpoint_dir=", f"run_dir={tmp}/runs"], 2, "checkpoint_dir= is empty"),
        (f[:-1] + ["out=/etc/passwd"], 2, "is a file, not a folder"),
        (f + ["lr=-1"], 2, "need 0 < lr <= 1"),
        (f + ["device=tpu"], 2, "device='tpu'; valid: cpu, cuda"),
        (f + ["loss_window=1000"], 2, "loss_window=1000: must be >= 1 and <= steps=333"),
        (["-m", "ssr.record", "recover", EXAMPLE, "--out", f"{tmp}/nope/x.mcap"], 2, "does not exist"),
        (["-m", "ssr.bench", "world", "profile=nope"], 2, "unknown profile 'nope'"),
        (["-m", "ssr.view", EXAMPLE, "--save", tmp], 2, "is a folder; give a file name"),
        (["-m", "ssr.view", EXAMPLE, "--video", f"{tmp}/v.mp4", "--fps", "0"], 2, "--fps 0: give 0.1 to 120"),
        (["-m", "ssr.bench", "world", "trials=-1"], 2, "trials=-1: must be >= 1"),
        (["-m", "ssr.bench", "ssr", "repeats=-2"], 2, "repeats=-2: must be >= 1"),
        (["-m", "ssr.sweep", "--cfg", "job", "method=nope"], 2, "unknown method 'nope'"),
    ]


CASE_IDS = [" ".join(str(a) for a in argv[1:4] + argv[-1:]) for argv, _, _ in _cases("T")]


@pytest.mark.slow
@pytest.mark.parametrize("index", range(len(CASE_IDS)), ids=CASE_IDS)
def test_a_bad_input_is_one_line(index, tmp_path):
    argv, code, text = _cases(tmp_path)[index]
    proc = run_cli(*argv, timeout=300)
    lines = [x for x in proc.stderr.splitlines()
             if x.strip() and not x.startswith(("[", "pybullet build", "argv[0]"))]   # Hydra's and pybullet's banners
    assert proc.returncode == code and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert len(lines) == 1 and text in lines[0], lines
    assert not list(REPO.glob("smoke")) and not (REPO / "index.jsonl").exists()   # nothing written into the checkout
