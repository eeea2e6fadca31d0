"""A portable HTML report of one or more sweeps: tables, figures, every trial, and provenance.

    python analysis/report.py [RUNS_DIR ...] [--trials FILE] --out DIR [--checkpoints DIR] [--thumb-px N]

Writes ``DIR/index.html`` and the files it links, and the folder opens from disk with no server
and no network, here or anywhere it is copied or zipped to: every link is relative and points
inside DIR. The page holds the tables (analysis/tables.py, the paper's values beside ours),
Figure 6 and the performance profiles as embedded PNGs, and a per-trial table (method, fold, env,
profile, policy seed, trial, success, actions, max progress, end reason, tie rate) that filters and
sorts in the browser with inline JavaScript. The URL query pre-sets the filters and the order,
e.g. ``index.html?method=ssr_ccd&fold=row&success=0&sort=actions&desc=1``.

RUNS_DIR is a sweep's folder (records, ``index.jsonl``), a folder holding only its index
(``results/cpu``: every column is filled from the index, and the page says once that the records
are not committed and which commands make them), or a folder of example records named
``<method>-<fold>-<trial>.mcap`` (``results/cpu/examples``); see ``analysis/report_inputs.py``.
Each trial whose MCAP record exists (an index's example records under ``examples/`` count for
their rows) gets a thumbnail of its last colour heightmap (``ssr.records.read_trial``) and links
to copies, under ``DIR/files/``, of the record, its video (``<record>.mp4`` or ``<stem>.mp4``
beside it, also played in the page's Videos section) and its Rerun file (``.rrd`` likewise).
The tie rate is ``tied_decisions / pair_decisions`` of the row (the share of the decisions between
policy-demo pairs with more than one pair at the best score), else, for rows without those
counts, the fraction of the record's decisions whose ``n_tied`` is above one; "–" where no
decision ranked candidates.

The provenance section (``analysis/report_provenance.py``) shows the inputs, the command lines
that made the runs and the checkpoints, the commit and package versions from the records, and
the checkpoints each method used (from ``--checkpoints``, default the project's ``checkpoints/``)
with their sha256 checked; their learning curves are copied into ``DIR/curves/``.

No file outside the runs folders and the checkpoints folder is read, embedded or linked (issue 23).
"""
from __future__ import annotations

import argparse
import base64
import html
import io
import math
import re
import shlex
import sys
import warnings
from pathlib import Path
from typing import Sequence

import numpy as np
import pandas as pd

from analysis import render, report_inputs, report_provenance, summary, tables
from analysis.loading import AnalysisWarning, default_runs_dir, warn
from analysis.report_inputs import Assets, Source, beside_inside, file_rel, row_record

REPO = Path(__file__).resolve().parent.parent
TRIAL_COLUMNS = (("method", "Method"), ("fold", "Fold"), ("env", "Env"), ("profile", "Profile"),
                 ("policy_seed", "Seed"), ("trial", "Trial"), ("success", "Success"),
                 ("n_actions", "Actions"), ("max_progress", "Max progress"),
                 ("end_reason", "End reason"), ("tie_rate", "Tie rate"))
FILTERS = ("method", "fold", "env", "profile", "policy_seed", "success")
MAX_PLAYERS = 48   # video players in the Videos section; further videos are linked from their rows
NOT_APPLICABLE = "–"


# --- per-trial media -------------------------------------------------------------------------
def record_path(row: dict) -> Path | None:
    """The row's MCAP record inside its sweep folder (its "path" under its "source"), or None."""
    src = row.get("source")
    if not isinstance(src, str) or not Path(src).is_dir():
        return None
    rec, _ = row_record(row, {src: Source(Path(src), "sweep", "runs")})
    return rec


def beside(record: Path, ext: str) -> Path | None:
    """``<record>.<ext>`` or ``<stem>.<ext>`` next to a record, whichever exists."""
    for p in (record.with_name(record.name + ext), record.with_suffix(ext)):
        if p.is_file():
            return p
    return None


