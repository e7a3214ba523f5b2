"""Durability: outputs appear complete or not at all."""
import json

import pytest

from orchestrator.outputs import atomic_path, write_json


def test_a_failed_write_leaves_the_good_file_and_no_temporary(tmp_path):
    target = tmp_path / "metrics.json"
    write_json(target, {"complete": True})
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text('{"complete": fal')  # half-written ...
            raise RuntimeError("crash while writing")  # ... and the process fails
    assert json.loads(target.read_text()) == {"complete": True}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.json"]


def test_the_file_appears_only_when_complete(tmp_path):
    target = tmp_path / "weights.npz"
    with atomic_path(target) as tmp:
        tmp.write_bytes(b"x" * 10)
        assert not target.exists()
    assert target.read_bytes() == b"x" * 10
