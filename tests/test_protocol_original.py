"""Four test-protocol rules made the original's (docs/original_protocol.md), each with the old
behaviour behind a switch: place release heights per task (``world.place_release``), the redraw
rule (``eval.redraw_started``), the no-change count (``eval.no_change_counts``) and the progress
scoring of the tables (``analysis/tables.py --topple-scoring``)."""
from dataclasses import asdict, replace

import pandas as pd
import pytest

from analysis.loading import validate_trials
from analysis.metrics import scored_max_progress
from ssr.core.config import load_profile
from ssr.core.geometry import world_to_pixel
from ssr.core.types import Action
from ssr.harness.fingerprint import fingerprint, trial_inputs
from ssr.harness.trial import trial_seed
from ssr.world import tasks
from ssr.world.env import BlockWorld, place_release_m
from ssr.world.primitives import MAX_OPENING, PLACE_CLEARANCE


@pytest.fixture(scope="module")
def cpu():
    return load_profile("cpu")


def _with(profile, world=None, eval=None):
    return replace(profile, world=replace(profile.world, **(world or {})),
                   eval=replace(profile.eval, **(eval or {})))


def _arrange(world, keep: dict) -> None:
    """Blocks in ``keep`` (index -> (x, y, z)) where given, the others far apart inside the
    workspace; settle and refresh the observation as a reset would."""
    spare = [(-0.15, -0.15), (0.15, 0.15), (-0.15, 0.15), (0.15, -0.15)]
    for i in range(4):
        pos = keep.get(i, (*spare[i], 0.025))
        world.scene.set_block_pose(i, pos, (0, 0, 0, 1))
    world.scene.settle(1.0)
    world.history.clear()
    world._obs = world._render()
    world.progress = world.current_progress()


# --- 1. place release heights ------------------------------------------------------------------
def test_release_heights_are_task_metadata():
    assert {t: tasks.TASK_SPECS[t].place_release_m for t in tasks.TASKS} == {
        "stack": 0.05, "row": 0.01, "unstack": 0.01, "vertical_square": 0.05}
    assert place_release_m("row", "original") == 0.01 and place_release_m("stack", "uniform") == PLACE_CLEARANCE
    with pytest.raises(ValueError, match="valid: original, uniform"):
        place_release_m("row", "high")


def _release_gap(profile, task: str, onto_block: bool) -> float:
    """Grasp a lone block, place it on another block (or on the table) and return the height of
    its bottom above that surface just before the fingers open."""
    world = BlockWorld(task, profile)
    world.reset(0)
    _arrange(world, {0: (0.0, 0.0, 0.025), 1: (0.1, 0.05, 0.025)})
    grip, seen, opened = world.gripper, [], world.gripper.set_fingers

    def spy(opening, steps):
        if opening == MAX_OPENING and grip.held is not None:
            seen.append(world.block_poses()[grip.held, 2])
        return opened(opening, steps)

    grip.set_fingers = spy
    r, c = world_to_pixel(0.1, 0.05, world.px)
    assert world.step(Action("grasp", 0, int(r), int(c))).grasp_success
    seen.clear()
    r, c = world_to_pixel(*((0.0, 0.0) if onto_block else (-0.08, 0.1)), world.px)
    world.step(Action("place", 0, int(r), int(c)))
    world.close()
    return float(seen[0]) - 0.025 - (0.05 if onto_block else 0.0)


@pytest.mark.parametrize("task, rule, onto, expected", [
    ("stack", "original", True, 0.05),            # over_block: 4 + 2 cm aim, grasp 4 cm below the top
    ("row", "original", False, 0.01),
    ("stack", "uniform", True, PLACE_CLEARANCE),  # the old rule: 1.2 cm for every task
])
def test_a_placed_block_is_let_go_at_its_task_height(cpu, task, rule, onto, expected):
    prof = _with(cpu, world={"place_release": rule})
    assert BlockWorld(task, prof).place_release_m == expected
    assert _release_gap(prof, task, onto) == pytest.approx(expected, abs=0.003)


# --- 2. redraw rule -----------------------------------------------------------------------------
def test_a_row_scene_at_progress_2_is_kept_and_the_switch_redraws_it(cpu):
    seed = trial_seed(cpu, "row", 0)              # measured: the first drop lands at progress 2
    world = BlockWorld("row", cpu)
    assert world.reset(seed).progress == 2 and world.redraws == 0
    old = BlockWorld("row", _with(cpu, eval={"redraw_started": True}))
    assert old.reset(seed).progress == 1 and old.redraws > 0
    assert world.reset(seed, clean=True).progress == 1   # demo scenes still start at progress 1
    world.close()
    old.close()


