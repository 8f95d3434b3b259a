"""Hostile and careless input: bounds, duplicate keys, signals, earlier results (issue 19).

The bounds and what each command does on a signal are listed in docs/RELIABILITY.md.
"""

from __future__ import annotations

import pytest

from bench.cli import main


def _refused(capsys, argv: list[str], *needles: str) -> str:
    """The command exits 2 with one line on stderr holding every needle."""
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0, err
    for needle in needles:
        assert needle in err, err
    return err


# ------------------------------------------------------------------ duplicate keys
def test_a_fault_key_given_twice_is_refused(tmp_path, capsys) -> None:
    out = tmp_path / "run"
    _refused(capsys, ["run", "--controller", "A", "--out", str(out),
                      "--fault", "loss:rate=0.1,rate=0.2"], "rate is given twice")
    assert not out.exists()  # before --out is touched


def test_a_vary_key_given_twice_is_refused(tmp_path, capsys) -> None:
    out = tmp_path / "mc"
    _refused(capsys, ["montecarlo", "--samples", "2", "--vary", "robot.mass=uniform(45,70)",
                      "--vary", "robot.mass=uniform(50,60)", "--out", str(out)],
             "robot.mass is given twice")
    assert not out.exists()


# ------------------------------------------------------------------ campaign size
def test_a_campaign_above_the_bound_is_refused_and_a_large_one_needs_yes(tmp_path,
                                                                          capsys) -> None:
    from bench.campaign.plan import CONFIRM_RUNS, MAX_RUNS

    out = tmp_path / "mc"
    _refused(capsys, ["montecarlo", "--samples", "1000000", "--out", str(out)],
             "4000000 runs", str(MAX_RUNS))
    _refused(capsys, ["montecarlo", "--samples", "1000000", "--yes", "--out", str(out)],
             str(MAX_RUNS))
    n = CONFIRM_RUNS // 4 + 1
    _refused(capsys, ["montecarlo", "--samples", str(n), "--out", str(out)], "--yes")
    assert not out.exists()


def test_a_sweep_of_an_unknown_key_names_param_not_set(tmp_path, capsys) -> None:
    err = _refused(capsys, ["sweep", "--param", "robot.nope", "--values", "1", "--direct",
                            "--out", str(tmp_path / "s")], "--param robot.nope", "unknown key")
    assert "--set" not in err
    err = _refused(capsys, ["sweep", "--param", "robot.mass", "--values", "60", "--direct",
                            "--set", "robot.nope=1", "--out", str(tmp_path / "s")],
                   "--set 'robot.nope=1'")
    assert not (tmp_path / "s").exists()


if __name__ == "__main__":  # pragma: no cover
    pytest.main([__file__])
