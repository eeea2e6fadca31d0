"""The benchmark scripts run and print the figures docs/measurements.md quotes (values are not timed here)."""

import pytest

from ssr.bench.cli import main as bench_main
from ssr.bench.spotq import bench_spotq


@pytest.mark.slow   # ~5 s (three timed training runs)
def test_bench_spotq_reports_median_of_repeats():
    out = bench_spotq("smoke", train_actions=4, paper_rotations=0, threads=1, repeats=3)
    assert len(out["train_actions_per_s_runs"]) == 3
    assert out["train_actions_per_s"] == sorted(out["train_actions_per_s_runs"])[1]
    assert out["train_actions"] == 4 and out["train_steps"] >= 4
    assert out["train_actions_per_cpu_s"] > 0 and out["forward_ms"] > 0 and out["train_step_ms"] > 0


def test_bench_cli_rejects_unknown_option(capsys):
    assert bench_main(["spotq", "repeat=3"]) == 2
    assert "unknown option(s) ['repeat']" in capsys.readouterr().err
    assert bench_main(["nope"]) == 2


def test_bench_cli_spotq_threads_must_be_positive(capsys):
    assert bench_main(["spotq", "threads=0"]) == 2
    assert "threads=0: must be >= 1" in capsys.readouterr().err
