"""A self-contained HTML report of one or more sweeps: tables, figures and every trial.

    python analysis/report.py [RUNS_DIR ...] [--trials FILE] --out DIR [--thumb-px N]

Writes ``DIR/index.html`` only, and it opens from disk with no server and no network: the
tables (analysis/tables.py, the paper's values beside ours), Figure 6 and the performance
profiles as embedded PNGs, and a per-trial table (method, fold, env, profile, policy seed,
trial, success, actions, end reason, tie rate) that filters and sorts in the browser with inline
JavaScript. The URL query pre-sets the filters and the order, e.g.
``index.html?method=ssr_ccd&fold=row&success=0&sort=actions&desc=1``.

Each trial whose MCAP record exists gets a thumbnail of its last colour heightmap (read with
``ssr.records.read_trial``) and links to the record, its video (``<record>.mp4`` or
``<stem>.mp4`` beside it) and its Rerun file (``.rrd`` likewise) where those exist. The tie
rate is the fraction of decisions whose ``n_tied`` (candidates tied at the best score) is above
one; it is blank when the decisions do not record ``n_tied``.
"""
from __future__ import annotations

import argparse
import base64
import html
import io
import os
import re
import sys
import warnings
from pathlib import Path
from typing import Sequence

import numpy as np
import pandas as pd

from analysis import render, summary, tables
from analysis.loading import AnalysisWarning, default_runs_dir, warn

TRIAL_COLUMNS = (("method", "Method"), ("fold", "Fold"), ("env", "Env"), ("profile", "Profile"),
                 ("policy_seed", "Seed"), ("trial", "Trial"), ("success", "Success"),
                 ("n_actions", "Actions"), ("max_progress", "Max progress"),
                 ("end_reason", "End reason"), ("tie_rate", "Tie rate"))
FILTERS = ("method", "fold", "env", "profile", "policy_seed", "success")


# --- per-trial media -------------------------------------------------------------------------
def record_path(row: dict) -> Path | None:
    """The row's MCAP record on disk (its "path" under its sweep folder), or None."""
    rel, src = row.get("path"), row.get("source")
    if not isinstance(rel, str) or not rel:
        return None
    p = Path(rel)
    if not p.is_absolute() and isinstance(src, str) and Path(src).is_dir():
        p = Path(src) / p
    return p if p.is_file() else None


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
def _link(target: Path | None, out: Path, label: str, title: str = "") -> str:
    if target is None:
        return ""
    href = Path(os.path.relpath(target.resolve(), out.resolve())).as_posix()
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


def trials_html(trials: pd.DataFrame, out: Path, px: int, thumbs: bool) -> str:
    rows, n_media = [], 0
    for r in trials.to_dict("records"):
        rec = record_path(r)
        media = trial_media(rec, px) if (rec is not None and thumbs) else {}
        n_media += bool(media)
        r = dict(r, fold=r.get("fold"), tie_rate=media.get("tie_rate"),
                 end_reason=r.get("end_reason") if isinstance(r.get("end_reason"), str)
                 else media.get("end_reason"))
        cells = []
        for key, _ in TRIAL_COLUMNS:
            text, val = _fmt(key, r.get(key))
            cls = f' class="{"ok" if r["success"] else "fail"}"' if key == "success" else ""
            cells.append(f'<td data-v="{html.escape(val)}"{cls}>{html.escape(text)}</td>')
        thumb = (f'<img class="thumb" alt="last heightmap" src="{media["thumb"]}">'
                 if "thumb" in media else '<span class="none">no record</span>'
                 if rec is None else "")
        links = " ".join(x for x in (
            _link(beside(rec, ".mp4"), out, "video") if rec else "",
            _link(beside(rec, ".rrd"), out, "rrd", "open with: rerun FILE.rrd") if rec else "",
            _link(rec, out, "mcap", "python -m ssr.view FILE.mcap") if rec else "") if x)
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


