"""``skidbench replay``: a run's own trace gives back its indexes; bad traces never crash.

Tolerances (short manoeuvre, T ≈ 5.1 s), all from the DBC's quantization:

* bus-based indexes (the run's ``metrics["bus"]``): the robot frames the
  controller used are the very frames in the trace, so wheel speeds, currents,
  voltages and the reference frames are identical; only the controller's
  desired values are quantized on the bus (OmegaDesired 0.001 rad/s, DesiredVx
  0.0005 m/s, DesiredOmega 0.0002 rad/s). A maximum can move by at most half
  an LSB, an integral by T times half an LSB. The desired path is integrated
  from the quantized DesiredVx/DesiredOmega: its rounding is zero-mean except
  over the turn ramps (½ LSB · t_ramp ≈ 2e-5 rad of heading → < 1e-4 m over the
  path); we allow one RefX LSB, 5e-4 m. Powers and energies: same frames, same
  formula → equal to rounding (1e-9 relative).
* truth-based indexes (the run's top level, plant state at each SYNC): the trace
  carries the truth quantized: RefX/RefY 0.0005 m, RefVx 0.0005 m/s, RefOmega
  0.0002 rad/s, current 1 mA, voltage 1 mV, and the wheel speed only as encoder
  counts: 1 increment per period = 2π/(4096·81.4·0.005 s) ≈ 0.0038 rad/s. Each
  error signal then differs by at most the sum of the half LSBs of its two sides
  (for the wheels: one encoder increment per period plus half an OmegaDesired
  LSB), maxima by that sum, integrals by T times it. The energy is the
  exception: the plant integrates |u i(t)| exactly while the bus has one
  current sample per period, which the intra-period current transient makes
  ~0.3 % smaller here (not a quantization effect): we allow 0.6 %.
"""

from __future__ import annotations

import json
import math
import random

import numpy as np
import pytest
from conftest import SHORT_MOTION
from skidbench.bench.can_run import run_on_bus
from skidbench.bench.cli import main
from skidbench.bench.metrics import INDEX_KEYS
from skidbench.bench.replay import parse_trace, replay
from skidbench.bench.scenario import load_scenario
from skidbench.bench.timeseries import read_csv
from skidbench.canbus.tracereader import frame_problem, read_line

SHORT = list(SHORT_MOTION)

ENC = 2 * math.pi / (4096 * 81.4 * 0.005)  # rad/s: one encoder increment per period
HALF = {"omega_d": 0.0005, "vx_d": 0.00025, "Omega_d": 0.0001,  # controller diagnostics
        "vx": 0.00025, "Omega": 0.0001, "X": 0.00025}  # reference frames
PATH_TOL = 0.0005  # m, desired path rebuilt from quantized velocities (one RefX LSB)


@pytest.fixture(scope="module")
def sc():
    return load_scenario(overrides=SHORT)


@pytest.fixture(scope="module")
def run(sc, tmp_path_factory):
    path = tmp_path_factory.mktemp("run") / "trace.log"
    res = run_on_bus(sc, "B", trace_path=path)
    assert res.outcome.exit_code == 0, res.outcome.reason
    return res, path


@pytest.fixture(scope="module")
def clean(run, sc, tmp_path_factory):
    out = tmp_path_factory.mktemp("replay")
    return replay(run[1], sc, out), out


@pytest.fixture(scope="module")
def lines(run):
    return run[1].read_text().splitlines()


def _write(tmp_path, name, lines) -> str:
    p = tmp_path / name
    p.write_text("".join(line + "\n" for line in lines))
    return str(p)


def _same(a: dict, b: dict, keys=INDEX_KEYS) -> None:
    for k in keys:
        assert a[k] == pytest.approx(b[k], rel=1e-12, abs=1e-15), k


# -------------------------------------------------------------- reproduction
def test_replay_reproduces_the_bus_indexes(run, clean) -> None:
    res, _ = run
    m, _ = clean
    want, got = res.metrics["bus"], m["bus"]
    T = want["T"]
    assert got["T"] == pytest.approx(T, abs=1e-12)
    tol = {"e_omega_max": HALF["omega_d"], "eps_omega": T * HALF["omega_d"],
           "e_v_max": HALF["vx_d"], "eps_v": T * HALF["vx_d"],
           "e_Omega_max": HALF["Omega_d"], "eps_Omega": T * HALF["Omega_d"],
           "e_p_max": PATH_TOL, "eps_p": T * PATH_TOL}
    for k in INDEX_KEYS:
        allowed = tol.get(k, 1e-9 * abs(want[k]))
        assert abs(got[k] - want[k]) <= allowed, f"{k}: replay {got[k]:.9g} run {want[k]:.9g}"
    for k in ("P_max", "E"):
        assert got["per_wheel"][k] == pytest.approx(want["per_wheel"][k], rel=1e-9)