def png_data_uri(data: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(data).decode("ascii")


def thumbnail(color: np.ndarray, px: int) -> str:
    """A (h, w, 3) uint8 heightmap as a px-wide PNG data URI (nearest neighbour)."""
    from PIL import Image

    img = Image.fromarray(np.ascontiguousarray(color, dtype=np.uint8))
    img = img.resize((px, max(1, round(px * img.height / img.width))), Image.NEAREST)
    buf = io.BytesIO()
    img.save(buf, format="PNG", optimize=True)
    return png_data_uri(buf.getvalue())


def tie_rate(decisions: Sequence[dict]) -> float | None:
    """Fraction of the decisions that record ``n_tied`` whose n_tied is above one (None if none)."""
    ties = [int(d["n_tied"]) for d in decisions if isinstance(d.get("n_tied"), (int, float))]
    return float(np.mean([t > 1 for t in ties])) if ties else None


def _count(v: object) -> int | None:
    if isinstance(v, (bool, np.bool_)) or v is None:
        return None
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)) and math.isfinite(v) and float(v).is_integer():
        return int(v)
    return None


def row_tie_rate(row: dict, record_rate: float | None = None) -> tuple[float | None, str]:
    """(tie rate, why) of one trial: the row's ``tied_decisions / pair_decisions``, else the
    record's (:func:`tie_rate`), else None with the reason."""
    tied, pairs = _count(row.get("tied_decisions")), _count(row.get("pair_decisions"))
    if pairs is not None and tied is not None:
        if pairs > 0:
            return tied / pairs, f"{tied} of {pairs} pair decisions tied"
        if record_rate is None:
            return None, "no decision ranked policy-demo pairs"
    if record_rate is not None:
        return record_rate, "from the record's decisions (n_tied)"
    return None, "no decision here records ties"


def trial_media(record: Path, px: int) -> dict:
    """Thumbnail, tie rate and end reason from a record; {} when it cannot be read."""
    from ssr.records import RecordError, read_trial

    try:
        rec = read_trial(record)
    except (RecordError, OSError) as e:
        warn(f"{record}: no thumbnail ({str(e).splitlines()[0][:100]})")
        return {}
    out: dict = {"tie_rate": tie_rate(rec.decisions)}
    frames = rec.images.get("/live/color") or {}
    if frames:
        out["thumb"] = thumbnail(frames[max(frames)], px)
    if rec.summary and rec.summary.get("end_reason") is not None:
        out["end_reason"] = rec.summary["end_reason"]
    return out


# --- HTML pieces -----------------------------------------------------------------------------
def _a(href: str | None, label: str, title: str = "") -> str:
    if not href:
        return ""
    tip = f' title="{html.escape(title)}"' if title else ""
    return f'<a href="{html.escape(href)}"{tip}>{label}</a>'


def _cell_html(text: object) -> str:
    """Escaped table text with the paper's values set in grey."""
    esc = html.escape(str(text))
    return re.sub(r"\(paper [^)]*\)", lambda m: f'<span class="paper">{m.group(0)}</span>', esc)


def table_html(shown: pd.DataFrame, name: str) -> str:
    if shown.empty:
        return ""
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in shown.columns)
    body = "".join("<tr>" + "".join(f"<td>{_cell_html(v)}</td>" for v in r) + "</tr>"
                   for r in shown.itertuples(index=False))
    return (f'<h3>{html.escape(render.TITLES[name])}</h3>\n<div class="scroll"><table '
            f'class="metrics" id="{name}"><thead><tr>{head}</tr></thead><tbody>{body}'
            "</tbody></table></div>\n")


def _fmt(key: str, v: object) -> tuple[str, str]:
    """(shown text, sort value) of one trial cell."""
    if v is None or (isinstance(v, float) and np.isnan(v)):
        return "", ""
    if key == "success":
        return ("yes" if v else "no"), ("1" if v else "0")
    if key == "tie_rate":
        return f"{float(v):.2f}", f"{float(v):.6f}"
    return str(v), str(v)


def _label(r: dict) -> str:
    env = "" if r.get("env") in (None, "sim") else f" {r['env']}"
    return f"{r.get('method')} {r.get('fold')}{env} s{r.get('policy_seed')} trial {r.get('trial')}"


