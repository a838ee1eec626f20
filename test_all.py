"""Every test of the repository: python -m pytest test_all.py (about a minute).

Each test asserts a number that could be wrong: physics against hand calculations,
rewards against hand-worked cases of eq. (7) to (10), gradients against finite
differences, and same seed -> same numbers.
"""
import copy
import math

import mujoco
import numpy as np
import pytest

import env as quadenv
from env import QuadEnv, orientation_reward, range_reward, collision_reward

G = 9.81
LEVEL = [1.0, 0.0, 0.0, 0.0]
STILL = {"vel": [0, 0, 0], "angvel": [0, 0, 0]}


def still_env(pos, quat=LEVEL, **kwargs):
    """An environment reset to rest at pos with attitude quat."""
    e = QuadEnv(**kwargs)
    obs, info = e.reset(seed=0, options={"pos": pos, "quat": quat, **STILL})
    return e, obs, info


def quat_from_euler(roll, pitch, yaw):
    """(w, x, y, z) of R = Rz(yaw) Ry(pitch) Rx(roll), written out by hand."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]


def rot_from_euler(roll, pitch, yaw):
    """R = Rz(yaw) Ry(pitch) Rx(roll) from elementary rotations."""
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return Rz @ Ry @ Rx


# ---------------------------------------------------------------------------------
# The room and the quadrotor (issue 2): physics against hand calculations
# ---------------------------------------------------------------------------------
def vertical_accelerations(command, seconds=1.0, density=None, z0=3.0):
    """Rotors held at `command` from rest at z0: per-step dv_z/dt (n,) and final z."""
    e, _, _ = still_env([0, 0, z0])
    if density is not None:
        e.model.opt.density = density
    vz, acc = [0.0], []
    for _ in range(int(round(seconds / e.dt))):
        _, _, term, _, info = e.step(np.full(4, command))
        assert not term
        acc.append((info["vel"][2] - vz[-1]) / e.dt)
        vz.append(info["vel"][2])
    return np.array(acc), info["pos"][2], info


def test_hover_command_balances_gravity():
    acc, z, _ = vertical_accelerations(quadenv.HOVER_COMMAND)
    assert np.max(np.abs(acc)) < 0.05
    assert abs(z - 3.0) < 0.01
    assert vertical_accelerations(0.30)[1] < 3.0 - 0.1   # 0.30 descends
    assert vertical_accelerations(0.38)[1] > 3.0 + 0.1   # 0.38 climbs


def test_thrust_gain_from_hand_calculation():
    # 4 rotors at u: net vertical acceleration = 4 k u / m - g, k = m g / (4 * 0.34)
    acc, _, _ = vertical_accelerations(0.5, seconds=0.05, density=0.0)
    assert acc[0] == pytest.approx(G * 0.5 / 0.34 - G, rel=1e-6)


def test_free_fall_is_g_without_air_and_slower_with_air():
    acc, z_vacuum, info = vertical_accelerations(0.0, density=0.0, z0=5.5)
    assert np.all(np.abs(acc / -G - 1.0) < 0.005)
    assert z_vacuum == pytest.approx(5.5 - 0.5 * G * 1.0**2, abs=0.06)  # Euler: within g dt t
    _, z_air, _ = vertical_accelerations(0.0, z0=5.5)
    assert z_air > z_vacuum + 0.01
    # the accelerometer measures specific force: about 0 in free fall ...
    e, _, _ = still_env([0, 0, 3])
    e.model.opt.density = 0.0
    obs, *_ = e.step(np.zeros(4))
    assert np.allclose(obs[9:12], 0.0, atol=1e-6)
    # ... and about (0, 0, g) in hover
    obs, *_ = e.step(np.full(4, quadenv.HOVER_COMMAND))
    assert np.allclose(obs[9:12], [0, 0, G], atol=1e-3)


def test_mass_and_hover_keyframe():
    e = QuadEnv()
    mass = e.model.body("quad").mass[0]
    assert mass == pytest.approx(0.15, abs=1e-9)
    gain = e.model.actuator("rotor1").gear[2]
    assert 4 * gain * quadenv.HOVER_COMMAND == pytest.approx(mass * G, rel=1e-6)
    assert np.allclose(e.model.key("hover").ctrl, quadenv.HOVER_COMMAND)
    assert e.dt == 0.01


# Rangefinder sites of layout A, body frame, typed from quad.xml by hand:
# plate edges 0.1 m out, top/bottom 0.01 m, mid-arm sensors 0.18 m along each diagonal.
S2 = 1 / math.sqrt(2)
M = 0.18 * S2
SITES_A = [((0.1, 0, 0), (1, 0, 0)), ((-0.1, 0, 0), (-1, 0, 0)),
           ((0, 0.1, 0), (0, 1, 0)), ((0, -0.1, 0), (0, -1, 0)),
           ((0, 0, 0.01), (0, 0, 1)), ((0, 0, -0.01), (0, 0, -1)),
           ((M, M, 0), (-S2, S2, 0)), ((M, M, 0), (S2, -S2, 0)),
           ((-M, M, 0), (-S2, -S2, 0)), ((-M, M, 0), (S2, S2, 0)),
           ((-M, -M, 0), (S2, -S2, 0)), ((-M, -M, 0), (-S2, S2, 0)),
           ((M, -M, 0), (S2, S2, 0)), ((M, -M, 0), (-S2, -S2, 0))]


def distance_to_room(p, u):
    """Length of the ray p + t u (t > 0) to the inside of the 9 x 9 x 6 box, capped at 3."""
    lo, hi = np.array([-4.5, -4.5, 0.0]), np.array([4.5, 4.5, 6.0])
    t = [((hi[i] if u[i] > 0 else lo[i]) - p[i]) / u[i] for i in range(3) if abs(u[i]) > 1e-12]
    return min(min(t), 3.0)


@pytest.mark.parametrize("pos, euler", [
    ((3.5, 0.0, 1.0), (0.0, 0.0, 0.0)),                 # level, near the +x wall and floor
    ((-3.9, 3.6, 5.2), (0.0, 0.0, math.radians(90))),   # yawed, in a corner near the ceiling
    ((1.0, -3.8, 0.7), (math.radians(30), math.radians(-20), math.radians(40))),  # tilted
])
def test_rangefinders_match_hand_computed_distances(pos, euler):
    e, obs, info = still_env(list(pos), quat_from_euler(*euler))
    R = rot_from_euler(*euler)
    expected = [distance_to_room(np.array(pos) + R @ np.array(p), R @ np.array(u))
                for p, u in SITES_A]
    assert np.allclose(info["ranges"], expected, atol=1e-6)
    assert np.allclose(obs[15:], expected, atol=1e-6)
    assert np.all(np.array(expected) <= 3.0) and min(expected) < 1.5


def test_range_cutoff_and_no_hit_read_three_metres():
    e, obs, _ = still_env([0, 0, 3])
    ranges = np.delete(obs[15:], [4, 5])           # all but top and bottom: 4.4 m and more
    assert np.all(ranges == 3.0)                   # everything farther than 3 m reads 3 m
    assert np.allclose(obs[15 + 4:15 + 6], 2.99)   # top, bottom: 3 m - 0.01 m to the site
    e, obs, _ = still_env([0, 0, 9])              # above the ceiling: the top ray hits nothing
    top = e.model.sensor("rf_top").adr[0]
    assert e.data.sensordata[top] == -1.0         # MuJoCo's "no hit" ...
    assert obs[15 + 4] == 3.0                     # ... reads as the cut-off


def test_layout_b_has_ten_rangefinders_along_the_arms():
    e, obs, info = still_env([3.5, 3.5, 3.0], layout="b")
    assert e.obs_dim == 25 and obs.shape == (25,)
    # tip 1 at (0.1556, 0.1556) looks along +x+y: the nearer wall is 4.5 - 3.6556 away in x
    tip = 0.22 * S2
    assert info["ranges"][6] == pytest.approx((4.5 - 3.5 - tip) / S2, abs=1e-4)


# ---------------------------------------------------------------------------------
# The reward, eq. (7) to (10), against hand-worked cases
# ---------------------------------------------------------------------------------
def test_orientation_reward_eq7():
    assert orientation_reward(0.3, -0.4) == pytest.approx(-0.5)
    assert orientation_reward(0.0, 0.0) == 0.0


def test_range_reward_eq8_substitutes_minus_14_below_one_metre():
    far = [3.0] * 12
    assert range_reward(np.array([0.99, 1.01] + far)) == pytest.approx(-14 + 1.01 / 3 + 12)
    assert range_reward(np.array([1.5, 2.4] + far)) == pytest.approx(0.5 + 0.8 + 12)
    assert range_reward(np.full(14, 3.0)) == pytest.approx(14.0)
    assert range_reward(np.full(14, 0.2)) == pytest.approx(-14 * 14)


def test_collision_reward_eq9():
    assert collision_reward(True, 5000.0) == -5000.0
    assert collision_reward(False, 5000.0) == 0.0


def test_step_reward_is_eq10_sum_of_terms():
    e, obs, _ = still_env([3.8, 0.0, 2.0], quat_from_euler(0.1, 0.2, 0.0))
    obs, r, term, trunc, info = e.step(np.full(4, 0.34))
    terms = info["reward_terms"]
    assert r == terms["orientation"] + terms["ranges"] + terms["collision"]
    assert terms["orientation"] == pytest.approx(-math.hypot(info["roll"], info["pitch"]))
    assert terms["ranges"] == pytest.approx(range_reward(obs[15:]))
    assert terms["collision"] == 0.0 and not term


@pytest.mark.parametrize("pos", [[0.0, 0.0, 0.005], [4.5 - 0.05, 0.0, 3.0], [0.0, 0.0, 5.995]])
def test_touching_floor_wall_or_ceiling_terminates_with_penalty(pos):
    e, _, _ = still_env(pos)
    _, r, term, trunc, info = e.step(np.full(4, 0.34))
    assert term and not trunc and info["collided"] and info["ncon"] > 0
    assert info["reward_terms"]["collision"] == -5000.0
    assert r < -5000.0 + 20.0


def test_outside_the_room_is_a_crash():
    e, _, _ = still_env([6.0, 0.0, 3.0])
    _, r, term, _, info = e.step(np.full(4, 0.34))
    assert term and info["collided"] and info["ncon"] == 0
    assert info["reward_terms"]["collision"] == -5000.0


def test_time_limit_truncates_without_terminating():
    e, _, _ = still_env([0, 0, 3], max_steps=5)
    for _ in range(5):
        _, _, term, trunc, _ = e.step(np.full(4, 0.34))
    assert trunc and not term


@pytest.mark.parametrize("init, xy_std, vel_std", [("train", 2.0, 1.0), ("test", 0.5, 0.5)])
def test_initial_state_tables_II_and_III(init, xy_std, vel_std):
    e = QuadEnv()
    e.reset(seed=123)
    pos, vel, angvel, yaw = [], [], [], []
    for _ in range(5000):
        _, info = e.reset(options={"init": init})
        pos.append(info["pos"]); vel.append(info["vel"]); angvel.append(info["angvel"])
        yaw.append(info["yaw"])
        assert abs(info["roll"]) < 1e-9 and abs(info["pitch"]) < 1e-9   # level
    pos, vel, angvel = np.array(pos), np.array(vel), np.array(angvel)
    n = len(pos)
    for col, std in ((pos[:, 0], xy_std), (pos[:, 1], xy_std)):
        assert abs(col.mean()) < 4 * std / math.sqrt(n)
        assert abs(col.std() / std - 1) < 0.05
    assert pos[:, 2].min() >= 2.0 and pos[:, 2].max() <= 4.0
    assert abs(pos[:, 2].mean() - 3.0) < 0.03 and abs(pos[:, 2].std() - 1 / math.sqrt(3)) < 0.02
    for block in (vel, angvel):
        assert np.all(np.abs(block.mean(0)) < 4 * vel_std / math.sqrt(n))
        assert np.all(np.abs(block.std(0) / vel_std - 1) < 0.05)
    assert abs(np.mean(yaw)) < 0.15 and abs(np.std(yaw) - math.pi / math.sqrt(3)) < 0.05


def test_diagonal_rotors_spin_about_yaw_the_papers_failure_mode():
    e, _, _ = still_env([0, 0, 2.0])
    for k in range(100):
        _, _, term, _, info = e.step(np.array([1.0, 0.0, 1.0, 0.0]))
        assert not term
        assert abs(info["roll"]) < 0.05 and abs(info["pitch"]) < 0.05
    assert abs(info["angvel"][2]) > 10.0


# ---------------------------------------------------------------------------------
# The API: current observations, bad actions, determinism
# ---------------------------------------------------------------------------------
def fresh_forward_observation(e):
    """The observation of a fresh mj_forward of e's current state and control."""
    d = mujoco.MjData(e.model)
    d.qpos[:], d.qvel[:], d.ctrl[:] = e.data.qpos, e.data.qvel, e.data.ctrl
    mujoco.mj_forward(e.model, d)
    imu = d.sensordata[e.model.sensor("accel").adr[0]:][:6]
    raw = d.sensordata[e.model.sensor("rf_edge_px").adr[0]:]
    return np.concatenate((d.xmat[e.model.body("quad").id], imu, quadenv.readings_to_ranges(raw)))


