"""The controller node's parts on their own: the SYNC producer and the strategy per mode."""

from __future__ import annotations

from skidbench.canbus.interfaces import open_bus
from skidbench.canbus.port import CanPort
from skidbench.controllers.collector import LockstepCollector, RealtimeCollector
from skidbench.controllers.sync_producer import SyncProducer

from skidbench import dbc


def test_lockstep_sync_counter_wraps_at_240_and_heartbeat_follows_sync_time() -> None:
    """SYNC_Counter runs 1..240 then starts again at 1; the controller heartbeat goes out
    with the first SYNC at or after each 0.1 s of SYNC time (k Ts)."""
    codec = dbc.default_codec()
    ctrl_bus, peer_bus = open_bus("virtual", "sync-producer"), open_bus("virtual", "sync-producer")
    try:
        sync = SyncProducer(CanPort(ctrl_bus, codec), 0.005, lockstep=True,
                            heartbeat_period=0.1, spin=0.0, fifo=False)
        peer = CanPort(peer_bus, codec)
        counters, heartbeat_at = [], []
        for _ in range(300):
            sync.send()
            f = peer.recv_nowait()
            while f is not None:
                if f.name == dbc.SYNC:
                    counters.append(int(f.signals["SYNC_Counter"]))
                elif f.name == dbc.heartbeat_frame_name(dbc.CONTROLLER_NODE):
                    heartbeat_at.append(sync.index)
                f = peer.recv_nowait()
        assert counters == [*range(1, 241), *range(1, 61)]
        assert sync.index == sync.sent == 300
        assert heartbeat_at == list(range(1, 300, 20))  # 0.005 s, then every 0.1 s
        assert sync.time == 300 * 0.005
    finally:
        ctrl_bus.shutdown()
        peer_bus.shutdown()


def test_node_takes_the_collector_of_its_time_model() -> None:
    """Lockstep collects with the lockstep strategy, real time with the real-time one; the
    supervisor reads the collector's silence counters (one dict, not a copy)."""
    from skidbench.bench.can_run import make_controller
    from skidbench.bench.scenario import load_scenario

    short_scenario = load_scenario(overrides=["motion.L1=0.8", "motion.L2=0.8"])
    bus = open_bus("virtual", "node-parts")
    try:
        for mode, kind in (("lockstep", LockstepCollector), ("realtime", RealtimeCollector)):
            node = make_controller(short_scenario, "A", CanPort(bus, dbc.default_codec()),
                                   mode, None, None)
            assert type(node.collector) is kind, mode
            node.collector.silent[3] = 2
            assert node.supervisor.check_silence() == [3]
    finally:
        bus.shutdown()
