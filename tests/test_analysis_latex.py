"""Paper-ready LaTeX (analysis/latex.py, ``tables.py --format latex``): a captioned, labelled
``table`` per table, constant columns named in the caption, --columns, the figures as PDF, and
every table of the committed results (with a method of one's own) within a plain article's text
width: estimated from Computer Modern metrics, and compiled with pdflatex (no "Overfull \\hbox")
where pdflatex is installed."""
from __future__ import annotations

import re
import shutil
import subprocess

import pandas as pd
import pytest

from analysis import latex, loading, render, tables
from conftest import REPO
from test_metrics import trial
from test_tables import run_main, sim_rows, write_index

LABELS = ["tab:table2", "tab:table4", "tab:table4-costs", "tab:table5", "tab:comparisons",
          "tab:orderings"]


def environments(text: str) -> list[str]:
    return re.findall(r"\\begin\{table\}.*?\\end\{table\}\n", text, re.S)


def small_runs(tmp_path):
    """sim_rows (ssr_ccd and ssr_l2cd, stack and unstack, 3 trials) and ssr_ccd on shifted."""
    rows = sim_rows() + [trial("ssr_ccd", "row", [1, 2, 3, 4], t < 1, t, env="shifted") for t in range(2)]
    return write_index(tmp_path / "runs", rows).parent


def test_every_table_is_a_captioned_labelled_table(tmp_path, capsys) -> None:
    rc, out, err = run_main([str(small_runs(tmp_path)), "--format", "latex", "--out",
                             str(tmp_path / "out")], capsys)
    assert rc == 0 and out.isascii() and "wider" not in err
    envs = environments(out)
    assert re.findall(r"\\label\{(tab:[\w-]+)\}", out) == LABELS and len(envs) == len(LABELS)
    assert all(e.count("\\caption{") == 1 and "\\toprule" in e and "\\bottomrule" in e for e in envs)
    t2 = envs[0]
    # one profile: no Profile column, named in the caption; two envs: a header row per task and env
    assert "All rows: profile unknown, seeds 1." in t2 and "Profile" not in t2 and "Seeds" not in t2
    assert "\\textit{stack (sim)}" in t2 and "\\textit{row (shifted)}" in t2
    # count, rate and the paper's value in their own columns: ssr_ccd 2 of 3 stacks, paper 24 %
    body = "\n".join(line for line in out.splitlines() if not line.startswith("%"))   # comments may say anything
    assert "ssr\\_ccd & 2/3 & 67 & 24 &" in t2 and re.search(r"(?<!\\)ssr_ccd", body) is None
    assert "\\multicolumn{3}{c}{Trials}" in t2 and "\\cmidrule(lr){2-4}" in t2
    assert "ssr\\_ccd \\textgreater{} ssr\\_l2cd" in envs[-1]  # the orderings' group rows
    for name, env in zip(render.SHOWN, envs):
        assert (tmp_path / "out" / f"{name}.tex").read_text() == env
    assert (tmp_path / "out" / "tables.tex").read_text() == out
    for fig in ("figure6", "profiles"):
        assert (tmp_path / "out" / f"{fig}.pdf").read_bytes().startswith(b"%PDF")
        assert (tmp_path / "out" / f"{fig}.png").stat().st_size > 1000


def test_columns_choose_the_parts_and_wide_choices_are_warned(tmp_path, capsys) -> None:
    runs = str(small_runs(tmp_path))
    rc, out, err = run_main([runs, "--format", "latex", "--columns", "interval,rate"], capsys)
    t2 = environments(out)[0]
    assert rc == 0 and "95\\% CI" in t2 and "[21, 94]" in t2  # Wilson interval of 2/3, in %
    head = t2.split("\\toprule")[1].split("\\midrule")[0]
    assert "$k/n$" not in head and "paper" not in head and "\\%" in head
    rc, out, err = run_main([runs, "--format", "latex", "--columns", ",".join(latex.PARTS)], capsys)
    assert rc == 0 and "$\\Delta$" in out
    assert re.search(r"latex table2 is about \d+ pt wide, more than the 345 pt text width", err)
    for args, says in ((["--format", "latex", "--columns", "rate,bogus"], "bogus is not a part"),
                       (["--columns", "rate"], "--columns chooses the columns of --format latex")):
        rc, out, err = run_main([runs, *args], capsys)
        assert rc == 2 and out == "" and err.count("\n") == 1 and says in err


def test_escape_spells_every_special_character() -> None:
    assert latex.escape("a_b & 5% #1 {x} ~ ^ \\ > >= ±") == (
        "a\\_b \\& 5\\% \\#1 \\{x\\} \\textasciitilde{} \\textasciicircum{} \\textbackslash{} "
        "\\textgreater{} $\\geq$ $\\pm$")
    with pytest.raises(ValueError, match="no LaTeX spelling"):
        latex.escape("é")


# --- the committed results, with a method of one's own ------------------------------------------
@pytest.fixture(scope="module")
def committed(tmp_path_factory):
    """results/cpu plus "patch_match" (one seed, 50 trials per task, on ssr_ccd's scenes) fed in
    with --trials: its tables, and the LaTeX files written by --out."""
    tmp = tmp_path_factory.mktemp("latex")
    mine = [trial("patch_match", task, [1, 2, 3, 4] if t % 3 else [1, 2, 1, 2], bool(t % 3), t,
                  policy_seed=0, profile="cpu") for task in ("stack", "unstack", "row",
                                                              "vertical_square") for t in range(50)]
    pd.DataFrame(mine).to_csv(tmp / "mine.csv", index=False)
    with pytest.warns(loading.AnalysisWarning):
        trials = loading.load_trials([REPO / "results" / "cpu"], [tmp / "mine.csv"])
        built = tables.build_all(trials)
    out = tmp / "out"
    out.mkdir()
    render.write_files(built, "latex", out, render.document(built, "latex"))
    return built, out


@pytest.mark.slow
def test_committed_tables_fit_the_text_width(committed) -> None:
    built, out = committed
    assert set(zip(built["comparisons"].method_a, built["comparisons"].method_b)) >= {
        ("patch_match", b) for b in tables.BASELINES}
    widths = {n: latex.width_pt(lay) for n, lay in latex.layouts(built).items() if lay}
    assert set(widths) == set(render.SHOWN) and max(widths.values()) <= latex.TEXT_WIDTH_PT, widths
    assert latex.width_warnings(built, latex.DEFAULT_PARTS) == []
    wide = latex.width_warnings(built, latex.PARTS)
    assert any(w.startswith("latex table2 is about") for w in wide)


@pytest.mark.slow
def test_committed_tables_compile_without_overfull_boxes(committed) -> None:
    if shutil.which("pdflatex") is None:
        pytest.skip("pdflatex is not installed (texlive-latex-base, texlive-latex-recommended)")
    _, out = committed
    inputs = "".join(f"\\input{{{n}.tex}}\n\\clearpage\n" for n in render.SHOWN)
    (out / "doc.tex").write_text("\\documentclass{article}\n\\usepackage{booktabs}\n"
                                 "\\begin{document}\n" + inputs + "\\end{document}\n")
    proc = subprocess.run(["pdflatex", "-interaction=nonstopmode", "-halt-on-error", "doc.tex"],
                          cwd=out, capture_output=True, text=True, timeout=120)
    log = (out / "doc.log").read_text(errors="replace")
    assert proc.returncode == 0, proc.stdout[-2000:]
    assert "Overfull \\hbox" not in log, re.findall(r"Overfull \\hbox.*", log)
    assert (out / "doc.pdf").stat().st_size > 1000