CSS = """
body{font:14px/1.4 system-ui,sans-serif;margin:1.5em;color:#111;background:#fff}
h1{font-size:1.5em;margin:.2em 0} h2{border-bottom:1px solid #ccc;padding-bottom:.2em}
h3{font-size:1em;margin:1.2em 0 .3em} nav a{margin-right:1em}
.warn{background:#fff4d6;border:1px solid #e0b84c;padding:.5em .8em;border-radius:4px}
.scroll{overflow-x:auto} table{border-collapse:collapse;font-size:12px}
th,td{border:1px solid #ddd;padding:2px 6px;text-align:left;vertical-align:middle}
th{background:#f2f2f2} .paper{color:#777} td.ok{color:#0a6d1f;font-weight:600}
td.fail{color:#b00020} #trial-table th[data-key]{cursor:pointer}
#trial-table th.asc::after{content:" \\25B2"} #trial-table th.desc::after{content:" \\25BC"}
img.thumb{width:64px;image-rendering:pixelated;display:block} .none,.note{color:#777}
.controls{margin:.5em 0 .8em} .controls label{margin-right:.8em} figure{margin:0 0 1em}
img.fig{max-width:100%;border:1px solid #eee}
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
               out: Path, sources: Sequence[Path], px: int = 64, thumbs: bool = True) -> str:
    """The whole page (a str of HTML, nothing loaded from outside it but the trial files)."""
    from analysis.figure import figure6, profiles_figure

    tabs = "".join(table_html(render.shown_frame(built, n), n) for n in render.SHOWN)
    fig6 = figure_uri(figure6(built["table4"])) if not built["table4"].empty else ""
    prof = figure_uri(profiles_figure(summary.run_scores(trials)))
    warn_html = "".join(f'<p class="warn">warning: {html.escape(n)}</p>' for n in notes)
    src = ", ".join(html.escape(str(s)) for s in sources)
    seeds = sorted(set(trials["policy_seed"]))
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>see-spot-run report</title><style>{CSS}</style></head>
<body>
<h1>see-spot-run report</h1>
<p>{len(trials)} trials from {src}; profiles {html.escape(", ".join(sorted(set(trials["profile"]))))};
policy seeds {html.escape(", ".join(map(str, seeds)))}.</p>
<nav><a href="#tables">Tables</a><a href="#figures">Figures</a><a href="#trials">Trials</a></nav>
{warn_html}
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
{trials_html(trials, out, px, thumbs)}</section>
<script>{JS}</script>
</body></html>
"""


def _parse(argv: Sequence[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs_dirs", nargs="*", type=Path, help="sweep directories")
    ap.add_argument("--trials", action="append", default=[], type=Path,
                    help="external per-trial table (.csv or .parquet); repeatable")
    ap.add_argument("--out", type=Path, required=True, help="folder for index.html")
    ap.add_argument("--thumb-px", type=int, default=64, help="thumbnail width in pixels")
    ap.add_argument("--no-thumbnails", action="store_true",
                    help="skip reading the records (faster for thousands of trials)")
    ap.add_argument("--topple-scoring", choices=["original", "project"], default="original",
                    help="progress scoring rule, as analysis/tables.py's; default %(default)s")
    return ap.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    args = _parse(argv)
    if not 8 <= args.thumb_px <= 512:
        print(f"error: --thumb-px {args.thumb_px} is outside 8..512", file=sys.stderr)
        return 2
    dirs = list(args.runs_dirs) or ([] if args.trials else [default_runs_dir()])
    if msg := tables.output_dir_error(args.out):
        print(f"error: {msg}", file=sys.stderr)
        return 2
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", AnalysisWarning)  # warn() already wrote them to stderr
        trials, rc = tables.load_or_explain(dirs, args.trials, args.topple_scoring)
        if trials is None:
            return rc
        built = tables.build_all(trials)
        note = tables.profile_warning(built)
        if note:
            warn(note)
        page = build_html(trials, built, [note] if note else [], args.out,
                          dirs + list(args.trials), args.thumb_px, not args.no_thumbnails)
    path = args.out / "index.html"
    path.write_text(page, encoding="utf-8")
    print(f"wrote {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
