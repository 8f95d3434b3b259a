"""The parts a CanPort is composed of, each on its own: clock, echo ledger, scheduler."""

from __future__ import annotations

import asyncio
import itertools

from skidbench.canbus import CanPort
from skidbench.canbus.busload import frame_bits
from skidbench.canbus.echo import EchoLedger
from skidbench.canbus.interfaces import open_bus
from skidbench.canbus.lockstep import LockstepClock
from skidbench.canbus.scheduler import InProcessScheduler

from skidbench import dbc

_channels = itertools.count()


def test_the_lockstep_clock_puts_each_frame_after_the_last_and_never_before_its_sync() -> None:
    clock = LockstepClock(0.005)
    wire = frame_bits(8) / 1_000_000
    clock.sync()  # SYNC 0 at 0
    assert clock.occupy(wire) == 0.0 and clock.occupy(wire) == wire
    assert clock.now() == 2 * wire
    clock.sync()  # SYNC 1 at 5 ms: the wire is long free by then
    assert clock.occupy(wire) == 0.005 and clock.now() == 0.005 + wire
    clock.start_cycle(0.0)  # the node's own count never moves a busy wire back
    assert clock.occupy(wire) == 0.005 + wire


def test_the_clock_without_a_period_takes_its_cycles_from_start_cycle() -> None:
    clock = LockstepClock(None)
    clock.sync()
    assert clock.syncs == 0 and clock.now() == 0.0
    clock.start_cycle(1.5)
    assert clock.occupy(1e-4) == 1.5


def test_the_echo_ledger_matches_each_frame_once_and_forgets_after_its_size() -> None:
    ledger = EchoLedger(size=3)
    ledger.remember(0x80, b"\x01")
    ledger.remember(0x80, b"\x01")
    assert ledger.take(0x80, b"\x01") and ledger.take(0x80, b"\x01")
    assert not ledger.take(0x80, b"\x01")  # a third one was not sent here: foreign
    ledger.remember(0x181, b"\x02")
    for k in range(3):  # three later sends: the first one's echo never came, forgotten
        ledger.remember(0x200, bytes([k]))
    assert not ledger.take(0x181, b"\x02")
    assert ledger.take(0x200, b"\x02") and ledger.matched == 3


async def test_the_scheduler_wakes_the_other_ports_of_the_process_in_real_time() -> None:
    channel = f"port-parts-{next(_channels)}"
    buses = [open_bus("virtual", channel) for _ in range(2)]
    try:
        a, b = (CanPort(bus, dbc.default_codec(), simulated=False, poll_interval=0.5)
                for bus in buses)
        scheduler = InProcessScheduler(realtime=True)
        scheduler.join(a)
        scheduler.join(b)
        a.send("SYNC", {"SYNC_Counter": 1})  # b is woken from now on: it waits on its event
        first = await b.recv(2.0)
        assert first is not None and first.signals["SYNC_Counter"] == 1
        waiting = asyncio.create_task(b.recv(2.0))
        await asyncio.sleep(0.05)  # b waits, nothing queued
        loop = asyncio.get_running_loop()
        start = loop.time()
        a.send("SYNC", {"SYNC_Counter": 2})
        second = await waiting
        assert second is not None and second.signals["SYNC_Counter"] == 2
        assert loop.time() - start < 0.4  # not its 0.5 s poll: the send woke it
    finally:
        for bus in buses:
            bus.shutdown()


async def test_a_port_whose_scheduler_says_nothing_can_come_stops_waiting() -> None:
    channel = f"port-parts-{next(_channels)}"
    bus = open_bus("virtual", channel)
    try:
        port = CanPort(bus, dbc.default_codec(), poll_interval=0.001)
        scheduler = InProcessScheduler(realtime=False)
        scheduler.join(port)
        scheduler.quiet_when(port, lambda: True)
        loop = asyncio.get_running_loop()
        start = loop.time()
        assert await port.recv(5.0) is None
        assert loop.time() - start < 1.0
        assert scheduler.quiet_check(port) is not None and scheduler.server(port) is None
    finally:
        bus.shutdown()