class Page:
    """What the trial table found on its way, for the sections after it."""

    def __init__(self, out: Path, sources: Sequence[Source], px: int, thumbs: bool) -> None:
        self.assets = Assets(out)
        self.sources = report_inputs.folder_sources(sources)
        self.px, self.thumbs = px, thumbs
        self.records: list[tuple[Path, dict]] = []          # (record, row) of rows with one
        self.videos: list[tuple[str, str, str]] = []        # (href, caption, poster)
        self.mcap_href: dict[Path, str] = {}

    def media(self, r: dict) -> dict:
        rec, src = row_record(r, self.sources)
        if rec is None or src is None:
            return {}
        media = trial_media(rec, self.px) if self.thumbs else {}
        media["mcap"] = self.mcap_href[rec] = self.assets.add(rec, file_rel(src, rec))
        for ext in (".mp4", ".rrd"):
            f = beside_inside(rec, ext, src.path)
            if f is not None:
                media[ext] = self.assets.add(f, file_rel(src, f))
        self.records.append((rec, r))
        if ".mp4" in media:
            self.videos.append((media[".mp4"], _label(r), media.get("thumb", "")))
        return media


def trials_html(trials: pd.DataFrame, page: Page) -> str:
    rows, n_media = [], 0
    for r in trials.to_dict("records"):
        media = page.media(r)
        n_media += "mcap" in media
        rate, why = row_tie_rate(r, media.get("tie_rate"))
        r = dict(r, fold=r.get("fold"), tie_rate=rate,
                 end_reason=r.get("end_reason") if isinstance(r.get("end_reason"), str)
                 else media.get("end_reason"))
        cells = []
        for key, _ in TRIAL_COLUMNS:
            text, val = _fmt(key, r.get(key))
            cls = f' class="{"ok" if r["success"] else "fail"}"' if key == "success" else ""
            if key == "tie_rate":
                cls, text = f' title="{html.escape(why)}"', text or NOT_APPLICABLE
            cells.append(f'<td data-v="{html.escape(val)}"{cls}>{html.escape(text)}</td>')
        thumb = (f'<img class="thumb" alt="last heightmap" src="{media["thumb"]}">'
                 if "thumb" in media else "")
        links = " ".join(x for x in (
            _a(media.get(".mp4"), "video"),
            _a(media.get(".rrd"), "rrd", "open with: rerun FILE.rrd"),
            _a(media.get("mcap"), "mcap", "python -m ssr.view FILE.mcap")) if x)
        attrs = " ".join(f'data-{k.replace("_", "-")}="{html.escape(_fmt(k, r.get(k))[1])}"'
                         for k in FILTERS)
        rows.append(f"<tr {attrs}>{''.join(cells)}<td>{thumb}</td><td>{links}</td></tr>")
    head = "".join(f'<th data-key="{k}" title="click to sort">{html.escape(label)}</th>'
                   for k, label in TRIAL_COLUMNS) + "<th>Last heightmap</th><th>Files</th>"
    selects = "".join(
        f'<label>{html.escape(label)} <select id="f-{k}" data-filter="{k}"><option value="">'
        "all</option>" + "".join(f'<option value="{html.escape(_fmt(k, v)[1])}">'
                                 f"{html.escape(_fmt(k, v)[0])}</option>"
                                 for v in _choices(trials, k)) + "</select></label> "
        for k, label in TRIAL_COLUMNS if k in FILTERS)
    return (f'<div class="controls">{selects}<label>Search <input id="q" type="search" '
            'placeholder="any text"></label> <span id="shown"></span></div>\n'
            f'<div class="scroll"><table id="trial-table"><thead><tr>{head}</tr></thead><tbody>'
            + "\n".join(rows) + "</tbody></table></div>\n"
            f'<p class="note">{n_media} of {len(trials)} trials have a readable record here.</p>')


def _choices(trials: pd.DataFrame, key: str) -> list:
    vals = trials[key].dropna().unique().tolist()
    return sorted(vals, key=lambda v: (str(type(v)), v))


