"""The fault layer's cost and the full-size flood: figures against a clean run of the same code.

``python benchmarks/faults.py`` (``--frames N``, default 10^6):

1. the fault layer's cost a frame: frames read from the in-process bus directly (the
   baseline) and through a FaultBus with a do-nothing fault (a loss of rate 0 on every
   frame); and a whole lockstep run without and with that fault (the run with a fault
   also ends sooner: the idle hook lets the robot's last 50 ms poll return at once);
2. ``N`` random frames (11- and 29-bit IDs, DLC 0-8, random data, remote and error
   frames) asked over a run long enough for the wire to carry them, injected into the
   controller's receive path at the wire's pace until a random frame on one of the
   controller's own IDs stops it: nothing may crash and every frame must be counted
   by the controller's port (exit 1 otherwise); tests/test_faults.py runs the same
   with 5000 frames.
"""

from __future__ import annotations

import argparse
import sys
import time

import can
from skidbench.bench.faults.matrix import MATRIX_MOTION
from skidbench.bench.faults.run import run_with_faults
from skidbench.bench.faults.spec import parse_option
from skidbench.bench.scenario import load_scenario
from skidbench.canbus.faults import FaultBus, FrameFault
from skidbench.canbus.inprocess import InProcessBus


def _timed(sc, specs, repeat: int = 3) -> tuple[float, object, object]:
    best, res, fr = float("inf"), None, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        res, fr = run_with_faults(sc, "B", specs, interface="skidbench")
        best = min(best, time.perf_counter() - t0)
    return best, res, fr


def per_frame(n: int = 200_000) -> tuple[float, float]:
    """Seconds a frame: read from the bus directly, and through a do-nothing fault."""
    out = []
    for wrapped in (False, True):
        a, b = InProcessBus("faults-bench"), InProcessBus("faults-bench")
        rx = FaultBus(b, [FrameFault("loss", rate=0.0)], clock=lambda: 0.0) if wrapped else b
        msg = can.Message(arbitration_id=0x181, is_extended_id=False, data=bytes(8))
        for _ in range(n):
            a.send(msg)
        recv = rx.recv
        t0 = time.perf_counter()
        while recv(0) is not None:
            pass
        out.append((time.perf_counter() - t0) / n)
        a.shutdown()
        b.shutdown()
    return out[0], out[1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1_000_000, help="random frames (default 10^6)")
    args = ap.parse_args(argv)
    sc = load_scenario(overrides=MATRIX_MOTION)
    run_with_faults(sc, "B", interface="skidbench")  # warm up: kernel, imports
    clean, _, _ = _timed(sc, [])
    idle, res, _ = _timed(sc, [parse_option("loss:rate=0")])
    cycles = res.outcome.cycles
    direct, wrapped = per_frame()
    print("reading a frame from the in-process bus")
    print(f"  directly                     {direct * 1e6:8.2f} us")
    print(f"  through a do-nothing fault   {wrapped * 1e6:8.2f} us  ({wrapped / direct:.1f} x)")
    print(f"lockstep run, {cycles} cycles, controller B, in-process bus (best of 3)")
    print(f"  no fault (no wrapper)        {clean * 1e3:8.1f} ms")
    print(f"  a fault that does nothing    {idle * 1e3:8.1f} ms  ({idle / clean:.2f} x)")

    n = args.frames
    # the wire carries about 10^4 random frames a second: a run long enough to hold them
    long_sc = load_scenario(overrides=[*MATRIX_MOTION[:-1],
                                       f"motion.settle_time={n / 10_000 + 1:g}"])
    t0 = time.perf_counter()
    res, fr = run_with_faults(long_sc, "B",
                              [parse_option(f"random_frames:count={n},start=0.1")],
                              interface="skidbench")
    wall = time.perf_counter() - t0
    fb = fr.buses["controller"]
    st = res.bus_stats
    malformed = sum(sum(v.values()) for v in st["malformed_frames"].values())
    foreign = sum(st["foreign_frames"].values())
    decoded = sum(st["frames"].values()) - st["frames_sent"]
    counted = malformed + foreign + decoded
    injected = fb.faults[0].injected  # a random frame on the controller's own ID stops it
    ok = (res.outcome.error is None and 0 < injected <= n and not fb._ready
          and st["frames_received"] == fb.delivered == counted)
    print(f"{injected} of {n} random frames (spread over the run at the wire's pace) into "
          f"the controller's receive path before it stopped: {wall:.1f} s wall")
    print(f"  injected {fb.faults[0].injected}, handed to the port {fb.delivered}, counted "
          f"{counted} (malformed {malformed}, foreign {foreign}, decoded {decoded})")
    print(f"  outcome: {res.outcome.reason}")
    print("  every frame counted, no crash" if ok else "  NOT every frame counted or a crash")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
