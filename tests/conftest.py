"""Shared test helpers: the checkout's root, a runner for the project's command-line programs and
the job config one of its Hydra apps composes.

Tests run in parallel (`make test`: pytest-xdist, `-n 2`), so a test writes only under its own
``tmp_path`` (or ``tmp_path_factory``); nothing writes into the checkout (runs/, checkpoints/,
demos/) or into a fixed folder. Tests that must not overlap in time because they change something
outside tmp_path (the checkout's git worktrees) take ``@pytest.mark.exclusive("name")``: they hold
a lock of that name while they run, across xdist workers and concurrent pytest runs. (xdist's own
``xdist_group`` + ``--dist loadgroup`` does nothing with pytest 9: xdist 3.8 renames
``item._nodeid``, which pytest 9 no longer reads.) Every test that starts a CLI of the project
(run_cli below, or subprocess) is marked ``@pytest.mark.slow``, as is any test over ~5 s;
``make test-fast`` leaves those out.

Test modules import these names directly (``from conftest import REPO, compose, run_cli``): tests/ is on
sys.path (pytest's default rootdir-less "prepend" import mode), as for ``from test_metrics import``.
"""
from __future__ import annotations

import fcntl
import importlib
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def run_cli(*args: str | Path, timeout: float = 600, check: bool = False, **kw) -> subprocess.CompletedProcess:
    """``python ARGS...`` (e.g. ``"-m", "ssr.sweep", ...`` or ``"analysis/tables.py", ...``) with this
    interpreter, in the checkout's root (unless ``cwd=`` is given), output captured as text. With
    ``check=True`` a non-zero exit fails the test with the end of its stderr."""
    kw.setdefault("cwd", REPO)
    proc = subprocess.run([sys.executable, *map(str, args)], capture_output=True, text=True, timeout=timeout, **kw)
    if check and proc.returncode != 0:
        raise AssertionError(f"python {' '.join(map(str, args))} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    return proc


def compose(config_name: str, *overrides: str):
    """One job's config as ``python -m ssr.<config_name> OVERRIDES...`` composes it (``conf/<config_name>.yaml``:
    sweep, pretrain, finetune or train_transporter), not yet checked by the app's ``resolve``."""
    from hydra import compose as hydra_compose, initialize_config_dir

    from ssr.core.config import CONF_DIR

    importlib.import_module(f"ssr.{config_name}")   # the app registers the config's schema (<config_name>_schema)
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return hydra_compose(config_name, overrides=list(overrides))


@pytest.hookimpl(trylast=True)
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Under pytest-xdist (`make test`: ``-n 2 --maxschedchunk=1``) the slow tests go first, so
    the two workers share the long ones and the short ones fill in at the end (a long test last
    would leave one core idle for up to a minute). Only in xdist's workers, which all collect in
    the same order; a plain ``pytest`` run keeps the file order."""
    if hasattr(config, "workerinput"):
        items.sort(key=lambda item: item.get_closest_marker("slow") is None)   # stable: file order within


@pytest.fixture(autouse=True)
def _exclusive(request: pytest.FixtureRequest):
    """``@pytest.mark.exclusive("name")``: hold the lock ``name`` (a file in the temp folder, shared by
    every test process on this machine) for the test's whole run."""
    mark = request.node.get_closest_marker("exclusive")
    if mark is None:
        yield
        return
    with open(Path(tempfile.gettempdir()) / f"see-spot-run-tests-{mark.args[0]}.lock", "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)   # released when the file closes
        yield


def one_line_usage_error(app, argv: list[str], capsys) -> str:
    """``check_command_line(argv, app)`` must exit 2 with one line on stderr; returns that line."""
    import pytest

    from ssr.harness.sweeper import check_command_line

    with pytest.raises(SystemExit) as e:
        check_command_line(argv, app)
    err = capsys.readouterr().err
    assert e.value.code == 2 and len(err.splitlines()) == 1, err
    return err.strip()
