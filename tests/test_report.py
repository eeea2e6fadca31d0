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
    hydra = root / ".hydra" / "20260101-120000"   # what `python -m ssr.sweep` leaves in OUT
    hydra.mkdir(parents=True)
    (hydra / "multirun.yaml").write_text(
        "hydra:\n  help:\n    app_name: ssr.sweep\n  overrides:\n    hydra:\n    - hydra/launcher=joblib\n"
        "    task:\n    - method=ssr_ccd,ssr_l2cd\n    - fold=row\n    - policy_seed=0,1\n    - trials=2\n")
    return rows


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> tuple[Path, list[dict], str]:
    root = tmp_path_factory.mktemp("report")
    rows = write_runs(root / "runs")
    (root / "ck").mkdir()   # an empty checkpoints folder: the test does not read the checkout's
    assert report.main([str(root / "runs"), "--out", str(root / "out"), "--checkpoints",
                        str(root / "ck")]) == 0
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
    assert all(re.search(r'<td data-v="0\.2\d+"[^>]*>0\.2\d</td>', r) for r in ccd)
    l2 = [r for r in body.split("<tr ")[1:] if 'data-method="ssr_l2cd"' in r]
    assert all('<td data-v="" title="no decision here records ties">–</td><td><img' in r for r in l2)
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


@pytest.mark.slow   # a browser in a subprocess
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


@pytest.mark.slow   # a browser in a subprocess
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


# --- portability, provenance and the committed results (issue 19, item 6) -------------------------
LINK = re.compile(r'\b(href|src|poster)="([^"]*)"')


def assert_portable(page: str, out: Path) -> int:
    """Every href/src/poster of the page is relative and names a file inside ``out`` (or is a
    data: URI or a #fragment of the page); returns how many files it links."""
    from urllib.parse import unquote

    n = 0
    for attr, raw in LINK.findall(page):
        url = html.unescape(raw)
        if url.startswith("#") or url.startswith("data:image/png;base64,"):
            continue
        assert url and not re.match(r"^[a-zA-Z][a-zA-Z0-9+.-]*:", url) and not url.startswith("/"), (attr, url)
        target = (out / unquote(url.split("#")[0])).resolve()
        assert target.is_relative_to(out.resolve()) and target.is_file(), (attr, url)
        n += 1
    return n


def test_sweep_report_is_portable_with_a_video_player_and_the_sweep_command(built, tmp_path) -> None:
    root, rows, page = built
    out = root / "out"
    assert assert_portable(page, out) >= 8 + 2
    videos = re.findall(r'<video controls[^>]* src="([^"]+)"', page)
    assert len(videos) == 1 and (out / html.unescape(videos[0])).read_bytes() == b"\x00"
    assert videos[0].startswith("files/runs/ssr_ccd/row/s1/")
    # The copies are the records themselves (hard links or copies), so the folder can be zipped.
    rec = root / "runs" / "ssr_ccd" / "row" / "s0" / "trial_000.mcap"
    assert (out / "files" / "runs" / "ssr_ccd" / "row" / "s0" / "trial_000.mcap").read_bytes() == rec.read_bytes()
    moved = tmp_path / "elsewhere"
    shutil.copytree(out, moved)
    assert_portable((moved / "index.html").read_text(encoding="utf-8"), moved)
    # The sweep's own command line from OUT/.hydra, and the records' commit and packages.
    prov = page.split('<section id="provenance">')[1]
    assert ("python -m ssr.sweep hydra/launcher=joblib method=ssr_ccd,ssr_l2cd fold=row "
            "policy_seed=0,1 trials=2") in prov
    assert "rebuilt from the rows" not in prov and "not committed" not in page
    assert prov.count("<tr><td><code>") >= 1 and "numpy " in prov and "Records of" in prov


def _pt(folder: Path, stem: str, data: bytes, **side) -> str:
    import hashlib

    (folder / f"{stem}.pt").write_bytes(data)
    sha = hashlib.sha256(data).hexdigest()
    (folder / f"{stem}.json").write_text(json.dumps({"sha256": sha, **side}))
    return sha


