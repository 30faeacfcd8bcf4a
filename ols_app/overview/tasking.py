"""Tasking and handoff: global target ids, and cueing the other stations when one finds
something (thesis 2.4). With one station's bearing only, a cue is that bearing ray (the
cued station searches along its projection, an epipolar search); once two stations see a
target the cue is the fused position and velocity, to the stations that add the most
(engine.handoff ranks them by convergence angle, range, field of view, reach).
"""
from __future__ import annotations

import itertools
import logging
import math
import threading

import numpy as np

from ols_app.engine import geodesy
from ols_app.engine.association import rays_meet
from ols_app.engine.handoff import rank_stations

_log = logging.getLogger(__name__)

RECENT_S = 1.5  # an observation this recent means the station sees the target
# A track two stations fixed this recently is still a good position to cue by (bearing-only
# updates since keep it on the remaining station's ray, and its range drifts slowly):
# better than the ray alone, which a cued station has to search along.
FIX_RECENT_S = 10.0
# A station's new local track this soon after it lost a target, and this close to where
# it last saw it, is that target re-found (a tracker that lost a drone in front of a
# cloud, and the scan that finds it again): the stations cued to it keep searching with
# the new geometry instead of a stale ray, and none is held for a new target id.
REFIND_S = 15.0
REFIND_RAD = math.radians(5.0)
# Two targets each seen by one station are one object when the two stations' rays meet,
# within their errors, for this long running (an operator's box on O round the drone T1's
# own scan holds): their bearings are then fused as one target. A crossing of two rays on
# different objects does not last as both move.
MEET_S = 1.5
MEET_SPEED_MPS = 30.0  # how fast an object may move between the two bearings' times


