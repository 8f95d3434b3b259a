"""Scenario files a careless or hostile user may give: refused in one line, exit 2.

Devices and FIFOs are refused before a byte is read (they would be read until
memory runs out, or forever), as are files over MAX_SCENARIO_BYTES; a file that
is not UTF-8 is named with the byte offset, one nested too deep for the TOML
reader with the position. Nothing in --out is touched.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from skidbench.bench.cli import main
from skidbench.bench.scenario import MAX_SCENARIO_BYTES, ScenarioError, load_scenario


def _cli_error(tmp_path: Path, capsys, *args: str) -> str:
    out = tmp_path / "out"
    code = main(["run", "--direct", "--controller", "A", "--out", str(out), *args])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2, err
    assert len(err) == 1 and err[0].startswith("skidbench: error: "), err
    assert "Traceback" not in err[0]
    assert not out.exists()
    return err[0]


@pytest.mark.parametrize("device", ["/dev/zero", "/dev/urandom"])
def test_a_device_is_refused_before_reading(tmp_path, capsys, device) -> None:
    if not os.path.exists(device):
        pytest.skip(f"{device} does not exist here")
    line = _cli_error(tmp_path, capsys, "--scenario", device)
    assert device in line and "not a regular file" in line


def test_a_fifo_is_refused_without_waiting_for_a_writer(tmp_path, capsys) -> None:
    fifo = tmp_path / "pipe.toml"
    os.mkfifo(fifo)
    line = _cli_error(tmp_path, capsys, "--scenario", str(fifo))
    assert str(fifo) in line and "not a regular file" in line


def test_a_directory_is_refused(tmp_path, capsys) -> None:
    (tmp_path / "d.toml").mkdir()
    line = _cli_error(tmp_path, capsys, "--scenario", str(tmp_path / "d.toml"))
    assert "is a directory" in line


def test_an_oversized_file_is_refused_before_reading(tmp_path, capsys) -> None:
    big = tmp_path / "big.toml"
    with big.open("wb") as fh:  # sparse: its size is what counts, not its content
        fh.truncate(MAX_SCENARIO_BYTES + 1)
    line = _cli_error(tmp_path, capsys, "--scenario", str(big))
    assert str(big) in line and str(MAX_SCENARIO_BYTES) in line


def test_non_utf8_names_the_file_and_the_offset(tmp_path, capsys) -> None:
    bad = tmp_path / "latin1.toml"
    bad.write_bytes("[robot]\n# masse en kg\nmass = 40.0 # \u00e9t\u00e9\n".encode("latin-1"))
    line = _cli_error(tmp_path, capsys, "--scenario", str(bad))
    offset = bad.read_bytes().index(b"\xe9")
    assert str(bad) in line and f"offset {offset}" in line and "line 3" in line


def test_deep_nesting_in_a_file_names_the_file_and_the_position(tmp_path, capsys) -> None:
    deep = tmp_path / "deep.toml"
    deep.write_text("[robot]\nmass = " + "[" * 100_000 + "]" * 100_000 + "\n")
    line = _cli_error(tmp_path, capsys, "--scenario", str(deep))
    assert str(deep) in line and "nested too deep" in line and "line 2, column" in line


def test_deep_nesting_in_a_set_value_is_a_usage_error(tmp_path, capsys) -> None:
    line = _cli_error(tmp_path, capsys, "--set", "robot.mass=" + "[" * 100_000)
    assert "robot.mass" in line and "nested" in line


def test_a_regular_small_file_still_loads(tmp_path) -> None:
    ok = tmp_path / "ok.toml"
    ok.write_text("[robot]\nmass = 41.5\n")
    assert load_scenario(ok).robot.mass == 41.5
    with pytest.raises(ScenarioError, match="does not exist"):
        load_scenario(tmp_path / "missing.toml")


@pytest.mark.parametrize("option", ["--dbc", "--can-config"])
def test_other_input_files_refuse_devices_and_oversized_files(tmp_path, capsys, option) -> None:
    argv = ["run", "--controller", "A", "--interface", "virtual", "--out", str(tmp_path / "o")]
    code = main([*argv, option, "/dev/zero"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "/dev/zero is not a regular file" in err[0], err
    big = tmp_path / "big"
    with big.open("wb") as fh:
        fh.truncate(64 << 20)
    code = main([*argv, option, str(big)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "bytes" in err[0], err
    assert not (tmp_path / "o").exists()


def test_a_campaign_definition_nested_too_deep_is_a_usage_error(tmp_path, capsys) -> None:
    out = tmp_path / "campaign"
    out.mkdir()
    (out / "campaign.json").write_text("[" * 100_000)
    code = main(["montecarlo", "--resume", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "is not a campaign definition" in err[0], err
