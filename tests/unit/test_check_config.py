"""The pipeline's first stage refuses a bad params.yaml with one line naming the key,
and its output never changes for a good one (so it never invalidates a stage)."""

from __future__ import annotations

import pytest
import yaml

from rwip.config.load import compose_dict
from rwip.stages import check_config


@pytest.mark.parametrize("override, key", [
    ("ocp.dt=-1", "ocp.dt"),                         # the schema
    ("filter.final.window=9", "filter.final.window"),  # longer than the horizon
    ("evaluate.success.window=0", "evaluate.success.window"),
])
def test_a_bad_value_stops_with_its_key_and_writes_nothing(tmp_path, monkeypatch, capsys, override, key):
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump(compose_dict(["scale=quick", override])))
    monkeypatch.setenv("RWIP_ROOT", str(tmp_path))  # where the stamp would go
    with pytest.raises(SystemExit) as exc:
        check_config.main(["--params", str(params)])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"config error: {key}"), err
    assert not (tmp_path / "data").exists()


def test_the_stamp_is_the_same_bytes_for_any_valid_configuration(tmp_path, monkeypatch):
    stamp = tmp_path / "data" / "check_config" / check_config.STAMP
    seen = []
    for overrides in (["scale=quick"], ["scale=quick", "train.lr=1e-3", "ocp.window_box=true"]):
        params = tmp_path / "params.yaml"
        params.write_text(yaml.safe_dump(compose_dict(overrides)))
        monkeypatch.setenv("RWIP_ROOT", str(tmp_path))
        check_config.main(["--params", str(params)])
        seen.append(stamp.read_bytes())
        monkeypatch.delenv("RWIP_ROOT")
    assert seen[0] == seen[1] == check_config.STAMP_TEXT.encode()


def test_a_missing_params_file_is_named(tmp_path, capsys):
    with pytest.raises(SystemExit):
        check_config.main(["--params", str(tmp_path / "nope.yaml")])
    assert "nope.yaml: not found" in capsys.readouterr().err


def test_a_broken_params_file_is_one_line(tmp_path, capsys):
    bad = tmp_path / "params.yaml"
    bad.write_text("ocp: [unclosed\n")
    with pytest.raises(SystemExit) as exc:
        check_config.main(["--params", str(bad)])
    assert exc.value.code == 2
    assert capsys.readouterr().err.startswith(f"config error: {bad}: not valid YAML")
