from pathlib import Path

from cdl_fmu.slaves.docs import tables


def test_the_variables_page_is_current():
    text = (Path(__file__).resolve().parents[2] / "docs" / "variables.md").read_text()
    body = text.split("<!-- tables:begin -->\n", 1)[1].split("<!-- tables:end -->", 1)[0]
    assert body.strip() == tables().strip(), "regenerate with: python -m cdl_fmu.slaves.docs"


def test_declared_python_floor_is_the_readmes_and_is_met():
    """pyproject's requires-python, the README's quick start and the interpreter running the suite agree
    (CI runs on the floor itself)."""
    import re
    import sys
    import tomllib

    root = Path(__file__).resolve().parents[2]
    spec = tomllib.loads((root / "pyproject.toml").read_text())["project"]["requires-python"]
    floor = tuple(int(x) for x in re.fullmatch(r">=(\d+)\.(\d+)", spec).groups())
    assert f"Python {floor[0]}.{floor[1]}+" in (root / "README.md").read_text()
    assert sys.version_info[:2] >= floor


ROOT = Path(__file__).resolve().parents[2]
PAGES = [ROOT / "README.md", ROOT / "fmus" / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def _links(text: str):
    import re

    text = re.sub(r"```.*?```", "", text, flags=re.S)  # code blocks hold commands, not links
    return re.findall(r"!?\[[^\]]*\]\(([^)\s]+)\)", text)


def test_every_link_of_the_readme_and_the_pages_is_inside_the_repository_and_exists():
    """A relative link (or image) points to a file of the repository that exists; a page names no file outside
    it (the mkdocs build in .ci/run checks the pages' anchors, in strict mode)."""
    for page in PAGES:
        text = page.read_text()
        assert "../shared" not in text and "/work/" not in text, page
        for target in _links(text):
            if target.startswith(("http://", "https://", "mailto:", "#")):
                continue
            path = (page.parent / target.split("#", 1)[0]).resolve()
            assert path.is_relative_to(ROOT), (page.name, target)
            assert path.exists(), (page.name, target)


def test_the_readme_is_a_first_five_minutes():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 150
    assert "pip install -e \".[test]\" && cdl-cosim run" in text and "python -m pytest" in text
    for page in sorted((ROOT / "docs").glob("*.md")):
        if page.name != "index.md":
            assert f"docs/{page.name}" in text, f"the README links no {page.name}"


def test_the_site_lists_every_page():
    nav = (ROOT / "mkdocs.yml").read_text()
    for page in sorted((ROOT / "docs").glob("*.md")):
        assert f": {page.name}" in nav, page.name
