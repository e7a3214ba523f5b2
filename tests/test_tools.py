"""How a test that needs a tool the machine lacks behaves: a one-line skip naming the package, and a failure
under CDL_FMU_REQUIRE_ALL_TESTS=1 (what .ci/run sets)."""
import pytest

pytest_plugins = ["pytester"]

INNER = '''
from tests.tools import need_tool

def test_needs_a_tool():
    need_tool("no-such-tool-cdl-fmu", "no-such-package")
'''


@pytest.mark.parametrize("required", [False, True])
def test_a_missing_tool_skips_naming_its_package_or_fails_when_required(pytester, monkeypatch, required):
    import shutil
    from pathlib import Path

    here = Path(__file__).resolve().parent
    inner = pytester.path / "tests"
    inner.mkdir()
    for name in ("__init__.py", "tools.py", "conftest.py"):  # the suite's own skip helper and hook
        shutil.copy(here / name, inner / name)
    (inner / "test_inner.py").write_text(INNER)
    if required:
        monkeypatch.setenv("CDL_FMU_REQUIRE_ALL_TESTS", "1")
    else:
        monkeypatch.delenv("CDL_FMU_REQUIRE_ALL_TESTS", raising=False)
    res = pytester.runpytest_subprocess("-p", "no:cacheprovider", "-rs", "tests/test_inner.py")
    text = res.stdout.str()
    assert "needs no-such-tool-cdl-fmu (Debian: apt-get install no-such-package)" in text, text
    if required:
        res.assert_outcomes(failed=1)
        assert "CDL_FMU_REQUIRE_ALL_TESTS=1" in text
    else:
        res.assert_outcomes(skipped=1)