def test_replay_columns_are_the_controllers_view(run, clean) -> None:
    res, _ = run
    _, out = clean
    log = res.control_log.arrays()
    ts = read_csv(out / "timeseries.csv")
    assert len(ts["t"]) == len(log["t"])
    np.testing.assert_allclose(ts["t"], log["t"], atol=1e-9)
    np.testing.assert_array_equal(ts["sync"], log["sync"])
    for j in range(1, 5):  # decoded from the same frames: equal to the CSV's 9 digits
        for col in ("omega_m", "i_m", "u_m"):
            np.testing.assert_allclose(ts[f"{col}{j}"], log[f"{col}{j}"], rtol=1e-8,
                                       atol=1e-9)
        np.testing.assert_allclose(ts[f"omega_d{j}"], log[f"omega_d{j}"],
                                   atol=HALF["omega_d"] + 1e-9)
    for col in ("X_ref", "Y_ref", "psi_ref", "vx_ref", "vy_ref", "Omega_ref"):
        np.testing.assert_allclose(ts[col], log[col], rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(ts["vx_d"], log["vx_d"], atol=HALF["vx_d"] + 1e-9)
    np.testing.assert_allclose(ts["Omega_d"], log["Omega_d"], atol=HALF["Omega_d"] + 1e-9)
    assert np.max(np.hypot(ts["X_d"] - log["X_d"], ts["Y_d"] - log["Y_d"])) <= PATH_TOL


def test_replay_reproduces_the_truth_indexes_within_quantization(run, clean) -> None:
    res, _ = run
    m, _ = clean
    want = res.metrics
    T = want["T"]
    wheel = ENC + HALF["omega_d"]
    v = HALF["vx"] + HALF["vx_d"]
    om = HALF["Omega"] + HALF["Omega_d"]
    pos = math.sqrt(2) * HALF["X"] + PATH_TOL
    p_max = 24.0 * 0.0005 + 12.0 * 0.0005  # U_max · ½ mA + I_max · ½ mV
    tol = {"e_omega_max": wheel, "eps_omega": T * wheel, "e_v_max": v, "eps_v": T * v,
           "e_Omega_max": om, "eps_Omega": T * om, "e_p_max": pos, "eps_p": T * pos,
           "P_max": p_max, "E": 0.006 * want["E"], "P_avg": 0.006 * want["P_avg"]}
    for k in INDEX_KEYS:
        assert abs(m[k] - want[k]) <= tol[k], f"{k}: replay {m[k]:.9g} truth {want[k]:.9g}"
    # the wheel speed at the SYNC is the central difference, not the drive's backward
    # one (that lags by half a period: ~0.02 rad/s at the start of the manoeuvre)
    assert abs(m["e_omega_max"] - want["e_omega_max"]) < ENC
    assert abs(want["bus"]["e_omega_max"] - want["e_omega_max"]) > 2 * ENC


def test_replay_report_of_a_clean_trace(clean, lines, run) -> None:
    m, out = clean
    info = m["replay"]
    assert info["frames"] == len(lines) and info["skipped_lines"] == 0
    assert info["skipped_reasons"] == {} and info["unknown_ids"] == {}
    assert info["missing"] == [] and info["notes"] == []
    assert info["cycles"] == len(run[0].control_log)
    # candump stamps are epoch times with 1 us digits; as doubles near 1.7e9 s they
    # carry 0.24 us steps, so the SYNC spacing is exact to the trace's resolution only
    assert info["Ts_trace"] == pytest.approx(0.005, abs=1e-6)
    saved = json.loads((out / "metrics.json").read_text())
    assert set(INDEX_KEYS) | {"per_wheel", "bus", "replay"} <= set(saved)
    assert saved["e_p_max"] == pytest.approx(m["e_p_max"])


# ----------------------------------------------------------------- robustness
def _line(text: str):
    """(timestamp or None, channel, ID, data) of one line as the replay reads it."""
    parsed = read_line(text)
    if parsed is None:
        return None
    msg, timed = parsed
    return (msg.timestamp if timed else None, msg.channel, msg.arbitration_id, bytes(msg.data))


def _reason(text: str) -> str | None:
    """Why the replay skips a line (None: it is a usable frame)."""
    try:
        parsed = read_line(text)
    except ValueError as exc:
        return str(exc)
    assert parsed is not None
    return frame_problem(parsed[0])


@pytest.mark.parametrize(("line", "want"), [
    ("(1.000000) can0 181#2700E80300000000",
     (1.0, "can0", 0x181, bytes.fromhex("2700E80300000000"))),
    ("(1.5) vcan1 28c#b0044100b60b T", (1.5, "vcan1", 0x28C, bytes.fromhex("B0044100B60B"))),
    ("(2.0) can0 080#01 R", (2.0, "can0", 0x80, b"\x01")),
    ("(2.0) can0 080#", (2.0, "can0", 0x80, b"")),
    ("  can0  181   [8]  27 00 E8 03 00 00 00 00", (None, "can0", 0x181,
                                                   bytes.fromhex("2700E80300000000"))),
    ("(4.0)  can0  080   [1]  05", (4.0, "can0", 0x80, b"\x05")),
    ("(1700000000.000065)  can0  181   [2]  27 00", (1700000000.000065, "can0", 0x181,
                                                     b"\x27\x00")),
    ("", None), ("# comment", None),
])
def test_read_line_accepts_candump_formats(line, want) -> None:
    """-L lines through python-can's reader, the screen layout through cantools' parser."""
    got = _line(line)
    if want is None or got is None:
        assert got == want
    else:
        assert got[1:] == want[1:]
        assert (got[0] is None) == (want[0] is None)
        if want[0] is not None:
            assert got[0] == pytest.approx(want[0], abs=1e-6)
    if want is not None:
        assert _reason(line) is None


@pytest.mark.parametrize(("line", "reason"), [
    ("(1.0) can0 18FF0001#0011", "extended ID"),
    ("(1.0) can0 20000080#0000000000000000", "error frame"),
    ("(1.0) can0 181##1001122", "CAN FD frame"),
    ("(1.0) can0 181#R", "remote frame"),
    ("(1.0) can0 181#R8", "remote frame"),
    ("  can0  181   [8]  remote request", "remote frame"),
    ("(1.0) can0 181#2700E", "truncated data"),
    ("(1.0) can0 181#001122334455667788", "data longer than 8 bytes"),
    ("(1.0) can0 999#00", "bad CAN ID"),
    ("(nan) can0 181#00", "bad timestamp"),
    ("(1.x) can0 181#00", "unparseable line"),
    ("(1.0) can0 181#27ZZ", "unparseable line"),
    ("(3.0) can0 201#0F.00.2B.48", "unparseable line"),  # cansend's syntax, not a trace's
    ("(1.00000", "unparseable line"),
    ("hello world", "unparseable line"),
])
def test_skip_reasons(line, reason) -> None:
    assert _reason(line) == reason


def test_garbage_truncation_and_unknown_ids_are_skipped_and_counted(
        tmp_path, sc, lines, clean) -> None:
    rng = random.Random(7)
    mixed: list[str] = []
    added = {"unparseable line": 0, "unknown ID": 0, "extended ID": 0, "CAN FD frame": 0,
             "remote frame": 0, "truncated data": 0, "short data": 0, "non-text line": 0}
    for line in lines:
        mixed.append(line.lower() + rng.choice(["", "", " R", " T"]))
        u = rng.random()
        long = len(line.split("#")[1]) >= 4
        if u < 0.02 and long:
            mixed.append(line[:-3])  # cut inside the data: an odd number of hex digits
            added["truncated data"] += 1
        elif u < 0.04 and long:
            mixed.append(line[:-2])  # a byte short of the DBC length
            added["short data"] += 1
        elif u < 0.05:
            mixed.append(line[: rng.randrange(1, line.index("#") - 4)])
            added["unparseable line"] += 1
        elif u < 0.06:
            mixed.append("(0.5) can0 7E5#0102")
            added["unknown ID"] += 1
        elif u < 0.065:
            mixed.append("(0.5) can0 18FEF100#01")
            added["extended ID"] += 1
        elif u < 0.07:
            mixed.append("(0.5) can0 181##0112233")
            added["CAN FD frame"] += 1
        elif u < 0.075:
            mixed.append("(0.5) can0 181#R")
            added["remote frame"] += 1
        elif u < 0.077:
            mixed.append("\x00\x01garbage\x02")
            added["non-text line"] += 1
    m = replay(_write(tmp_path, "mixed.log", mixed), sc)
    info = m["replay"]
    assert info["skipped_reasons"] == {k: v for k, v in added.items() if v}
    assert info["skipped_lines"] == sum(added.values())
    assert info["unknown_ids"] == {"7E5": added["unknown ID"]}
    assert info["frames"] == len(lines)
    _same(m, clean[0])  # every real frame survived: the same indexes
    _same(m["bus"], clean[0]["bus"])


def test_missing_reference_pose_gives_null_path_indexes(tmp_path, sc, lines, clean) -> None:
    kept = [line for line in lines if " 18C#" not in line]
    m = replay(_write(tmp_path, "nopose.log", kept), sc, tmp_path / "out")
    info = m["replay"]
    assert "REF_POSE" in info["missing"]
    assert any("e_p_max" in n and "REF_POSE" in n for n in info["notes"])
    saved = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert saved["e_p_max"] is None and saved["eps_p"] is None
    assert saved["bus"]["e_p_max"] is None
    _same(m, clean[0], [k for k in INDEX_KEYS if k not in ("e_p_max", "eps_p")])


def test_missing_controller_diagnostics(tmp_path, sc, lines, clean) -> None:
    kept = [line for line in lines if " 38F#" not in line]  # no CTRL_DESIRED
    m = replay(_write(tmp_path, "nodes.log", kept), sc)
    assert m["replay"]["missing"] == ["CTRL_DESIRED"]
    assert math.isnan(m["e_omega_max"]) and math.isnan(m["eps_omega"])
    _same(m, clean[0], [k for k in INDEX_KEYS if k not in ("e_omega_max", "eps_omega")])
    kept = [line for line in kept if " 48F#" not in line]  # and no CTRL_ESTIMATE
    m = replay(_write(tmp_path, "noctrl.log", kept), sc)
    assert all(math.isnan(m[k]) for k in INDEX_KEYS[:8])
    assert m["P_max"] == pytest.approx(clean[0]["P_max"])  # drive frames still give power
    assert any("Operation enabled" in n for n in m["replay"]["notes"])


def test_lost_and_repeated_sync_lines_are_restored(tmp_path, sc, lines, clean) -> None:
    syncs = [i for i, line in enumerate(lines) if " 080#" in line]
    drop = set(syncs[10::25])
    kept = [line for i, line in enumerate(lines) if i not in drop]
    doubled = []
    for i, line in enumerate(kept):
        doubled.append(line)
        if i % 97 == 0:
            doubled.append(line)  # the same line twice
    m = replay(_write(tmp_path, "sync.log", doubled), sc)
    assert m["replay"]["cycles"] == clean[0]["replay"]["cycles"]
    assert any("restored" in n for n in m["replay"]["notes"])
    _same(m, clean[0])


@pytest.mark.parametrize("content", [
    b"", b"\n\n\n", random.Random(0).randbytes(50_000), bytes(range(256)) * 40,
    b"x" * 100_000, b"(1.0) can0 080#01\n" * 3], ids=[
    "empty", "blank", "random", "binary", "one-long-line", "only-sync"])
def test_hopeless_traces_never_raise(tmp_path, sc, content) -> None:
    p = tmp_path / "bad.log"
    p.write_bytes(content)
    m = replay(p, sc, tmp_path / "out")
    assert all(math.isnan(m[k]) for k in INDEX_KEYS)
    info = m["replay"]
    assert info["cycles"] == 0 and info["notes"]
    assert "CTRL_DESIRED" in info["missing"]
    saved = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert saved["E"] is None
    frames, report = parse_trace(p)
    assert report.lines >= len(frames)


# ------------------------------------------------------------------------ CLI
def test_cli_replay_writes_metrics(tmp_path, run, capsys) -> None:
    argv = ["replay", str(run[1]), "--out", str(tmp_path / "r")]
    for s in SHORT:
        argv += ["--set", s]
    assert main(argv) == 0
    saved = json.loads((tmp_path / "r" / "metrics.json").read_text())
    assert set(INDEX_KEYS) <= set(saved) and saved["replay"]["skipped_lines"] == 0
    assert (tmp_path / "r" / "timeseries.csv").is_file()
    out = capsys.readouterr().out
    assert "e_p,max" in out and "skipped 0 line(s)" in out


def test_cli_replay_reports_skips(tmp_path, lines, capsys) -> None:
    trace = _write(tmp_path, "t.log", [*lines[:400], "garbage", "(1.0) can0 7E5#00"])
    assert main(["replay", trace, "--out", str(tmp_path / "r"), "--accept-partial"]) == 0
    out = capsys.readouterr().out
    assert "1 unparseable line" in out and "unknown IDs: 7E5 x1" in out


def test_cli_replay_missing_trace_is_a_usage_error(tmp_path, capsys) -> None:
    code = main(["replay", str(tmp_path / "nope.log"), "--out", str(tmp_path / "r")])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("skidbench: error: trace file not found")
    assert not (tmp_path / "r").exists()
