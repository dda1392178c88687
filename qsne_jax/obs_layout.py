"""The observation layout, in one place: what the env emits and every reader slices.

One observation is (OBS_SIZE,) = (725,) float32:
  SCAN  [0:720]    LiDAR ranges in m, ray i at 2 pi i / 720 rad counter-clockwise from the
                   robot's forward axis (sim/lidar.py); in [0, range_max_m], or the null
                   sentinel -1 m (sim/degrade.py NULL_RANGE_M) for a dropped ray
  ODOM  [720:725]  odometry d_t, channels ``odometry_channels(odom_frame)``:
                   "body"  [dx_body_m, dy_body_m, dphi_rad, v_mps, w_radps], the goal (or the
                           waypoint, env.goal_input) in the robot frame and its bearing
                   "world" [x_m, y_m, yaw_rad, v_mps, w_radps]
  VEL   [723:725]  the last two odometry channels in both frames: the body speeds achieved over
                   the control period that ended at this observation (wheel odometry)
The observation the network reads (``policy.ActOut.obs_net``, what the rollout stores) is this
layout with its scan fused, and with ``agent.clearance_input`` the sensor-only arc clearances of
the shield's command grid appended after ODOM (``extra``).
Shapes below: any leading axes (..., OBS_SIZE).
"""

from __future__ import annotations

NUM_RAYS = 720
ODOM_SIZE = 5
OBS_SIZE = NUM_RAYS + ODOM_SIZE
SCAN = slice(0, NUM_RAYS)
ODOM = slice(NUM_RAYS, OBS_SIZE)
GOAL = slice(NUM_RAYS, NUM_RAYS + 3)  # body frame: dx, dy, dphi
VEL = slice(OBS_SIZE - 2, OBS_SIZE)

_CHANNELS = {
    "body": ("dx_body_m", "dy_body_m", "dphi_rad", "v_mps", "w_radps"),
    "world": ("x_m", "y_m", "yaw_rad", "v_mps", "w_radps"),
}


def odometry_channels(odom_frame: str) -> tuple[str, ...]:
    """Names of the ODOM_SIZE odometry numbers for ``env.odom_frame``."""
    return _CHANNELS[odom_frame]


def scan(obs):
    """(..., OBS_SIZE) -> (..., NUM_RAYS) ranges (null < 0)."""
    return obs[..., SCAN]


def odometry(obs):
    """(..., OBS_SIZE) -> (..., ODOM_SIZE)."""
    return obs[..., ODOM]


def velocity(obs):
    """(..., OBS_SIZE) -> (..., 2) achieved (v_mps, w_radps)."""
    return obs[..., VEL]


def extra(obs_net):
    """(..., OBS_SIZE + E) network observation -> (..., E) what follows ODOM (E = 0: none)."""
    return obs_net[..., OBS_SIZE:]
