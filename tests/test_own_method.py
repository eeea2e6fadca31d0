"""Methods from outside the project (ssr.methods.lookup, docs/own_method.md): a builder named by a
yaml's ``_target_`` in the user's own config folder, or an installed package's entry point; the
worked example examples/patch_match under the default and joblib launchers, and the tables'
paired tests for it."""
from __future__ import annotations

import json
import os
import shutil
import textwrap
from dataclasses import dataclass
from pathlib import Path

import pytest

from conftest import REPO, run_cli
from ssr.methods import MethodSpec, build_method, method_options, method_spec
from ssr.methods.lookup import MethodError, as_spec, find_spec
from ssr.methods.options import MethodOptions, OptionsError

EXAMPLE = REPO / "examples" / "patch_match"


# ---------------------------------------------------------------- finding a method (no subprocess)
@dataclass
class _Opts(MethodOptions):
    width: int = 3

    def check(self) -> None:
        if self.width < 1:
            raise ValueError(f"method.options.width={self.width}: give 1 or more")


def _builder(fold, profile, env_cfg, policy_seed, options: _Opts):
    from ssr.methods.scripted import RandomPolicy
    return RandomPolicy(profile)


def _plain(fold, profile, env_cfg, policy_seed, options):
    return None


def test_a_builder_brings_its_options_dataclass_from_its_annotation():
    spec = as_spec(_builder, "mine", "here")
    assert spec.options is _Opts and spec.learned
    assert as_spec(_plain, "mine", "here").options is MethodOptions
    plain = MethodSpec(_builder, _Opts, learned=False)
    assert as_spec(plain, "mine", "here") is plain
    with pytest.raises(MethodError, match="not a builder"):
        as_spec(3, "mine", "here")
    with pytest.raises(MethodError, match=r"takes 2 argument\(s\)"):
        as_spec(lambda a, b: None, "mine", "here")

    def bad(fold, profile, env_cfg, policy_seed, options: dict):
        return None
    with pytest.raises(MethodError, match="subclasses ssr.methods.options.MethodOptions"):
        as_spec(bad, "mine", "here")


def test_a_target_is_imported_and_a_missing_module_names_its_package():
    target = f"{__name__}._builder"
    assert find_spec("mine", target).options is _Opts
    assert find_spec("mine", f"{__name__}:_builder").options is _Opts
    assert method_options("mine", {"width": "5"}, target=target).width == 5
    with pytest.raises(OptionsError, match="width=0: give 1 or more"):
        method_options("mine", {"width": 0}, target=target)
    with pytest.raises(OptionsError, match="has no such option; valid: width"):
        method_options("mine", {"wdth": 1}, target=target)
    with pytest.raises(MethodError, match=r"no module named 'nopkg'.*install the package that provides 'nopkg'"):
        find_spec("mine", "nopkg.sub.build")
    with pytest.raises(MethodError, match="has no attribute 'nothing'"):
        find_spec("mine", f"{__name__}.nothing")
    with pytest.raises(MethodError, match="unknown method 'mine'; valid: ssr_ccd"):
        method_spec("mine")


def test_an_entry_point_makes_a_method_known_by_name(tmp_path, monkeypatch):
    """A dist-info folder on sys.path is what `pip install` leaves: importlib.metadata reads it."""
    (tmp_path / "fake_pkg").mkdir()
    (tmp_path / "fake_pkg" / "__init__.py").write_text("")
    (tmp_path / "fake_pkg" / "m.py").write_text(textwrap.dedent("""
        from ssr.methods.scripted import RandomPolicy

        def build(fold, profile, env_cfg, policy_seed, options):
            return RandomPolicy(profile)
        build.learned = False
    """))
    dist = tmp_path / "fake_pkg-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: fake-pkg\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[ssr.methods]\nfake_random = fake_pkg.m:build\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    from ssr.core.config import load_profile

    spec = method_spec("fake_random")
    assert not spec.learned
    policy = build_method("fake_random", "row", load_profile("smoke"))
    assert policy.checkpoint_hashes == {}


def test_a_fingerprint_gains_target_and_files_only_when_set(tmp_path):
    from ssr.harness.fingerprint import trial_inputs
    from ssr.harness.jobs import option_files

    common = dict(method="m", options={"checkpoint": None, "k": 1}, policy_seed=0, profile={}, env={}, fold="row",
                  trial=0, trial_seed=1, checkpoints={}, demos={})
    plain = trial_inputs(**common)
    assert "target" not in plain["method"] and "files" not in plain
    assert plain["method"]["options"] == {"k": 1}       # an unset path option leaves old fingerprints alone
    f = tmp_path / "w.bin"
    f.write_bytes(b"weights")

    @dataclass
    class PathOpts(MethodOptions):
        weights: str = str(f)
        many: tuple = (str(f), str(tmp_path / "missing"))
    files = option_files(PathOpts())
    assert set(files) == {"options.weights", "options.many[0]"}
    full = trial_inputs(**common, target="pkg.build", files=files)
    assert full["method"]["target"] == "pkg.build" and full["files"] == files


