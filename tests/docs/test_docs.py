"""The documentation stands alone and matches the code (docs/, README.md).

Checks that can fail when code or docs drift: no pointer outside the repository,
every relative link and anchor resolves, the flag and field tables equal the schema,
the TOML examples load, and the README's layout names every public module and
sub-package of the tree.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / "docs"
PAGES = sorted(DOCS.glob("*.md")) + [ROOT / "README.md"]
OUTSIDE = ("../shared", "PHYSICS.md", "DESIGN.md", "STYLE.md", "/work/", "seed/000_")


def _slug(heading: str) -> str:
    """GitHub's anchor of a Markdown heading."""
    s = heading.strip().lower()
    s = re.sub(r"[^\w\- ]", "", s)
    return s.replace(" ", "-")


def _anchors(path: Path) -> set[str]:
    text = re.sub(r"```.*?```", "", path.read_text(encoding="utf-8"), flags=re.S)
    return {_slug(m.group(1)) for m in re.finditer(r"^#{1,6} +(.+?) *$", text, flags=re.M)}


def _table(text: str, header_start: str) -> list[list[str]]:
    """Rows (cells stripped) of the Markdown table whose header line starts so."""
    lines = text.splitlines()
    i = next(k for k, ln in enumerate(lines) if ln.startswith(header_start))
    rows = []
    for ln in lines[i + 2:]:
        if not ln.startswith("|"):
            break
        rows.append([c.strip() for c in ln.strip().strip("|").split("|")])
    return rows


def test_pages_exist():
    names = {p.name for p in DOCS.glob("*.md")}
    assert {"README.md", "physics.md", "architecture.md", "formats.md",
            "references.md"} <= names


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_no_pointer_outside_the_repository(page):
    text = page.read_text(encoding="utf-8")
    found = [s for s in OUTSIDE if s in text]
    assert not found, f"{page.name} points outside the repository: {found}"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_relative_links_and_anchors_resolve(page):
    text = re.sub(r"```.*?```", "", page.read_text(encoding="utf-8"), flags=re.S)
    bad = []
    for target in re.findall(r"\]\(([^)\s]+)\)", text):
        if re.match(r"[a-z]+:", target):
            continue
        file, _, anchor = target.partition("#")
        dest = (page.parent / file).resolve() if file else page
        if not dest.exists():
            bad.append(target)
        elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
            bad.append(target)
    assert not bad, f"{page.name}: unresolved links {bad}"


def test_flag_table_equals_schema_flags():
    from magprobe.schema import Flags
    rows = _table((DOCS / "formats.md").read_text(encoding="utf-8"), "| bit | name |")
    documented = {r[1].strip("`"): int(r[0]) for r in rows}
    assert documented == {m.name: int(m) for m in Flags}


def test_field_table_equals_default_fields():
    from magprobe.schema import default_fields
    rows = _table((DOCS / "formats.md").read_text(encoding="utf-8"), "| dataset | shape |")
    documented = {r[0].strip("`"): (r[2], r[3]) for r in rows if not r[0].startswith("*")}
    expected = {k: (s.dtype, s.unit or "–") for k, s in default_fields(6).items()}
    assert documented == expected


def test_toml_examples_load(tmp_path):
    import inspect

    from magprobe import Actuator, TwinConfig
    sectioned = "camera" in inspect.signature(TwinConfig).parameters
    text = (DOCS / "formats.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```toml\n(.*?)```", text, flags=re.S)
    kinds = []
    for i, block in enumerate(blocks):
        path = tmp_path / f"example{i}.toml"
        path.write_text(block, encoding="utf-8")
        if "[actuator]" in block:
            act = Actuator.load(path)
            assert act.flux_matrix_kind == "measured" and act.current_limit == 2.0
            kinds.append("actuator")
        elif "[twin]" in block:                       # flat keys: every version reads them
            cfg = TwinConfig.load(path)
            assert cfg.camera_rate == 200.0 and cfg.mode == "fast"
            assert cfg.true_drag.tolist() == [5.51e-8, 5.51e-8, 1.31e-7]
            kinds.append("twin-flat")
        elif "[twin." in block:
            kinds.append("twin-sections")
            if not sectioned:
                continue                              # a TwinConfig without sections
            cfg = TwinConfig.load(path)
            assert cfg.camera_rate == 200.0 and cfg.mode == "fast"
            assert cfg.camera_delay_samples == 2 and cfg.height == 5e-6
    assert sorted(kinds) == ["actuator", "twin-flat", "twin-sections"]


def test_readme_layout_names_every_public_module_and_package():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    layout = text[text.index("## Layout"):]
    pkg = ROOT / "src" / "magprobe"
    names = [p.name + "/" for p in pkg.iterdir() if (p / "__init__.py").is_file()]
    names += [p.name for p in pkg.glob("*.py") if not p.name.startswith("_")]
    missing = [n for n in sorted(names) if n not in layout]
    assert not missing, f"README layout lacks {missing}"
