"""Fault injection: the fault layer, the faults inside the robot, the reaction to fatal faults,
robustness to frame loss and to a flood of random frames, [[faults]], --fault, the matrix."""

from __future__ import annotations

import csv
import itertools
import json
from pathlib import Path

import can
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from skidbench.bench.cli import main
from skidbench.bench.faults.inject import frame_target
from skidbench.bench.faults.matrix import MATRIX_MOTION, STANDARD_FAULTS, check_rows
from skidbench.bench.faults.run import run_with_faults
from skidbench.bench.faults.spec import FaultError, parse_option, parse_tables
from skidbench.bench.scenario import ScenarioError, from_dict, load_raw, load_scenario
from skidbench.canbus.faults import CAN_ERR_BUSOFF, FaultBus, FrameFault
from skidbench.canbus.inprocess import InProcessBus
from skidbench.canbus.tracereader import read_trace
from skidbench.firmware_model.thermal import ThermalParams, WindingTemperature

from skidbench import dbc


@pytest.fixture(scope="module")
def sc():
    return load_scenario(overrides=MATRIX_MOTION)


@pytest.fixture(scope="module")
def clean(sc):
    """One clean run per controller used here (B and D), in-process lockstep."""
    return {c: run_with_faults(sc, c, interface="skidbench")[0] for c in "BD"}


# ------------------------------------------------------------------ the fault layer itself
_channels = itertools.count()


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _pair(faults, direction="rx"):
    channel = f"faults-test-{next(_channels)}"
    a, b = InProcessBus(channel), InProcessBus(channel)
    clock = Clock()
    fb = FaultBus(b, faults, clock=clock) if direction == "rx" else FaultBus(a, faults,
                                                                             clock=clock)
    return a, b, fb, clock


def _msg(fid: int, data: bytes = b"\x01\x02\x03\x04") -> can.Message:
    return can.Message(arbitration_id=fid, is_extended_id=False, data=data)


def _drain(bus) -> list[can.Message]:
    out = []
    while (m := bus.recv(0)) is not None:
        out.append(m)
    return out


def test_loss_rate_bursts_and_ids_are_seeded_and_counted() -> None:
    f = FrameFault("loss", rate=0.1, ids=frozenset({0x181}), seed=3)
    a, b, fb, _ = _pair([f])
    try:
        for _ in range(5000):
            a.send(_msg(0x181))
            a.send(_msg(0x182))
        got = _drain(fb)
    finally:
        a.shutdown(), b.shutdown()
    lost = 5000 - sum(m.arbitration_id == 0x181 for m in got)
    assert sum(m.arbitration_id == 0x182 for m in got) == 5000  # other IDs untouched
    assert lost == f.affected and 400 < lost < 600  # 10 % +- 4 sigma
    again = FrameFault("loss", rate=0.1, ids=frozenset({0x181}), seed=3)
    assert [again._rng.random() < 0.1 for _ in range(5000)].count(True) == lost
    burst = FrameFault("loss", rate=0.01, burst=5, seed=1)
    a, b, fb, _ = _pair([burst])
    try:
        for k in range(2000):
            a.send(_msg(0x100, k.to_bytes(2, "little")))
        seq = [int.from_bytes(m.data, "little") for m in _drain(fb)]
    finally:
        a.shutdown(), b.shutdown()
    gaps = [y - x - 1 for x, y in itertools.pairwise(seq) if y - x > 1]
    assert gaps and all(g % 5 == 0 for g in gaps)  # losses come five in a row


def test_delay_holds_until_its_time_and_window_bounds_act() -> None:
    f = FrameFault("delay", delay=0.004, start=0.01, end=0.02)
    a, b, fb, clock = _pair([f])
    try:
        a.send(_msg(0x181))  # before the window: through at once
        assert fb.recv(0) is not None
        clock.t = 0.01
        a.send(_msg(0x182))
        assert fb.recv(0) is None and fb.idle()  # held: nothing for now, nothing lost
        clock.t = 0.013
        assert fb.recv(0) is None
        clock.t = 0.014
        assert not fb.idle()
        assert fb.recv(0).arbitration_id == 0x182
        assert fb.idle()  # nothing held, nothing queued on the channel
    finally:
        a.shutdown(), b.shutdown()
    assert f.affected == 1 and f.first == 0.01


