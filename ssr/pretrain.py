"""Pretrain SPOT-Q policies (RLBD step I): ``python -m ssr.pretrain task=stack profile=cpu``.

Arguments are ``key=value``: the keys of ``conf/pretrain.yaml`` (task, profile, run_dir,
checkpoint_dir, device, progress_bar) and profile overrides with their section prefix
(``spotq.train_actions=2000``, ``world.heightmap_px=48``). ``task=all`` trains the four tasks
one after another. Re-running the same command resumes an interrupted run; a finished one is
not retrained.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

from omegaconf import OmegaConf

from ssr.checkpoints import REPO
from ssr.config import CONF_DIR, TASKS, check_task, load_profile
from ssr.spotq.trainer import pretrain

PROFILE_SECTIONS = ("world", "spotq", "transporter", "eval")


def parse_args(argv: list[str]) -> tuple[dict, dict]:
    """``key=value`` strings -> (run options from conf/pretrain.yaml, profile overrides)."""
    bad = [a for a in argv if "=" not in a]
    if bad:
        raise SystemExit(f"arguments must be key=value; got {bad}. Example: python -m ssr.pretrain task=stack profile=cpu")
    profile_args = [a for a in argv if a.split("=", 1)[0].split(".")[0] in PROFILE_SECTIONS]
    run_args = [a for a in argv if a not in profile_args]
    base = OmegaConf.load(CONF_DIR / "pretrain.yaml")
    OmegaConf.set_struct(base, True)
    try:
        opts = OmegaConf.to_container(OmegaConf.merge(base, OmegaConf.from_dotlist(run_args)))
    except Exception as e:  # omegaconf raises ConfigKeyError and friends
        valid = ", ".join(list(base.keys()) + [f"{s}.*" for s in PROFILE_SECTIONS])
        raise SystemExit(f"bad argument: {str(e).splitlines()[0]}; valid keys: {valid}") from None
    return opts, OmegaConf.to_container(OmegaConf.from_dotlist(profile_args))


def main(argv: list[str] | None = None) -> list[dict]:
    opts, overrides = parse_args(sys.argv[1:] if argv is None else argv)
    tasks = list(TASKS) if opts["task"] == "all" else [opts["task"]]
    try:
        for t in tasks:
            check_task(t)
        profile = load_profile(opts["profile"], overrides)
    except Exception as e:  # unknown task/profile, or a misspelt or mistyped profile override
        msg = str(e).splitlines()[0]
        raise SystemExit(msg + (" (or task=all)" if msg.startswith("unknown task") else "")) from None
    results = []
    for task in tasks:
        meta = pretrain(task, profile, run_dir=Path(REPO / opts["run_dir"]) / profile.name / task / f"s{int(opts['seed'])}",
                        checkpoint_dir=REPO / opts["checkpoint_dir"], device=opts["device"],
                        progress_bar=bool(opts["progress_bar"]), seed=int(opts["seed"]))
        print(json.dumps({k: meta.get(k) for k in ("task", "profile", "seed", "actions", "train_steps", "success_rate",
                                                   "success_rate_n", "wall_time_s", "sha256")}))
        results.append(meta)
    return results


if __name__ == "__main__":
    main()
