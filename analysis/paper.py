"""The paper's reported values, as fractions (0.36, not 36 %), for comparison with ours.

Source: ``shared/paper/see-spot-run-appendix.txt`` (Table 4, Table 5 and the per-task text of
Sec. C.3, which is the only place Table 2's values appear). ``None`` means the paper does not
report the value. Known inconsistencies in the paper, kept as printed:

- Sec. C.3 prose gives SSR-CCD a 29 % recovery rate; Table 4 prints 19 %. We store Table 4's.
  (The mean of the three per-task recoveries in C.3 is 22 %; for L2CD and TransporterNet the
  mean of the per-task recoveries does match Table 4.)
- Sec. C.4 prose gives the real average progress as 84 % and recovery 35 %; Table 5 prints
  82 % and 33 %. We store Table 5's.
- Sim Stack recoveries in C.3 (24 %, 0 %, 12 %) equal the trial rates; stored as printed.

Trial counts (``trials``) are not printed in the appendix; the original code runs 50 sim trials
per task and 10 real trials (``docs/original_protocol.md`` §7), consistent with every
printed percentage. Table 4 counts the three compared methods over four tasks (200); the
Good Robot row's count is unknown.
"""
from __future__ import annotations

# Row order of every table and figure: the paper's methods as in its tables, then ours.
METHOD_ORDER = ("transporter", "ssr_l2cd", "ssr_ccd", "ssr_l2cd_ft", "ssr_ccd_ft", "spot_q", "oracle",
                "random")

# Our method name -> the paper's row label. oracle and random have no paper values.
METHOD_LABELS: dict[str, str] = {
    "transporter": "TransporterNet",
    "ssr_l2cd": "L2 Consistency Dist.",
    "ssr_ccd": "See-Spot-Run",
    "spot_q": "Good Robot",
}

# Keys the paper can report, per table (shared with analysis.tables for paper_<key> columns).
TABLE2_KEYS = ("trials", "success_rate", "action_efficiency", "progress", "progress_se",
               "recovery", "train_steps", "annotated_actions")
EFFICIENCY_KEYS = ("success_per_train_step", "progress_per_train_step",
                   "success_per_annotated_action", "progress_per_annotated_action")
TABLE4_KEYS = TABLE2_KEYS + EFFICIENCY_KEYS
TABLE5_KEYS = TABLE2_KEYS

SIM_TRIALS_PER_TASK = 50
REAL_TRIALS_PER_TASK = 10


def _row(keys: tuple[str, ...], **values: float | None) -> dict[str, float | None]:
    unknown = set(values) - set(keys)
    if unknown:
        raise KeyError(f"not a paper metric: {sorted(unknown)}")
    return {k: values.get(k) for k in keys}


def _t2(success: float, progress: float, recovery: float | None) -> dict[str, float | None]:
    return _row(TABLE2_KEYS, trials=SIM_TRIALS_PER_TASK, success_rate=success,
                progress=progress, recovery=recovery)


# Table 2 (Sec. C.3 text): (method, task) -> values. Efficiency and SE are not in the text.
TABLE2: dict[tuple[str, str], dict[str, float | None]] = {
    ("ssr_ccd", "stack"): _t2(0.24, 0.75, 0.24),
    ("ssr_l2cd", "stack"): _t2(0.00, 0.51, 0.00),
    ("transporter", "stack"): _t2(0.12, 0.51, 0.12),
    ("ssr_ccd", "unstack"): _t2(0.66, 0.82, None),
    ("ssr_l2cd", "unstack"): _t2(0.38, 0.76, None),
    ("transporter", "unstack"): _t2(0.86, 0.94, None),
    ("ssr_ccd", "row"): _t2(0.30, 0.81, 0.28),
    ("ssr_l2cd", "row"): _t2(0.06, 0.73, 0.07),
    ("transporter", "row"): _t2(0.02, 0.24, 0.02),
    ("ssr_ccd", "vertical_square"): _t2(0.24, 0.79, 0.14),
    ("ssr_l2cd", "vertical_square"): _t2(0.08, 0.67, 0.07),
    ("transporter", "vertical_square"): _t2(0.20, 0.32, 0.09),
}

