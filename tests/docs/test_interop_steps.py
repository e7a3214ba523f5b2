"""The interop page's "libcosim and ecos, step by step" as a user runs it: its commands and its script copied from
the page and run in a shell, with only the stop time shortened (10 s of learning to 0.05 s), on the page's own
export; what each tool then prints, as the page quotes it. (What both do with the SSP 2.0 export, the messages
the page quotes, is tested in tests/orchestrator/test_ssp2.py.)"""
from __future__ import annotations

import csv
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration
ROOT = Path(__file__).resolve().parents[2]
PAGE = ROOT / "docs" / "interop.md"
SECTION = "## libcosim and ecos, step by step"


def _blocks():
    """The section's code blocks, in order: (language, text)."""
    text = PAGE.read_text().split(SECTION, 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```(\w+)\n(.*?)```", text, flags=re.S)


def _shorter(text: str, old: str, new: str) -> str:
    assert old in text, f"the page's block no longer holds {old!r}"
    return text.replace(old, new)


def _shell(script: str, cwd: Path, env: dict):
    return subprocess.run(["bash", "-euo", "pipefail", "-c", script], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=300)


@pytest.mark.long
def test_the_libcosim_and_ecos_steps_run_as_written(tmp_path, fmu_cache):
    pytest.importorskip("libcosimpy", reason="needs libcosimpy (pip install 'cdl-fmu[interop]'; Linux x86_64)")
    from importlib.util import find_spec

    from ..tools import tbb_lib_dir

    if find_spec("ecospy") is None or tbb_lib_dir() is None:
        pytest.skip("needs ecospy and tbb (pip install 'cdl-fmu[interop]'; Linux x86_64)")
    blocks = _blocks()
    assert [lang for lang, _ in blocks] == ["bash", "python", "bash", "bash"], blocks
    (_, export), (_, script), (_, run_libcosim), (_, run_ecos) = blocks
    assert run_ecos in (ROOT / "docs" / "fmus.md").read_text(), "the FMUs page runs ecos as the interop page does"
    # the environment the page assumes: the project's, active (cdl-cosim on PATH, $VIRTUAL_ENV set)
    env = dict(os.environ, VIRTUAL_ENV=sys.prefix, PATH=f"{Path(sys.prefix) / 'bin'}{os.pathsep}{os.environ['PATH']}")
    env.pop("LD_LIBRARY_PATH", None)

    r = _shell(export, tmp_path, env)
    assert r.returncode == 0, r.stderr

    # libcosim: the script runs the SSP file, and a file libcosim refuses is libcosim's own reason in one line
    (tmp_path / "libcosim_run.py").write_text(_shorter(script, "10_000_000_000", "50_000_000"))
    r = _shell(run_libcosim, tmp_path, env)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip() == "libcosim: paper.ssp ran to 0.05 s", r.stdout
    assert "[debug]" not in r.stderr  # the FMI calls are not logged
    r = _shell(run_libcosim.replace("paper.ssp", "missing.ssp"), tmp_path, env)
    assert r.returncode == 1 and r.stderr.startswith("libcosim: ") and "missing.ssp" in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "AssertionError" not in r.stderr, r.stderr

    # ecos: not on PATH and not executable where the wheel puts it, as the page says; the page's steps run it
    installed = Path(sys.prefix) / "Scripts" / "ecos"
    assert installed.is_file() and not os.access(installed, os.X_OK), "the ecospy wheel's ecos changed: see the page"
    ecos = _shorter(run_ecos, "--stopTime 10 ", "--stopTime 0.05 ")
    r = _shell(ecos, tmp_path, env)
    assert r.returncode == 0, (r.stdout[-1000:], r.stderr[-2000:])
    with open(tmp_path / "paper.csv") as f:
        head = next(csv.reader(f))
        rows = sum(1 for _ in f)
    assert "plant_1::x[REAL]" in [h.strip() for h in head] and rows >= 49, (head[:5], rows)
