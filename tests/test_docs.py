"""The docs say what the code does."""
from __future__ import annotations

import re
import subprocess
import sys

import pytest

from orchestrator.cli import make_parser
from orchestrator.docs import update_readmes
from tests.conftest import ROOT


def test_fmu_readme_variable_tables_match_the_code():
    assert update_readmes(check=True, report=None) == []


def test_readme_quick_start_is_two_commands_and_ci_runs_the_test_one():
    readme = (ROOT / "README.md").read_text()
    block = readme.split("## Quick start", 1)[1].split("```sh", 1)[1].split("```", 1)[0]
    commands = [l.split("#")[0].strip() for l in block.strip().splitlines() if l.strip()]
    assert commands == ["python3 run.py paper", "python3 run.py test"]
    assert "python3 run.py test" in (ROOT / ".ci" / "run").read_text()


def test_every_cli_subcommand_in_the_readme_exists():
    readme = (ROOT / "README.md").read_text()
    sub = next(a for a in make_parser()._actions if a.dest == "command").choices
    for cmd in set(re.findall(r"^worm-cosim ([a-z-]+)", readme, re.M)):
        assert cmd in sub, cmd


def _layout_entry(readme: str, folder: str) -> str:
    """The text of README's Layout entry for ``folder`` ("docs/"): its line and the indented lines after it."""
    block = readme.split("## Layout", 1)[1].split("```", 2)[1]
    lines = block.splitlines()
    start = next(i for i, l in enumerate(lines) if l.startswith(folder + " "))
    entry = [lines[start][len(folder):]]
    for l in lines[start + 1:]:
        if not l.startswith(" "):
            break
        entry.append(l)
    return " ".join(entry)


def test_readme_layout_lists_every_docs_file():
    """Every docs/*.md (and docs' subfolders) is named in README's Layout entry for docs/."""
    entry = _layout_entry((ROOT / "README.md").read_text(), "docs/")
    listed = set(re.findall(r"[\w.-]+\.md|[\w.-]+/", entry))
    present = {p.name for p in (ROOT / "docs").glob("*.md")} | {p.name + "/" for p in (ROOT / "docs").iterdir()
                                                                 if p.is_dir()}
    assert present - listed == set(), f"docs files missing from README's Layout: {sorted(present - listed)}"
    assert listed - present == set(), f"README's Layout names docs files that do not exist: {sorted(listed - present)}"


# sweep's flags are another engineer's to document (--out, --set, --progress have no help there yet)
UNCHECKED_HELP = {"sweep"}


def test_every_flag_of_every_subcommand_has_a_help_text():
    sub = next(a for a in make_parser()._actions if a.dest == "command").choices
    assert {"optimize", "paper", "validate"} <= set(sub) - UNCHECKED_HELP
    missing = {f"{name} {a.option_strings[-1]}" for name, p in sub.items() if name not in UNCHECKED_HELP
               for a in p._actions if a.option_strings and not a.help}
    assert missing == set(), f"flags without a help text: {sorted(missing)}"


def test_run_py_help_works_without_a_venv():
    r = subprocess.run([sys.executable, str(ROOT / "run.py"), "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "python3 run.py paper" in r.stdout


def test_docs_copies_the_report_table_between_the_readme_markers(tmp_path, monkeypatch):
    from orchestrator import docs

    report = tmp_path / "report.md"
    report.write_text("# The paper and this project\n\nGenerated.\n\n| claim | paper | this project | note |\n"
                      "|---|---|---|---|\n| a | 1 | 2 | x \\| y |\n\nPlots: a.png\n")
    readme = tmp_path / "README.md"
    readme.write_text(f"intro\n{docs.PAPER_BEGIN}\n| old | table |\n{docs.PAPER_END}\nafter\n")
    assert docs.update_paper_table(report, readme, check=True) is True
    assert "| old | table |" in readme.read_text()  # check only: unchanged
    assert docs.update_paper_table(report, readme) is True
    text = readme.read_text()
    assert docs.readme_paper_table(text) == docs.report_table(report.read_text())
    assert text.startswith("intro\n") and text.endswith(f"{docs.PAPER_END}\nafter\n") and "old" not in text
    assert docs.update_paper_table(report, readme) is False  # idempotent
    # `worm-cosim docs` takes $WORM_PAPER_REPORT (or results/paper/report.md)
    monkeypatch.setattr(docs, "README", readme)
    monkeypatch.setenv("WORM_PAPER_REPORT", str(report))
    assert docs.update_readmes(check=True) == []


def test_docs_refuses_a_quick_report_and_a_readme_without_markers(tmp_path):
    import pytest

    from orchestrator import docs

    from orchestrator.errors import CosimError

    with pytest.raises(CosimError, match="--quick"):
        docs.report_table("Generated. **Quick run: ...**\n\n| a | b |\n|---|---|\n| 1 | 2 |\n")
    with pytest.raises(CosimError, match="markers"):
        docs.readme_paper_table("no markers here", "README.md")


def test_docs_check_after_a_quick_paper_run_is_an_error_not_a_bug(tmp_path, monkeypatch, capsys):
    """`python3 run.py paper --quick` then `worm-cosim docs --check`: exit 2, one line saying what to run."""
    from orchestrator.cli import main

    report = tmp_path / "report.md"
    report.write_text("Generated. **Quick run: 20 s sweeps**\n\n| a | b |\n|---|---|\n| 1 | 2 |\n")
    monkeypatch.setenv("WORM_PAPER_REPORT", str(report))
    assert main(["docs", "--check"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "internal error" not in err and "bug" not in err
    assert str(report) in err and "python3 run.py paper" in err and "without --quick" in err


def test_docs_help_says_it_writes_the_readme_paper_table():
    sub = next(a for a in make_parser()._actions if a.dest == "command")
    assert "paper table" in " ".join(sub.choices["docs"].format_help().split())  # `worm-cosim docs --help`
    assert any("paper table" in (c.help or "") for c in sub._choices_actions if c.dest == "docs")  # `worm-cosim --help`


def test_readme_has_the_paper_table_markers_once():
    from orchestrator import docs

    text = (ROOT / "README.md").read_text()
    assert text.count(docs.PAPER_BEGIN) == 1 and text.count(docs.PAPER_END) == 1
    assert docs.readme_paper_table(text).startswith("| claim | paper | this project | note |\n|---|")


@pytest.mark.parametrize("word,hint", [("bogus", ""), ("tset", " (did you mean 'test'?)")])
def test_run_py_names_an_unknown_command_and_lists_the_commands(word, hint):
    r = subprocess.run([sys.executable, str(ROOT / "run.py"), word], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stdout == "", (r.stdout, r.stderr)
    assert r.stderr == (f"[run.py] unknown command {word!r}{hint}; the commands are paper, test, shell "
                        f"(python3 run.py --help)\n"), r.stderr
