"""The comparison: methods x folds x trials, as a Hydra multirun (no ``-m`` needed).

    python -m ssr.sweep method=ssr_ccd fold=all
    python -m ssr.sweep method=all fold=all trials=10 profile=smoke out=/tmp/sweep
    python -m ssr.sweep method=ssr_ccd fold=all env=shifted              # Table 5 (sim-to-real proxy)
    python -m ssr.sweep method=all fold=all hydra/launcher=joblib hydra.launcher.n_jobs=2

Trials go to ``OUT/<method>/<fold>/trial_NNN.mcap`` (``.../<fold>/<env>/...`` off the nominal sim;
OUT defaults to ``runs/<profile>``) and
one summary row per completed trial is appended to ``OUT/index.jsonl``. A re-run skips complete
trials, so a killed sweep loses at most the trials in flight.
"""
from __future__ import annotations

import json
import os
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Optional

import hydra
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf

from ssr.config import CONF_DIR, TASKS, EnvCfg, Profile, validate_profile


@dataclass
class MethodCfg:
    name: str = MISSING
    options: dict[str, Any] = field(default_factory=dict)


@dataclass
class SweepCfg:
    method: MethodCfg = field(default_factory=MethodCfg)
    profile: Profile = field(default_factory=Profile)
    env: EnvCfg = field(default_factory=EnvCfg)
    fold: str = "stack"
    trials: Optional[int] = None
    first_trial: int = 0
    out: str = "runs/cpu"
    threads: int = 0
    progress_bar: bool = True


ConfigStore.instance().store(name="sweep_schema", node=SweepCfg)


def _choices(group: str) -> list[str]:
    return sorted(p.stem for p in (CONF_DIR / group).glob("*.yaml"))


def expand_argv(argv: list[str]) -> list[str]:
    """Rewrite ``fold=all`` / ``method=all`` into Hydra sweeps and check names before launching."""
    from ssr.methods import METHODS

    out = []
    for arg in argv:
        key, _, value = arg.partition("=")
        if key == "fold":
            folds = list(TASKS) if value == "all" else value.split(",")
            bad = [f for f in folds if f not in TASKS]
            if bad:
                raise SystemExit(f"error: unknown fold {bad[0]!r}; valid: {', '.join(TASKS)}, all")
            arg = "fold=" + ",".join(folds)
        elif key == "method":
            names = list(METHODS) if value == "all" else value.split(",")
            bad = [m for m in names if m not in METHODS]
            if bad:
                raise SystemExit(f"error: unknown method {bad[0]!r}; valid: {', '.join(METHODS)}, all")
            missing = [m for m in names if m not in _choices("method")]
            if missing:
                raise SystemExit(f"error: method {missing[0]!r} has no conf/method/{missing[0]}.yaml")
            arg = "method=" + ",".join(names)
        elif key in ("profile", "env") and value not in _choices(key):
            raise SystemExit(f"error: unknown {key} {value!r}; valid: {', '.join(_choices(key))}")
        out.append(arg)
    return out


def _threads(cfg: DictConfig) -> int:
    if cfg.threads > 0:
        return int(cfg.threads)
    try:
        from hydra.core.hydra_config import HydraConfig

        n_jobs = int(HydraConfig.get().launcher.get("n_jobs", 1) or 1)
    except Exception:  # not under Hydra (tests call run_job directly)
        n_jobs = 1
    n_jobs = os.cpu_count() if n_jobs < 0 else n_jobs
    return max(1, (os.cpu_count() or 1) // max(1, n_jobs))


def _append_index(out: Path, row: dict) -> None:
    # One short line per write with O_APPEND: safe across parallel workers on one machine.
    with open(out / "index.jsonl", "a", encoding="utf-8") as f:
        f.write(json.dumps(row, default=str) + "\n")


def run_job(cfg: DictConfig) -> dict:
    """One (method, fold): run every pending trial; returns {"done": n, "skipped": n}."""
    import torch
    from tqdm import tqdm

    from ssr.checkpoints import CheckpointError
    from ssr.demos import DemoError
    from ssr.methods import build_method
    from ssr.trial import run_trial, trial_path

    schema = OmegaConf.to_object(cfg)
    profile, env_cfg = schema.profile, schema.env
    validate_profile(profile)
    torch.set_num_threads(_threads(cfg))
    method, fold = schema.method.name, schema.fold
    n = schema.trials if schema.trials is not None else profile.eval.trials
    if n < 1:
        raise SystemExit(f"error: trials={n}; need at least 1")
    out = Path(schema.out)
    trials = range(schema.first_trial, schema.first_trial + n)
    pending = [t for t in trials if not trial_path(out, method, fold, t, env_cfg.name).exists()]
    if not pending:
        print(f"{method}/{fold}: all {n} trials complete in {out}, nothing to do", file=sys.stderr)
        return {"done": 0, "skipped": n}
    try:
        policy = build_method(method, fold, profile, env_cfg, **schema.method.options)
    except (CheckpointError, DemoError, TypeError) as e:
        raise SystemExit(f"error: cannot build method {method} for fold {fold}: {e}") from e
    resolved = {"method": asdict(schema.method), "profile": asdict(profile), "env": asdict(env_cfg), "fold": fold}
    wins = 0
    bar = tqdm(pending, desc=f"{method}/{fold}", unit="trial", disable=not schema.progress_bar)
    for k, t in enumerate(bar, 1):
        row = run_trial(method, policy, fold, t, profile, env_cfg, trial_path(out, method, fold, t, env_cfg.name),
                        resolved)
        _append_index(out, row)
        wins += row["success"]
        bar.set_postfix(success=f"{wins}/{k}", last=row["end_reason"])
    _point_latest(out)
    return {"done": len(pending), "skipped": n - len(pending)}


def _point_latest(out: Path) -> None:
    """runs/latest -> the sweep's output (what ``analysis/tables.py`` reads by default)."""
    latest = out.parent / "latest"
    if out.parent.name != "runs" or (latest.exists() and not latest.is_symlink()):
        return
    tmp = out.parent / f".latest.{os.getpid()}"
    tmp.unlink(missing_ok=True)
    tmp.symlink_to(out.name)
    os.replace(tmp, latest)  # atomic, so parallel jobs cannot collide


@hydra.main(config_path="../conf", config_name="sweep", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    return run_job(cfg)


if __name__ == "__main__":
    try:
        sys.argv = [sys.argv[0]] + expand_argv(sys.argv[1:])
    except SystemExit as e:
        print(e, file=sys.stderr)
        sys.exit(2)
    main()
