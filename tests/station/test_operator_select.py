"""An operator's box round the drone where it crosses cloud texture: the station takes what
moves against the sky in the box (the last frames, warped by the unit's motion), not the
compact dark gap between bright puffs a single frame shows nearest the box's centre. The
outcome checked is the station's bearings against the scenario's truth."""
import math
import time
from pathlib import Path

import numpy as np
import pytest
from worker_on_world import worker_on_world

from ols_app.engine import geodesy
from ols_app.sim.scenario import load_scenario
from ols_app.sim.truth import GroundTruth

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "resources" / "scenarios" / "default.toml"


def _observations(client, seconds: float) -> list:
    out, end = [], time.monotonic() + seconds
    while time.monotonic() < end:
        m = client.recv(0.2)
        if type(m).__name__ == "Observation":
            out.append(m)
    return out


@pytest.mark.parametrize("t0", [30.0])
def test_a_box_round_the_drone_in_front_of_clouds_tracks_the_drone(t0):
    # O 30-35 s in: the drone 0.7 km off, 2-3 px dark in front of the cloud band; in the
    # end-to-end run a box here once started O's track on cloud texture 7 px beside it
    sc = load_scenario(SCENARIO)
    truth = GroundTruth(sc)
    drone = sc.targets[0]
    with worker_on_world(sc, "O", t0=t0, scale=1.0) as (world, sim, worker, client, _):
        eye = truth.eye("O")
        pos, _ = drone.state(world.clock.now() + 2.0 - sc.start_utc)
        az, el, _ = (float(x) for x in geodesy.enu_to_aer(pos - eye))
        assert client.command("goto", az=az, el=el, timeout=3.0).ok
        end = time.monotonic() + 20.0
        while time.monotonic() < end:
            m = client.recv(0.2)
            if type(m).__name__ == "Status" and abs(m.el - el) < 3e-3 and \
                    abs((m.az - az + math.pi) % (2 * math.pi) - math.pi) < 3e-3:
                break
        else:
            pytest.fail("O did not slew to the drone")
        time.sleep(1.5)  # an operator sees the drone and drags a box round it
        fr = sim.last_frame
        u, v = (float(x) for x in sim.renderer.project(fr.pose, drone.state(fr.t - sc.start_utc)[0]))
        reply = client.command("select", box=[u - 16.0, v - 16.0, 32.0, 32.0], frame_id=0, timeout=3.0)
        assert reply.ok, reply.error
        obs = _observations(client, 4.0)
    assert len(obs) >= 10, f"{len(obs)} observations in 4 s"
    t = np.array([o.t for o in obs])
    t_az, t_el, _ = truth.target_azel("O", drone.id, t)
    off = np.hypot(((np.array([o.az for o in obs]) - t_az + math.pi) % (2 * math.pi) - math.pi) * np.cos(t_el),
                   np.array([o.el for o in obs]) - t_el)
    # the drone spans 2 mrad at 0.7 km; a pixel is 0.54 mrad, the stationing errors a few tenths
    assert np.median(off) < 1.0e-3 and off.max() < 2.0e-3, \
        f"O's bearings {1e3 * np.median(off):.1f} mrad (median), {1e3 * off.max():.1f} mrad (max) off the drone"
