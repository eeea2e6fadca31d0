"""End-to-end on the smoke profile: shipped checkpoints + demos -> sweep -> MCAP -> tables -> viewer."""
import json

import pytest

from conftest import run_cli
from ssr.records import read_trial

METHODS = "ssr_ccd,ssr_l2cd,spot_q,transporter,oracle"


def run(*cmd):
    return run_cli(*cmd, timeout=900, check=True)


@pytest.mark.slow
def test_smoke_sweep_tables_and_viewer(tmp_path):
    out = tmp_path / "runs"
    run("-m", "ssr.sweep", f"method={METHODS}", "fold=all", "trials=1", "profile=smoke", f"out={out}",
        "progress_bar=false")
    rows = [json.loads(line) for line in (out / "index.jsonl").read_text().splitlines()]
    assert len(rows) == 5 * 4
    assert {r["method"] for r in rows} == set(METHODS.split(","))
    assert all(r["train_steps"] == 0 and r["annotated_actions"] == 12 for r in rows if r["method"].startswith("ssr"))
    assert all(r["train_steps"] > 0 for r in rows if r["method"] in ("spot_q", "transporter"))

    rec = read_trial(out / "ssr_ccd" / "row" / "s0" / "trial_000.mcap")
    d = rec.decisions[0]
    assert len(d["policies"]) == 3 and "row" not in d["policies"]           # leave-one-out: M = 3
    assert len(d["demos"]) == 2 and len(d["pairs"]) == 6
    assert {"C", "A", "l2cd", "ccd", "chosen_pair", "a_d", "a_l", "a_rematch"} <= set(d)
    assert rec.annotations["/pairs/0/rematch"]                              # the arrows are in the record
    assert rec.metadata["provenance"]["checkpoints"]                        # checkpoint sha256s recorded

    proc = run("analysis/tables.py", str(out), "--format", "json", "--out", str(tmp_path / "tables"))
    tables = json.loads(proc.stdout)
    assert {r["method"] for r in tables["table4"]} == set(METHODS.split(","))
    assert (tmp_path / "tables" / "figure6.png").stat().st_size > 1000

    run("-m", "ssr.view", str(out / "ssr_ccd" / "row" / "s0" / "trial_000.mcap"),
        str(out / "ssr_l2cd" / "row" / "s0" / "trial_000.mcap"), "--save", str(tmp_path / "v.rrd"))
    assert (tmp_path / "v.rrd").stat().st_size > 1000
