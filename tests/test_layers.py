"""The house rules of the package, read off the source with `ast` (docs/architecture.md):

- host/'s rooms form layers: no module imports from a room above its own;
- codegen/ imports nothing of host/, fmu/ or firmware/ (data flows one way: codegen produces);
- no module imports a private name (`_x`) from another module of the project;
- no two modules of the project's packages share a name.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("codegen", "fmu", "host", "firmware")
# host/'s rooms, lowest first; a room may import from rooms of a lower rank only
LAYERS = {"motion": 0, "wire": 0, "report": 0, "sim": 1, "rig": 2, "run": 3, "study": 4,
          "cli": 5}


def modules(folder: str) -> list[Path]:
    return sorted(p for p in (ROOT / folder).rglob("*.py") if "templates" not in p.parts)


def dotted(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return "tvude." + ".".join(parts)


def imports(path: Path, source: str | None = None) -> list[tuple[str, list[str], int]]:
    """(absolute module, imported names, line) of every import in `path` (or in `source`, read
    as if it were that file), relative ones resolved."""
    tree = ast.parse(path.read_text() if source is None else source, str(path))
    here = dotted(path).split(".")
    if path.name != "__init__.py":
        here = here[:-1]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            base = here[:len(here) - node.level + 1] if node.level else []
            mod = ".".join(base + ([node.module] if node.module else []))
            out.append((mod, [a.name for a in node.names], node.lineno))
        elif isinstance(node, ast.Import):
            out += [(a.name, [], node.lineno) for a in node.names]
    return out


def room(module: str) -> str | None:
    parts = module.split(".")
    return parts[2] if len(parts) > 2 and parts[:2] == ["tvude", "host"] else None


def test_host_has_only_its_rooms():
    """Every module of host/ lives in one of the rooms (nothing left flat but __init__)."""
    flat = [p.name for p in (ROOT / "host").glob("*.py") if p.name != "__init__.py"]
    assert flat == []
    rooms = {p.name for p in (ROOT / "host").iterdir() if (p / "__init__.py").is_file()}
    assert rooms == set(LAYERS)


def upward(path: Path, source: str | None = None) -> list[str]:
    """The imports of `path` that reach a room above its own."""
    mine = room(dotted(path))
    found = []
    for mod, names, line in imports(path, source):
        for target in [mod] + [f"{mod}.{n}" for n in names if mod == "tvude.host"]:
            theirs = room(target)
            if theirs in LAYERS and mine in LAYERS and LAYERS[theirs] > LAYERS[mine]:
                found.append(f"{path.relative_to(ROOT)}:{line}: host.{mine} imports from "
                             f"host.{theirs}, a room above it")
    return found


@pytest.mark.parametrize("path", modules("host"), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_no_import_reaches_up(path):
    assert upward(path) == []


@pytest.mark.parametrize("path", modules("codegen"),
                         ids=lambda p: p.relative_to(ROOT).as_posix())
def test_codegen_imports_no_consumer(path):
    for mod, _, line in imports(path):
        assert not mod.startswith(("tvude.host", "tvude.fmu", "tvude.firmware")), (
            f"{path.relative_to(ROOT)}:{line}: codegen imports {mod}")


def test_no_private_name_crosses_a_module():
    """Nor from a tool: tools/ is the project's code too (the tests may reach a helper)."""
    crossings = []
    for folder in (*PACKAGES, "tools"):
        for path in modules(folder):
            for mod, names, line in imports(path):
                if mod.startswith("tvude."):
                    crossings += [f"{path.relative_to(ROOT)}:{line}: {mod}.{n}" for n in names
                                  if n.startswith("_") and not n.startswith("__")]
    assert crossings == []


def test_no_two_modules_share_a_name():
    """`plant` in fmu/ and host/ read alike in a traceback and an import; one name, one module
    (__init__ and __main__ aside; the firmware's application is one flat folder on the board)."""
    seen: dict[str, list[str]] = {}
    for folder in PACKAGES:
        for path in modules(folder):
            if path.stem not in ("__init__", "__main__"):
                seen.setdefault(path.stem, []).append(path.relative_to(ROOT).as_posix())
    assert {k: v for k, v in seen.items() if len(v) > 1} == {}


def test_the_check_sees_an_upward_import():
    """The layer check itself: a sim module importing the study, and the CLI imported by
    the rig (`from tvude.host import cli`), are named."""
    bench = ROOT / "host" / "sim" / "bench.py"
    src = bench.read_text() + "\nfrom tvude.host.study.experiments import Experiment\n"
    assert [f for f in upward(bench, src) if "host.study" in f]
    rig = ROOT / "host" / "rig" / "drives.py"
    assert upward(rig, rig.read_text() + "\nfrom tvude.host import cli\n")
    assert upward(bench) == [] and upward(rig) == []