# ---------------------------------------------------------------- the worked example, as a user runs it
def _install_example(tmp_path: Path) -> Path:
    """pip install --no-deps --target: the example's package and its entry point, outside the checkout."""
    src = tmp_path / "src"
    shutil.copytree(EXAMPLE, src, ignore=shutil.ignore_patterns("build", "*.egg-info"))
    site = tmp_path / "site"
    proc = run_cli("-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "--no-index",
                   "--target", site, src, timeout=300)
    if proc.returncode != 0:
        pytest.fail(f"pip install of the example failed:\n{proc.stderr[-2000:]}")
    assert (site / "ssr_patch_match" / "method.py").exists()
    return site


def _env(path: Path) -> dict:
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(path), os.environ.get("PYTHONPATH", "")])}


@pytest.mark.slow
@pytest.mark.parametrize("launcher", [[], ["hydra/launcher=joblib", "hydra.launcher.n_jobs=2"]],
                         ids=["basic", "joblib"])
def test_the_installed_example_sweeps_and_gets_paired_tests(tmp_path, launcher):
    site = _install_example(tmp_path)
    out = tmp_path / "out"
    run_cli("-m", "ssr.sweep", "method=patch_match,ssr_ccd", "fold=row,stack", "trials=2", "profile=smoke",
            f"out={out}", "progress_bar=false", *launcher, env=_env(site), check=True)
    rows = [json.loads(line) for line in (out / "index.jsonl").read_text().splitlines()]
    assert sorted((r["method"], r["fold"]) for r in rows) == sorted(
        (m, f) for m in ("patch_match", "ssr_ccd") for f in ("row", "stack") for _ in range(2))
    tables = tmp_path / "tables"
    run_cli("analysis/tables.py", out, "--format", "json", "--out", tables, check=True)
    doc = json.loads((tables / "tables.json").read_text())
    assert {r["method"] for r in doc["table4"]} == {"patch_match", "ssr_ccd"}
    pairs = {(c["method_a"], c["method_b"], c["task"]) for c in doc["comparisons"]}
    assert {("patch_match", "ssr_ccd", t) for t in ("row", "stack", "all")} <= pairs


@pytest.mark.slow
def test_the_yaml_route_from_a_config_folder_and_its_one_line_errors(tmp_path):
    conf = EXAMPLE / "ssr_patch_match" / "conf"
    out = tmp_path / "out"
    args = ["-m", "ssr.sweep", "method=patch_match", "fold=row", "trials=1", "profile=smoke", f"out={out}",
            f"hydra.searchpath=[file://{conf}]", "progress_bar=false"]
    env = _env(EXAMPLE)
    run_cli(*args, env=env, check=True)
    from ssr.records import read_trial_metadata

    meta = read_trial_metadata(out / "patch_match" / "row" / "s0" / "trial_000.mcap")
    assert meta["fingerprint"]["inputs"]["method"]["target"] == "ssr_patch_match.method.build"
    assert meta["fingerprint"]["inputs"]["demos"]       # the demo it acts from is hashed

    def error(*extra, env=env):
        proc = run_cli(*args, *extra, env=env)
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and len(lines) == 1, proc.stderr
        return lines[0]
    assert "patch_match has no such option; valid: patch_px, demo" in error("method.options.patch_sz=3")
    assert "patch_px=4: give an odd number" in error("method.options.patch_px=4")
    bare = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    assert "install the package that provides 'ssr_patch_match'" in error(env=bare)


@pytest.mark.slow
def test_a_checkpoint_by_path_is_hashed_into_the_fingerprint(tmp_path):
    from ssr.core.checkpoints import sha256_file
    from ssr.records import read_trial_metadata

    ckpt = REPO / "checkpoints" / "smoke" / "spotq-row-s0.pt"
    out = tmp_path / "out"
    base = ["-m", "ssr.sweep", "method=spot_q", "trials=1", "profile=smoke", "progress_bar=false"]
    run_cli(*base, "fold=row", f"out={out}", f"method.options.checkpoint={ckpt}", check=True)
    inputs = read_trial_metadata(out / "spot_q" / "row" / "s0" / "trial_000.mcap")["fingerprint"]["inputs"]
    assert inputs["files"] == {"options.checkpoint": sha256_file(ckpt)}
    assert inputs["checkpoints"] == {"spotq-row": sha256_file(ckpt)}
    wrong = run_cli(*base, f"out={tmp_path / 'o2'}", "fold=stack", f"method.options.checkpoint={ckpt}")
    assert wrong.returncode == 1 and "task=row by its sidecar, but task=stack was asked for" in wrong.stderr
