"""The docs stay true: the API page matches the docstrings, the figures and links exist,
and the block-sweep facts docs/methods.md states hold."""

import importlib.util
import re
import sys
from pathlib import Path

import pytest

from tests import helpers

ROOT = helpers.ROOT
DOCS = ROOT / "docs"
#: every page whose links are checked
PAGES = sorted(["README.md", "CHANGELOG.md", "docs/results/README.md"]
               + [p.relative_to(ROOT).as_posix() for p in DOCS.glob("*.md")])


def _load(path: Path, name: str):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def test_api_page_is_current():
    """docs/api.md is what docs/gen_api.py renders from the docstrings."""
    gen = _load(DOCS / "gen_api.py", "dempar_gen_api")
    current = (DOCS / "api.md").read_text()
    assert current == gen.render(), ("docs/api.md is out of date with the docstrings: "
                                     "run python docs/gen_api.py")


def test_block_sweep_facts_and_figure():
    """The block-sweep facts docs/methods.md states hold by brute force, and its figure
    exists."""
    bs = _load(DOCS / "figures" / "block_sweep.py", "dempar_block_sweep")
    # every neighbour cell pair exactly once, disjoint same-colour write sets
    assert bs.check_block_rule((5, 4, 3)) == (True, 0)               # walled, odd sizes
    assert bs.check_block_rule((4, 6, 4), (True, True, True)) == (True, 0)
    # odd periodic counts and 2-cell periodic axes fail (why the grid avoids them)
    assert bs.check_block_rule((5, 4, 4), (True, False, False))[1] > 0
    assert bs.check_block_rule((2, 4, 4), (True, False, False))[0] is False
    # the 13-neighbour half stencil with 8 colours races: hundreds of conflicts
    assert bs.check_half_stencil((6, 6, 6)) >= 100
    for ext in ("png", "svg"):
        f = DOCS / "figures" / f"block_sweep.{ext}"
        assert f.exists() and f.stat().st_size > 10_000, f
    assert "figures/block_sweep.png" in (DOCS / "methods.md").read_text()


def _links(page: Path):
    """(target file or '', anchor or '') of every relative link outside code blocks."""
    text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)
    for target in re.findall(r"\]\(([^)\s]+)\)", text):
        if re.match(r"[a-z]+:", target):
            continue
        path, _, anchor = target.partition("#")
        yield path, anchor


def _anchors(page: Path) -> set[str]:
    """The anchors GitHub gives a page's headings: lower case, punctuation dropped,
    spaces to hyphens, a repeated heading numbered."""
    seen: dict[str, int] = {}
    out = set()
    text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)
    for title in re.findall(r"^#{1,6}\s+(.*?)\s*$", text, flags=re.M):
        slug = re.sub(r"[^\w\- ]", "", title.replace("`", "").lower()).replace(" ", "-")
        k = seen.get(slug, 0)
        seen[slug] = k + 1
        out.add(slug if k == 0 else f"{slug}-{k}")
    return out


@pytest.mark.parametrize("md", PAGES)
def test_links_resolve(md):
    """Every relative link of the README, the changelog and the docs resolves to a file,
    and a link to a heading of a Markdown page to a heading that exists."""
    page = ROOT / md
    missing = []
    for target, anchor in _links(page):
        path = (page.parent / target).resolve() if target else page
        if not path.exists():
            missing.append(target)
        elif anchor and path.suffix == ".md" and anchor not in _anchors(path):
            missing.append(f"{target}#{anchor}")
    assert not missing, f"{md}: broken links {missing}"


def _python_blocks(page: Path) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", page.read_text(), flags=re.S | re.M)


@pytest.mark.parametrize("page", ["README.md", "docs/getting-started.md"])
def test_python_examples_run(page, tmp_path, monkeypatch, capsys):
    """Every Python block of the pages a new user reads first runs as written (from a
    folder holding the examples, as the repository root does)."""
    blocks = _python_blocks(ROOT / page)
    assert blocks, f"{page} has no Python block"
    monkeypatch.chdir(tmp_path)
    (tmp_path / "examples").symlink_to(ROOT / "examples")
    for code in blocks:
        exec(compile(code, page, "exec"), {"__name__": "__doc_example__"})
    assert capsys.readouterr().out.strip()


def _resolves(dotted: str) -> bool:
    """Whether dempar.a.b... names a module or an attribute of one."""
    parts = dotted.split(".")
    obj = importlib.import_module(parts[0])
    for i, part in enumerate(parts[1:], start=1):
        if hasattr(obj, part):
            obj = getattr(obj, part)
            continue
        try:
            obj = importlib.import_module(".".join(parts[:i + 1]))
        except ImportError:
            return False
    return True


DOC_PAGES = sorted(["README.md"] + [p.relative_to(ROOT).as_posix() for p in DOCS.glob("*.md")])


@pytest.mark.parametrize("md", DOC_PAGES)
def test_named_dempar_objects_exist(md):
    """Every ``dempar.x.y`` the docs name (in prose or code) is something a user can import:
    a renamed or never-written function is not left behind in the text."""
    names = set(re.findall(r"\bdempar(?:\.[A-Za-z_]\w*)+", (ROOT / md).read_text()))
    # a trailing file suffix (dempar.bench.md is a page, dempar.scenefile.py a file) is not a name
    names = {re.sub(r"\.(md|py|pyx|h|json|csv)$", "", n) for n in names}
    missing = sorted(n for n in names if not _resolves(n))
    assert not missing, f"{md} names what dempar does not have: {missing}"