def records_note(sources: Sequence[Source], trials: pd.DataFrame,
                 cmds: report_provenance.Commands) -> str:
    """The one note for runs folders that hold an index but not its records, with the commands
    that make them."""
    bare = [s for s in sources if s.kind == "index"]
    if not bare:
        return ""
    n = sum(s.n_rows for s in bare)
    ex = sum(e.matched for s in bare for e in s.examples)   # after trials_html matched them
    where = ", ".join(str(s.path) for s in bare)
    profiles = sorted(set(trials[trials["source"].astype(str).isin({str(s.path) for s in bare})]
                          ["profile"].astype(str)))
    out_dir = f"runs/{profiles[0]}" if len(profiles) == 1 else "runs/<profile>"
    made = ("the commands that made them" if cmds.exact else
            f"these commands, rebuilt from the rows (their methods, folds, policy seeds, env and "
            f"trials per fold; into {out_dir}, the sweep's default out=; each new record's "
            "fingerprint tells whether it was made with the same inputs as its row)")
    examples = (f" Only the {ex} trial(s) with an example record (see <a href=\"#examples\">Example "
                "records</a>) have a heightmap and files here." if ex else "")
    return (f'<div class="warn" id="records-note"><p>The MCAP records of these {n} trials are not '
            f"committed: {html.escape(where)} holds their index.jsonl only, so every column of the "
            f"trial table comes from the index.{examples} Make the records with {made}:</p>"
            f"<pre><code>{html.escape(chr(10).join(cmds.best))}</code></pre>"
            f"<p>then <code>python analysis/report.py {html.escape(out_dir)} --out DIR</code> for "
            "a report with every trial's heightmap, record and video.</p></div>")


def examples_html(sources: Sequence[Source], page: Page) -> str:
    rows = []
    for s in sources:
        for ex in s.examples:
            href = page.mcap_href.get(ex.file.resolve()) or page.assets.add(
                ex.file.resolve(), file_rel(s, ex.file.resolve()))
            r = ex.row
            rate, why = row_tie_rate(r)
            rel = ex.file.as_posix()
            matched = ("its own row" if s.kind == "examples" else "row of the index" if ex.matched
                       else "not in the index (another key or fingerprint)")
            rows.append(f"<tr><td>{_a(href, html.escape(ex.file.name))}</td><td>"
                        f"{html.escape(_label(r))}</td><td>{'yes' if r.get('success') else 'no'}</td>"
                        f"<td>{html.escape(str(r.get('n_actions')))}</td><td>"
                        f"{html.escape(str(r.get('end_reason') or ''))}</td><td title=\"{html.escape(why)}\">"
                        f"{'' if rate is None else f'{rate:.2f}'}</td><td>{html.escape(matched)}</td>"
                        f"<td><code>python -m ssr.view {html.escape(rel)}</code></td></tr>")
    if not rows:
        return ""
    return ('<section id="examples"><h2>Example records</h2><p>Records kept beside the results '
            "for the viewers; copies are in this folder (links). Open one in the Fig. 5 view with "
            "the command beside it, or write its video with <code>--video FILE.mp4</code>; a video "
            "named like the record and put beside it is played in the report.</p>"
            '<div class="scroll"><table class="prov" id="example-table"><thead><tr><th>Record</th>'
            "<th>Trial</th><th>Success</th><th>Actions</th><th>End reason</th><th>Tie rate</th>"
            "<th>In the table as</th><th>View</th></tr></thead><tbody>" + "".join(rows)
            + "</tbody></table></div></section>\n")


def videos_html(page: Page) -> str:
    if not page.videos:
        return ""
    players = "".join(
        f'<figure class="video"><video controls preload="metadata" src="{html.escape(h)}"'
        + (f' poster="{p}"' if p else "") + f'></video><figcaption>{html.escape(c)}</figcaption>'
        "</figure>" for h, c, p in page.videos[:MAX_PLAYERS])
    more = (f'<p class="note">{len(page.videos) - MAX_PLAYERS} more videos are linked from their '
            "rows in the trial table.</p>" if len(page.videos) > MAX_PLAYERS else "")
    return (f'<section id="videos"><h2>Videos ({len(page.videos)})</h2><div class="grid">{players}'
            f"</div>{more}</section>\n")