def test_duplicate_reorder_and_corrupt() -> None:
    dup = FrameFault("duplicate", rate=1.0)
    a, b, fb, _ = _pair([dup])
    try:
        a.send(_msg(0x181))
        assert [m.arbitration_id for m in _drain(fb)] == [0x181, 0x181]
    finally:
        a.shutdown(), b.shutdown()
    assert dup.injected == 1
    reo = FrameFault("reorder", ids=frozenset({0x181, 0x182}))
    a, b, fb, _ = _pair([reo])
    try:
        for fid in (0x181, 0x182, 0x183):
            a.send(_msg(fid))
        assert [m.arbitration_id for m in _drain(fb)] == [0x182, 0x181, 0x183]
    finally:
        a.shutdown(), b.shutdown()
    flip = FrameFault("corrupt", bits=3, seed=2)
    cut = FrameFault("corrupt", dlc=2, ids=frozenset({0x18A}))
    a, b, fb, _ = _pair([flip])
    a2, b2, fb2, _ = _pair([cut])
    try:
        data = bytes(8)
        a.send(_msg(0x181, data))
        m = fb.recv(0)
        assert sum(bin(x).count("1") for x in m.data) == 3 and len(m.data) == 8
        a2.send(_msg(0x18A, bytes(range(6))))
        m2 = fb2.recv(0)
        assert m2.dlc == 2 and bytes(m2.data) == b"\x00\x01"
    finally:
        for bus in (a, b, a2, b2):
            bus.shutdown()


def test_bus_off_raises_on_send_and_reports_an_error_frame() -> None:
    off = FrameFault("bus_off", direction="tx", start=0.5)
    a, b, fb, clock = _pair([off], direction="tx")
    try:
        fb.send(_msg(0x181))  # before the onset
        assert b.recv(0) is not None
        clock.t = 0.5
        with pytest.raises(can.CanOperationError, match="bus-off"):
            fb.send(_msg(0x181))
        err = fb.recv(0)
        assert err.is_error_frame and err.arbitration_id == CAN_ERR_BUSOFF
        assert b.recv(0) is None
    finally:
        a.shutdown(), b.shutdown()
    assert off.affected == 1 and off.injected == 1


def test_babble_floods_at_its_rate() -> None:
    bab = FrameFault("babble", flood_id=0x001, frame_rate=4000.0, start=0.1, end=0.2)
    a, b, fb, clock = _pair([bab])
    try:
        n = 0
        for k in range(0, 41):
            clock.t = 0.1 + k * 0.005
            n += len(_drain(fb))
    finally:
        a.shutdown(), b.shutdown()
    assert n == bab.injected == 401  # 0.1 s at 4000/s, the first at the onset


def test_node_targets_are_the_dbcs_ids() -> None:
    codec = dbc.default_codec()
    side, direction, ids = frame_target(parse_option("silent:node=drive1"), codec)
    assert (side, direction) == ("robot", "tx")
    assert ids == {0x081, 0x181, 0x281, 0x581, 0x701}
    side, direction, ids = frame_target(parse_option("loss:node=drive2,direction=rx"), codec)
    assert ids == {0x202, 0x602}  # its RPDO and SDO requests; broadcasts are node=robot's
    assert frame_target(parse_option("babble"), codec)[:2] == ("controller", "rx")
    assert frame_target(parse_option("loss:ids=0x180-0x182+IMU_GYRO"), codec)[2] == {
        0x180, 0x181, 0x182, 0x28A}


# ------------------------------------------------------------------- specs and their errors
@pytest.mark.parametrize(("text", "words"), [
    ("nosuch", "kind must be one of"),
    ("loss:rate=1.5", "rate must be in [0, 1]"),
    ("loss:rate=x", "rate must be a number"),
    ("loss:start=0.5,end=0.2", "must be after start"),
    ("loss:foo=1", "unknown key 'foo'"),
    ("loss:node=wheel", "node must be one of"),
    ("loss:rate", "expected key=value"),
    ("emcy_overcurrent:drive=5", "drive must be an integer in [1, 4]"),
    ("emcy_overcurrent:node=robot", "node, direction and ids are for frame faults"),
    ("silent:direction=rx", "direction tx"),
])
def test_bad_faults_are_one_line_errors(text, words) -> None:
    with pytest.raises(FaultError) as exc:
        parse_option(text)
    msg = str(exc.value)
    assert words in msg and "\n" not in msg and msg.startswith("--fault")