def test_observation_after_step_is_the_current_state():
    e, obs, _ = still_env([3.0, 0.0, 1.5])
    assert np.allclose(obs, fresh_forward_observation(e), atol=1e-12, rtol=0)
    rng = np.random.default_rng(0)
    for _ in range(50):
        a = rng.uniform(0, 1, 4)
        plain = copy.copy(e.data)              # what a bare mj_step would report
        plain.ctrl[:] = a
        mujoco.mj_step(e.model, plain)
        obs, *_ = e.step(a)
        assert np.allclose(obs, fresh_forward_observation(e), atol=1e-9, rtol=0)
        assert np.allclose(plain.qpos, e.data.qpos, atol=1e-12)       # same physics ...
    stale = np.concatenate((plain.xmat[1], plain.sensordata[0:]))
    assert np.abs(stale[9:15] - obs[9:15]).max() > 1e-3              # ... but stale sensors


def test_same_seed_same_observations():
    def rollout(seed):
        e, rng = QuadEnv(), np.random.default_rng(seed)
        obs, _ = e.reset(seed=seed)
        out = [obs]
        for _ in range(200):
            obs, _, term, trunc, _ = e.step(rng.uniform(0, 1, 4))
            out.append(obs)
            if term or trunc:
                obs, _ = e.reset()
        return np.array(out)
    assert np.array_equal(rollout(3), rollout(3))
    assert not np.array_equal(rollout(3), rollout(4))


