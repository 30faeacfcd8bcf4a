"""The simulated deployment: every station's devices as twins fed by one scenario.

A :class:`SimStation` runs, for one station, the PTU-D46 emulator (TCP on 127.0.0.1),
an NMEA GPS twin at the station's TRUE position, an ASCII inclinometer twin at its TRUE
level, a Pelco-D zoom twin where the deployment gives the station a zoom lens, and a
camera whose frames the renderer draws at the PTU's TRUE joint angles at the exposure
time. Everything runs on the scenario's :class:`SimClock`. A station worker reaches the
devices through the same ``open_*`` functions and URIs it would use in the field
(:meth:`SimStation.device_uris`); only the camera is handed over in-process (a GigE
stream has no wire protocol worth emulating here), through the ``RenderedCamera`` hook.

The sun direction is taken once, at the start of the run: it moves 0.25 deg a minute,
which no part of the picture depends on.
"""
from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

from ols_app.devices.camera.interface import Camera
from ols_app.devices.camera.rendered import RenderedCamera
from ols_app.devices.gps.twin import GpsTwin
from ols_app.devices.inclinometer.twin import AsciiTiltTwin
from ols_app.devices.ptu.emulator import PtuEmulator
from ols_app.devices.zoom.twin import PelcoDLensTwin
from ols_app.engine.geodesy import aer_to_enu
from ols_app.sim import render as rd
from ols_app.sim.clock import SimClock
from ols_app.sim.scenario import Scenario
from ols_app.sim.truth import GroundTruth

# What the other stations' stationing LEDs and the landmarks look like.
LED_HEIGHT_M = 0.35  # above the ground joint, on the tripod head
LED_SIZE_M = 0.05
LED_BRIGHTNESS_DN = 220.0  # peak DN of the spot at 1 km
LANDMARK_SIZE_M = 25.0
LANDMARK_CONTRAST = -0.45  # a dark mast or spire against the sky
GPS_SIGMA_H_M = 0.8
GPS_SIGMA_V_M = 1.5
INCLINOMETER_SIGMA_RAD = 5e-5


def _luminance(rgb) -> float:
    r, g, b = rgb
    return 0.299 * r + 0.587 * g + 0.114 * b


def _seed(*parts) -> int:
    """A stable 31-bit seed from the scenario seed and names (same run, same noise)."""
    return zlib.crc32("/".join(str(p) for p in parts).encode()) & 0x7FFFFFFF


def render_environment(scenario: Scenario, station_id: str, t: float) -> rd.Environment:
    """The renderer's environment for one station from the scenario's, at time t."""
    env = scenario.environment
    az, el = scenario.sun_azel(t)
    sun = aer_to_enu(az, el) if el > -0.05 else None
    clouds = None
    if env.clouds.cover > 0:
        clouds = rd.Clouds(cover=env.clouds.cover, altitude=env.clouds.altitude,
                           drift=tuple(env.clouds.drift), seed=env.clouds.seed)
    horizon = env.horizon_for(station_id)
    boxes = tuple(rd.Box(centre=b.centre, size=(b.width, b.depth, b.height), yaw=b.yaw) for b in env.buildings)
    return rd.Environment(
        sky_zenith=_luminance(env.sky.zenith),
        sky_horizon=_luminance(env.sky.horizon),
        sun_direction=sun,
        clouds=clouds,
        horizon_azimuths=None if horizon is None else horizon.azimuths,
        horizon_elevations=None if horizon is None else horizon.elevations,
        buildings=boxes,
        seed=_seed(scenario.seed, station_id, "ground"),
    )


class SimWorld:
    """The scenario's world: ground truth, the objects every camera may see, the stations."""

    def __init__(self, scenario: Scenario, clock: SimClock | None = None, scale: float | None = None,
                 frame_rate: float | None = None):
        self.scenario = scenario
        self.frame_rate = frame_rate  # overrides the scenario's camera rate (a lighter run)
        self.truth = GroundTruth(scenario)
        self.clock = clock if clock is not None else scenario.clock()
        self.scale = scenario.camera.scale if scale is None else scale
        self._sky_dn = 0.5 * (_luminance(scenario.environment.sky.zenith) + _luminance(scenario.environment.sky.horizon))
        dep = scenario.deployment
        self._landmarks = [
            rd.SceneObject(position=lm.enu, size_m=LANDMARK_SIZE_M, brightness=LANDMARK_CONTRAST * self._sky_dn,
                           kind="landmark", id=lm.name)
            for lm in dep.landmarks
        ]
        self._leds = {
            st.id: rd.SceneObject(position=self.truth.eye(st.id) + np.array([0.0, 0.0, LED_HEIGHT_M]),
                                  size_m=LED_SIZE_M, brightness=LED_BRIGHTNESS_DN, kind="led", lit=True,
                                  id=f"led-{st.id}")
            for st in dep.stations
        }
        self.stations: dict[str, SimStation] = {}

    def objects(self, t: float, station_id: str | None = None) -> list[rd.SceneObject]:
        """Targets active at UTC t, the other stations' LEDs and the landmarks."""
        out = []
        for target in self.scenario.targets:
            t_rel = t - self.scenario.start_utc
            if not bool(target.active(t_rel)):
                continue
            pos, vel = target.state(t_rel)
            brightness = target.brightness * (LED_BRIGHTNESS_DN if target.lit else self._sky_dn)
            out.append(rd.SceneObject(position=pos, size_m=target.size, brightness=brightness, kind=target.kind,
                                      lit=target.lit, velocity=vel, id=target.id))
        out.extend(led for sid, led in self._leds.items() if sid != station_id)
        out.extend(self._landmarks)
        return out

    def station(self, station_id: str) -> "SimStation":
        """The running twins of one station (started on first use)."""
        if station_id not in self.stations:
            self.scenario.deployment.station(station_id)  # ConfigError naming the known ids
            self.stations[station_id] = SimStation(self, station_id).start()
        return self.stations[station_id]

    def close(self) -> None:
        for st in self.stations.values():
            st.close()
        self.stations.clear()

    def __enter__(self) -> "SimWorld":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass
class FrameTruth:
    """What a rendered frame really shows: for tests and reports."""

    t: float
    pan: float  # true joint angles, rad
    tilt: float
    pose: np.ndarray  # 4x4 true camera pose


class SimStation:
    """One station's twins, driven by the world's clock."""

    def __init__(self, world: SimWorld, station_id: str):
        sc = world.scenario
        self.world = world
        self.id = station_id
        self.config = sc.deployment.station(station_id)
        self.truth = sc.station_truth(station_id)
        geom = world.truth.geometry(station_id)
        lat, lon, alt = sc.deployment.frame.to_geodetic(geom.position)
        clock = world.clock
        self.ptu = PtuEmulator("d46-70", tcp_port=0, clock=clock, seed=_seed(sc.seed, station_id, "ptu"))
        self.gps = GpsTwin(float(lat), float(lon), float(alt), sigma_north_m=GPS_SIGMA_H_M, sigma_east_m=GPS_SIGMA_H_M,
                           sigma_up_m=GPS_SIGMA_V_M, transport="tcp", clock=clock,
                           seed=_seed(sc.seed, station_id, "gps"))
        self.inclinometer = AsciiTiltTwin(geom.level_pitch, geom.level_roll, sigma_rad=INCLINOMETER_SIGMA_RAD,
                                          clock=clock, seed=_seed(sc.seed, station_id, "inclinometer"))
        self.zoom = PelcoDLensTwin(clock=clock) if "zoom" in self.config.devices else None
        noise = rd.Noise(read_noise_dn=sc.camera.read_noise_dn, shot=sc.camera.shot_noise,
                         gain=sc.camera.gain_e_per_dn, seed=_seed(sc.seed, station_id, "camera"))
        self.renderer = rd.Renderer(self.config.camera, render_environment(sc, station_id, sc.start_utc), noise,
                                    scale=world.scale, psf_sigma_px=max(sc.camera.blur_px, 0.3))
        self.frame_rate = world.frame_rate or sc.camera.frame_rate_hz
        self._frames = 0
        self.last_frame: FrameTruth | None = None
        self.camera: Camera = RenderedCamera(self.render, frame_rate=self.frame_rate, clock=clock,
                                             width=self.renderer.camera.width, height=self.renderer.camera.height,
                                             pixel_format="mono8")

    def start(self) -> "SimStation":
        self.ptu.start()
        self.gps.start()
        self.inclinometer.start()
        if self.zoom is not None:
            self.zoom.start()
        self.camera.open()
        return self

    def close(self) -> None:
        for dev in (self.camera, self.zoom, self.inclinometer, self.gps, self.ptu):
            if dev is not None:
                dev.close()

    def true_joint_angles(self) -> tuple[float, float]:
        """Where the PTU's shafts really point now (lost steps and step-scale error included)."""
        pan, tilt = self.truth.true_joint_angles(*self.ptu.true_angles())
        return float(pan), float(tilt)

    def render(self, t: float) -> np.ndarray:
        """The frame exposed at UTC t (the camera hook calls this at the exposure time)."""
        pan, tilt = self.true_joint_angles()
        pose = self.world.truth.station_pose(self.id, pan, tilt)
        img = self.renderer.render(pose, t, self.world.objects(t, self.id), frame_index=self._frames)
        self._frames += 1
        self.last_frame = FrameTruth(t, pan, tilt, pose)
        return img

    def device_uris(self) -> dict[str, str]:
        """Field-style URIs of the twins, for the station worker's open_* calls."""
        uris = {"ptu": self.ptu.socket_uri, "gps": self.gps.tcp_url, "inclinometer": self.inclinometer.url}
        if self.zoom is not None:
            uris["zoom"] = f"serial://{self.zoom.port_path}"
        return uris
