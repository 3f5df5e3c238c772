"""dac_ros.files: the one atomic write behind checkpoints, results CSVs and the timing table."""

from __future__ import annotations

import json

import pytest

from dac_ros.files import atomic_write, write_json_atomic


def test_a_write_that_raises_leaves_the_old_file_whole_and_no_temporary_file(tmp_path):
    path = tmp_path / "sub" / "state.json"
    write_json_atomic(path, {"step": 1})
    with pytest.raises(RuntimeError, match="killed"):
        with atomic_write(path) as f:
            f.write('{"step": 2, "half')
            raise RuntimeError("killed mid-write")
    assert json.loads(path.read_text()) == {"step": 1}
    assert sorted(p.name for p in path.parent.iterdir()) == ["state.json"]


def test_a_write_replaces_the_file_and_keeps_newlines_as_written(tmp_path):
    path = tmp_path / "rows.csv"
    path.write_text("old\n")
    with atomic_write(path, newline="") as f:
        f.write("a,b\r\n1,2\r\n")
    assert path.read_bytes() == b"a,b\r\n1,2\r\n"
    write_json_atomic(path, {"x": [1, 2]}, indent=1)
    assert path.read_text().endswith("\n") and json.loads(path.read_text()) == {"x": [1, 2]}
    assert [p.name for p in tmp_path.iterdir()] == ["rows.csv"]