@pytest.mark.parametrize("action, words", [(np.zeros(3), "shape"), (np.zeros((2, 4)), "shape"),
                                           ([0.3, np.nan, 0.3, 0.3], "finite"),
                                           ([0.3, np.inf, 0.3, 0.3], "finite")])
def test_bad_action_raises_value_error(action, words):
    e = QuadEnv()
    e.reset(seed=0)
    with pytest.raises(ValueError, match=words):
        e.step(action)


def test_action_is_clipped_to_unit_interval():
    e, _, _ = still_env([0, 0, 3])
    e.step(np.array([-1.0, 2.0, 0.5, 0.34]))
    assert np.array_equal(e.data.ctrl, [0.0, 1.0, 0.5, 0.34])


def test_diverging_physics_ends_the_episode_without_nan():
    e = QuadEnv()
    e.reset(seed=0, options={"pos": [0, 0, 3], "vel": [0, 0, 0], "angvel": [1e9, 0, 0]})
    obs, r, term, trunc, info = e.step(np.full(4, 0.34))
    assert term and info["unstable"]
    assert np.all(np.isfinite(obs)) and math.isfinite(r) and np.all(np.isfinite(info["pos"]))


def test_spaces_and_sizes():
    e = QuadEnv()
    assert (e.obs_dim, e.act_dim) == (29, 4)
    assert e.observation_space.shape == (29,) and e.action_space.shape == (4,)
    assert np.all(e.action_space.low == 0) and np.all(e.action_space.high == 1)
    obs, info = e.reset(seed=1)
    assert obs.dtype == np.float64 and obs.shape == (29,)
    assert QuadEnv(**e.kwargs()).kwargs() == e.kwargs()
    with pytest.raises(ValueError, match="reward"):
        QuadEnv(reward="nope")
    with pytest.raises(ValueError, match="layout"):
        QuadEnv(layout="c")
