"""Overfit check: on one synthetic demo a briefly trained tiny TransporterNet reproduces its own
demo grasp and place actions (pixel within 1 px, exact rotation) on the demo scenes.

Kept apart from test_transporter_train.py (whose synthetic demo it reuses) because it trains for
~30 s on one thread."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from ssr.methods.transporter.network import preprocess
from ssr.methods.transporter.train import samples_from_demos, train
from test_transporter_train import PX, profile, synthetic_demo  # tests/ is on sys.path (pytest rootdir-less import)

torch.set_num_threads(1)


@pytest.mark.slow
def test_overfit_reproduces_demo_actions(tmp_path):
    demo, prof = synthetic_demo(), profile()
    res = train([demo], prof, steps=450, run_dir=tmp_path / "run", checkpoint_path=None, augment=False, lr=1e-3,
                progress=False)
    model = res.model.eval()
    for s in samples_from_demos([demo], PX, prof.world.n_rotations):
        pred = model.predict(preprocess(s.color, s.height))
        for got, want in ((pred["pick"], s.pick), (pred["place"], s.place)):
            assert got["rot"] == want.rot, (s.step_index, pred, want)
            assert abs(got["row"] - want.row) <= 1 and abs(got["col"] - want.col) <= 1, (s.step_index, pred, want)
    assert np.mean([sum(x) for x in res.losses[-20:]]) < 0.5 * np.mean([sum(x) for x in res.losses[:20]])