class Tasker:
    def __init__(self, overview, auto_cue: bool = True, cooldown_s: float = 12.0,
                 ray_range_m: tuple[float, float] = (250.0, 4500.0), max_cued: int = 3,
                 confirm_timeout_s: float = 50.0, ceiling_m: float = 1000.0, yield_s: float = 10.0):
        self.ov = overview
        # A station on a lock of its own that nobody has confirmed for this long is taken
        # for a track two other stations fix: a third station lets the back end catch a
        # wrong lock there, while a lock nobody else is free to check is worth less.
        self.yield_s = yield_s
        # A track this far above the deployment's origin is taken for cloud texture that
        # several stations locked onto (a cloud lump triangulates as well as a drone, at
        # the cloud base and the wind's speed): its stations are released.
        self.ceiling_m = ceiling_m
        # A target only its finder sees this long after the others were cued along its
        # bearing is taken for a false lock (cloud texture, a skyline feature) and released.
        self.confirm_timeout_s = confirm_timeout_s
        self._alone_since: dict[str, float] = {}
        self._manual: set[str] = set()
        self.auto_cue = auto_cue
        self.cooldown_s = cooldown_s
        self.ray_range_m = ray_range_m
        self.max_cued = max_cued
        self._ids = itertools.count(1)
        self._map: dict[tuple[str, int], str] = {}  # (station, local track id) -> target
        self._latest: dict[str, dict[str, object]] = {}  # target -> station -> last observation
        self._alias: dict[str, str] = {}  # a target merged into another -> that one
        self._meeting: dict[tuple[str, str], float] = {}  # two lone targets whose rays meet -> since
        self._appearance: dict[str, bytes] = {}
        self._asked: dict[int, tuple[str, str]] = {}  # reply id -> (station, target) awaiting appearance
        self._cued: dict[tuple[str, str], float] = {}  # (station, target) -> time of the last cue
        self._refreshed: dict[tuple[str, str], float] = {}
        self._fixed_at: dict[str, tuple] = {}  # target -> (t, position, velocity, covariance) of its last fix
        self.handoffs: list[dict] = []
        self._lock = threading.RLock()  # adopt() comes from the console's threads, step() from the link thread

    def new_target_id(self) -> str:
        return f"A{next(self._ids)}"

    def adopt(self, station: str, track_id: int, target: str, appearance: bytes | None, manual: bool = False) -> None:
        with self._lock:
            self._adopt(station, track_id, target, appearance, manual)

    def _adopt(self, station: str, track_id: int, target: str, appearance: bytes | None, manual: bool) -> None:
        self._map[(station, track_id)] = target
        if appearance:
            self._appearance[target] = bytes(appearance)
        if manual:  # an operator's choice is cued at once, whatever the cooldowns say
            self._manual.add(target)
            for key in [k for k in self._cued if k[1] == target]:
                del self._cued[key]

    def resolve(self, target: str) -> str:
        """The id a target goes by now: itself, or the one it was merged into (two
        stations' rays on one object, e.g. an operator's second selection of a drone
        another station holds under the first)."""
        with self._lock:
            return self._alias.get(target, target)

    def latest(self, target: str) -> dict:
        """Station -> its newest observation of the target."""
        with self._lock:
            return dict(self._latest.get(target, {}))

    def target_for(self, station: str, obs) -> str:
        """The global target an observation belongs to (a new id for a new local track)."""
        with self._lock:
            return self._target_for(station, obs)

    def _target_for(self, station: str, obs) -> str:
        key = (station, int(obs.track_id))
        target = obs.target or self._map.get(key)
        target = self._alias.get(target, target)
        if target is None:
            target = self._refound(station, obs)
            if target is not None:
                self.ov.log("info", station, f"local track {obs.track_id} taken for {target}, re-found where "
                                             f"it was lost")
        if target is None:
            target = self.new_target_id()
            self.ov.log("info", station, f"new target {target} (local track {obs.track_id})")
            self.ov.event("discovered", station=station, target=target, az=obs.az, el=obs.el)
            self._ask_appearance(station, target)
        self._map[key] = target
        self._latest.setdefault(target, {})[station] = obs
        return target

    def _refound(self, station: str, obs) -> str | None:
        """The target this station lost within REFIND_S whose last bearing is within
        REFIND_RAD of this new local track's, nearest first; None when there is none."""
        here = np.asarray(geodesy.aer_to_enu(obs.az, obs.el, 1.0), float)
        best = None
        for target, per_station in self._latest.items():
            last = per_station.get(station)
            if last is None or int(last.track_id) == int(obs.track_id) or not 0.0 < obs.t - last.t <= REFIND_S:
                continue
            then = np.asarray(geodesy.aer_to_enu(last.az, last.el, 1.0), float)
            angle = math.acos(max(-1.0, min(1.0, float(here @ then))))
            if angle <= REFIND_RAD and (best is None or angle < best[0]):
                best = (angle, target)
        return None if best is None else best[1]

    def _ask_appearance(self, station: str, target: str) -> None:
        client = self.ov._clients.get(station)
        if client is None:
            return
        try:
            cid = client.send_command("appearance")
            self._asked[cid] = (station, target)
        except Exception as exc:  # the cue simply goes without an appearance
            _log.debug("appearance request to %s failed: %s", station, exc)

    def on_reply(self, station: str, reply) -> None:
        asked = self._asked.pop(reply.id, None)
        if asked is not None and reply.ok and reply.result.get("appearance"):
            self._appearance[asked[1]] = bytes(reply.result["appearance"])

    def step(self, now: float) -> None:
        if not self.auto_cue:
            return
        with self._lock:
            self._step(now)

    def _step(self, now: float) -> None:
        views = self.ov._views
        tracks = {t.id: t for t in self.ov._tracks}
        self._merge_met(views, now)
        for target, per_station in list(self._latest.items()):
            seeing = {s for s, o in per_station.items() if self.ov.clock() - o.t < RECENT_S}
            if not seeing:
                self._alone_since.pop(target, None)
                continue
            if self._unconfirmed(target, seeing, tracks, now) or self._above_ceiling(target, seeing, tracks):
                continue
            track = self._track_for(target, tracks)
            fix = self._fix(target, track, now)  # also notes when two stations last fixed it
            # stations searching for this target get the newest geometry about once a second
            refresh = [sid for sid, v in views.items()
                       if sid not in seeing and v.link == "up" and v.status is not None and v.status.mode == "cue"
                       and (sid, target) in self._cued and now - self._refreshed.get((sid, target), -1e9) >= 1.0]
            candidates = [sid for sid, v in views.items()
                          if sid not in seeing and v.link == "up" and v.status is not None
                          and (v.status.mode == "scan" or (len(seeing) == 2 and v.status.mode == "track"
                                                           and self._yielding(sid, now)))
                          and now - self._cued.get((sid, target), -1e9) > self.cooldown_s]
            if not candidates and not refresh:
                continue
            for sid in refresh:
                self._refreshed[(sid, target)] = now
                self.ov.send(sid, "cue", target=target, **self._cue_geometry(fix, per_station, seeing))
            if not candidates:
                continue
            if fix is not None:
                pos, vel, cov = fix
                ranked = rank_stations(pos, vel, {sid: (v.geometry, v.camera) for sid, v in views.items()},
                                       seeing=seeing, covariance=cov)
                chosen = [r.station for r in ranked if r.score > 0 and r.station in candidates][: self.max_cued]
                for sid in chosen:
                    self._cue(sid, target, now, position=pos.tolist(), velocity=vel.tolist(), why="track")
            else:
                src = min(seeing)
                obs = per_station[src]
                origin = views[src].position_enu
                d = np.asarray(geodesy.aer_to_enu(obs.az, obs.el, 1.0), float)
                for sid in candidates[: self.max_cued]:
                    self._cue(sid, target, now, ray={"origin": origin.tolist(), "direction": d.tolist(),
                                                     "range_min": self.ray_range_m[0],
                                                     "range_max": self.ray_range_m[1]}, why=f"bearing of {src}")

    def _merge_met(self, views: dict, now: float) -> None:
        """Merge two targets, each seen by one station alone, whose stations' rays have met
        for MEET_S: the operator's one (else the older) keeps its id, the other's local
        track is mapped to it, and stations still searching for the other go back to
        scanning (the merged target's fix cues them again)."""
        clock = self.ov.clock()
        lone = {}
        for target, per in self._latest.items():
            seeing = [s for s, o in per.items() if clock - o.t < RECENT_S]
            if len(seeing) == 1 and seeing[0] in views:
                lone[target] = (seeing[0], per[seeing[0]])
        met = set()
        for a, b in itertools.combinations(sorted(lone), 2):
            (sa, oa), (sb, ob) = lone[a], lone[b]
            if sa == sb:
                continue
            da = np.asarray(geodesy.aer_to_enu(oa.az, oa.el, 1.0), float)
            db = np.asarray(geodesy.aer_to_enu(ob.az, ob.el, 1.0), float)
            if rays_meet(views[sa].position_enu, da, oa.sigma_rad, views[sb].position_enu, db, ob.sigma_rad,
                         self.ray_range_m[0], self.ray_range_m[1], slack_m=MEET_SPEED_MPS * abs(oa.t - ob.t)):
                met.add((a, b))
        self._meeting = {k: self._meeting.get(k, now) for k in met}
        for (a, b), since in list(self._meeting.items()):
            if now - since < MEET_S or a not in self._latest or b not in self._latest:
                continue
            if (a in self._manual) != (b in self._manual):
                keep, gone = (a, b) if a in self._manual else (b, a)
            else:  # the older id (A2 before A10)
                keep, gone = sorted((a, b), key=lambda t: (len(t), t))
            self._merge(keep, gone)

    def _merge(self, keep: str, gone: str) -> None:
        stations = sorted(self._latest.get(gone, {}))
        self._alias[gone] = keep
        for k, v in list(self._alias.items()):
            if v == gone:
                self._alias[k] = keep
        for key, target in list(self._map.items()):
            if target == gone:
                self._map[key] = keep
        self._latest.setdefault(keep, {}).update(self._latest.pop(gone, {}))
        if gone in self._appearance and keep not in self._appearance:
            self._appearance[keep] = self._appearance[gone]
        self._alone_since.pop(gone, None)
        self._alone_since.pop(keep, None)
        self._fixed_at.pop(gone, None)
        for sid, target in [k for k in self._cued if k[1] == gone]:
            del self._cued[(sid, target)]
            self._refreshed.pop((sid, target), None)
            status = getattr(self.ov._views.get(sid), "status", None)
            if getattr(status, "mode", None) == "cue" and sid not in stations:
                self.ov.send(sid, "mode", mode="scan")
        self._meeting = {k: v for k, v in self._meeting.items() if gone not in k}
        self.ov.log("info", "overview", f"target {gone} ({', '.join(stations)}) is {keep}: their bearings meet")
        self.ov.event("merged", target=keep, merged=gone, stations=stations)

    def _yielding(self, sid: str, now: float) -> bool:
        """True when everything the station sees is a lock of its own alone, not the
        operator's, that no other station has confirmed for ``yield_s``."""
        clock = self.ov.clock()
        mine = [t for t, per in self._latest.items() if sid in per and clock - per[sid].t < RECENT_S]
        for t in mine:
            seeing = {s for s, o in self._latest[t].items() if clock - o.t < RECENT_S}
            since = self._alone_since.get(t)
            if seeing != {sid} or t in self._manual or since is None or now - since < self.yield_s:
                return False
        return bool(mine)

    def _above_ceiling(self, target: str, seeing: set, tracks: dict) -> bool:
        track = self._track_for(target, tracks)
        if track is None or len(track.stations) < 2 or track.position_enu[2] <= self.ceiling_m \
                or target in self._manual:
            return False
        self._release(target, seeing, "above_ceiling", f"{track.position_enu[2]:.0f} m up, above the "
                      f"{self.ceiling_m:.0f} m ceiling: taken for cloud texture and released")
        return True

    def _unconfirmed(self, target: str, seeing: set, tracks: dict, now: float) -> bool:
        """Release a lone station's target that no cued station has found in time."""
        track = self._track_for(target, tracks)
        if len(seeing) >= 2 or (track is not None and len(track.stations) >= 2) or target in self._manual:
            self._alone_since.pop(target, None)
            return False
        since = self._alone_since.setdefault(target, now)
        cued = [k for k in self._cued if k[1] == target]
        if now - since < self.confirm_timeout_s or not cued:
            return False
        del self._alone_since[target]
        for sid, _ in cued:  # the searches for it end too
            status = getattr(self.ov._views.get(sid), "status", None)
            if sid not in seeing and getattr(status, "mode", None) == "cue":
                self.ov.send(sid, "mode", mode="scan")
        self._release(target, seeing, "unconfirmed", f"seen alone for {now - since:.0f} s, no cued station "
                      "found it: taken for a false lock and released")
        return True

    def _release(self, target: str, seeing: set, kind: str, why: str) -> None:
        """Send the stations holding a target taken for a false lock back to scanning, away from it."""
        for sid in sorted(seeing):
            self.ov.send(sid, "mode", mode="scan", reject=True)
            self.ov.log("warning", sid, f"target {target}: {why}")
            self.ov.event(kind, station=sid, target=target)
        del self._latest[target]

    def _fix(self, target: str, track, now: float):
        """(position, velocity, covariance) to cue by, or None: the target's track when two
        or more stations updated it, and for FIX_RECENT_S after (a station that lost the
        target is cued back by it): the track as bearing-only updates keep it on the
        remaining ray, or the last fix carried on at its velocity when there is no track."""
        if track is not None and len(track.stations) >= 2:
            self._fixed_at[target] = (now, track.position_enu.copy(), track.velocity_enu.copy(),
                                      np.asarray(track.covariance, float).copy())
            return track.position_enu, track.velocity_enu, track.covariance
        last = self._fixed_at.get(target)
        if last is None or now - last[0] > FIX_RECENT_S:
            return None
        if track is not None:
            return track.position_enu, track.velocity_enu, track.covariance
        t, pos, vel, cov = last
        return pos + vel * (now - t), vel, cov

    def _cue_geometry(self, fix, per_station: dict, seeing: set) -> dict:
        """The newest geometry of a target for a cue: its fix (:meth:`_fix`) when there is
        one, else the bearing ray of a station that sees it."""
        if fix is not None:
            return {"position": np.asarray(fix[0]).tolist(), "velocity": np.asarray(fix[1]).tolist()}
        src = min(seeing)
        obs = per_station[src]
        d = np.asarray(geodesy.aer_to_enu(obs.az, obs.el, 1.0), float)
        return {"ray": {"origin": self.ov._views[src].position_enu.tolist(), "direction": d.tolist(),
                        "range_min": self.ray_range_m[0], "range_max": self.ray_range_m[1]}}

    def _track_for(self, target: str, tracks: dict):
        if target in tracks:
            return tracks[target]
        for t in tracks.values():
            if t.label == target:
                return t
        return None

    def _cue(self, station: str, target: str, now: float, why: str, **args) -> None:
        self._cued[(station, target)] = now
        app = self._appearance.get(target)
        self.ov.send(station, "cue", target=target, appearance=app, **args)
        self.ov.log("info", station, f"cued to {target} ({why})")
        event = {"station": station, "target": target, "why": why}
        self.handoffs.append({"t": now, **event})
        self.ov.event("cue", **event)