def test_the_frame_kinds_are_the_fault_layers() -> None:
    import skidbench.canbus.faults
    from skidbench.bench.faults import spec

    assert spec.FRAME_KINDS == skidbench.canbus.faults.FRAME_KINDS
    assert set(spec.FRAME_PARAMS) == set(skidbench.canbus.faults.FRAME_KINDS)


def test_scenario_faults_tables_round_trip_and_errors() -> None:
    raw = load_raw()
    raw["faults"] = [{"kind": "loss", "rate": 0.1, "start": 0.2, "ids": ["0x181-0x184"]},
                     {"kind": "overtemp", "drive": 2, "name": "hot motor"},
                     {"kind": "heartbeat_loss", "start": 0.3}]
    sc = from_dict(raw)
    assert [f.kind for f in sc.faults] == ["loss", "overtemp", "silent"]
    assert sc.faults[2].label == "heartbeat_loss" and sc.faults[2].ids == ("HEARTBEAT_127",)
    assert sc.faults[1].label == "hot motor" and sc.faults[1].param("T_max") == 155.0
    assert from_dict(sc.to_dict()).faults == sc.faults
    raw["faults"] = [{"kind": "loss", "rate": 2}]
    with pytest.raises(ScenarioError, match=r"faults\[0\] \(loss\): rate must be in"):
        from_dict(raw)
    with pytest.raises(FaultError, match="list of tables"):
        parse_tables({"kind": "loss"})


# ------------------------------------------------------------------------- physics
def test_winding_temperature_matches_the_ode_and_its_steady_state() -> None:
    p = ThermalParams()
    assert p.C_w == pytest.approx(41.6 / 1.92) and p.C_h == pytest.approx(1190 / 4.65)
    model = WindingTemperature(p, ambient=25.0)
    power = 20.0
    for _ in range(200):
        model.step(power, 0.5)  # 100 s

    def rhs(_t, T):
        return [(power - (T[0] - T[1]) / p.R_th1) / p.C_w,
                ((T[0] - T[1]) / p.R_th1 - (T[1] - 25.0) / p.R_th2) / p.C_h]

    ref = solve_ivp(rhs, (0, 100), [25.0, 25.0], method="Radau", rtol=1e-10, atol=1e-10)
    assert model.winding == pytest.approx(ref.y[0, -1], abs=1e-6)
    assert model.housing == pytest.approx(ref.y[1, -1], abs=1e-6)
    far = WindingTemperature(p, ambient=25.0)
    far.step(power, 20 * 1190.0)
    assert far.winding == pytest.approx(p.steady_winding(power, 25.0), rel=1e-6)
    assert p.steady_winding(power, 25.0) == pytest.approx(25 + 20 * (1.92 + 4.65))


# ----------------------------------------------------- no fault: nothing in the hot path
def test_without_faults_the_port_talks_to_the_bus_itself(sc) -> None:
    seen = {}

    def setup(robot_node, node):
        seen["bus"], seen["idle"] = node.port.bus, node.port.idle

    res, fr = run_with_faults(sc, "A", interface="skidbench", setup=setup)
    assert fr is None and "faults" not in res.metrics
    assert isinstance(seen["bus"], InProcessBus) and seen["idle"] is None


# ---------------------------------------------------------------------- fatal faults
def _trace_detect(path: Path, onset: float, Ts: float) -> int | None:
    """Detect periods from the controller's trace: SYNCs counted, RPDO voltages read."""
    codec = dbc.default_codec()
    rpdos = {codec.frame_id(dbc.drive_frame_name("RPDO1", n)) for n in dbc.DRIVE_NODES}
    sync, nmt = codec.frame_id(dbc.SYNC), codec.frame_id(dbc.NMT)
    k, cycles = -1, {}
    for rec in read_trace(path):
        m = rec.message
        if m is None:
            continue
        if m.arbitration_id == sync:
            k += 1
        elif m.arbitration_id in rpdos or m.arbitration_id == nmt:
            if m.arbitration_id == nmt:
                stopping = m.data[0] != 0x01
            else:
                _, v = codec.decode(m.arbitration_id, bytes(m.data))
                stopping = v["VoltageCommand"] == 0 or int(v["Controlword"]) != 0x0F
            cycles[k] = cycles.get(k, True) and stopping
    k_on, detect = round(onset / Ts), None
    for c in sorted(cycles, reverse=True):
        if c < k_on or not cycles[c]:
            break
        detect = c
    return None if detect is None else detect - k_on


