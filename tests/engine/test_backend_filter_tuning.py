"""The back end's track filter tuning on what it tracks: a multirotor turning at 0.36 g
seen at 8 frames/s by three stations, then by one. The reported covariance stays honest
while it turns, triangulated and coasting on one station's bearings alike. (With the
engine's default white acceleration of 1 m²/s³ the same runs give NEES means of 4.7
triangulated and 11 coasting: overconfident.)"""
import math

import numpy as np
from scipy.stats import chi2

from fusion_truth import bearings_of, equilateral, frame_times
from ols_app.engine.fusion import Fuser, FusionConfig
from ols_app.engine.tracking import nees
from ols_app.overview.backend import BACKEND_Q
from ols_app.sim.trajectory import Manoeuvre
from test_fusion import run_fuser


def test_a_turning_drone_stays_within_the_back_ends_covariance_triangulated_and_coasting():
    fixed, coasting = [], []
    for run in range(10):
        rng = np.random.default_rng(500 + run)
        stations = equilateral(1000.0, 3)
        traj = Manoeuvre([-400, -200, 200], rng.uniform(0, 2 * math.pi), 12.0, 1.0, math.radians(270),
                         turn_g=0.36, altitude_change=10.0)
        # all three stations for 3 s, then A alone
        times = {s: frame_times(6.0 if s == "A" else 3.0, 8.0, phase=rng.uniform()) for s in stations}
        bs = bearings_of(stations, {"X": traj}, times, 0.4e-3, rng)
        fuser = Fuser(stations, FusionConfig(q=BACKEND_Q, max_extrapolation=0.2))
        for t, est in run_fuser(fuser, bs, np.arange(0.1, 5.9, 1 / 8)):
            assert len(est) == 1
            e = est[0]
            value = nees(e.position - traj.position(t), e.position_covariance)
            if 1.5 < t < 2.9:
                fixed.append(value)
            elif t > 3.3:
                assert set(e.stations) <= {"A"}  # (an epoch without a new bearing: none)
                coasting.append(value)
    for values in (np.array(fixed), np.array(coasting)):
        assert np.mean(values < chi2.ppf(0.999, 3)) > 0.97
        assert np.mean(values) < 4.0  # 3 if honest; errors along a track are correlated
