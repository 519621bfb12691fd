"""The README and docs/: every link resolves, the README stays a user's page."""

import pathlib
import re

ROOT = pathlib.Path(__file__).parents[2]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
LINK = re.compile(r"\]\(([^)#\s]+)(#[^)]*)?\)")


def test_every_relative_link_resolves():
    broken = []
    for page in PAGES:
        for target, _anchor in LINK.findall(page.read_text()):
            if "://" in target:
                continue
            if not (page.parent / target).exists():
                broken.append(f"{page.relative_to(ROOT)} -> {target}")
    assert broken == []


def test_readme_is_short_and_names_the_two_commands():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 300
    assert "`./dev demo`" in text and "`./dev test`" in text
    ci = (ROOT / ".ci" / "run").read_text()
    assert "./dev test" in ci  # CI runs the README's test command


def test_architecture_doc_describes_the_registry():
    text = (ROOT / "docs" / "architecture.md").read_text()
    assert "## How to add a transfer method" in text
    from prt_addon import methods

    for name in ("prt_addon/methods/", "tests/toy_method/", "methods.load(", "register("):
        assert name in text
    for method in methods.items():
        assert f"`{method.name}`" in (ROOT / "docs" / "engine.md").read_text()