def curves_html(curves: Sequence[tuple[str, str]]) -> str:
    if not curves:
        return ('<section id="curves"><h2>Learning curves</h2><p class="note">No learning curve of '
                "the checkpoints used is in the checkpoints folder.</p></section>\n")
    figs = "".join(f'<figure class="curve{" wide" if h.endswith("-losses.png") else ""}"><a '
                   f'href="{html.escape(h)}"><img class="curve" alt="{html.escape(c)}" '
                   f'src="{html.escape(h)}"></a><figcaption>'
                   f"{html.escape(c)}</figcaption></figure>" for h, c in curves)
    return (f'<section id="curves"><h2>Learning curves of the policies used ({len(curves)})</h2>'
            f'<div class="grid">{figs}</div></section>\n')


CSS = """
body{font:14px/1.4 system-ui,sans-serif;margin:1.5em;color:#111;background:#fff}
h1{font-size:1.5em;margin:.2em 0} h2{border-bottom:1px solid #ccc;padding-bottom:.2em}
h3{font-size:1em;margin:1.2em 0 .3em} nav a{margin-right:1em}
.warn{background:#fff4d6;border:1px solid #e0b84c;padding:.5em .8em;border-radius:4px}
div.warn p{margin:.3em 0} div.warn pre{margin:.3em 0}
.scroll{overflow-x:auto} table{border-collapse:collapse;font-size:12px}
th,td{border:1px solid #ddd;padding:2px 6px;text-align:left;vertical-align:middle}
th{background:#f2f2f2} .paper{color:#777} td.ok{color:#0a6d1f;font-weight:600}
td.fail{color:#b00020} #trial-table th[data-key]{cursor:pointer}
#trial-table th.asc::after{content:" \\25B2"} #trial-table th.desc::after{content:" \\25BC"}
img.thumb{width:64px;image-rendering:pixelated;display:block} .none,.note{color:#777}
.controls{margin:.5em 0 .8em} .controls label{margin-right:.8em} figure{margin:0 0 1em}
img.fig{max-width:100%;border:1px solid #eee}
pre{background:#f6f6f6;border:1px solid #e4e4e4;padding:.4em .6em;overflow-x:auto;font-size:12px}
code{font-size:12px} code.sha{font-size:10px;color:#444} span.ok{color:#0a6d1f}
span.bad{color:#b00020;font-weight:600} table.prov td{vertical-align:top}
.grid{display:flex;flex-wrap:wrap;gap:10px} figure.curve{width:330px;margin:0}
img.curve{width:100%;border:1px solid #eee} figure.curve figcaption{font-size:11px;color:#444}
figure.wide{width:670px} table.nowrap td{white-space:nowrap} table.nowrap td.wrap{white-space:normal}
td.sha{white-space:normal!important;min-width:200px;max-width:210px} td.sha code.sha{word-break:break-all}
figure.video{margin:0} figure.video video{width:320px;background:#000;display:block}
figure.video figcaption{font-size:11px}
"""

