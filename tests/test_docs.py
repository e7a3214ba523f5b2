from pathlib import Path

from cdl_fmu.fmi.docs import tables


def test_fmus_readme_tables_are_current():
    text = (Path(__file__).resolve().parents[1] / "fmus" / "README.md").read_text()
    body = text.split("<!-- tables:begin -->\n", 1)[1].split("<!-- tables:end -->", 1)[0]
    assert body.strip() == tables().strip(), "regenerate with: python -m cdl_fmu.fmi.docs"


def test_declared_python_floor_is_the_readmes_and_is_met():
    """pyproject's requires-python, the README's quick start and the interpreter running the suite agree
    (CI runs on the floor itself)."""
    import re
    import sys
    import tomllib

    root = Path(__file__).resolve().parents[1]
    spec = tomllib.loads((root / "pyproject.toml").read_text())["project"]["requires-python"]
    floor = tuple(int(x) for x in re.fullmatch(r">=(\d+)\.(\d+)", spec).groups())
    assert f"Python {floor[0]}.{floor[1]}+" in (root / "README.md").read_text()
    assert sys.version_info[:2] >= floor
