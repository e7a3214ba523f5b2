from pathlib import Path

from cdl_fmu.fmi.docs import tables


def test_fmus_readme_tables_are_current():
    text = (Path(__file__).resolve().parents[1] / "fmus" / "README.md").read_text()
    body = text.split("<!-- tables:begin -->\n", 1)[1].split("<!-- tables:end -->", 1)[0]
    assert body.strip() == tables().strip(), "regenerate with: python -m cdl_fmu.fmi.docs"