JS = """
(function(){
  var table=document.getElementById('trial-table'); if(!table) return;
  var body=table.tBodies[0], rows=Array.prototype.slice.call(body.rows);
  var selects=document.querySelectorAll('select[data-filter]'), q=document.getElementById('q');
  var heads=table.tHead.rows[0].cells, sortKey=null, desc=false;
  function col(key){for(var i=0;i<heads.length;i++){if(heads[i].dataset.key===key)return i;}
    return -1;}
  function apply(){
    var want={}, terms=q.value.toLowerCase().split(/\\s+/).filter(Boolean), n=0;
    selects.forEach(function(s){if(s.value!=='')want[s.dataset.filter]=s.value;});
    rows.forEach(function(r){
      var ok=true;
      for(var k in want){if(r.getAttribute('data-'+k.replace(/_/g,'-'))!==want[k])ok=false;}
      if(ok&&terms.length){var t=r.textContent.toLowerCase();
        ok=terms.every(function(w){return t.indexOf(w)>=0;});}
      r.style.display=ok?'':'none'; if(ok)n++;
    });
    document.getElementById('shown').textContent=n+' of '+rows.length+' trials shown';
    document.body.dataset.shown=n; layout();
  }
  function sortBy(key,descending){
    var i=col(key); if(i<0)return; sortKey=key; desc=descending;
    rows.sort(function(a,b){
      var x=a.cells[i].dataset.v, y=b.cells[i].dataset.v, fx=parseFloat(x), fy=parseFloat(y);
      var c=(!isNaN(fx)&&!isNaN(fy))?fx-fy:x.localeCompare(y);
      return descending?-c:c;});
    rows.forEach(function(r){body.appendChild(r);});
    for(var j=0;j<heads.length;j++){heads[j].classList.remove('asc','desc');}
    heads[i].classList.add(descending?'desc':'asc'); layout();
  }
  for(var j=0;j<heads.length;j++){(function(h){if(!h.dataset.key)return;
    h.addEventListener('click',function(){sortBy(h.dataset.key,sortKey===h.dataset.key&&!desc);});
  })(heads[j]);}
  selects.forEach(function(s){s.addEventListener('change',apply);});
  q.addEventListener('input',apply);
  function box(id){var e=document.getElementById(id); if(!e)return null;
    var r=e.getBoundingClientRect();
    return {x:r.left+window.scrollX,y:r.top+window.scrollY,w:r.width,h:r.height};}
  function layout(){document.body.dataset.layout=JSON.stringify(
    {tables:box('tables'),figures:box('figures'),trials:box('trial-table')});}
  var p=new URLSearchParams(location.search);
  selects.forEach(function(s){var k=s.dataset.filter; var v=p.get(k==='policy_seed'?'seed':k);
    if(v!==null)s.value=v;});
  if(p.get('q'))q.value=p.get('q');
  var sk=p.get('sort'); if(sk)sortBy(sk==='actions'?'n_actions':sk==='seed'?'policy_seed':sk,
                                      p.get('desc')==='1');
  apply();
})();
"""


def figure_uri(fig) -> str:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    return png_data_uri(buf.getvalue())


