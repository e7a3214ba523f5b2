from pathlib import Path

from cdl_fmu.variable_tables import tables

from ..helpers import assert_bad


def test_the_variables_page_is_current():
    text = (Path(__file__).resolve().parents[2] / "docs" / "variables.md").read_text()
    body = text.split("<!-- tables:begin -->\n", 1)[1].split("<!-- tables:end -->", 1)[0]
    assert body.strip() == tables().strip(), "regenerate with: python -m cdl_fmu.variable_tables"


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


def _scenario_blocks():
    """The TOML blocks of the scenarios page's "Scenario files" section: the example, then the [fmus] template."""
    import re

    text = (ROOT / "docs" / "scenarios.md").read_text().split("## Scenario files", 1)[1]
    return re.findall(r"```toml\n(.*?)```", text, flags=re.S)


def _modes(folder: Path):
    import stat

    return {str(p.relative_to(folder)): stat.S_IMODE(p.stat().st_mode) for p in sorted(folder.rglob("*"))
            if p.is_file()}


def test_the_scenario_example_runs_as_written_and_its_files_get_the_umasks_mode(tmp_path, native_fmus):
    """The scenarios page's example, copied verbatim into a file and run as the page says, under umask 027: it
    completes, writes every output of the outputs table, each with mode 0640 (0666 less the umask), not mkstemp's
    0600; the same files under umask 022 get 0644 (a second, figure-less run)."""
    import json
    import os
    import subprocess
    import sys

    example = _scenario_blocks()[0]
    (tmp_path / "my-fleet.toml").write_text(example)
    for umask, args, want in ((0o027, (), 0o640), (0o022, ("--no-figures",), 0o644)):
        out = tmp_path / f"out-{umask:o}"
        r = subprocess.run([sys.executable, "-m", "orchestrator", "run", "my-fleet.toml", "--out", str(out), "--quiet",
                            *args], cwd=tmp_path, capture_output=True, text=True, timeout=600,
                           preexec_fn=lambda m=umask: os.umask(m))
        assert r.returncode == 0, r.stderr
        modes = _modes(out)
        assert {"scenario.toml", "learning.csv", "experience.csv", "weights.npz", "metrics.json"} <= set(modes)
        assert any(k.startswith("figures/") for k in modes) == (not args)
        assert set(modes.values()) == {want}, modes
    metrics = json.loads((tmp_path / "out-27" / "metrics.json").read_text())
    assert metrics["scenario"] == "my-fleet" and metrics["flavour"] == "native" and metrics["complete"]
    assert len(metrics["learning"]["tracking_rms"]) == 3


def test_the_fmus_template_is_marked_and_fails_as_the_page_says(tmp_path):
    """The [fmus] template names files that do not exist: with the example it is one line, exit 2, naming the
    missing FMU, as the page warns; without the template the example's own [fmus] table is valid."""
    import subprocess
    import sys

    example, template = _scenario_blocks()[:2]
    assert "template" in (ROOT / "docs" / "scenarios.md").read_text().split(template, 1)[0][-400:].lower()
    head = example.split("[fmus]", 1)[0]
    (tmp_path / "t.toml").write_text(head + template)
    r = subprocess.run([sys.executable, "-m", "orchestrator", "run", "t.toml", "--t-learn", "0.01", "--window",
                        "0.005", "--t-exp", "0.01", "--quiet", "--no-figures"], cwd=tmp_path, capture_output=True,
                       text=True, timeout=300)
    assert_bad(r, "no such FMU file")
