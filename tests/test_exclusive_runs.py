"""Two training runs never write one checkpoint (issue 23, RACE/PC): each run holds the claim of
its product (ssr.harness.claims.exclusive), as the sweep claims trials."""
from __future__ import annotations

import json
import socket

import pytest

from conftest import run_cli
from ssr.harness.claims import _boot_id, claim_path, exclusive, try_claim
from ssr.harness.sweeper import JobFailed


def test_a_held_product_stops_the_second_run_and_a_dead_holder_is_taken_over(tmp_path):
    product = tmp_path / "spotq-row-s0.pt"
    with exclusive(product, "row seed 0"):
        assert claim_path(product).exists()
        with pytest.raises(JobFailed, match=r"row seed 0: another run \(pid \d+ on .*\) is writing"):
            with exclusive(product, "row seed 0"):
                pass
    assert not claim_path(product).exists()                     # released
    dead = {"pid": 999999999, "host": socket.gethostname(), "boot_id": _boot_id(), "start": 1}
    claim_path(product).write_text(json.dumps(dead))
    with exclusive(product, "row seed 0"):                       # a dead run's claim is taken over
        pass


@pytest.mark.slow
@pytest.mark.parametrize("app, args, product", [
    ("ssr.pretrain", ["task=row", "seed=0", "profile.spotq.train_actions=2"], "smoke/spotq-row-s0.pt"),
    ("ssr.train_transporter", ["fold=row", "seed=0", "steps=1"], "smoke/transporter-row-s0.pt"),
])
def test_a_second_training_of_one_checkpoint_is_one_line(tmp_path, app, args, product):
    held = try_claim(tmp_path / "ck" / product, tmp_path / "ck" / "smoke")
    with held:
        proc = run_cli("-m", app, *args, "profile=smoke", f"checkpoint_dir={tmp_path / 'ck'}",
                       f"run_dir={tmp_path / 'runs'}", "progress_bar=false")
    lines = [x for x in proc.stderr.splitlines() if "another run" in x]
    assert proc.returncode == 1 and len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert not (tmp_path / "ck" / product).exists()