def build_html(trials: pd.DataFrame, built: dict[str, pd.DataFrame], notes: Sequence[str],
               out: Path, sources: Sequence[Source], px: int = 64, thumbs: bool = True,
               checkpoints: Path | None = None, report_cmd: str = "python analysis/report.py"
               ) -> str:
    """The whole page (a str of HTML); the files it links are copied under ``out`` meanwhile."""
    from analysis.figure import figure6, profiles_figure

    if not isinstance(trials, pd.DataFrame) or "source" not in trials.columns:
        trials = trials.assign(source="")
    page = Page(out, sources, px, thumbs)
    tabs = "".join(table_html(render.shown_frame(built, n), n) for n in render.SHOWN)
    fig6 = figure_uri(figure6(built["table4"])) if not built["table4"].empty else ""
    prof = figure_uri(profiles_figure(summary.run_scores(trials)))
    trial_table = trials_html(trials, page)
    examples = examples_html(sources, page)
    videos = videos_html(page)
    root = checkpoints if checkpoints is not None else REPO / "checkpoints"
    cmds = report_provenance.commands(sources, trials)
    provs = report_provenance.record_provenance(page.records)
    cks, problems = report_provenance.used_checkpoints(trials, root, provs)
    for p in problems:
        warn(p)
    curves = curves_html(report_provenance.curves(cks, page.assets))
    prov = report_provenance.provenance_html(sources, trials, cmds, provs, cks, problems, root,
                                             report_cmd)
    warn_html = "".join(f'<p class="warn">warning: {html.escape(n)}</p>' for n in notes)
    note = records_note(sources, trials, cmds)
    src = ", ".join(html.escape(str(s.path)) for s in sources)
    seeds = sorted(set(trials["policy_seed"]))
    nav = "".join(f'<a href="#{k}">{v}</a>' for k, v, on in (
        ("tables", "Tables", True), ("figures", "Figures", True), ("trials", "Trials", True),
        ("examples", "Example records", bool(examples)), ("videos", "Videos", bool(videos)),
        ("curves", "Learning curves", True), ("provenance", "Provenance", True)) if on)
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>see-spot-run report</title><style>{CSS}</style></head>
<body>
<h1>see-spot-run report</h1>
<p>{len(trials)} trials from {src}; profiles {html.escape(", ".join(sorted(set(trials["profile"]))))};
policy seeds {html.escape(", ".join(map(str, seeds)))}.</p>
<nav>{nav}</nav>
{warn_html}
{note}
<section id="tables"><h2>Tables (ours, with the paper's values in grey)</h2>
{tabs}</section>
<section id="figures"><h2>Figures</h2>
<figure><img class="fig" alt="Figure 6" src="{fig6}"><figcaption>Figure 6: Table 4 averages
per method (error bars: intervals; dots: per-seed values; diamonds: the paper).</figcaption>
</figure>
<figure><img class="fig" alt="performance profiles" src="{prof}"><figcaption>Performance
profiles: the fraction of runs (task x policy seed) whose success rate exceeds each threshold.
</figcaption></figure></section>
<section id="trials"><h2>Trials</h2>
{trial_table}</section>
{examples}{videos}{curves}<section id="provenance"><h2>Provenance</h2>
{prov}</section>
<script>{JS}</script>
</body></html>
"""


def _parse(argv: Sequence[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs_dirs", nargs="*", type=Path,
                    help="sweep directories, index-only folders or folders of example records")
    ap.add_argument("--trials", action="append", default=[], type=Path,
                    help="external per-trial table (.csv or .parquet); repeatable")
    ap.add_argument("--out", type=Path, required=True,
                    help="folder for index.html and the files it links")
    ap.add_argument("--checkpoints", type=Path, default=None,
                    help="the checkpoints folder (<it>/<profile>/*.json sidecars); default: the "
                         "project's checkpoints/")
    ap.add_argument("--thumb-px", type=int, default=64, help="thumbnail width in pixels")
    ap.add_argument("--no-thumbnails", action="store_true",
                    help="skip reading the records (faster for thousands of trials)")
    ap.add_argument("--topple-scoring", choices=["original", "project"], default="original",
                    help="progress scoring rule, as analysis/tables.py's; default %(default)s")
    return ap.parse_args(argv)


def out_inside_runs(out: Path, dirs: Sequence[Path]) -> str | None:
    """Why ``out`` must not be used: inside a runs folder its copies of the records would be read
    as trials of that folder."""
    o = out.resolve()
    for d in dirs:
        if d.is_dir() and o.is_relative_to(d.resolve()):
            return (f"--out {out} is inside the runs folder {d}, where its copies of the records "
                    "would be read as trials; pick a folder outside it")
    return None


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = _parse(argv)
    if not 8 <= args.thumb_px <= 512:
        print(f"error: --thumb-px {args.thumb_px} is outside 8..512", file=sys.stderr)
        return 2
    dirs = list(args.runs_dirs) or ([] if args.trials else [default_runs_dir()])
    if not (args.out.exists() and not args.out.is_dir()) and (msg := out_inside_runs(args.out, dirs)):
        print(f"error: {msg}", file=sys.stderr)
        return 2
    if msg := tables.output_dir_error(args.out):
        print(f"error: {msg}", file=sys.stderr)
        return 2
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", AnalysisWarning)  # warn() already wrote them to stderr
        trials, rc, sources = report_inputs.load(dirs, args.trials, args.topple_scoring)
        if trials is None:
            return rc
        built = tables.build_all(trials)
        note = tables.profile_warning(built)
        if note:
            warn(note)
        page = build_html(trials, built, [note] if note else [], args.out, sources,
                          args.thumb_px, not args.no_thumbnails, args.checkpoints,
                          shlex.join(["python", "analysis/report.py", *argv]))
    path = args.out / "index.html"
    path.write_text(page, encoding="utf-8")
    print(f"wrote {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