def write_committed(root: Path) -> tuple[Path, Path, list[dict]]:
    """An index without its records (as results/cpu): oracle, ssr_ccd and transporter on row, 3 trials
    each, with the sweep's tie counts; an example record of ssr_ccd row trial 0 under examples/; a
    checkpoints folder with the SPOT-Q policies ssr_ccd uses on row (one whose file no longer
    matches its sidecar), an unused one, the TransporterNet, and a sidecar linked from outside."""
    record = pytest.importorskip("ssr.records")
    from PIL import Image

    runs, ck = root / "committed", root / "ck"
    (ck / "smoke").mkdir(parents=True)
    stack = _pt(ck / "smoke", "spotq-stack-s0", b"stack", kind="spotq", task="stack", seed=0,
                commit="c0ffee1", make_cmd="python -m ssr.pretrain task=stack profile=smoke seed=0")
    Image.new("RGB", (40, 20), (20, 120, 200)).save(ck / "smoke" / "spotq-stack-s0.curve.png")
    _pt(ck / "smoke", "spotq-unstack-s0", b"unstack", kind="spotq", task="unstack", seed=0,
        commit="c0ffee2", make_cmd="python -m ssr.pretrain task=unstack profile=smoke seed=0")
    (ck / "smoke" / "spotq-unstack-s0.pt").write_bytes(b"retrained since")   # sidecar now stale
    _pt(ck / "smoke", "spotq-row-s0", b"row", kind="spotq", task="row", seed=0)   # ssr_ccd on row: unused
    _pt(ck / "smoke", "transporter-row-s0", b"tn", method="transporter", fold="row", seed=0,
        commit="c0ffee3", loss_curve=[3.0, 2.0, 1.5], train_steps=30)
    outside = root / "outside"
    outside.mkdir()
    _pt(outside, "spotq-vertical_square-s0", b"vs", kind="spotq", task="vertical_square", seed=0)
    (ck / "smoke" / "spotq-vertical_square-s0.json").symlink_to(outside / "spotq-vertical_square-s0.json")
    (ck / "smoke" / "spotq-vertical_square-s0.pt").symlink_to(outside / "spotq-vertical_square-s0.pt")

    rows = []
    for m, tied, pairs in (("oracle", 0, 0), ("ssr_ccd", 1, 4), ("transporter", 0, 0)):
        for t in range(3):
            ok = t != 2
            seq = [1, 2, 3, 4] if ok else [1, 2, 1, 2]
            rows.append(dict(trial(m, "row", seq, ok, t, profile="smoke", end_reason="success" if ok else "budget"),
                             progress_seq=seq, tied_decisions=tied, pair_decisions=pairs, redraws=0,
                             initial_progress=1, wall_s=1.0, fingerprint=f"{m}{t}".ljust(64, "0"),
                             path=f"{m}/row/s0/trial_{t:03d}.mcap", policy_seed=0))
    runs.mkdir()
    (runs / "index.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    for name, fp in (("ssr_ccd-row-000.mcap", rows[3]["fingerprint"]), ("ssr_ccd-row-001.mcap", "x" * 64)):
        row = dict(rows[3 + int(name[-6])], fingerprint=fp)
        with record.TrialWriter(runs / "examples" / name, {"trial": row, "provenance": {
                "git_commit": "feedbeef" * 5, "checkpoints": {"spotq-stack": stack}}}) as w:
            for step in range(4):
                w.log_observation(step, *heightmap(step))
                w.log_decision(step, {"n_tied": 2 if step == 0 else 1})
                w.log_step(step, {"progress_after": row["progress_seq"][step]})
            w.log_observation(4, *heightmap(4))
            w.log_summary(row)
    return runs, ck, rows


@pytest.fixture(scope="module")
def committed(tmp_path_factory) -> tuple[Path, list[dict], str, str]:
    root = tmp_path_factory.mktemp("committed")
    runs, ck, rows = write_committed(root)
    import contextlib
    import io

    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert report.main([str(runs), "--out", str(root / "out"), "--checkpoints", str(ck)]) == 0
    return root, rows, (root / "out" / "index.html").read_text(encoding="utf-8"), err.getvalue()


def _trial_rows(page: str) -> list[list[str]]:
    body = page.split('id="trial-table"')[1].split("</table>")[0]
    return [re.findall(r"<td[^>]*>(.*?)</td>", r) for r in body.split("<tr ")[1:]]


def test_committed_results_fill_every_column_and_say_once_how_to_make_the_records(committed) -> None:
    root, rows, page, _ = committed
    got = _trial_rows(page)
    assert len(got) == len(rows) == 9
    assert all(len(cells) == len(report.TRIAL_COLUMNS) + 2 for cells in got)
    assert all(all(c.strip() for c in cells[:len(report.TRIAL_COLUMNS)]) for cells in got), got
    assert ">no record<" not in page   # the per-row "no record" of before
    assert page.count("not committed") == 1
    note = page.split('id="records-note"')[1].split("</div>")[0]
    assert "python -m ssr.sweep method=oracle,ssr_ccd,transporter fold=row profile=smoke trials=3" in note
    assert "python analysis/report.py runs/smoke --out DIR" in note
    assert "Only the 1 trial(s) with an example record" in note   # the other example is not a row's
    # Tie rate from the index's counts: ssr_ccd 1 of 4; oracle and transporter rank no pairs.
    tie = {(c[0], c[5]): c[10] for c in got}
    assert {v for (m, _), v in tie.items() if m == "ssr_ccd"} == {"0.25"}
    assert {v for (m, _), v in tie.items() if m != "ssr_ccd"} == {report.NOT_APPLICABLE}
    assert {c[9] for c in got} == {"success", "budget"}   # end reason, from the index
    # The example record is its row's (same key and fingerprint): a heightmap and a copy of it.
    ccd0 = next(c for c in got if c[0] == "ssr_ccd" and c[5] == "0")
    assert ccd0[11].startswith('<img class="thumb"') and "files/committed/examples/ssr_ccd-row-000.mcap" in ccd0[12]
    assert sum(c[11] != "" for c in got) == 1
    ex = page.split('<section id="examples">')[1].split("</section>")[0]
    assert ex.count('<a href="files/committed/examples/') == 2
    assert "row of the index" in ex and "not in the index (another key or fingerprint)" in ex
    assert_portable(page, root / "out")


def test_committed_results_provenance_checkpoints_and_curves(committed) -> None:
    root, rows, page, err = committed
    prov = page.split('<section id="provenance">')[1]
    assert "rebuilt from the rows" in prov and "index.jsonl only" in prov
    assert "feedbeef" * 5 in prov   # the example record's commit
    ck = prov.split('id="prov-checkpoints"')[1].split("</table>")[0]
    names = re.findall(r"<tr><td[^>]*>smoke/([^<]+)</td>", ck)
    assert names == ["spotq-stack-s0", "spotq-unstack-s0", "transporter-row-s0"]   # row and the outside one: not
    stack = ck.split("smoke/spotq-stack-s0")[1].split("</tr>")[0]
    assert "file ok" in stack and "records ok" in stack and "c0ffee1" in stack
    assert "python -m ssr.pretrain task=stack profile=smoke seed=0" in stack
    import hashlib

    assert hashlib.sha256(b"stack").hexdigest() in stack
    assert "file differs" in ck.split("smoke/spotq-unstack-s0")[1].split("</tr>")[0]
    assert "spotq-unstack-s0.pt: its sha256" in err
    assert "not recorded" in ck.split("smoke/transporter-row-s0")[1].split("</tr>")[0]
    assert "spotq-vertical_square" not in page
    # Learning curves: the SPOT-Q curve copied in, the TransporterNet's loss drawn from its sidecar.
    out = root / "out"
    copied = out / "curves" / "smoke" / "spotq-stack-s0.curve.png"
    assert copied.read_bytes() == (root / "ck" / "smoke" / "spotq-stack-s0.curve.png").read_bytes()
    curves = page.split('<section id="curves">')[1].split("</section>")[0]
    assert 'src="curves/smoke/spotq-stack-s0.curve.png"' in curves
    assert 'src="curves/smoke/transporter-losses.png"' in curves
    assert (out / "curves" / "smoke" / "transporter-losses.png").stat().st_size > 1000


def test_examples_folder_is_an_input(committed, tmp_path, capsys) -> None:
    root, _, _, _ = committed
    examples = root / "committed" / "examples"
    assert report.main([str(examples), "--out", str(tmp_path / "out"), "--checkpoints", str(root / "ck")]) == 0
    page = (tmp_path / "out" / "index.html").read_text(encoding="utf-8")
    got = _trial_rows(page)
    assert [(c[0], c[5]) for c in got] == [("ssr_ccd", "0"), ("ssr_ccd", "1")]
    assert all(c[11].startswith('<img class="thumb"') for c in got)
    assert all(c[10] == "0.25" for c in got)   # the summary's tied_decisions / pair_decisions
    assert "not committed" not in page and "example records" in page
    assert assert_portable(page, tmp_path / "out") >= 2
    # A record whose name does not match its summary is skipped and said.
    shutil.copy(examples / "ssr_ccd-row-000.mcap", tmp_path / "ssr_ccd-stack-000.mcap")
    shutil.copy(examples / "ssr_ccd-row-001.mcap", tmp_path / "ssr_ccd-row-001.mcap")
    capsys.readouterr()
    assert report.main([str(tmp_path), "--out", str(tmp_path.parent / (tmp_path.name + "-o"))]) == 0
    assert "ssr_ccd-stack-000.mcap (its summary says fold 'row')" in capsys.readouterr().err


def test_no_file_outside_the_runs_and_checkpoints_folders(built, tmp_path, capsys) -> None:
    """Issue 23: a video linked to a file outside, a --trials row naming one, and --out inside the
    runs folder."""
    root, rows, _ = built
    runs = tmp_path / "runs"
    shutil.copytree(root / "runs", runs)
    secret = tmp_path / "secret.mp4"
    secret.write_bytes(b"secret")
    (runs / "ssr_ccd" / "row" / "s0" / "trial_000.mp4").symlink_to(secret)
    csv = tmp_path / "mine.csv"
    import pandas as pd

    row = dict(rows[0], method="mine", path=str(root / "runs" / rows[0]["path"]), progress_seq="1 2 3 4")
    pd.DataFrame([row]).to_csv(csv, index=False)
    out = tmp_path / "out"
    assert report.main([str(runs), "--trials", str(csv), "--out", str(out), "--checkpoints", str(tmp_path)]) == 0
    page = (out / "index.html").read_text(encoding="utf-8")
    assert len(re.findall(r"<video ", page)) == 1   # only the real one, ssr_ccd s1 trial 1
    assert b"secret" not in b"".join(p.read_bytes() for p in out.rglob("*") if p.is_file())
    mine = [c for c in _trial_rows(page) if c[0] == "mine"]
    assert len(mine) == 1 and mine[0][11:] == ["", ""]
    assert_portable(page, out)
    capsys.readouterr()
    assert report.main([str(runs), "--out", str(runs / "report")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "inside the runs folder" in err and not (runs / "report").exists()


@pytest.mark.slow
def test_the_committed_results_cpu(tmp_path) -> None:
    """The report on results/cpu itself: every row filled from its index, the examples linked, the
    checkpoints of checkpoints/cpu with their sha256, the SPOT-Q curves copied in."""
    from conftest import REPO

    if not (REPO / "results" / "cpu" / "index.jsonl").is_file():
        pytest.skip("no results/cpu")
    out = tmp_path / "out"
    assert report.main([str(REPO / "results" / "cpu"), "--out", str(out), "--no-thumbnails"]) == 0
    page = (out / "index.html").read_text(encoding="utf-8")
    got = _trial_rows(page)
    n = sum(1 for line in (REPO / "results/cpu/index.jsonl").read_text().splitlines() if line.strip())
    assert len(got) == n and all(all(c.strip() for c in cells[:11]) for cells in got)
    assert page.count("not committed") == 1 and ">no record<" not in page
    assert {c[10] for c in got if c[0] == "spot_q"} == {report.NOT_APPLICABLE}
    assert all(re.fullmatch(r"\d\.\d\d", c[10]) for c in got if c[0].startswith("ssr_"))
    assert page.count('href="files/cpu/examples/') >= 2
    assert "spotq-row-s0" in page and "python -m ssr.pretrain task=row profile=cpu seed=0" in page
    if (REPO / "checkpoints/cpu/spotq-row-s0.curve.png").is_file():
        assert (out / "curves/cpu/spotq-row-s0.curve.png").is_file()
    assert_portable(page, out)


def test_the_checkpoint_folder_is_the_one_the_records_name(tmp_path) -> None:
    """A profile whose yaml points its models elsewhere (cpu: retrain/cpu) still finds the models of
    results made before the pointer (checkpoints/cpu), by the sha256s the records name."""
    from analysis.report_provenance import checkpoint_folder
    from ssr.core.config import checkpoint_folder_of

    now = checkpoint_folder_of("cpu")
    assert now != "cpu"
    for folder, sha in (("cpu", "a" * 64), (now, "b" * 64)):
        (tmp_path / folder).mkdir(parents=True)
        (tmp_path / folder / "spotq-row-s0.json").write_text(json.dumps({"sha256": sha, "kind": "spotq"}))
    prov = lambda sha: [{"profile": "cpu", "provenance": {"checkpoints": {"spotq-row": sha}}}]  # noqa: E731
    assert checkpoint_folder(tmp_path, "cpu", prov("a" * 64)) == "cpu"
    assert checkpoint_folder(tmp_path, "cpu", prov("b" * 64)) == now
    assert checkpoint_folder(tmp_path, "cpu", []) == now == checkpoint_folder(tmp_path, "cpu", prov("c" * 64))
