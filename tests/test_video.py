"""ssr.viz.video: one frame per step, the Fig. 5 marks where the layout puts them, folders of runs."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from ssr import records as R

av = pytest.importorskip("av")
sys.path.insert(0, str(Path(__file__).parent))

from ssr.viz import fig5, rerun as view, video  # noqa: E402  (after the importorskip: ssr.viz.video imports av)
from test_view import PX, write  # noqa: E402  (after the sys.path edit)


def n_frames(mp4: Path) -> tuple[int, tuple[int, int]]:
    with av.open(str(mp4)) as c:
        frames = [f for f in c.decode(video=0)]
    return len(frames), (frames[0].height, frames[0].width)


def test_video_has_one_frame_per_step(tmp_path):
    a = tmp_path / "trial_003.mcap"
    write(a, 3, n_steps=5)
    out = video.write_trial_video(a, tmp_path / "v" / "t.mp4")
    assert out == tmp_path / "v" / "t.mp4" and not list((tmp_path / "v").glob("*.tmp*"))
    n, (h, w) = n_frames(out)
    assert n == len(R.read_trial(a).steps) == 5 and h % 2 == 0 and w % 2 == 0


def test_frame_draws_the_marks_at_the_layout_positions(tmp_path):
    a = tmp_path / "trial_000.mcap"
    write(a, 0, n_steps=2)
    trial = R.read_trial(a)
    frames, r = video.trial_frames(trial)
    assert len(frames) == 2 and r.s == 16                      # 16 px heightmaps scaled 16x
    f = frames[1]                                              # step 1 chose pair A: a_d (3.5, 2.5), a_l (23.5, 10.5)
    x0, y0 = video.PAD, r.top_y
    at = lambda q: (int(y0 + r.s * q[1]), int(x0 + r.s * q[0]))  # noqa: E731  (row, col) of a layout point
    assert tuple(f[at((3.5, 2.5))]) == (255, 255, 255)                        # the a_d dot
    assert tuple(f[at((23.5, 10.5))]) == video.MATCH_RGB[True]                 # the a_l dot of the chosen pair
    lay = fig5.Layout.for_px(PX)
    demo = trial.images["/pairs/0/demo_color"][1]
    assert tuple(f[at((10.5, 12.5))]) == tuple(demo[12, 10])                    # demo pixel (12, 10), unmarked there
    assert tuple(f[at((lay.live_x0 + 10.5, 14.5))]) == tuple(trial.images["/live/color"][1][14, 10])
    png = tmp_path / "f.png"
    assert view.main([str(a), "--png", str(png), "--step", "1"]) == 0
    assert np.array_equal(np.asarray(Image.open(png).convert("RGB")), f)      # the same frame, lossless
    assert view.main([str(a), "--png", str(png), "--step", "9"]) == 2           # no such step


def test_cli_video_folder_writes_one_per_trial(tmp_path, capsys):
    runs = tmp_path / "runs"
    write(runs / "ssr_ccd" / "row" / "trial_000.mcap", 0, n_steps=2)
    write(runs / "ssr_ccd" / "row" / "s2" / "trial_001.mcap", 1, n_steps=3)
    assert view.main([str(runs), "--video", str(tmp_path / "vids")]) == 0
    got = sorted(p.relative_to(tmp_path / "vids").as_posix() for p in (tmp_path / "vids").rglob("*.mp4"))
    assert got == ["ssr_ccd/row/s2/trial_001.mp4", "ssr_ccd/row/trial_000.mp4"]
    assert n_frames(tmp_path / "vids" / "ssr_ccd/row/s2/trial_001.mp4")[0] == 3
    assert view.main([str(runs), "--video", str(tmp_path / "one.mp4")]) == 2          # two trials, one file
    assert "give a folder" in capsys.readouterr().err
    assert view.main([str(runs), "--seed", "2", "--video", str(tmp_path / "one.mp4")]) == 0
    assert n_frames(tmp_path / "one.mp4")[0] == 3


def test_committed_example_video_frame_count(tmp_path):
    example = Path(__file__).resolve().parent.parent / "results" / "cpu-v1" / "examples" / "ssr_ccd-row-000.mcap"
    if not example.exists():
        pytest.skip("no committed example record")
    n, _ = n_frames(video.write_trial_video(example, tmp_path / "ex.mp4"))
    assert n == len(R.read_trial(example, images=False).steps) == 19
