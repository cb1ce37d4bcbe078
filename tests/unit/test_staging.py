"""Work folders outside DVC's outputs: adopting a finished output, publishing atomically."""

from __future__ import annotations

from rwip.paths import Paths
from rwip.staging import adopt, publish


def _tree(root):
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())


def test_publish_renames_or_copies_without_the_excluded_resume_state(tmp_path):
    work = tmp_path / "work" / "agg"
    (work / "round-01").mkdir(parents=True)
    (work / "round-01" / "shard-00000.parquet").write_text("a")
    (work / "checkpoint-round-01.pt").write_text("state")
    out = tmp_path / "data" / "aggregate" / "job"
    out.mkdir(parents=True)
    (out / "stale.parquet").write_text("old")  # whatever was there is replaced, not merged
    publish(work, out, keep=True, exclude=("*.pt",))
    assert _tree(out) == ["round-01/shard-00000.parquet"]
    assert _tree(work) == ["checkpoint-round-01.pt", "round-01/shard-00000.parquet"]  # kept to resume
    publish(work, out)  # a rename: the work is gone, everything published
    assert _tree(out) == ["checkpoint-round-01.pt", "round-01/shard-00000.parquet"] and not work.exists()
    assert not list(tmp_path.rglob("*.publish"))


def test_a_rename_cannot_leave_files_out(tmp_path):
    import pytest

    (tmp_path / "w").mkdir()
    with pytest.raises(ValueError, match="exclude needs keep=True"):
        publish(tmp_path / "w", tmp_path / "o", exclude=("*.pt",))
    assert (tmp_path / "w").exists() and not (tmp_path / "o").exists()


def test_adopt_moves_a_finished_output_into_an_absent_work_folder_only(tmp_path):
    out, work = tmp_path / "out", tmp_path / "w" / "x"
    out.mkdir()
    (out / "f").write_text("1")
    adopt(out, work)
    assert (work / "f").read_text() == "1" and not out.exists()
    out.mkdir()
    (out / "f").write_text("2")
    adopt(out, work)  # the work folder wins: it holds the newer partial work
    assert (work / "f").read_text() == "1" and (out / "f").read_text() == "2"


def test_work_folders_are_per_stage_and_key_under_the_write_root(tmp_path):
    paths = Paths(tmp_path / "r", tmp_path / "w")
    assert paths.work("generate", "nominal") == tmp_path / "w" / ".rwip" / "work" / "generate@nominal"
    assert paths.work("ceiling") == tmp_path / "w" / ".rwip" / "work" / "ceiling"