def test_which_initial_states_are_redrawn(cpu):
    world = BlockWorld("row", cpu)
    old = BlockWorld("row", _with(cpu, eval={"redraw_started": True}))
    for w in (world, old):
        w.reset(trial_seed(cpu, "row", 2))
    line = {i: (-0.09 + 0.06 * i, 0.0, 0.025) for i in range(4)}
    _arrange(world, line)
    assert world.progress == 4 and not world._valid_initial_state(False)   # complete: nothing to do
    _arrange(world, {0: line[0], 1: line[1]})
    assert world.progress == 2 and world._valid_initial_state(False)       # started: kept
    _arrange(old, {0: line[0], 1: line[1]})
    assert not old._valid_initial_state(False)                             # the old rule redraws it
    assert not world._valid_initial_state(True)                            # and so do demo scenes
    _arrange(world, {0: (0.215, 0.0, 0.025)})
    assert not world._valid_initial_state(False)                           # a block outside the workspace
    world.close()
    old.close()


def test_a_trial_may_start_at_progress_2_and_its_record_validates(cpu, tmp_path, recwarn):
    from ssr.core.config import EnvCfg
    from ssr.harness.trial import run_trial
    from ssr.methods.scripted import OraclePolicy

    summary = run_trial("oracle", OraclePolicy("row"), "row", 0, cpu, EnvCfg(), tmp_path / "t.mcap")
    assert summary["initial_progress"] == 2 and summary["success"]
    rows = validate_trials(pd.DataFrame([summary]))
    assert rows.loc[0, "max_progress"] == 4 and rows.loc[0, "had_reversal"] == summary["had_reversal"]
    assert not [w for w in recwarn if "had_reversal" in str(w.message)]


def test_the_switches_are_in_the_fingerprint(cpu):
    def fp(profile):
        return fingerprint(trial_inputs(method="oracle", options={}, policy_seed=0, profile=asdict(profile),
                                        env={}, fold="row", trial=0, trial_seed=1, checkpoints={}, demos={}))
    base = fp(cpu)
    for switched in (_with(cpu, world={"place_release": "uniform"}), _with(cpu, eval={"redraw_started": True}),
                     _with(cpu, eval={"no_change_counts": "all"})):
        assert fp(switched) != base


# --- 3. the no-change count -----------------------------------------------------------------------
def _run(world, primitives: str):
    """Act at the empty far corner pixel (nothing changes): "g" a grasp, "p" a place with nothing
    held. Returns the StepResults up to the end of the trial."""
    out = []
    for c in primitives:
        res = world.step(Action("grasp" if c == "g" else "place", 0, 0, 0))
        out.append(res)
        if res.done:
            break
    return out


def test_places_that_change_nothing_never_end_a_trial_as_no_change(cpu):
    world = BlockWorld("stack", _with(cpu, world={"max_trial_actions": 14}))
    world.reset(trial_seed(cpu, "stack", 0))
    steps = _run(world, "p" * 20)
    assert [s.changed for s in steps] == [False] * 14 and {s.no_change_run for s in steps} == {0}
    assert steps[-1].end_reason == "budget"
    world.close()


def test_only_grasps_advance_the_count_and_the_switch_counts_every_action(cpu):
    world = BlockWorld("stack", cpu)
    world.reset(trial_seed(cpu, "stack", 0))
    steps = _run(world, "g" * 6 + "p" * 5 + "g" * 10)
    assert [s.no_change_run for s in steps] == [1, 2, 3, 4, 5, 6] + [6] * 5 + [7, 8, 9, 10, 11]
    assert steps[-1].end_reason == "no_change" and len(steps) == 16
    every = BlockWorld("stack", _with(cpu, eval={"no_change_counts": "all"}))
    every.reset(trial_seed(cpu, "stack", 0))
    steps = _run(every, "g" * 6 + "p" * 5 + "g" * 10)
    assert [s.no_change_run for s in steps] == list(range(1, 12)) and steps[-1].end_reason == "no_change"
    world.close()
    every.close()


