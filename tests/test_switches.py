"""analysis/switches.py pairs a switched run with the default run on identical scenes."""
import pandas as pd
import pytest

from analysis.switches import paired_effect


def _rows(successes, fold="row", method="ssr_ccd", profile="cpu"):
    return pd.DataFrame({"method": method, "fold": fold, "env": "sim", "policy_seed": 0, "profile": profile,
                         "trial": range(len(successes)), "success": successes})


def test_pairs_on_scene_and_counts_discordant_trials():
    base = pd.concat([_rows([True, True, False, False]), _rows([True], method="spot_q")])
    switched = _rows([True, False, False, True, True])          # trial 4 has no default partner
    eff = paired_effect(base, switched, "ssr_ccd")
    assert eff["pairs"] == 4 and eff["tasks"] == {"row": (4, 2, 2)}
    b01, b10, p = eff["mcnemar"]
    assert (b01, b10) == (1, 1) and p == pytest.approx(1.0)
    # The same trial indices of another profile are other scenes: never paired.
    assert paired_effect(base, _rows([True] * 4, profile="smoke"), "ssr_ccd")["pairs"] == 0
