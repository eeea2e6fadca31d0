"""Fuzzing every app's command line from its own schema (issue 23, item 6): random keys of the
composed config with wrong types, out-of-range values and odd strings must end in a checked
refusal (exit 2 before launch: ``BadInput`` or the sweeper's ``fail``) or a valid job config,
never in another exception. Folder keys only ever get values under the test's own tmp folder.

CI runs ``FUZZ_EXAMPLES`` examples per app (default 25); ``FUZZ_EXAMPLES=400 pytest -m slow
tests/test_fuzz_inputs.py`` runs a longer search, and the slow test also runs a few valid
fuzzed sweeps end to end, checking that records and tables already in OUT are unchanged."""
from __future__ import annotations

import hashlib
import importlib
import json
import math
import os
from pathlib import Path

import pytest

from conftest import REPO, compose, run_cli

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings, strategies as st  # noqa: E402

from ssr.harness.sweeper import BadInput, check_command_line  # noqa: E402

APPS = ("sweep", "pretrain", "finetune", "train_transporter")
PATH_KEYS = {"out", "run_dir", "checkpoint_dir", "demo_dir", "method.options.cache_dir",
             "method.options.checkpoint", "method.options.embedders", "profile.spotq.densenet_weights"}
EXAMPLES = int(os.environ.get("FUZZ_EXAMPLES", "25"))
SAFE_TEXT = st.text(st.characters(min_codepoint=33, max_codepoint=126, exclude_characters="'\"\\,[]{}()=$%*?:~"),
                    min_size=0, max_size=12)   # no quoting or sweep syntax: the values, not Hydra's parser


def _keys(app: str) -> dict[str, object]:
    """Dotted key -> default of every leaf of the app's composed config (hydra node left out)."""
    from omegaconf import OmegaConf

    tree = OmegaConf.to_container(compose(app), resolve=False)
    tree.pop("hydra", None)

    def flat(node, prefix=""):
        for k, v in node.items():
            if isinstance(v, dict):
                yield from flat(v, f"{prefix}{k}.")
            else:
                yield f"{prefix}{k}", v
    return dict(flat(tree))


KEYS = {app: _keys(app) for app in APPS}


def _quote(v: object) -> str:
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float) and not math.isfinite(v):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
    if isinstance(v, str):
        return f"'{v}'"
    return str(v)


def _value(key: str, default: object, tmp: Path):
    if key in PATH_KEYS:
        return st.sampled_from(["''", f"'{tmp}/sub'", f"'{tmp}/a_file'", f"'{tmp}'"])
    anything = st.one_of(st.integers(-10**12, 10**12), st.floats(allow_nan=True, allow_infinity=True),
                         st.booleans(), SAFE_TEXT, st.just("null"))
    near = st.integers(-5, 5) if isinstance(default, int) and not isinstance(default, bool) else \
        st.floats(-5, 5) if isinstance(default, float) else SAFE_TEXT
    return st.one_of(anything, near).map(lambda v: v if v == "null" else _quote(v))


@st.composite
def _overrides(draw, app: str, tmp: Path) -> list[str]:
    keys = sorted(KEYS[app])
    chosen = draw(st.lists(st.sampled_from(keys), min_size=1, max_size=4, unique=True))
    return [f"{k}={draw(_value(k, KEYS[app][k], tmp))}" for k in chosen]


def _base(app: str, tmp: Path) -> list[str]:
    base = {"sweep": [f"out={tmp}/out", "profile=smoke"],
            "pretrain": [f"run_dir={tmp}/runs", f"checkpoint_dir={tmp}/ck", "profile=smoke"],
            "finetune": [f"out={tmp}/ft", "profile=smoke"],
            "train_transporter": [f"run_dir={tmp}/runs", f"checkpoint_dir={tmp}/ck", "profile=smoke"]}
    return base[app]


def checked(app: str, overrides: list[str]) -> str:
    """"refused" or "ok" for a command line, as the app checks it before any job starts; any
    other exception fails the test."""
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    module = importlib.import_module(f"ssr.{app}")
    try:
        check_command_line(overrides, module.APP)
    except SystemExit as e:
        assert e.code == 2, f"exit {e.code} for {overrides}"
        return "refused"
    try:
        cfg = compose(app, *overrides)
    except (HydraException, OmegaConfBaseException):
        return "refused"   # check_command_line composes the same way: the user sees one line
    try:
        module.APP.check(cfg)
    except BadInput:
        return "refused"
    return "ok"


@pytest.mark.slow   # > 5 s each
@pytest.mark.parametrize("app", APPS)
def test_fuzzed_command_lines_are_refused_or_valid(app, tmp_path_factory, capsys):
    tmp = tmp_path_factory.mktemp(f"fuzz_{app}")
    (tmp / "a_file").write_text("not a folder")

    @settings(max_examples=EXAMPLES, deadline=None, derandomize=True,
              suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
    @given(_overrides(app, tmp))
    def run(extra):
        checked(app, _base(app, tmp) + extra)
        err = capsys.readouterr().err
        assert "Traceback" not in err and len([x for x in err.splitlines() if x.startswith("error:")]) <= 1, err
    run()
    assert not (REPO / "index.jsonl").exists() and not list(REPO.glob("''*"))   # nothing in the checkout


def _digest(folder: Path) -> dict[str, str]:
    """sha256 of every record and table (the index, lock and claims may change: checked apart)."""
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and ".hydra" not in p.parts
            and p.name not in ("index.jsonl", ".lock")}


def _rows(folder: Path) -> list[str]:
    return sorted((folder / "index.jsonl").read_text().splitlines())


@pytest.mark.slow
def test_fuzzed_sweeps_end_in_0_1_or_2_and_leave_records_alone(tmp_path):
    out = tmp_path / "out"
    base = ["-m", "ssr.sweep", "method=oracle", "fold=row", "trials=1", "profile=smoke", f"out={out}",
            "progress_bar=false"]
    run_cli(*base, check=True)
    run_cli("analysis/tables.py", out, "--format", "json", "--out", out / "tables", check=True)
    before, rows = _digest(out), _rows(out)
    import random

    rng = random.Random(0)
    keys = [k for k in KEYS["sweep"] if k not in PATH_KEYS and not k.startswith(("method.", "hydra"))]
    for _ in range(max(3, EXAMPLES // 8)):
        extra = [f"{k}={_quote(rng.choice([-1, 0, 2, 0.5, 1e9, 'x', True]))}" for k in rng.sample(keys, 2)]
        proc = run_cli(*base, *extra, timeout=300)
        assert proc.returncode in (0, 1, 2, 130) and "Traceback" not in proc.stderr, (extra, proc.stderr[-2000:])
        now = _digest(out)
        assert {k: v for k, v in now.items() if k in before} == before, extra   # nothing made before changed
        assert set(rows) <= set(_rows(out)), extra
    assert json.loads((out / "tables" / "tables.json").read_text())
