"""ssr.view: two synthetic trials converted to .rrd and read back with rerun.chunk.RrdReader."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ssr import record as R

rr = pytest.importorskip("rerun")
from rerun.chunk import RrdReader  # noqa: E402

from ssr import view  # noqa: E402

PX = 16
ROW = {k: 0 for k in R.ROW_FIELDS}


def write(path: Path, trial_id: int, seed: int, n_steps: int = 3, chunk_size: int = 1 << 20) -> list[dict]:
    """A trial with 2 pairs per step (the second step's pair 0 has no rematch); returns the decisions."""
    rng = np.random.default_rng(seed)
    decisions = []
    meta = {"trial": {"method": "ssr_ccd", "task": "row", "trial": trial_id, "seed": seed}, "config": {"px": PX}}
    with R.TrialWriter(path, meta, chunk_size=chunk_size) as w:
        for s in range(n_steps):
            w.log_observation(s, rng.integers(0, 256, (PX, PX, 3), dtype=np.uint8), rng.random((PX, PX), dtype=np.float32))
            pairs = [{"policy": "row", "demo": d, "demo_color": rng.integers(0, 256, (PX, PX, 3), dtype=np.uint8),
                      "a_d_px": rng.integers(0, PX, 2).tolist(), "a_l_px": rng.integers(0, PX, 2).tolist(),
                      "a_rematch_px": None if (s, d) == (1, 0) else rng.integers(0, PX, 2).tolist(),
                      "l2cd": 0.5, "ccd": 0.01 * (s + d + 1)} for d in range(2)]
            decision = {"pairs": pairs, "chosen": (s + seed) % 2}
            w.log_decision(s, decision)
            decisions.append(decision)
            w.log_step(s, {"primitive": "grasp", "progress_before": 1, "progress_after": 1 + s % 2, "reversal": s == 2})
        w.log_summary({**ROW, "trial": trial_id})
    return decisions


def chunks_by_entity(rrd: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    for ch in RrdReader(rrd).stream().to_chunks():
        out.setdefault(str(ch.entity_path), []).append(ch.to_record_batch().to_pydict())
    return out


def column(batches: list[dict], name: str) -> list:
    """All (step, value) rows of a component column over the chunks of one entity, by step."""
    rows = [(step, v) for b in batches if name in b for step, v in zip(b["step"], b[name])]
    return sorted(rows, key=lambda r: r[0])


def test_convert_arrows_carry_recorded_coordinates(tmp_path):
    a, b = tmp_path / "trial_005.mcap", tmp_path / "trial_009.mcap"
    dec = {5: write(a, 5, seed=0), 9: write(b, 9, seed=1)}
    rrd = view.convert([a, b], tmp_path / "out.rrd")
    ents = chunks_by_entity(rrd)
    n_arrows = 0
    for k, decisions in dec.items():
        for j in range(2):
            got = column(ents.get(f"/trial_{k}/pairs/{j}/rematch", []), "Arrows2D:origins")
            vecs = dict(column(ents.get(f"/trial_{k}/pairs/{j}/rematch", []), "Arrows2D:vectors"))
            labels = dict(column(ents.get(f"/trial_{k}/pairs/{j}/rematch", []), "Arrows2D:labels"))
            want_steps = [s for s, d in enumerate(decisions) if d["pairs"][j]["a_rematch_px"] is not None]
            assert [s for s, _ in got] == want_steps
            for s, origins in got:
                pair = decisions[s]["pairs"][j]
                (r, c), (r2, c2) = pair["a_d_px"], pair["a_rematch_px"]
                assert origins == [[c + 0.5, r + 0.5]]
                assert vecs[s] == [[float(c2 - c), float(r2 - r)]]
                assert labels[s] == [f"row/demo{j} CCD {pair['ccd']:.3f} m"]
                n_arrows += 1
    assert n_arrows == 2 * (3 + 3 - 1)


def test_convert_logs_images_candidates_metrics(tmp_path):
    a = tmp_path / "t.mcap"
    decisions = write(a, 2, seed=3)
    rec = R.read_trial(a)
    ents = chunks_by_entity(view.convert([a], tmp_path / "t.rrd"))
    assert {"/trial_2/live/color", "/trial_2/height", "/trial_2/pairs/1/demo", "/trial_2/metadata",
            "/trial_2/metrics/progress", "/trial_2/metrics/ccd", "/trial_2/log"} <= set(ents)
    depth = column(ents["/trial_2/height"], "DepthImage:buffer")
    assert [s for s, _ in depth] == [0, 1, 2]
    assert np.array_equal(np.frombuffer(bytes(depth[1][1][0]), np.float32).reshape(PX, PX),
                          rec.images["/live/depth"][1])
    cands = dict(column(ents["/trial_2/live/candidates"], "Points2D:positions"))
    colours = dict(column(ents["/trial_2/live/candidates"], "Points2D:colors"))
    for s, d in enumerate(decisions):
        assert cands[s] == [[p["a_l_px"][1] + 0.5, p["a_l_px"][0] + 0.5] for p in d["pairs"]]
        hot = colours[s][d["chosen"]]
        assert hot != colours[s][1 - d["chosen"]] and hot == int.from_bytes(bytes([*view.CHOSEN_RGB, 255]), "big")
    ccd = [v for _, v in column(ents["/trial_2/metrics/ccd"], "Scalars:scalars")]
    assert ccd == [[d["pairs"][d["chosen"]]["ccd"]] for d in decisions]


def test_convert_recovers_truncated_file_with_warning(tmp_path):
    a = tmp_path / "t.mcap"
    write(a, 1, seed=4, n_steps=4, chunk_size=1500)
    cut = tmp_path / "cut.mcap"
    data = a.read_bytes()
    cut.write_bytes(data[: int(len(data) * 0.6)])
    with pytest.warns(UserWarning, match="truncated"):
        rrd = view.convert([cut], tmp_path / "cut.rrd")
    ents = chunks_by_entity(rrd)
    n_recovered = len(R.recover_trial(cut).images["/live/color"])
    assert 0 < n_recovered < 4
    assert len(column(ents["/trial_1/live/color"], "Image:buffer")) == n_recovered


def test_blueprint_has_one_column_per_trial(tmp_path):
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    write(a, 0, seed=0)
    write(b, 0, seed=1)  # same trial index: fall back to file order
    assert view.trial_keys([R.read_trial(a), R.read_trial(b)]) == [0, 1]
    bp = view.blueprint([("/trial_0", 2), ("/trial_1", 0)])
    top = bp.root_container
    assert isinstance(top, rr.blueprint.Horizontal) and len(top.contents) == 2
    first, second = top.contents
    assert [type(c).__name__ for c in first.contents] == ["Horizontal", "Grid", "TimeSeriesView", "Tabs"]
    assert len(first.contents[1].contents) == 2
    assert [type(c).__name__ for c in second.contents] == ["Horizontal", "TimeSeriesView", "Tabs"]
    reader = RrdReader(view.convert([a, b], tmp_path / "ab.rrd"))
    (store,) = reader.blueprints()
    assert store.application_id == view.APP_ID
    origins = {o for ch in reader.stream(store=store).to_chunks()
               for o in sum(ch.to_record_batch().to_pydict().get("ViewBlueprint:space_origin", []), [])}
    assert {"/trial_0/live", "/trial_1/live", "/trial_0/pairs/0", "/trial_1/pairs/1", "/trial_0/metrics",
            "/trial_1/log", "/trial_0/metadata", "/trial_1/height"} <= origins