# Table 4: method -> averages over the four folds, costs and the four efficiency columns.
TABLE4: dict[str, dict[str, float | None]] = {
    "transporter": _row(
        TABLE4_KEYS, trials=4 * SIM_TRIALS_PER_TASK, success_rate=0.30, action_efficiency=0.35,
        progress=0.50, progress_se=0.03, recovery=0.08, train_steps=40_000, annotated_actions=12,
        success_per_train_step=0.0000075, progress_per_train_step=0.000013,
        success_per_annotated_action=0.025, progress_per_annotated_action=0.04),
    "ssr_l2cd": _row(
        TABLE4_KEYS, trials=4 * SIM_TRIALS_PER_TASK, success_rate=0.13, action_efficiency=0.30,
        progress=0.67, progress_se=0.01, recovery=0.05, train_steps=0, annotated_actions=12,
        success_per_train_step=0.13, progress_per_train_step=0.67,
        success_per_annotated_action=0.011, progress_per_annotated_action=0.06),
    "ssr_ccd": _row(
        TABLE4_KEYS, trials=4 * SIM_TRIALS_PER_TASK, success_rate=0.36, action_efficiency=0.41,
        progress=0.79, progress_se=0.01, recovery=0.19, train_steps=0, annotated_actions=12,
        success_per_train_step=0.36, progress_per_train_step=0.79,
        success_per_annotated_action=0.030, progress_per_annotated_action=0.07),
    "spot_q": _row(
        TABLE4_KEYS, success_rate=0.91, action_efficiency=0.57, progress=0.96, progress_se=0.01,
        recovery=0.90, train_steps=120_000, annotated_actions=40_000,
        success_per_train_step=0.0000076, progress_per_train_step=0.000008,
        success_per_annotated_action=0.000023, progress_per_annotated_action=0.000024),
}


def _t5(success: float, eff: float, progress: float, se: float,
        recovery: float | None) -> dict[str, float | None]:
    return _row(TABLE5_KEYS, trials=REAL_TRIALS_PER_TASK, success_rate=success,
                action_efficiency=eff, progress=progress, progress_se=se, recovery=recovery)


# Table 5 (real robot, SSR-CCD): task (or "average") -> values.
TABLE5: dict[str, dict[str, float | None]] = {
    "stack": _t5(0.30, 0.25, 0.80, 0.05, 0.22),
    "unstack": _t5(0.90, 0.86, 0.97, 0.03, None),
    "row": _t5(0.30, 0.28, 0.77, 0.07, 0.66),
    "vertical_square": _t5(0.10, 0.27, 0.75, 0.04, 0.10),
    "average": _t5(0.40, 0.42, 0.82, 0.03, 0.33),
}
TABLE5["average"]["trials"] = 4 * REAL_TRIALS_PER_TASK


def table2_values(method: str, task: str) -> dict[str, float | None]:
    """The paper's Table 2 values for one cell (all None when the paper has none)."""
    return dict(TABLE2.get((method, task), dict.fromkeys(TABLE2_KEYS)))


def table4_values(method: str) -> dict[str, float | None]:
    """The paper's Table 4 row for one method (all None when the paper has none)."""
    return dict(TABLE4.get(method, dict.fromkeys(TABLE4_KEYS)))


def table5_values(task: str) -> dict[str, float | None]:
    """The paper's Table 5 row for a task or "average" (all None when unknown)."""
    return dict(TABLE5.get(task, dict.fromkeys(TABLE5_KEYS)))


# The orderings between methods that the paper's Table 2 shows (issue 10 checks each per training
# seed): (better, relation, worse, tasks). ">=" lets a tie hold.
ORDERINGS: tuple[tuple[str, str, str, tuple[str, ...]], ...] = (
    ("ssr_ccd", ">", "ssr_l2cd", ("stack", "row", "unstack", "vertical_square")),
    ("ssr_ccd", ">", "transporter", ("row", "vertical_square")),
    ("transporter", ">=", "ssr_ccd", ("unstack",)),
)
