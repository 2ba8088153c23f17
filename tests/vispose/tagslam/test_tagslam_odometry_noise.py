"""The odometry's relative pose factors carry TagSLAM's noise (``OdometryProcessor``): on hand-made
message pairs, the sigmas its ``makeAdaptiveNoise`` gives (the deviation from the previous
link's constant velocity and angular velocity, clamped to ``[min, max] * dt^2``), ``dt`` being the
interval between the two frames' stamps (TagSLAM's ``t``, the frame's first tag message: with
approximate sync not the odometry messages' own stamps); fixed noise where both are given; a
second message at a stamp already linked is dropped (TagSLAM drops a frame whose stamp is not
newer)."""

from __future__ import annotations

import numpy as np
import pytest

from vispose.tagslam.odometry import OdometryLinks, odometry_links
from vispose.tagslam.tagslam_config import OdomSpec
from vispose.transforms import invert_T, make_T, rotvec_to_matrix

MS = 1_000_000
TOPIC = "/rig/odom"
BODY_T_ODOM = make_T(rotvec_to_matrix([0.3, -0.2, 1.1]), [0.05, -0.02, 0.01])
ADAPTIVE = OdomSpec(TOPIC, np.eye(4), (1.0, 10.0), (1.0, 10.0))


def _odom_T_body(x: float, yaw: float) -> np.ndarray:
    """The odometry frame's pose: ``x`` metres along x, turned ``yaw`` about z."""
    return make_T(rotvec_to_matrix([0.0, 0.0, yaw]), [x, 0.0, 0.0])


def _odometry(
    spec: OdomSpec, msg_ms: list[int], poses: list[np.ndarray], stamps_ms: list[int], approx: bool
) -> OdometryLinks:
    odometry = {TOPIC: (np.array(msg_ms, dtype=np.int64) * MS, np.stack(poses))}
    stamps = np.array(stamps_ms, dtype=np.int64) * MS
    return odometry_links(odometry, spec, stamps, approx, "hand.bag")


def _links(spec: OdomSpec, msg_ms: list[int], poses: list[np.ndarray], stamps_ms: list[int], approx: bool) -> list:
    return _odometry(spec, msg_ms, poses, stamps_ms, approx).links


def test_adaptive_noise_is_tagslams_over_the_frames_interval() -> None:
    # frames at 0, 200, 400 ms; the odometry at 10, 180, 430 ms (approximate sync), 0.1 m and
    # 0.1 rad in the first interval, 0.15 m / 0.15 rad in the second. TagSLAM (dt = 0.2 s both):
    # link 1: |dx - 0| = 0.1 in [1, 10] * 0.04 -> 0.1; velocity 0.5 m/s, 0.5 rad/s;
    # link 2: |0.15 - 0.5 * 0.2| = 0.05 in [0.04, 0.4] -> 0.05 (message stamps would give dt
    # 0.25 s: |0.15 - 0.588 * 0.25| = 0.003, floored at 0.0625).
    poses = [_odom_T_body(0.0, 0.0), _odom_T_body(0.1, 0.0), _odom_T_body(0.25, 0.0)]
    rot = [_odom_T_body(0.0, 0.0), _odom_T_body(0.0, 0.1), _odom_T_body(0.0, 0.25)]
    for approx, msg in ((True, [10, 180, 430]), (False, [0, 200, 400])):
        links = _links(ADAPTIVE, msg, poses, [0, 200, 400], approx)
        assert [(a, b) for a, b, _, _ in links] == [(0, 1), (1, 2)]
        np.testing.assert_allclose(links[0][3][3:], 0.1, atol=1e-12)
        np.testing.assert_allclose(links[1][3][3:], 0.05, atol=1e-12)
        np.testing.assert_allclose(links[1][3][:3], 0.04, atol=1e-12)  # no rotation: the floor
        links = _links(ADAPTIVE, msg, rot, [0, 200, 400], approx)
        np.testing.assert_allclose([links[0][3][0], links[1][3][0]], [0.1, 0.05], atol=1e-9)
        np.testing.assert_allclose(links[1][3][3:], 0.04, atol=1e-12)


def test_a_jump_is_clamped_at_the_maximum_and_T_body_odom_applies() -> None:
    # 20 Hz: floor 5 * 0.0025 = 12.5 mm (test_11's odom_acceleration 5), ceiling 125 mm; a 0.5 m
    # jump after steady 10 mm steps is clamped at the ceiling; the motion is
    # T_body_odom odom_prev^-1 odom_curr T_body_odom^-1 and the noise is measured on it.
    spec = OdomSpec(TOPIC, BODY_T_ODOM, (5.0, 50.0), (5.0, 50.0))
    xs = [0.0, 0.01, 0.02, 0.52]
    poses = [_odom_T_body(x, 0.0) for x in xs]
    links = _links(spec, [0, 50, 100, 150], poses, [0, 50, 100, 150], False)
    for (_, _, delta, _), P0, P1 in zip(links, poses, poses[1:]):
        np.testing.assert_allclose(delta, BODY_T_ODOM @ invert_T(P0) @ P1 @ invert_T(BODY_T_ODOM), atol=1e-12)
    sig = np.array([sg for _, _, _, sg in links])
    np.testing.assert_allclose(sig[:, 3], [0.0125, 0.0125, 0.125], atol=1e-12)  # 10 mm, 0 mm, jump
    np.testing.assert_allclose(sig[:, :3], 0.0125, atol=1e-12)


def test_fixed_noise_is_used_as_given() -> None:
    spec = OdomSpec(TOPIC, np.eye(4), (1.0, 10.0), (1.0, 10.0), fixed_noise=(0.02, 0.003))
    poses = [_odom_T_body(0.0, 0.0), _odom_T_body(0.7, 0.4), _odom_T_body(0.7, 0.4)]
    links = _links(spec, [0, 200, 400], poses, [0, 200, 400], False)
    for _, _, _, sg in links:
        np.testing.assert_allclose(sg, [0.02] * 3 + [0.003] * 3)


@pytest.mark.parametrize("approx", [False, True])
def test_a_second_message_at_a_linked_stamp_is_dropped(approx: bool) -> None:
    # two messages at the middle stamp (exact: the same header stamp; approximate: both nearest
    # to it): TagSLAM keeps the first (a frame whose stamp is not newer is dropped), so the
    # second link starts from the first one's pose and its noise from the first link's velocity
    poses = [_odom_T_body(0.0, 0.0), _odom_T_body(0.1, 0.0), _odom_T_body(0.3, 0.0), _odom_T_body(0.25, 0.0)]
    msg = [0, 200, 200, 400] if not approx else [0, 200, 230, 400]
    odom = _odometry(ADAPTIVE, msg, poses, [0, 200, 400], approx)
    links = odom.links
    assert [(a, b) for a, b, _, _ in links] == [(0, 1), (1, 2)]
    np.testing.assert_allclose(links[1][2], invert_T(poses[1]) @ poses[3], atol=1e-12)
    if not approx:  # approximate sync matches one message per stamp (the nearest): the other is at none
        assert "4 at a stamp of the solve (0 at none: not used, 1 at a stamp an earlier message is at" in odom.line()
    else:
        assert "3 at a stamp of the solve (1 at none: not used), 2 relative pose factors" in odom.line()
    np.testing.assert_allclose(links[1][3][3:], 0.05, atol=1e-12)
