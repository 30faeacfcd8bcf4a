"""The simulated deployment as separate processes on one machine: one `ols worker`
process per station on the simulated world (its device twins speak their wire protocols),
all on one shared simulated clock, linked over real ZeroMQ sockets on 127.0.0.1 to an
overview back end in this process. Used by `ols sim run`, `ols demo` and the tests.
"""
from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from ols_app.config.deployment import Deployment
from ols_app.errors import OlsError
from ols_app.link.transport import free_port_block
from ols_app.sim.clock import SimClock
from ols_app.sim.scenario import Scenario, load_scenario


def _believed(scenario: Scenario, path: Path) -> Deployment:
    """The deployment in `path`, which must hold the scenario's stations at its frame origin."""
    from ols_app.config.deployment import load_deployment

    dep = load_deployment(path)
    want = sorted(s.id for s in scenario.deployment.stations)
    got = sorted(s.id for s in dep.stations)
    if got != want:
        raise OlsError(f"{path}: stations {got} differ from the scenario's {want}")
    if not np.allclose(dep.frame.origin, scenario.deployment.frame.origin, atol=1e-9):
        raise OlsError(f"{path}: its frame origin {tuple(dep.frame.origin)} is not the scenario's "
                       f"{tuple(scenario.deployment.frame.origin)}")
    return dep


class SimStack:
    """Start with :meth:`start`, stop with :meth:`close` (no orphan processes)."""

    def __init__(self, scenario: Scenario | str | Path, scale: float = 0.5, fps: float = 10.0,
                 stations: list[str] | None = None, log_dir: Path | None = None, start_offset_s: float = 0.0,
                 mode: str = "scan", record_dir: Path | None = None, overview_kwargs: dict | None = None,
                 config: Path | None = None, log_level: str = "INFO"):
        self.scenario = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
        self.scenario_path = Path(self.scenario.path) if getattr(self.scenario, "path", None) else Path(scenario)
        self.scale, self.fps, self.mode = scale, fps, mode
        self.log_level = log_level
        # What the system believes: the scenario's deployment file, or `config` (e.g. the one the
        # wizards corrected). The world always stands as the scenario's truth says.
        self.config = Path(config) if config is not None else None
        dep = self.scenario.deployment if config is None else _believed(self.scenario, self.config)
        ids = stations or [s.id for s in dep.stations]
        self.addresses = {sid: f"tcp://127.0.0.1:{free_port_block()}" for sid in ids}
        self.deployment: Deployment = dataclasses.replace(dep, stations=[
            dataclasses.replace(s, address=self.addresses.get(s.id)) for s in dep.stations])
        self.log_dir = log_dir
        self.record_dir = record_dir
        self.overview_kwargs = overview_kwargs or {}
        self.sim_time0 = self.scenario.start_utc + start_offset_s
        self.anchor = time.monotonic()
        self.clock = SimClock(self.sim_time0)
        self.procs: dict[str, subprocess.Popen] = {}
        self.overview = None

    def worker_command(self, sid: str) -> list[str]:
        return [sys.executable, "-m", "ols_app.cli", "worker", "--scenario", str(self.scenario_path),
                "--station", sid, "--address", self.addresses[sid], "--sim-time", repr(self.sim_time0),
                "--anchor", repr(self.anchor), "--scale", repr(self.scale), "--fps", repr(self.fps),
                "--mode", self.mode, "--parent-pid", str(os.getpid()), "--log-level", self.log_level] + \
            (["--config", str(self.config)] if self.config is not None else [])

    def start_worker(self, sid: str) -> subprocess.Popen:
        out = subprocess.DEVNULL
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            out = open(self.log_dir / f"worker_{sid}.log", "ab")
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        proc = subprocess.Popen(self.worker_command(sid), stdout=out, stderr=subprocess.STDOUT, env=env,
                                start_new_session=True)
        if out is not subprocess.DEVNULL:
            out.close()
        self.procs[sid] = proc
        return proc

    def kill_worker(self, sid: str) -> None:
        proc = self.procs.get(sid)
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait(5)

    def start(self, wait_up_s: float = 60.0):
        from ols_app.overview.backend import Overview

        for sid in self.addresses:
            self.start_worker(sid)
        self.overview = Overview(self.deployment, clock=self.clock, record_dir=self.record_dir,
                                 **self.overview_kwargs).start()
        deadline = time.monotonic() + wait_up_s
        while time.monotonic() < deadline:
            snap = self.overview.snapshot()
            if all(v.link == "up" for v in snap.stations.values()):
                return self
            dead = {sid: p.returncode for sid, p in self.procs.items() if p.poll() is not None}
            if dead:
                self.close()
                raise OlsError(f"worker process(es) exited at start: {dead}"
                               + (f"; see {self.log_dir}" if self.log_dir else ""))
            time.sleep(0.2)
        down = [sid for sid, v in self.overview.snapshot().stations.items() if v.link != "up"]
        self.close()
        raise OlsError(f"stations {down} did not come up within {wait_up_s:g} s")

    def close(self) -> None:
        if self.overview is not None:
            self.overview.close()
            self.overview = None
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + 5.0
        for proc in self.procs.values():
            try:
                proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()
