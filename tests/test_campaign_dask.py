"""Campaigns on Dask: a LocalCluster of 2 worker processes, and a `dask scheduler` with a
`dask worker` started as processes on localhost, used through --scheduler; Ctrl-C."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from skidbench.bench.campaign.engine import DaskEngine, EngineError
from skidbench.bench.campaign.execute import open_output, run_campaign, stored_campaign
from skidbench.bench.campaign.runner import SampleTask, run_task
from test_campaign_run import read_csv, run_serial, set_args, tiny_campaign, vary_args

pytestmark = pytest.mark.subprocess

BIN = Path(sys.executable).parent
VARY = {"robot.mass": "uniform(45, 70)", "ground.mu_s[2]": "uniform(0.8, 1.0)"}


def explode_on_sample_1(base, task: SampleTask):
    """A task that dies outside the per-run error handling (as a lost worker would)."""
    if task.sample == 1:
        raise MemoryError("worker ran out of memory")
    return run_task(base, task)


def test_local_cluster_of_two_processes_gives_the_serial_rows(tmp_path) -> None:
    c = tiny_campaign(samples=3, controllers="AB", vary=VARY)
    reference = run_serial(c, tmp_path / "ref")
    engine = DaskEngine(workers=2, function=explode_on_sample_1)
    try:
        assert engine.threads == 2 and len(engine.client.scheduler_info()["workers"]) == 2
        pids = set(engine.client.run(os.getpid).values())
        assert len(pids) == 2 and os.getpid() not in pids  # two worker processes
        out = tmp_path / "dask"
        out.mkdir()
        rows = run_campaign(c, open_output(out, c, resume=False), engine).rows
    finally:
        engine.close()
    assert [(r["sample"], r["controller"]) for r in rows] == [
        (r["sample"], r["controller"]) for r in reference]
    for got, want in zip(rows, reference, strict=True):
        if got["sample"] == 1:
            assert got["status"] == "failed"
            assert got["reason"] == "MemoryError: worker ran out of memory"
        else:
            assert got == want  # the same floats as in this process


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@pytest.fixture
def scheduler(tmp_path):
    """`dask scheduler` and one `dask worker` (1 thread) on localhost; the address."""
    dask = BIN / "dask"
    if not dask.exists():
        pytest.skip(f"the dask command is not installed next to {sys.executable}")
    address = f"tcp://127.0.0.1:{_free_port()}"
    with open(tmp_path / "dask.log", "w") as log:
        procs = [subprocess.Popen([str(dask), "scheduler", "--host", "127.0.0.1", "--port",
                                   address.rsplit(":", 1)[1], "--no-dashboard"],
                                  stdout=log, stderr=log, start_new_session=True)]
        try:
            procs.append(subprocess.Popen([str(dask), "worker", address, "--nworkers", "1",
                                           "--nthreads", "1", "--no-dashboard",
                                           "--local-directory", str(tmp_path / "worker")],
                                          stdout=log, stderr=log, start_new_session=True,
                                          cwd=tmp_path))
            yield address
        finally:
            for p in reversed(procs):
                _stop(p)


def test_scheduler_and_worker_processes_with_ctrl_c_and_resume(tmp_path, scheduler) -> None:
    """A campaign through --scheduler, interrupted by SIGINT to its process group (as Ctrl-C
    on a terminal), keeps its rows and exits 130; resumed on the same cluster, the result
    equals the same campaign run through in this process."""
    c = tiny_campaign(samples=12, controllers="AB", vary=VARY)
    reference = tmp_path / "ref"
    run_serial(c, reference)
    out = tmp_path / "mc"
    cmd = [str(BIN / "skidbench"), "montecarlo", *set_args(), *vary_args(VARY),
           "--samples", "12", "--seed", "5", "--controllers", "AB", "--estimator", "ideal",
           "--scheduler", scheduler, "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while len(read_csv(out / "samples.csv") if (out / "samples.csv").exists() else []) < 2:
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "no row within 60 s"
            time.sleep(0.02)
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        _stop(proc)
    assert proc.returncode == 130, err
    assert f"Dask scheduler {scheduler}" in err and "Traceback" not in err
    assert f"resume with: skidbench montecarlo --resume --out {out}" in err
    kept = read_csv(out / "samples.csv")
    assert 2 <= len(kept) < 24 and len(kept) % 2 == 0  # whole samples, not all of them

    engine = DaskEngine(scheduler=scheduler)  # the rest, through the same scheduler
    try:
        resumed = run_campaign(c, open_output(out, stored_campaign(out), resume=True), engine)
    finally:
        engine.close()
    assert resumed.resumed_runs == len(kept) and resumed.new_runs == 24 - len(kept)
    assert (out / "samples.csv").read_bytes() == (reference / "samples.csv").read_bytes()


def test_an_unreachable_scheduler_is_named() -> None:
    address = f"tcp://127.0.0.1:{_free_port()}"
    with pytest.raises(EngineError, match=f"cannot reach the Dask scheduler at {address}"):
        DaskEngine(scheduler=address, connect_timeout="0.5s")
