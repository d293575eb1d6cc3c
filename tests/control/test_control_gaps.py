"""Ticks without a usable frame (stale timestamps, invalid frames): the estimators predict
through a short gap and the law resumes bumplessly; after a long gap they restart from the
next frame."""

import math

import numpy as np

from exohil.control import ControllerParams, build_controller
from exohil.dynamics import SEAParams
from exohil.studies.control.testbed import TwoLinkLeg
from tests._helpers import WalkingFrames


def _run(gap, *, predict=True, kind="stale", n_ticks=1000):
    dyn = TwoLinkLeg(legs=2)
    n = dyn.n
    sea = SEAParams()
    params = ControllerParams().replace(motor_damping=sea.damping_nms_per_rad,
                                        predict_through_gaps=predict)
    ctl = build_controller("transparent", dyn, sea, params=params)
    w = WalkingFrames(n_ticks, n, sea.K)
    t, q, frame = w.t, w.q, w.frame
    ctl.reset(w.fill(0))
    u = np.zeros(n)
    U = np.zeros((n_ticks, n))
    QH = np.zeros((n_ticks, n))
    k0 = 600
    for k in range(1, n_ticks):
        w.fill(k)
        if k0 <= k < k0 + gap:
            if kind == "stale":
                frame.t_s = t[k0 - 1]
            else:
                frame.q[1] = math.nan
        U[k] = ctl.step(frame, 1e-3, u)
        QH[k] = ctl.q_hat
        assert np.all(np.isfinite(u))
    d = np.abs(np.diff(U, axis=0)).max(axis=1)
    return ctl, q, QH, d[300:k0 - 1].max(), d[k0 + gap - 1:k0 + gap + 40].max()


def test_short_stale_gap_resumes_without_a_jump():
    ctl, _, _, normal, after = _run(8)
    assert ctl.fault == 0                       # 8 ms is below the 10 ms stale timeout
    assert after <= 2.0 * normal, (after, normal)
    # without the prediction the first fresh frame carries the whole gap
    _, _, _, normal0, after0 = _run(8, predict=False)
    assert after0 > 10.0 * normal0, (after0, normal0)


def test_invalid_frames_then_a_long_gap_restart_the_estimators():
    ctl, q, q_hat, _, _ = _run(40, kind="invalid")
    assert ctl.fault != 0                       # latched: transparent fallback
    # 40 ms > the prediction bound (10 ms): at the first fresh frame the estimators restart
    # from it (a 40 ms extrapolation would be off by the gap's motion)
    k = 640
    np.testing.assert_allclose(q_hat[k], q[k], atol=1e-3)
    assert np.max(np.abs(q[k] - q[600])) > 0.01      # the joints did move in the gap


def test_the_reset_frame_is_not_a_gap():
    """The first step repeats the frame of reset() (a 'stale' tick): nothing to predict
    from yet, so the run equals one without gap prediction, tick for tick."""
    dyn = TwoLinkLeg(legs=2)
    sea = SEAParams()
    U = []
    for predict in (True, False):
        params = ControllerParams().replace(motor_damping=sea.damping_nms_per_rad,
                                            predict_through_gaps=predict)
        ctl = build_controller("transparent", dyn, sea, params=params)
        w = WalkingFrames(300, dyn.n, sea.K)
        ctl.reset(w.fill(0))
        u = np.zeros(dyn.n)
        U.append(np.array([ctl.step(w.fill(k), 1e-3, u).copy() for k in range(300)]))
    np.testing.assert_array_equal(U[0], U[1])
