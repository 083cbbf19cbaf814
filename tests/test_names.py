"""Names a reader can follow: no Python file under the code's folders names a tracker's issue, in
its file name or its text (module, test and function names, docstrings, comments, strings).  A
name or a docstring says the behaviour; the history lives in README.md and benchmarks/README.md.
Pure file reading."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = ("app", "workers", "tests", "benchmarks", "migrations", "examples")
# "Issue 15", "issue #3", "issues 3-5", "test_issue10_limits", "issue-12 code", "(#12)"; not
# "tissue 5", "issuer" or "issued 3"
IN_TEXT = re.compile(r"(?<![a-z])issues?[ _-]?#?\d+|\(#\d+\)", re.IGNORECASE)
IN_NAME = re.compile(r"issues?[ _-]?\d+", re.IGNORECASE)


def _python_files() -> list[Path]:
    files = []
    for folder in FOLDERS:
        files += (p for p in (ROOT / folder).rglob("*.py") if "__pycache__" not in p.parts)
    return sorted(files)


def test_the_scan_sees_the_code():
    names = {p.relative_to(ROOT).as_posix() for p in _python_files()}
    assert {"app/cli.py", "tests/test_names.py", "workers/runner.py"} <= names


def test_the_patterns_catch_what_they_are_for():
    for text in ("(issue 15)", "Issue #3", "test_issue10_limits", "issues 3-5", "issue-12", "(#12)"):
        assert IN_TEXT.search(text), text
    for text in ("tissue 5", "the key's issuer 1", "issued 3 keys", "dataset 10"):
        assert not IN_TEXT.search(text), text
    assert IN_NAME.search("test_issue10_limits.py") and not IN_NAME.search("test_limits.py")


def test_no_python_file_name_holds_an_issue_number():
    named = [p.relative_to(ROOT).as_posix() for p in _python_files() if IN_NAME.search(p.name)]
    assert named == []


def test_no_python_file_text_holds_an_issue_number():
    hits = []
    for path in _python_files():
        if path == Path(__file__).resolve():
            continue  # its examples of what the patterns catch
        for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
            if IN_TEXT.search(line):
                hits.append(f"{path.relative_to(ROOT)}:{number}: {line.strip()}")
    assert hits == []