FATAL_CASES = {
    "emcy_overcurrent": ("emcy_overcurrent:drive=2,start=0.2", "EMCY 0x2310"),
    "heartbeat_loss": ("heartbeat_loss:start=0.1", "EMCY 0x8130"),
    "node_silent": ("silent:node=robot,start=0.2", "plant lost"),
    "drive_silent": ("silent:node=drive3,start=0.25", "drive 3 stopped answering"),
    "bus_off": ("bus_off:node=robot,start=0.2", "plant lost"),
}


@pytest.mark.parametrize("case", sorted(FATAL_CASES))
def test_fatal_faults_end_in_a_safe_stop_within_3_sync_periods(sc, case, tmp_path) -> None:
    text, reason = FATAL_CASES[case]
    trace = tmp_path / "trace.log"
    res, fr = run_with_faults(sc, "B", [parse_option(text)], interface="skidbench",
                              trace_path=trace)
    assert res.outcome.exit_code == 1 and reason in res.outcome.reason
    assert res.outcome.error is None
    onset = fr.onset(fr.specs[0])
    assert onset is not None and onset >= fr.specs[0].start
    detect, stop = fr.reaction(onset)
    assert detect is not None and stop is not None
    assert 0 <= detect <= stop <= 3  # 0 V to every drive within 3 SYNC periods of the onset
    assert _trace_detect(trace, onset, sc.control.Ts) == detect  # the wire agrees
    assert fr.robot_faults.log[-1][1]  # and every drive applies 0 V at the end
    rec = res.metrics["faults"][0]
    assert rec["kind"] == text.partition(":")[0]
    assert rec["onset"] == onset and (rec.get("frames_affected") or rec.get(
        "samples_affected")) > 0


def test_overtemperature_trips_where_the_thermal_model_crosses_155_degrees(sc) -> None:
    """On drive 4, the outer rear wheel of the left arc (heavier axle): it carries the most
    current. (The inner side is back-driven in the arc and, with the gear's directional
    efficiency, needs eta^2 of the current for its braking torque: drive 1 peaks at
    154.93 degrees from 154.9 and never trips.)"""
    res, fr = run_with_faults(sc, "B", [parse_option("overtemp:drive=4,start=0.05")],
                              interface="skidbench")
    rec = res.metrics["faults"][0]
    assert "EMCY 0x4310" in res.outcome.reason
    assert rec["winding_max"] > 155.0 and rec["tripped_at"] == rec["onset"]
    _, stop = fr.reaction(rec["onset"])
    assert stop is not None and stop <= 3


# ---------------------------------------------------------------------- robustness
def test_ten_percent_loss_of_tpdos_and_imu_frames_is_survived(sc, clean) -> None:
    loss = parse_option("loss:rate=0.1,start=0.1,ids=0x181-0x184+0x281-0x284+IMU_ACCEL"
                        "+IMU_GYRO")
    for letter in "BD":
        res, _ = run_with_faults(sc, letter, [loss], interface="skidbench")
        assert res.outcome.exit_code == 0, res.outcome.reason
        lost = res.metrics["faults"][0]["frames_affected"]
        due = res.outcome.timing.drive_pdos_due
        assert 0.05 * due < lost < 0.15 * (due + 2 * res.outcome.cycles)
        base = clean[letter].metrics["e_p_max"]
        assert res.metrics["e_p_max"] <= 2 * base, (letter, res.metrics["e_p_max"], base)


def test_a_flood_of_random_frames_crashes_nothing_and_every_frame_is_counted(sc) -> None:
    """5000 random frames (11/29-bit IDs, DLC 0-8, data, remote, error frames) into the
    controller's receive path during the run, near what the wire carries in its 0.7 s
    (the 10^6 run: benchmarks/faults.py)."""
    n = 5_000
    res, fr = run_with_faults(sc, "B", [parse_option(f"random_frames:count={n},start=0.1")],
                              interface="skidbench")
    assert res.outcome.error is None and res.outcome.exit_code == 1
    assert "on the controller's own ID" in res.outcome.reason  # random IDs hit its own
    fb = fr.buses["controller"]
    injected = fb.faults[0].injected  # spread over the run, which stops at its own ID
    assert 100 < injected <= n and not fb._ready  # every one handed to the port
    st = res.bus_stats
    assert st["frames_received"] == fb.delivered
    malformed = sum(sum(v.values()) for v in st["malformed_frames"].values())
    foreign = sum(st["foreign_frames"].values())
    decoded = sum(st["frames"].values()) - st["frames_sent"]  # per name: sent + decoded
    assert decoded > 0
    assert st["frames_received"] == malformed + foreign + decoded  # each in exactly one
    kinds = {r for v in st["malformed_frames"].values() for r in v}
    assert {"extended ID", "remote frame", "error frame", "unknown ID"} <= kinds
    assert malformed > 0.5 * injected and foreign > 0


