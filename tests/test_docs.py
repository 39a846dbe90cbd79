"""The repository documents itself: a short README, docs/ that resolve, no outside notes cited.

Every tracked file is checked (pyproject.toml included): a clone has no ``shared/`` folder,
so no file may send a reader to the team's design notes or the paper's copy there.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path
from urllib.parse import unquote

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
MAX_README_LINES = 300
# Written by another branch; linked already, allowed to be missing until it lands.
PENDING: set[str] = set()
CITATION = re.compile("shared" + r"/(design|paper)")   # split: this file must not match itself
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def tracked_files() -> list[str]:
    out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    return [name for name in out.decode().split("\0") if name]


def doc_pages() -> list[Path]:
    return [README, *sorted((ROOT / "docs").glob("*.md"))]


def test_readme_is_short():
    lines = README.read_text(encoding="utf-8").splitlines()
    assert len(lines) <= MAX_README_LINES, f"README.md has {len(lines)} lines (at most {MAX_README_LINES})"


def test_no_tracked_file_cites_the_shared_notes():
    hits = []
    for name in tracked_files():
        path = ROOT / name
        if not path.is_file():
            continue
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue
        for number, line in enumerate(text.splitlines(), 1):
            if CITATION.search(line):
                hits.append(f"{name}:{number}: {line.strip()}")
    assert not hits, "cite docs/ instead:\n" + "\n".join(hits)


def test_relative_links_resolve():
    tracked = set(tracked_files())
    broken = []
    for page in doc_pages():
        for target in LINK.findall(page.read_text(encoding="utf-8")):
            if re.match(r"^[a-z][a-z0-9+.-]*:", target) or target.startswith("#"):
                continue                                  # a URL or an anchor on the same page
            rel = (page.parent / unquote(target.split("#", 1)[0])).resolve().relative_to(ROOT).as_posix()
            if rel not in tracked and rel not in PENDING:
                broken.append(f"{page.relative_to(ROOT)}: {target}")
    assert not broken, "links to files that are not in the repository:\n" + "\n".join(broken)


def test_docs_are_in_the_map():
    readme = README.read_text(encoding="utf-8")
    missing = [p.relative_to(ROOT).as_posix() for p in doc_pages()[1:]
               if f"]({p.relative_to(ROOT).as_posix()})" not in readme]
    assert not missing, f"README's map of the docs lacks {missing}"


def test_readme_test_command_is_the_one_ci_runs():
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8").splitlines()
    commands = [line for line in ci if "pytest" in line and not line.startswith("#")]
    assert commands, ".ci/run runs no pytest command"
    blocks = re.findall(r"```sh\n(.*?)```", README.read_text(encoding="utf-8"), re.S)
    readme_lines = {line.strip() for block in blocks for line in block.splitlines()}
    assert commands[0].strip() in readme_lines, f"README does not show CI's test command {commands[0]!r}"
