"""docs/architecture.md matches the tree, and the docs cite only what the repository holds.

- every module of codegen/, fmu/, firmware/ and host/ (Python and C, templates included) is
  named, by its path inside its folder, in that folder's section of docs/architecture.md;
- every file the page names exists;
- every `docs/NAME.md` that a tracked file cites exists, and no file cites a document that is
  not in the repository (DESIGN, RIG_CONTRACT).
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "architecture.md"
FOLDERS = ("codegen", "fmu", "firmware", "host")
SOURCES = (".py", ".c", ".h", ".in", ".xml")
NAMED = re.compile(r"`([\w./-]+\.(?:py|c|h|in|xml|md))`")


def sections(text: str) -> dict[str, str]:
    """The page's `## `folder/`` sections, by folder."""
    out = {}
    parts = re.split(r"^## ", text, flags=re.M)
    for part in parts[1:]:
        m = re.match(r"`(\w+)/`", part)
        if m:
            out[m.group(1)] = part
    return out


def modules(folder: str) -> list[str]:
    base = ROOT / folder
    return sorted(p.relative_to(base).as_posix() for p in base.rglob("*")
                  if p.suffix in SOURCES and p.name != "__init__.py"
                  and "__pycache__" not in p.parts and p.is_file()
                  and p.name != "default_arm.urdf")


def test_every_folder_has_its_section():
    assert set(sections(DOC.read_text())) >= set(FOLDERS)


@pytest.mark.parametrize("folder", FOLDERS)
def test_every_module_is_named_in_its_section(folder):
    section = sections(DOC.read_text())[folder]
    named = set(NAMED.findall(section))
    missing = [m for m in modules(folder) if m not in named]
    assert missing == [], f"docs/architecture.md, section {folder}/, does not name {missing}"


def test_every_file_named_exists():
    """Each module a section's table names (its first column), and each path (a name with a
    folder in it) anywhere on the page, exists: the page names nothing that is gone."""
    text = DOC.read_text()
    gone = []
    for folder, section in sections(text).items():
        for name in re.findall(r"^\| `([^`]+)` \|", section, flags=re.M):
            if not (ROOT / folder / name).exists():
                gone.append(f"{folder}/{name}")
    for name in NAMED.findall(text):
        if "/" in name and not any((base / name).exists() for base in
                                   [ROOT, *(ROOT / f for f in FOLDERS)]):
            gone.append(name)
    assert gone == []


def tracked_text() -> list[Path]:
    out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True)
    if out.returncode != 0:
        pytest.skip("not a git checkout: the tracked files cannot be listed")
    return [ROOT / f for f in out.stdout.split("\n")
            if f.endswith((".py", ".md", ".c", ".h", ".xml", ".in", ".toml", ".cmake", ".mk"))]


def test_cited_docs_exist_and_nothing_outside_is_cited():
    cited, outside = [], []
    for path in tracked_text():
        if not path.is_file():
            continue
        text = path.read_text(errors="replace")
        rel = path.relative_to(ROOT)
        if path.name == Path(__file__).name:
            continue
        for m in re.finditer(r"\bdocs/([\w-]+\.md)", text):
            if not (ROOT / "docs" / m.group(1)).is_file():
                cited.append(f"{rel}: docs/{m.group(1)}")
        if re.search(r"DESIGN §|DESIGN\.md|RIG_CONTRACT", text):
            outside.append(str(rel))
    assert cited == [] and outside == []
