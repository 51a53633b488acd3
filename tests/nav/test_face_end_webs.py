"""The face-end fix of each pass of a shift: the configured ends are the first pass's, and the
arrival that ends pass p is p webs on (the scenario's convention, sim.scenarios.Trajectory)."""

import math

import numpy as np

from firmware_py.nav import aided, earth
from firmware_py.recording import FaceEnd
from firmware_py.sim import aided as sim_aided
from firmware_py.sim import errors as sim_errors

WEB = np.array([0.0, 0.8, 0.0])
ENDS = (FaceEnd("maingate", 0.0, (0.0, 0.0, 0.0), 0.0), FaceEnd("tailgate", 300.0,
                                                                (-300.0, 0.0, 0.0), 0.0))


def _navigator() -> aided.Navigator:
    lat = math.radians(35.0)
    w = earth.OMEGA_IE_RPS
    # Level, heading north: body axes are E, N, U.
    g = np.tile([0.0, w * math.cos(lat), w * math.sin(lat)], (200, 1))
    f = np.tile([0.0, 0.0, earth.gravity(lat, 0.0)], (200, 1))
    model = sim_errors.get_preset("adis16448")
    params = sim_aided.filter_params(model, 4, 100.0)
    start = aided.align_start(g, f, 100.0, 2.0, 35.0, 110.0, 0.0, 0.0, 0.1, params,
                              sim_aided.turn_on_accel_sd(model, 4), 0.01)
    cfg = aided.AidingConfig(kinds=frozenset({"zupt", "odometer", "fixes"}), face_ends=ENDS,
                             web_enu_m=tuple(WEB))
    return aided.Navigator([start.state], start.cov[None], params, cfg, 100.0,
                           start.gyro_bias[None], start.accel_bias[None],
                           odometer_m=np.zeros(1))


def test_each_arrival_is_fixed_at_its_pass_s_webs():
    nav = _navigator()
    # (chainage, true position) of the start stand and the arrivals that end passes 0, 1, 2.
    visits = [(0.0, ENDS[0].enu_m), (300.0, ENDS[1].enu_m), (0.0, np.add(ENDS[0].enu_m, WEB)),
              (300.0, np.add(ENDS[1].enu_m, 2 * WEB))]
    for chain, where in visits:
        nav.chainage_m[:] = chain
        nav.d[:] = where  # the solution stands exactly where the machine is
        nav._fixed[:] = False
        nav._stand_epochs[:] = 100
        assert nav._face_end_fix(np.array([True]))[0]
        # Innovation = predicted − surveyed: zero only if the fix is this pass's end.
        assert np.abs(nav.fix_innovation_m[0]).max() < 1e-9, (chain, nav.fix_innovation_m[0])
