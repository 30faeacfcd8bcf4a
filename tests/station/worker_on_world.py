"""A station worker on the simulated world, as these tests run it: its devices are the
twins at wire level, its link the real ZeroMQ server, a StationClient commands it as the
overview does; the worker runs in a thread until the block ends."""
from __future__ import annotations

import threading
from contextlib import contextmanager

from ols_app.link.transport import StationClient, StationServer, free_port_block
from ols_app.sim.clock import SimClock
from ols_app.sim.world import SimWorld
from ols_app.station.devices import StationDevices
from ols_app.station.worker import StationWorker


@contextmanager
def worker_on_world(sc, sid: str, *, t0: float = 0.0, scale: float = 0.5, fps: float = 8.0, options=None,
                    prepare=None):
    """Yields (world, sim station, worker, client, thread); ``prepare(worker)`` is called
    before the worker's thread starts (to wrap its parts)."""
    world = SimWorld(sc, clock=SimClock(sc.start_utc + t0), scale=scale, frame_rate=fps)
    sim = world.station(sid)
    devices = StationDevices.open(sim.device_uris(), clock=world.clock, camera=sim.camera)
    address = f"tcp://127.0.0.1:{free_port_block()}"
    server = StationServer(sid, address)
    worker = StationWorker(sc.deployment, sid, devices, server, clock=world.clock, options=options)
    client = StationClient(sid, address)
    if prepare is not None:
        prepare(worker)
    stop = threading.Event()
    thread = threading.Thread(target=worker.run, args=(stop,), daemon=True)
    thread.start()
    try:
        yield world, sim, worker, client, thread
    finally:
        stop.set()
        thread.join(10)
        client.close()
        server.close()
        devices.close()
        world.close()