# ------------------------------------------------------------------ command line, matrix
def test_run_with_a_fault_writes_what_was_injected(tmp_path, capsys) -> None:
    out = tmp_path / "run"
    args = ["run", "--controller", "A", "--interface", "skidbench", "--estimator", "ideal",
            "--quiet", "--out", str(out), "--fault", "emcy_overcurrent:drive=1,start=0.2"]
    for item in MATRIX_MOTION:
        args += ["--set", item]
    assert main(args) == 1
    m = json.loads((out / "metrics.json").read_text())
    assert m["complete"] is False and "EMCY 0x2310" in m["reason"]
    assert m["faults"][0]["kind"] == "emcy_overcurrent" and m["faults"][0]["onset"] == 0.2
    capsys.readouterr()
    assert main(["run", "--controller", "A", "--out", str(tmp_path / "x"),
                 "--fault", "loss:rate=7"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "rate must be in [0, 1]" in err
    assert not (tmp_path / "x").exists()  # checked before --out is touched
    assert main(["run", "--controller", "A", "--direct", "--out", str(tmp_path / "y"),
                 "--fault", "loss"]) == 2
    for bad in ("loss:ids=NO_SUCH_MESSAGE", "terrain_patch:surface=lava"):
        assert main(["run", "--controller", "A", "--out", str(tmp_path / "z"),
                     "--fault", bad]) == 2
        assert "fault 0" in capsys.readouterr().err
    assert not (tmp_path / "z").exists()


def test_fault_matrix_command_writes_the_csv_and_report(tmp_path, capsys) -> None:
    out = tmp_path / "m"
    code = main(["faults", "--controllers", "B", "--faults", "node_silent,babble",
                 "--workers", "1", "--quiet", "--out", str(out)])
    assert code == 0, capsys.readouterr().out
    with (out / "faults.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0])[:8] == ["fault", "controller", "outcome", "detect_periods",
                                 "stop_periods", "e_p_max", "E", "trace_complete"]
    by = {r["fault"]: r for r in rows}
    assert set(by) == {"none", "node_silent", "babble"}
    assert by["none"]["outcome"] == by["babble"]["outcome"] == "completed"
    assert by["node_silent"]["outcome"] == "safe_stop"
    assert int(by["node_silent"]["stop_periods"]) <= 3
    assert all(r["trace_complete"] == "True" for r in rows)
    assert (out / "report.md").read_text().count("| node_silent | B | safe_stop |") == 1
    assert "data:image/png;base64," in (out / "report.html").read_text()
    assert (out / "figures" / "faults.png").stat().st_size > 1000
    assert main(["faults", "--faults", "nosuch", "--out", str(tmp_path / "n")]) == 2


def test_matrix_requirements_are_checked() -> None:
    rows = [{"fault": "none", "controller": "B", "outcome": "completed", "e_p_max": 0.01},
            {"fault": "loss_10pct", "controller": "B", "outcome": "completed",
             "e_p_max": 0.03},
            {"fault": "bus_off", "controller": "B", "outcome": "safe_stop", "stop_periods": 4},
            {"fault": "overtemp", "controller": "B", "outcome": "completed"},
            {"fault": "babble", "controller": "B", "outcome": "crashed", "reason": "boom"}]
    problems = check_rows(rows)
    assert len(problems) == 4 and any("twice the clean" in p for p in problems)
    assert {name for name, _ in STANDARD_FAULTS} >= {"bus_off", "overtemp", "loss_10pct"}
    assert all(parse_option(text) for _, text in STANDARD_FAULTS)


def test_a_node_alone_refuses_faults_of_the_other_side(capsys) -> None:
    assert main(["plant", "--interface", "skidbench-unix", "--channel", "/nonexistent/x.sock",
                 "--fault", "babble"]) == 2
    assert "controller's side" in capsys.readouterr().err
    assert main(["controller", "--controller", "B", "--interface", "skidbench-unix",
                 "--channel", "/nonexistent/x.sock", "--fault", "overtemp"]) == 2
    assert "robot's side" in capsys.readouterr().err


def test_duplicated_frames_from_the_start_still_configure_and_complete(sc) -> None:
    """Every frame of the robot twice, SDO answers included: a stale duplicate answer is
    dropped by the controller's SDO client (as canopen's client does), not an abort."""
    res, _ = run_with_faults(sc, "A", [parse_option("duplicate:rate=1.0")],
                             interface="skidbench")
    assert res.outcome.exit_code == 0 and res.outcome.configured, res.outcome.reason
    assert res.metrics["faults"][0]["frames_injected"] > 100


def test_sweeps_and_campaigns_refuse_scenario_faults(tmp_path) -> None:
    from importlib import resources

    from skidbench.bench import sweep
    from skidbench.bench.scenario import DEFAULT_SCENARIO

    text = resources.files("skidbench.bench").joinpath("scenarios", DEFAULT_SCENARIO).read_text()
    path = tmp_path / "faulty.toml"
    path.write_text(text + '\n[[faults]]\nkind = "loss"\nrate = 0.1\n')
    assert load_scenario(path).faults[0].param("rate") == 0.1
    with pytest.raises(ScenarioError, match="does not inject"):
        sweep.plan("ground.mu_s", ["0.9"], "A", str(path), [])


def test_the_controllers_own_bus_off_is_a_bus_error_not_a_crash(sc) -> None:
    res, fr = run_with_faults(sc, "B", [parse_option("bus_off:node=controller,start=0.2")],
                              interface="skidbench")
    assert res.outcome.exit_code == 1 and res.outcome.error is None
    assert res.outcome.reason.startswith("CAN bus error, the controller cannot send (bus-off")
    assert res.outcome.cycles > 0
    assert fr.buses["controller"].faults[0].affected >= 1


def test_a_sagging_battery_obeys_its_equation_and_limits_the_applied_voltage(sc) -> None:
    from types import SimpleNamespace

    from skidbench.bench.faults.inject import RobotFaultSet

    spec = parse_option("supply_sag:U_oc=8,R_i=0.5")
    faults = RobotFaultSet([spec], sc)
    supplies = []
    plant = SimpleNamespace(p=SimpleNamespace(U_max=24.0), set_supply=supplies.append)
    robot = SimpleNamespace(plant=plant)
    u, i = (3.0, 2.5, -1.0, 3.0), (3.0, 2.0, -1.0, 3.0)  # 24 W drawn
    faults.at_sync(robot, 0.0, SimpleNamespace(u=u, current=i, theta=(0,) * 4))
    U = supplies[-1]
    power = sum(a * b for a, b in zip(u, i, strict=True))
    assert abs(U - 6.0) < 1e-12
    assert abs(U - (8.0 - 0.5 * power / U)) < 1e-12  # U = U_oc - R_i P / U
    faults.at_sync(robot, 0.005, SimpleNamespace(u=(8.0,) * 4, current=(2.0,) * 4,
                                                 theta=(0,) * 4))
    assert supplies[-1] == 4.0  # 64 W: beyond the pack's U_oc^2 / (4 R_i) = 32 W
    res, _ = run_with_faults(sc, "B", [spec], interface="skidbench")
    a = res.timeseries.arrays()
    applied = np.abs(np.stack([a[f"u{j}"] for j in range(1, 5)]))
    asked = np.abs(np.stack([a[f"u_cmd{j}"] for j in range(1, 5)]))
    rec = res.metrics["faults"][0]
    assert rec["supply_min"] < 8.0 < rec["supply_max"]  # sags drawing, rises regenerating
    assert applied.max() <= rec["supply_max"] + 1e-9
    assert (asked - applied).max() > 0.3  # the sagging supply, not the command, set u


def test_lost_frames_are_not_waited_for_on_python_cans_virtual_bus_either(sc, clean) -> None:
    """Lockstep on ``virtual`` (the CLI's default bus): a lost frame is not waited for
    (else the controller waits 2 s wall and the robot's 1 s watchdog stops the drives)."""
    loss = parse_option("loss:rate=0.1,start=0.1,ids=0x181-0x184+0x281-0x284")
    res, _ = run_with_faults(sc, "B", [loss], interface="virtual")
    assert res.outcome.exit_code == 0, res.outcome.reason
    assert res.wall_time < 1.5 and res.metrics["faults"][0]["frames_affected"] > 50
    assert res.metrics["e_p_max"] <= 2 * clean["B"].metrics["e_p_max"]
