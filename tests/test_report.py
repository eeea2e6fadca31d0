"""analysis/report.py: a self-contained HTML report, checked as HTML and as rendered by headless
Chromium (screenshot and DOM after the inline JavaScript ran)."""
from __future__ import annotations

import html
import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from analysis import report
from test_metrics import trial  # tests/ is on sys.path (rootdir import mode)

RED = (230, 20, 20)


def heightmap(k: int) -> tuple[np.ndarray, np.ndarray]:
    """A 32 px grey table with one red block whose place depends on k."""
    color = np.full((32, 32, 3), 110, np.uint8)
    r = 4 + 3 * k
    color[r:r + 8, 6:14] = RED
    return color, np.zeros((32, 32), np.float32)


def write_runs(root: Path) -> list[dict]:
    """ssr_ccd (records whose decisions carry n_tied) and ssr_l2cd (without), policy seeds 0 and
    1 in the OUT/<method>/<fold>/s<k>/ layout, 2 trials each; one record has a video and an rrd."""
    record = pytest.importorskip("ssr.records")
    rows = []
    for m in ("ssr_ccd", "ssr_l2cd"):
        for s in (0, 1):
            for t in range(2):
                ok = (t + s) % 2 == 0
                seq = [1, 2, 3, 4] if ok else [1, 2, 1, 2, 2]
                row = trial(m, "row", seq, ok, t, policy_seed=s, profile="smoke",
                            end_reason="success" if ok else "budget")
                row["progress_seq"] = seq
                path = root / m / "row" / f"s{s}" / f"trial_{t:03d}.mcap"
                with record.TrialWriter(path, {"trial": row}) as w:
                    for step in range(len(seq)):
                        w.log_observation(step, *heightmap(step))
                        w.log_decision(step, {"n_tied": 2 if step == 0 else 1} if m == "ssr_ccd"
                                       else {})
                        w.log_step(step, {"progress_after": seq[step]})
                    w.log_observation(len(seq), *heightmap(len(seq)))
                    w.log_summary(row)
                rows.append(dict(row, path=path.relative_to(root).as_posix()))
    target = root / "ssr_ccd" / "row" / "s1" / "trial_001.mcap"
    target.with_suffix(".mp4").write_bytes(b"\x00")
    target.with_name(target.name + ".rrd").write_bytes(b"\x00")
    return rows


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> tuple[Path, list[dict], str]:
    root = tmp_path_factory.mktemp("report")
    rows = write_runs(root / "runs")
    assert report.main([str(root / "runs"), "--out", str(root / "out")]) == 0
    return root, rows, (root / "out" / "index.html").read_text(encoding="utf-8")


def test_helpers_by_hand(tmp_path: Path) -> None:
    assert report.tie_rate([{"n_tied": 2}, {"n_tied": 1}, {"n_tied": 1}, {}]) == pytest.approx(1 / 3)
    assert report.tie_rate([{}, {"chosen": 0}]) is None  # older records: no n_tied
    rec = tmp_path / "trial_000.mcap"
    rec.write_bytes(b"")
    assert report.beside(rec, ".mp4") is None
    (tmp_path / "trial_000.mp4").write_bytes(b"")
    assert report.beside(rec, ".mp4") == tmp_path / "trial_000.mp4"
    (tmp_path / "trial_000.mcap.mp4").write_bytes(b"")
    assert report.beside(rec, ".mp4") == tmp_path / "trial_000.mcap.mp4"


def test_html_is_self_contained_with_every_trial(built) -> None:
    root, rows, page = built
    assert not re.search(r"""(src|href)=["']?(https?:)?//""", page)  # no CDN, no network
    assert "<script>" in page and "<script src" not in page
    body = page.split('id="trial-table"')[1]
    assert body.count("<tr data-method=") == len(rows) == 8
    assert body.count('src="data:image/png;base64,') == 8  # a thumbnail per record
    assert page.count('alt="Figure 6" src="data:image/png;base64,') == 1
    assert page.count('alt="performance profiles" src="data:image/png;base64,') == 1
    # Links are relative to the report and point at real files.
    links = re.findall(r'<a href="([^"]+)"[^>]*>(video|rrd|mcap)</a>', body)
    assert sorted(k for _, k in links).count("mcap") == 8
    assert {k for _, k in links} == {"video", "rrd", "mcap"}
    for href, _ in links:
        assert (root / "out" / html.unescape(href)).resolve().is_file(), href
    # Tie rate: ssr_ccd's first decision of each trial is tied (1 of 4 or 5), ssr_l2cd has none.
    ccd = [r for r in body.split("<tr ")[1:] if 'data-method="ssr_ccd"' in r]
    assert all(re.search(r'<td data-v="0\.2\d+">0\.2\d</td>', r) for r in ccd)
    l2 = [r for r in body.split("<tr ")[1:] if 'data-method="ssr_l2cd"' in r]
    assert all('<td data-v=""></td><td><img' in r for r in l2)
    # Two seeds: a Seeds column; the paper's values in grey beside ours; the profile warning.
    assert "<th>Seeds</th>" in page and '<span class="paper">(paper 0.30, ' in page
    assert '<p class="warn">warning: profile smoke is compared with the paper' in page


def chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        if shutil.which(name):
            return shutil.which(name)
    return None


def run_chromium(args: list[str], tmp: Path) -> subprocess.CompletedProcess:
    exe = chromium()
    if exe is None:
        pytest.skip("no headless Chromium (apt-get install -y chromium)")
    cmd = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
           "--no-first-run", f"--user-data-dir={tmp / 'profile'}", "--window-size=1400,3200"]
    return subprocess.run(cmd + args, capture_output=True, text=True, timeout=120, cwd=tmp)


def dom(url: str, tmp: Path) -> str:
    proc = run_chromium(["--dump-dom", url], tmp)
    assert proc.returncode == 0, proc.stderr[-1000:]
    return proc.stdout


def test_report_renders_in_headless_chromium(built, tmp_path: Path) -> None:
    from PIL import Image

    root, rows, _ = built
    url = (root / "out" / "index.html").resolve().as_uri()
    shot = tmp_path / "shot.png"
    proc = run_chromium([f"--screenshot={shot}", url], tmp_path)
    assert proc.returncode == 0 and shot.is_file(), proc.stderr[-1000:]
    img = np.asarray(Image.open(shot).convert("RGB")).astype(int)
    assert img.std() > 20  # not a blank page
    page = dom(url, tmp_path)
    layout = json.loads(html.unescape(re.search(r'data-layout="([^"]+)"', page).group(1)))
    assert re.search(r'id="shown">8 of 8 trials shown<', page)  # the script ran

    def region(name: str) -> np.ndarray:
        b = layout[name]
        y0, y1, x0, x1 = int(b["y"]), int(b["y"] + b["h"]), int(b["x"]), int(b["x"] + b["w"])
        assert y1 <= img.shape[0] and x1 <= img.shape[1], (name, b, img.shape)
        return img[y0:y1, x0:x1]

    tables, trials = region("tables"), region("trials")
    for name, part in (("tables", tables), ("trials", trials)):
        ink = (part.sum(axis=2) < 3 * 120).mean()  # dark text and rules
        assert ink > 0.01, (name, ink)
    red = (trials[..., 0] > 180) & (trials[..., 1] < 80) & (trials[..., 2] < 80)
    assert red.sum() > 8 * 50  # the red block of eight thumbnails
    assert not ((tables[..., 0] > 180) & (tables[..., 1] < 80) & (tables[..., 2] < 80)).any()


def test_filters_and_sorting_in_the_browser(built, tmp_path: Path) -> None:
    root, rows, _ = built
    url = (root / "out" / "index.html").resolve().as_uri()
    page = dom(url + "?method=ssr_l2cd&seed=1", tmp_path)
    assert re.search(r'id="shown">2 of 8 trials shown<', page)
    shown = [r for r in page.split('<tr data-method=')[1:] if 'style="display: none;"' not in r]
    assert len(shown) == 2 and all(r.startswith('"ssr_l2cd"') and 'data-policy-seed="1"' in r
                                   for r in shown)
    page = dom(url + "?success=0&sort=actions&desc=1", tmp_path)
    assert re.search(r'id="shown">4 of 8 trials shown<', page)
    order = re.findall(r'<tr data-method="[^"]+" data-fold[^>]*data-success="(\d)"[^>]*>'
                       r'(?:<td[^>]*>[^<]*</td>){7}<td data-v="(\d+)"', page)
    assert [int(n) for _, n in order] == sorted((int(n) for _, n in order), reverse=True)
    assert [s for s, _ in order][:4] == ["0"] * 4  # the failures (5 actions) sort first


def test_bad_out_gives_one_line(tmp_path: Path, capsys) -> None:
    afile = tmp_path / "afile"
    afile.write_text("x")
    assert report.main([str(tmp_path), "--out", str(afile)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "is a file, not a folder" in err