def test_bad_switch_values_name_the_valid_ones():
    with pytest.raises(ValueError, match="place_release='low': valid: original, uniform"):
        load_profile("smoke", {"world": {"place_release": "low"}})
    with pytest.raises(ValueError, match="no_change_counts='places': valid: grasps, all"):
        load_profile("smoke", {"eval": {"no_change_counts": "places"}})
    with pytest.raises(ValueError, match="redraw_started"):
        from ssr.core.config import validate_profile
        prof = load_profile("smoke")
        validate_profile(replace(prof, eval=replace(prof.eval, redraw_started="yes")))


# --- 4. progress scoring ------------------------------------------------------------------------
@pytest.mark.parametrize("task, seq, success, raw, initial, toppled, original, project", [
    ("unstack", [2, 2, 4], False, 4, 1, True, 2, 2),    # a topple read as unstacked: second-to-last
    ("unstack", [2, 2, 3], False, 3, 1, True, 3, 2),    # original: only a 4 is corrected
    ("unstack", [2], False, 2, 1, True, 1, 1),          # the first action toppled: 1
    ("unstack", [4], False, 4, 1, False, 1, 4),         # one action, a block off the table: 1
    ("unstack", [2, 2, 4], False, 4, 1, False, 2, 4),   # failed (left the workspace) at 4
    ("unstack", [2, 3, 4], True, 4, 1, False, 4, 4),    # a success keeps its 4
    ("row", [1, 2, 1], False, 2, 1, False, 2, 2),
    ("row", [2, 2], False, 3, 3, False, 2, 3),          # original: the starting scene is not credited
    ("row", [4], True, 4, 3, False, 4, 4),
])
def test_progress_scoring_rules(task, seq, success, raw, initial, toppled, original, project):
    assert scored_max_progress("original", task, seq, success, raw, initial, toppled) == original
    assert scored_max_progress("project", task, seq, success, raw, initial, toppled) == project


def _row(task, seq, success, trial, end_reason, initial=1, had_reversal=None):
    return {"method": "ssr_ccd", "fold": task, "task": task, "env": "sim", "trial": trial, "seed": trial,
            "success": success, "n_actions": len(seq), "ideal_actions": 6, "max_progress": max([initial, *seq]),
            "progress_seq": seq, "had_reversal": had_reversal, "train_steps": 0, "annotated_actions": 0,
            "end_reason": end_reason, "initial_progress": initial}


def test_validated_rows_are_scored_once_and_keep_the_raw_value():
    rows = pd.DataFrame([_row("unstack", [2, 2, 4], False, 0, "topple"),
                         _row("unstack", [3], False, 1, "left_workspace"),
                         _row("unstack", [2, 2, 3], False, 2, "topple"),
                         _row("row", [2, 2, 3, 3, 4], True, 3, "success", initial=2)])
    out = validate_trials(rows)
    assert out["max_progress"].tolist() == [2, 1, 3, 4]
    assert out["max_progress_raw"].tolist() == [4, 3, 3, 4] and set(out["topple_scoring"]) == {"original"}
    again = validate_trials(out)                                      # validated twice: the same
    assert again["max_progress"].tolist() == [2, 1, 3, 4]
    proj = validate_trials(out, topple_scoring="project")             # rescored from the raw values
    assert proj["max_progress"].tolist() == [2, 3, 2, 4]
    assert validate_trials(proj)["max_progress"].tolist() == [2, 3, 2, 4]   # keeps its rule
    with pytest.raises(ValueError, match="valid: original, project"):
        validate_trials(rows, topple_scoring="max")


def test_a_first_action_that_undoes_the_starting_progress_is_a_reversal(recwarn):
    rows = pd.DataFrame([_row("row", [1, 2], False, 0, "budget", initial=2, had_reversal=True),
                         _row("row", [2, 3], False, 1, "budget", initial=2, had_reversal=False)])
    out = validate_trials(rows)
    assert out["had_reversal"].tolist() == [True, False]
    assert not [w for w in recwarn if "had_reversal" in str(w.message)]


def test_tables_take_the_scoring_switch(tmp_path, capsys):
    from analysis import tables
    pd.DataFrame([_row("unstack", [2, 2, 3], False, 0, "topple")]).to_csv(tmp_path / "t.csv", index=False)
    for rule, progress in (("original", 0.75), ("project", 0.5)):
        assert tables.main(["--trials", str(tmp_path / "t.csv"), "--format", "json",
                            "--topple-scoring", rule]) == 0
        doc = __import__("json").loads(capsys.readouterr().out)
        assert [r["progress"] for r in doc["table2"]] == [progress]
    with pytest.raises(SystemExit):
        tables.main(["--trials", str(tmp_path / "t.csv"), "--topple-scoring", "max"])
