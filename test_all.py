"""Every test of the repository: python -m pytest test_all.py

In the paper's order: the room and its physics (III.A, IV.A), the sensors (IV.A, Fig. 3),
the reward (eq. (7) to (10)), the agent (III.B, Table I), training and evaluation, runs
that lose nothing, and past the paper. Each test asserts a number that could be wrong:
physics against hand calculations, rewards against hand-worked cases, gradients against
finite differences, and same seed -> same numbers.
"""
import ast
import copy
import csv
import ctypes
import functools
import glob
import importlib
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time

import mujoco
import numpy as np
import pytest

import ddpg_numpy as dd
import env as quadenv
import evaluate
import figures
import runs
import train
from class_kit.exercises import numerical_grad as num_grad   # centred finite differences, h = 1e-5
from controllers import pd
from real_room import residual, sensors
from real_room import train as room
from real_room import world as quadworld
from real_room.commanded import CommandedEnv
from ddpg_numpy import (ACTOR_LR, BATCH_SIZE, BUFFER_SIZE, CRITIC_LR, DDPG, FORMAT, GAMMA, HIDDEN,
                        MLP, OUT_KINDS, TAU, Adam, CheckpointError, ReplayBuffer, soft_update)
from env import QuadEnv, collision_reward, orientation_reward, range_reward

HERE = os.path.dirname(os.path.abspath(__file__))
# the programs the tests start find the float kernels pinned, and need not start again (runs.start)
os.environ.update({k: v for k, v in runs.PINNED.items() if k not in os.environ})
G = 9.81
LEVEL = [1.0, 0.0, 0.0, 0.0]
STILL = {"vel": [0, 0, 0], "angvel": [0, 0, 0]}


def make(world=None, **kwargs):
    """The environment of these env_kwargs (real_room/train.py: env_of), in a world.World or none."""
    return room.env_of(kwargs, world)


def varied(world=None, hold=0.0, **kwargs):
    """QuadEnv(**kwargs) with its sensors, in a world.World of the given ranges and hold weight
    (none: the paper's room)."""
    return room.env_of(kwargs, None if world is None else quadworld.World(world, hold))


def still_env(pos, quat=LEVEL, world=None, **kwargs):
    """An environment reset to rest at pos with attitude quat (in a world of those ranges)."""
    e = varied(world, **kwargs)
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


@pytest.fixture(autouse=True)
def no_training_plot(request, monkeypatch):
    """Drawing training.png costs about 0.2 s a run: only tests asking for real_plot draw it."""
    if "real_plot" not in request.fixturenames:
        monkeypatch.setattr(figures, "plot_training", lambda out: None)


@pytest.fixture
def real_plot():
    """Marks a test that checks training.png."""


# Children: what a test needs of other processes (a Python of its own, as the OpenGL back end is
# chosen when mujoco is imported; a C compiler) starts before the first test, so that it runs on
# the second core while this one goes through the rest. A test names what it starts in
# @pytest.mark.child.with_args(start), a module fixture in EARLY; start(folder) returns what the
# test reads (Popens among it), and finished() or compiled() waits for a child.
STARTED = []    # every child started, so that none outlives the session


@pytest.fixture(scope="session", autouse=True)
def children(request, tmp_path_factory):
    """{test or fixture name: (its folder, what its start returned, or the error it raised)}."""
    wanted = {}
    for item in request.session.items:
        wanted.update({item.name: mark.args[0] for mark in item.iter_markers("child")})
        wanted.update({name: EARLY[name] for name in item.fixturenames if name in EARLY})
    started = {}
    for name, start in wanted.items():
        folder = tmp_path_factory.mktemp(name.removeprefix("test_")[:40])
        try:
            started[name] = folder, start(folder)
        except (Exception, pytest.skip.Exception, pytest.fail.Exception) as error:
            started[name] = folder, error   # raised in the test that reads it, not in every test
    yield started
    for p in STARTED:
        if p.poll() is None:                # a test that failed early, or was skipped, leaves it running
            p.kill()
            p.communicate()


def started_for(children, name):
    """(folder, what name's start returned); its error (or skip), raised, if it raised one."""
    folder, started = children[name]
    if isinstance(started, BaseException):
        raise started
    return folder, started


@pytest.fixture
def child(request, children):
    """(folder, what this test's @pytest.mark.child started)."""
    return started_for(children, request.node.name)


def start_child(argv, env=None):
    """argv started, its output kept, at the lowest priority (nice 19), so that this process, which
    runs the tests, keeps a core of its own while the children share the other. nice is a command
    here, not os.nice in a preexec_fn: that would make Python fork this large process, ten times slower."""
    nice = ["nice", "-n", "19"] if shutil.which("nice") else []
    STARTED.append(subprocess.Popen(nice + argv, cwd=HERE, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                    text=True))
    return STARTED[-1]


def finished(p, timeout=120):
    """A started child's CompletedProcess (returncode, stdout, stderr), once it has ended."""
    stdout, stderr = p.communicate(timeout=timeout)
    return subprocess.CompletedProcess(p.args, p.returncode, stdout, stderr)


def headless(**changes):
    """os.environ with no display and no OpenGL choice, then changes."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("DISPLAY", "WAYLAND_DISPLAY", "MUJOCO_GL", "PYOPENGL_PLATFORM")}
    return dict(env, **changes)


def eq10_by_hand(roll, pitch, ranges, collided):
    """eq. (7) + (8) + (9) written out: -|(roll, pitch)|, d / 3 or -14 under 1 m, -5000."""
    return (-math.sqrt(roll ** 2 + pitch ** 2) + sum(-14.0 if d < 1.0 else d / 3.0 for d in ranges)
            - 5000.0 * collided)


# =================================================================================
# The room and the quadrotor (III.A, IV.A): physics against hand calculations
# =================================================================================
def vertical_accelerations(command, seconds=1.0, density=None, z0=3.0, world=None):
    """Rotors held at `command` from rest at z0: per-step dv_z/dt (n,) and final z."""
    e, _, _ = still_env([0, 0, z0], world=world)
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


def test_mass_and_hover_keyframe():
    e = QuadEnv()
    mass = e.model.body("quad").mass[0]
    assert mass == pytest.approx(0.15, abs=1e-9)
    gain = e.model.actuator("rotor1").gear[2]
    assert 4 * gain * quadenv.HOVER_COMMAND == pytest.approx(mass * G, rel=1e-6)
    assert np.allclose(e.model.key("hover").ctrl, quadenv.HOVER_COMMAND)
    assert e.dt == 0.01


def test_diagonal_rotors_spin_about_yaw_the_papers_failure_mode():
    e, _, _ = still_env([0, 0, 2.0])
    for k in range(100):
        _, _, term, _, info = e.step(np.array([1.0, 0.0, 1.0, 0.0]))
        assert not term
        assert abs(info["roll"]) < 0.05 and abs(info["pitch"]) < 0.05
    assert abs(info["angvel"][2]) > 10.0


def test_action_is_clipped_to_unit_interval():
    e, _, _ = still_env([0, 0, 3])
    e.step(np.array([-1.0, 2.0, 0.5, 0.34]))
    assert np.array_equal(e.data.ctrl, [0.0, 1.0, 0.5, 0.34])


@pytest.mark.parametrize("action, words", [(np.zeros(3), "shape"), (np.zeros((2, 4)), "shape"),
                                           ([0.3, np.nan, 0.3, 0.3], "finite"),
                                           ([0.3, np.inf, 0.3, 0.3], "finite")])
def test_bad_action_raises_value_error(action, words):
    e = QuadEnv()
    e.reset(seed=0)
    with pytest.raises(ValueError, match=words):
        e.step(action)


def test_diverging_physics_ends_the_episode_without_nan(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)              # MuJoCo writes its warning to MUJOCO_LOG.TXT, here
    e = QuadEnv()
    e.reset(seed=0, options={"pos": [0, 0, 3], "vel": [0, 0, 0], "angvel": [1e9, 0, 0]})
    obs, r, term, trunc, info = e.step(np.full(4, 0.34))
    assert term and info["unstable"]
    assert np.all(np.isfinite(obs)) and math.isfinite(r) and np.all(np.isfinite(info["pos"]))
    assert math.isfinite(info["paper_reward"]) and info["paper_reward"] <= -5000.0 + 14.0
    assert os.path.isfile("MUJOCO_LOG.TXT")   # MuJoCo saw the divergence too


@pytest.mark.parametrize("init, xy_std, vel_std", [("train", 2.0, 1.0), ("test", 0.5, 0.5)])
def test_initial_state_tables_II_and_III(init, xy_std, vel_std):
    table = quadenv.INIT_TRAIN if init == "train" else quadenv.INIT_TEST
    e = QuadEnv()
    for seed in range(20):          # reset starts where the sampler says, level
        _, info = e.reset(seed=seed, options={"init": init})
        drawn = quadenv.sample_initial_state(np.random.default_rng(seed), table)
        for k in ("pos", "vel", "angvel"):
            assert np.allclose(info[k], drawn[k], rtol=0, atol=1e-12), k
        assert info["yaw"] == pytest.approx(2 * math.atan2(drawn["quat"][3], drawn["quat"][0]), abs=1e-12)
        assert abs(info["roll"]) < 1e-9 and abs(info["pitch"]) < 1e-9
    rng = np.random.default_rng(123)
    states = [quadenv.sample_initial_state(rng, table) for _ in range(5000)]
    pos, vel, angvel = (np.array([s[k] for s in states]) for k in ("pos", "vel", "angvel"))
    yaw = np.array([2 * math.atan2(s["quat"][3], s["quat"][0]) for s in states])   # a level quat's heading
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


def test_time_limit_truncates_without_terminating():
    e, _, _ = still_env([0, 0, 3], max_steps=5)
    for k in range(5):
        _, _, term, trunc, _ = e.step(np.full(4, 0.34))
        assert trunc == (k == 4) and not term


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


# =================================================================================
# The sensors (IV.A, Fig. 3): rangefinders, IMU, and when they are read
# =================================================================================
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


def test_accelerometer_reads_zero_in_free_fall_and_g_in_hover():
    e, _, _ = still_env([0, 0, 3])
    e.model.opt.density = 0.0
    obs, *_ = e.step(np.zeros(4))
    assert np.allclose(obs[9:12], 0.0, atol=1e-6)        # specific force: 0 in free fall
    obs, *_ = e.step(np.full(4, quadenv.HOVER_COMMAND))
    assert np.allclose(obs[9:12], [0, 0, G], atol=1e-3)  # and (0, 0, g) in hover


def test_imu_saturates_at_its_full_scale_so_every_bound_is_finite():
    e = QuadEnv()
    assert np.all(np.isfinite(e.observation_space.low)) and np.all(np.isfinite(e.observation_space.high))
    obs, _ = e.reset(seed=0, options={"angvel": [50.0, -60.0, 1.0]})  # 50 rad/s = 2865 deg/s
    assert np.allclose(obs[12:15], [quadenv.GYRO_RANGE, -quadenv.GYRO_RANGE, 1.0])
    assert np.all(obs >= e.observation_space.low) and np.all(obs <= e.observation_space.high)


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


# =================================================================================
# The reward, eq. (7) to (10), against hand-worked cases
# =================================================================================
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


def test_step_reward_is_eq10_by_hand():
    e, obs, _ = still_env([3.8, 0.0, 2.0], quat_from_euler(0.1, 0.2, 0.0))
    obs, r, term, trunc, info = e.step(np.full(4, 0.34))
    assert not term and min(info["ranges"]) < 1.0          # one ray scores -14
    assert r == pytest.approx(eq10_by_hand(info["roll"], info["pitch"], obs[15:], False), rel=1e-12)
    assert info["reward_terms"]["ranges"] == pytest.approx(range_reward(obs[15:]))


@pytest.mark.parametrize("pos", [[0.0, 0.0, 0.005], [4.5 - 0.05, 0.0, 3.0], [0.0, 0.0, 5.995]])
def test_touching_floor_wall_or_ceiling_terminates_with_penalty(pos):
    e, _, _ = still_env(pos)
    _, r, term, trunc, info = e.step(np.full(4, 0.34))
    assert term and not trunc and info["collided"] and info["ncon"] > 0
    assert info["reward_terms"]["collision"] == -5000.0
    assert r == pytest.approx(eq10_by_hand(info["roll"], info["pitch"], info["ranges"], True))


def test_outside_the_room_is_a_crash():
    e, _, _ = still_env([6.0, 0.0, 3.0])
    _, r, term, _, info = e.step(np.full(4, 0.34))
    assert term and info["collided"] and info["ncon"] == 0
    assert info["reward_terms"]["collision"] == -5000.0


def test_paper_reward_is_eq10_summed_over_the_physics_steps_of_a_decision():
    """info["paper_reward"]: eq. (10) with the penalty 5000, on any environment."""
    start = {"pos": [3.9, 0.5, 2.5], "quat": quat_from_euler(0.05, -0.1, 0.3),
             "vel": [1.5, 0.0, 0.0], "angvel": [0.0, 0.0, 0.0]}
    paper = QuadEnv()                                     # 100 Hz: the reward itself
    slow = QuadEnv(reward="improved", action_repeat=2)    # 50 Hz, another reward
    paper.reset(seed=0, options=start)
    slow.reset(seed=0, options=start)
    command, crashed = np.array([0.36, 0.33, 0.36, 0.33]), False
    while not crashed:
        _, r1, crashed, _, info1 = paper.step(command)
        assert info1["paper_reward"] == r1
        total = r1
        if not crashed:
            _, r2, crashed, _, info2 = paper.step(command)
            total += r2
        _, r, term, _, info = slow.step(command)
        assert term == crashed and info["paper_reward"] == pytest.approx(total, rel=1e-12)
        assert r != pytest.approx(info["paper_reward"])     # it trains on something else
    assert info["paper_reward"] <= -5000.0                  # the crash decision


# =================================================================================
# The agent (III.B, Table I): DDPG in numpy, eq. (3) to (6)
# =================================================================================
def rel_err(a, b):
    """Largest relative error, denominator floored at 1e-8 (CS231n gradient check)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b) / np.maximum(1e-8, np.abs(a) + np.abs(b))))


def small_agent(**kw):
    """S = 3, A = 2, H = (5, 4), B = 8: small enough for finite differences."""
    return DDPG(3, 2, seed=0, hidden=(5, 4), buffer_size=64, batch_size=8, **kw)


def to_box(agent, y):
    """The actor output -> action map, written out: low + span y, or mid + half y for tanh."""
    lo, hi = agent.act_low, agent.act_high
    return (lo + hi) / 2 + (hi - lo) / 2 * y if agent.actor.out == "tanh" else lo + (hi - lo) * y


def fill(agent, n, rng):
    """n random transitions into the agent's buffer (S, A from the agent)."""
    S, A = agent.obs_dim, agent.act_dim
    for _ in range(n):
        agent.remember(rng.standard_normal(S) * 3, rng.uniform(0, 1, A), rng.standard_normal(),
                       rng.standard_normal(S) * 3, rng.random() < 0.2)


def test_table_i_constants():
    assert (BUFFER_SIZE, BATCH_SIZE, CRITIC_LR, ACTOR_LR, HIDDEN, GAMMA, TAU) == \
        (50000, 128, 0.002, 0.001, (64, 64), 0.99, 0.995)
    ag = DDPG(29, 4)
    assert [ag.actor.sizes, ag.critic.sizes] == [(29, 64, 64, 4), (33, 64, 64, 1)]   # Fig. 4, 5
    assert (ag.batch_size, ag.buffer.capacity, ag.gamma, ag.tau) == (128, 50000, 0.99, 0.995)
    assert (ag.actor_opt.lr, ag.critic_opt.lr) == (0.001, 0.002)


def test_init_glorot_zero_bias_small_last_layer():
    net = MLP([40, 60, 50, 4], seed=3, last_init=0.003)
    for l, (m, n) in enumerate([(40, 60), (60, 50)], start=1):
        W, limit = net.params[f"W{l}"], math.sqrt(6 / (m + n))
        assert W.shape == (m, n) and 0.95 * limit < np.abs(W).max() <= limit
        assert abs(W.std() - limit / math.sqrt(3)) < 0.05 * limit    # std of U(-l, l)
    assert 0.0025 < np.abs(net.params["W3"]).max() <= 0.003
    assert all(np.all(net.params[f"b{l}"] == 0) for l in (1, 2, 3))
    assert np.array_equal(MLP([40, 60, 50, 4], seed=3, last_init=0.003).theta, net.theta)  # seeded
    ag = DDPG(5, 2, seed=4)
    assert np.array_equal(ag.actor.theta, ag.actor_targ.theta)          # targets start as copies
    assert np.array_equal(ag.critic.theta, ag.critic_targ.theta)
    assert not np.allclose(ag.critic.params["W1"][:2], ag.actor.params["W1"][:2])


def test_an_update_of_the_flat_vector_is_an_update_of_the_network():
    """Adam and the soft update act on theta alone: the layers must see every change."""
    net, x = MLP([3, 5, 2], seed=0), np.ones((1, 3))
    assert net.theta.size == 3 * 5 + 5 + 5 * 2 + 2
    y0 = net.forward(x)[0]
    net.theta += 0.1
    assert not np.allclose(net.forward(x)[0], y0)
    net.dtheta[...] = 0.0
    net.backward(np.ones((1, 2)), net.forward(x)[1])
    assert np.count_nonzero(net.dtheta) == net.theta.size     # every parameter gets its gradient


def test_mlp_gradients_every_output_kind():
    rng = np.random.default_rng(0)
    for out in OUT_KINDS:
        net = MLP([3, 5, 4, 2], out=out, seed=1)
        net.params["W3"][...] *= 4.0                          # push some outputs past the clip
        net.params["b3"][...] = 0.5
        x = rng.uniform(-1, 1, (7, 3))
        y, cache = net.forward(x)
        z = cache[1]
        assert y.shape == (7, 2) and z.shape == (7, 2)
        if out == "clip":                                     # no output at a clip edge
            assert np.min(np.minimum(np.abs(z), np.abs(z - 1))) > 1e-3
            assert 0 < np.sum((z > 0) & (z < 1)) < z.size     # both branches exercised
        w = rng.standard_normal((7, 2))
        f = lambda: float(np.sum(w * net.forward(x)[0]))      # loss = sum(w * y)
        net.dtheta[...] = np.nan                              # backward must write every entry
        dx = net.backward(w, cache)
        assert dx.shape == (7, 3) and np.all(np.isfinite(net.dtheta))
        for k in net.params:
            assert rel_err(num_grad(f, net.params[k]), net.grads[k]) < 1e-6, (out, k)
        assert rel_err(num_grad(f, x), dx) < 1e-6, out


def test_critic_gradient_eq3():
    rng = np.random.default_rng(1)
    ag = small_agent()
    s, a, y = rng.standard_normal((8, 3)), rng.uniform(0, 1, (8, 2)), rng.standard_normal((8, 1))
    loss, q_mean = ag.critic_grads(s, a, y)
    f = lambda: float(np.mean((ag.critic.forward(np.hstack([s, a]))[0] - y) ** 2))
    assert abs(loss - f()) < 1e-12
    assert abs(q_mean - float(ag.critic.forward(np.hstack([s, a]))[0].mean())) < 1e-12
    for k in ag.critic.params:
        assert rel_err(num_grad(f, ag.critic.params[k]), ag.critic.grads[k]) < 1e-6, k


def test_actor_gradient_eq4_through_critic():
    rng = np.random.default_rng(2)
    for out, box in [("clip", (0.0, 1.0)), ("tanh", (-1.0, 2.0)), ("sigmoid", ([0, -1], [1, 3]))]:
        ag = small_agent(actor_out=out, act_low=box[0], act_high=box[1])
        ag.actor.params["W3"][...] = rng.uniform(-0.5, 0.5, (4, 2))
        ag.actor.params["b3"][...] = 0.5                     # clip: outputs inside (0, 1)
        s = rng.standard_normal((8, 3))
        mu = lambda: to_box(ag, ag.actor.forward(s)[0])
        f = lambda: -float(np.mean(ag.critic.forward(np.hstack([s, mu()]))[0]))   # eq. (4)
        if out == "clip":
            z = ag.actor.forward(s)[1][1]
            assert np.all((z > 1e-3) & (z < 1 - 1e-3))
        critic0 = ag.critic.theta.copy()
        J = ag.actor_grads(s)
        assert abs(J - f()) < 1e-12
        assert np.array_equal(ag.critic.theta, critic0)        # the actor step moves no critic
        for k in ag.actor.params:
            assert rel_err(num_grad(f, ag.actor.params[k]), ag.actor.grads[k]) < 1e-6, (out, k)


def test_adam_two_steps_by_hand():
    w = np.array([1.0, -3.0])
    opt = Adam(w, lr=0.1)
    opt.step(np.array([2.0, 0.5]))
    # element 0, t = 1: m = 0.1 * 2 = 0.2, v = 0.001 * 4 = 0.004, alpha = 0.1 sqrt(0.001) / 0.1
    p1 = 1.0 - 0.1 * math.sqrt(0.001) / 0.1 * 0.2 / (math.sqrt(0.004) + 1e-7)
    assert abs(w[0] - p1) < 1e-15 and abs(p1 - 0.9000001581) < 1e-10
    opt.step(np.array([-1.0, 0.5]))
    # t = 2: m = 0.9 * 0.2 - 0.1 = 0.08, v = 0.999 * 0.004 + 0.001 = 0.004996;
    # m / (1 - 0.81) = 0.42105, v / (1 - 0.998001) = 2.49925: step 0.1 * 0.42105 / 1.58090
    p2 = p1 - 0.1 * math.sqrt(1 - 0.999 ** 2) / (1 - 0.9 ** 2) * 0.08 / (math.sqrt(0.004996) + 1e-7)
    assert abs(w[0] - p2) < 1e-15 and abs(p2 - 0.8733664918) < 1e-10
    # element 1, constant gradient: each bias-corrected step is lr (less an eps-sized bit)
    assert abs(w[1] - (-3.2)) < 2e-6 and w[1] > -3.2
    assert opt.t == 2 and abs(opt.m[0] - 0.08) < 1e-15
    assert abs(opt.v[0] - 0.004996) < 1e-15


def test_soft_update_eq5_eq6_and_targets_untouched_by_critic_step():
    targ, theta = np.array([1.0, 2.0, -4.0]), np.array([3.0, 0.0, 4.0])
    soft_update(targ, theta, 0.995)
    assert np.allclose(targ, [0.995 * 1 + 0.005 * 3, 0.995 * 2, 0.995 * -4 + 0.005 * 4], atol=1e-15)
    rng = np.random.default_rng(3)
    ag = small_agent()
    fill(ag, 20, rng)
    critic_targ0, actor_targ0 = ag.critic_targ.theta.copy(), ag.actor_targ.theta.copy()
    ag.critic_grads(rng.standard_normal((8, 3)), rng.uniform(0, 1, (8, 2)), np.ones((8, 1)))
    ag.critic_opt.step(ag.critic.dtheta)
    assert np.array_equal(ag.critic_targ.theta, critic_targ0)       # the gradient step spares it
    assert not np.array_equal(ag.critic.theta, critic_targ0)
    ag.learn()
    assert np.allclose(ag.critic_targ.theta, TAU * critic_targ0 + (1 - TAU) * ag.critic.theta,
                       rtol=0, atol=1e-15)                             # eq. (5)
    assert np.allclose(ag.actor_targ.theta, TAU * actor_targ0 + (1 - TAU) * ag.actor.theta,
                       rtol=0, atol=1e-15)                             # eq. (6)


def test_bootstrap_mask():
    rng = np.random.default_rng(4)
    ag = small_agent()
    ag.critic_targ.theta[...] = rng.standard_normal(ag.critic_targ.theta.shape)
    ag.critic_targ.params["b3"][...] = 2.0                                      # Q_targ far from 0
    r, s2, d = np.array([1.5, -2.0]), rng.standard_normal((2, 3)), np.array([1.0, 0.0])
    y = ag.target(r, s2, d)
    assert y.shape == (2, 1) and y[0, 0] == 1.5                          # terminal: exactly r
    mu2 = to_box(ag, ag.actor_targ.forward(s2)[0])
    q2 = ag.critic_targ.forward(np.hstack([s2, mu2]))[0][1, 0]
    assert abs(q2) > 0.1 and abs(y[1, 0] - (-2.0 + GAMMA * q2)) < 1e-12
    ag.actor.theta[...] = 0.0                                 # the online actor plays no part
    assert np.array_equal(ag.target(r, s2, d), y)
    ag.remember(np.ones(3), np.zeros(2), 0.0, np.ones(3), terminal=True)
    assert ag.buffer.d[0] == 1.0


def test_replay_buffer_wraps_and_samples():
    D = ReplayBuffer(5, 2, 1)
    for i in range(7):
        D.add([i, -i], [0.1 * i], 10.0 * i, [i + 100, 0], i % 2)
    assert len(D) == 5 and D.ptr == 2 and D.size == 5 and D.data.shape == (5, 2 * 2 + 1 + 2)
    assert D.s[:, 0].tolist() == [5, 6, 2, 3, 4]                        # 0, 1 overwritten
    s, a, r, s2, d = D.sample(64, np.random.default_rng(0))
    assert [x.shape for x in (s, a, r, s2, d)] == [(64, 2), (64, 1), (64,), (64, 2), (64,)]
    assert set(s[:, 0].tolist()) == {2, 3, 4, 5, 6}                     # uniform over what is held
    assert np.all(s2[:, 0] - s[:, 0] == 100) and np.all(r == 10 * s[:, 0])  # rows stay whole
    assert np.all(d == s[:, 0] % 2) and np.allclose(a[:, 0], 0.1 * s[:, 0])
    s_again = D.sample(64, np.random.default_rng(0))[0]
    assert np.array_equal(s, s_again)                                    # the passed rng decides


def test_save_load_round_trip(tmp_path):
    rng = np.random.default_rng(5)
    ag = small_agent(obs_scale=[3.0, 2.0, 0.5])
    fill(ag, 40, rng)
    for _ in range(3):
        ag.learn()
    ag.env_kwargs = {"layout": "A", "max_steps": 2000}
    path = str(tmp_path / "agent.ckpt")
    ag.save(path, buffer=True, meta={"episode": 12})
    assert os.listdir(tmp_path) == ["agent.ckpt"]                      # exact name, no temp left
    assert os.stat(path).st_mode & 0o777 == 0o644
    assert str(np.load(path)["format"]) == FORMAT == "ddpg_numpy-2"
    ag2 = DDPG.load(path)
    assert ag2.config == ag.config
    assert ag2.env_kwargs == ag.env_kwargs and ag2.meta == {"episode": 12} and ag2.steps == 3
    assert np.array_equal(ag2.obs_scale, [3.0, 2.0, 0.5]) and len(ag2.buffer) == 40
    assert np.array_equal(ag2.buffer.data, ag.buffer.data) and ag2.buffer.ptr == ag.buffer.ptr
    o = rng.standard_normal(3)
    assert np.array_equal(ag.act(o), ag2.act(o))
    assert np.array_equal(ag.act(o, 0.5, 0.3), ag2.act(o, 0.5, 0.3))   # same rng state
    assert ag.learn() == ag2.learn()
    for name in ("actor", "critic", "actor_targ", "critic_targ"):
        assert np.array_equal(getattr(ag, name).theta, getattr(ag2, name).theta), name
    assert np.array_equal(ag.critic_opt.v, ag2.critic_opt.v)
    assert ag.actor_opt.t == ag2.actor_opt.t == 4
    ag.save(path)                                                      # no buffer: it starts empty
    assert len(DDPG.load(path).buffer) == 0 and DDPG.load(path).meta == {}


def test_bad_checkpoints_raise_checkpoint_error(tmp_path):
    ag = small_agent()
    good = str(tmp_path / "good.npz")
    ag.save(good)
    data = open(good, "rb").read()
    bad = {"missing": None, "truncated": data[:len(data) // 2], "text": b"hello, not a checkpoint",
           "corrupt": data[:len(data) // 2] + bytes(b ^ 0xFF for b in data[len(data) // 2:][:64])
           + data[len(data) // 2 + 64:]}
    np.save(str(tmp_path / "array.npy"), np.zeros(3))
    np.savez(str(tmp_path / "foreign.npz"), x=np.zeros(3))
    z = dict(np.load(good))
    for name, actor in (("short", z["actor"][:-1]), ("long", np.append(z["actor"], 0.0))):
        np.savez(str(tmp_path / f"{name}.npz"), **dict(z, actor=actor))      # one number off
    np.savez(str(tmp_path / "older.npz"), **dict(z, format=np.array("ddpg_numpy-1")))
    for name, content in bad.items():
        if content is not None:
            open(tmp_path / name, "wb").write(content)
    names = [*bad, "array.npy", "foreign.npz", "short.npz", "long.npz", "older.npz"]
    for p in [str(tmp_path / n) for n in names]:
        try:
            DDPG.load(p)
        except CheckpointError as e:
            assert p in str(e) and "\n" not in str(e) and isinstance(e, ValueError)
        else:
            raise AssertionError(f"{p} loaded")
    for p in ("text", "array.npy", "foreign.npz", "older.npz"):   # another kind is named so
        with pytest.raises(CheckpointError, match="not a checkpoint of this project"):
            DDPG.load(str(tmp_path / p))


def test_bench_keeps_no_suite_time_of_a_failing_suite(monkeypatch):
    from tools import bench
    monkeypatch.setattr(bench.subprocess, "run", lambda *a, **k: subprocess.CompletedProcess(a, 1))
    with pytest.raises(runs.BadInput, match="failed .status 1.*nothing written"):
        bench.test_suite_s()


def test_float32_agent():
    rng = np.random.default_rng(7)
    ag = DDPG(29, 4, seed=1, batch_size=32, dtype=np.float32, actor_out="tanh", act_low=-1.0,
              obs_scale=np.linspace(1.0, 3.0, 29))                        # float64 given
    fill(ag, 40, rng)
    outs = [ag.learn() for _ in range(3)]
    assert all(np.isfinite(v) and isinstance(v, float) for o in outs for v in o.values())
    for net in (ag.actor, ag.critic, ag.actor_targ, ag.critic_targ):
        assert net.theta.dtype == net.dtheta.dtype == np.float32
        assert all(p.dtype == np.float32 for p in [*net.params.values(), *net.grads.values()])
    for opt in (ag.actor_opt, ag.critic_opt):
        assert opt.m.dtype == opt.v.dtype == np.float32
    assert ag.buffer.data.dtype == np.float32 and ag.obs_scale.dtype == np.float32
    s, a, r, s2, d = ag.buffer.sample(32, rng)
    y, (hs, z, _) = ag.actor.forward(s)
    assert all(x.dtype == np.float32 for x in (y, z, *hs, ag.target(r, s2, d)))
    a = ag.act(rng.standard_normal(29), 0.5, 0.3)
    assert a.shape == (4,) and a.dtype == np.float32 and np.all((a >= -1) & (a <= 1))


def test_act_is_clipped_to_the_box_and_noise_is_gaussian():
    ag = small_agent(act_low=-1.0, act_high=[1.0, 3.0])
    o = np.ones(3)
    a0 = ag.act(o)
    assert np.allclose(a0, to_box(ag, ag.actor.forward(o[None])[0][0]), rtol=0, atol=1e-15)
    noisy = np.array([ag.act(o, 0.5, 0.3) for _ in range(4000)])
    assert np.all(noisy >= [-1, -1]) and np.all(noisy <= [1, 3])
    assert abs(noisy[:, 1].mean() - (a0[1] + 0.5)) < 0.02 and abs(noisy[:, 1].std() - 0.3) < 0.02
    a1 = ag.act(o)
    a1 += 100.0                                                    # a new array each call
    assert np.array_equal(ag.act(o), a0)


def point_return(agent, x0, noise_std=0.0, rng=None, steps=30):
    """Drive x to 0: x' = x + 0.1 a, a in [-1, 1], reward -x'^2; with rng it explores and learns
    once per step. Returns the episode return."""
    x, ret = np.array([x0]), 0.0
    for _ in range(steps):
        a = agent.act(x, 0.0, noise_std, rng)
        x2 = np.clip(x + 0.1 * a, -2.0, 2.0)
        r = -float(x2[0] ** 2)
        if rng is not None:
            agent.remember(x, a, r, x2, False)
            agent.learn()
        ret, x = ret + r, x2
    return ret


def test_it_learns_a_point_mass():
    starts = np.linspace(-1.5, 1.5, 7)
    ag = DDPG(1, 1, seed=0, hidden=(32, 32), buffer_size=5000, batch_size=32, gamma=0.9, tau=0.95,
              actor_out="tanh", act_low=-1.0, act_high=1.0)
    before = np.mean([point_return(ag, x0) for x0 in starts])     # a ~ 0: x stays put, about -30
    rng = np.random.default_rng(0)
    for _ in range(100):                                          # 3000 steps, under a second
        point_return(ag, rng.uniform(-1.5, 1.5), noise_std=0.5, rng=rng)
    after = np.mean([point_return(ag, x0) for x0 in starts])      # best possible: -3.8
    assert before < -25 and after > -6, (before, after)


# =================================================================================
# Training and evaluation: train.py and evaluate.py on tiny runs
# =================================================================================
TINY = ["--max-steps", "60", "--buffer-size", "300", "--batch-size", "16", "--hidden", "16,16",
        "--report-every", "1"]


def read_log(out):
    with open(os.path.join(out, "log.csv")) as f:
        return list(csv.DictReader(f))


def without_wall(rows):
    """log rows minus the wall-clock column, the one thing a machine cannot repeat."""
    return [{k: v for k, v in r.items() if k != "wall_seconds"} for r in rows]


def program(script):
    """The command line of a program of the repository: train.py, or a module in a folder."""
    return [sys.executable, os.path.join(HERE, script)] if script.endswith(".py") else [sys.executable, "-m", script]


def run_cli(script, *args, timeout=120, **kw):
    return subprocess.run([*program(script), *args], cwd=HERE, capture_output=True, text=True, timeout=timeout, **kw)


def test_short_training_run_writes_its_outputs(tmp_path, real_plot):
    out = str(tmp_path / "run")
    assert train.main(["--episodes", "6", "--noise-switch", "3", "--actor-lr", "0.0005",
                       "--out", out] + TINY) == 0
    cfg = json.load(open(os.path.join(out, "config.json")))
    assert cfg["actor_lr"] == 0.0005 and cfg["noise_switch"] == 3 and cfg["tau"] == 0.995
    assert cfg["env_kwargs"]["max_steps"] == 60 and "mujoco" in cfg["versions"]
    rows = read_log(out)
    assert [int(r["episode"]) for r in rows] == [1, 2, 3, 4, 5, 6]
    for col in ("steps", "return", "length", "crashed", "r_orientation", "r_ranges",
                "r_collision", "noise_mean", "critic_loss", "actor_loss", "wall_seconds"):
        assert col in rows[0]
    assert [float(r["noise_mean"]) for r in rows] == [0.5, 0.5, 0.5, 0.0, 0.0, 0.0]  # IV.B switch
    for r in rows:   # each episode's return is the sum of its logged reward terms, eq. (10)
        terms = sum(float(r[k]) for k in ("r_orientation", "r_ranges", "r_collision"))
        assert float(r["return"]) == pytest.approx(terms, rel=1e-9, abs=1e-9)
    assert int(rows[-1]["steps"]) == sum(int(r["length"]) for r in rows)
    agent = dd.DDPG.load(os.path.join(out, "checkpoint.npz"))
    assert agent.config["actor_lr"] == 0.0005 and agent.config["hidden"] == [16, 16]
    assert QuadEnv(**agent.env_kwargs).obs_dim == agent.obs_dim == 29
    assert os.path.getsize(os.path.join(out, "training.png")) > 10_000


def test_same_seed_same_log_and_parameters_different_seed_differs(tmp_path):
    outs = [str(tmp_path / n) for n in ("a", "b", "c")]
    for out, seed in zip(outs, ("1", "1", "2")):
        train.main(["--episodes", "4", "--seed", seed, "--out", out] + TINY)
    a, b, c = (without_wall(read_log(o)) for o in outs)
    assert a == b and a != c
    pa, pb = (dd.DDPG.load(os.path.join(o, "checkpoint.npz")) for o in outs[:2])
    assert np.array_equal(pa.actor.theta, pb.actor.theta)
    assert np.array_equal(pa.critic.theta, pb.critic.theta)


def test_update_every_k_decisions_learns_on_every_kth_step_only(tmp_path):
    updates = {}
    for k in (1, 3):
        out = str(tmp_path / f"k{k}")
        train.main(["--episodes", "3", "--update-every", str(k), "--out", out] + TINY)
        total = int(read_log(out)[-1]["steps"])
        updates[k] = (dd.DDPG.load(os.path.join(out, "checkpoint.npz")).steps, total)
    # learn() at step t (counted from 0) when t % k == 0, once D holds B = 16 transitions
    for k, (steps, total) in updates.items():
        assert steps == sum(1 for t in range(total) if t % k == 0 and t + 1 >= 16), (k, steps)
    assert updates[3][0] < updates[1][0] / 2.5


def test_a_run_inside_its_warm_up_says_so_at_the_start_and_the_end(tmp_path, capsys):
    assert train.main(["--episodes", "2", "--warmup", "1000", "--out", str(tmp_path / "w")]
                      + TINY) == 0
    lines = capsys.readouterr().out.splitlines()
    assert "learn nothing" in lines[1] and "ended inside the warm-up (120 of 1,000" in lines[-1]
    assert dd.DDPG.load(str(tmp_path / "w" / "checkpoint.npz")).steps == 0


def logged(lengths, seconds_per_step):
    """log.csv rows of episodes of these lengths, each step taking seconds_per_step."""
    rows, steps, wall = [], 0, 0.0
    for i, (n, dt) in enumerate(zip(lengths, seconds_per_step)):
        steps, wall = steps + n, wall + n * dt
        rows.append({"episode": i + 1, "steps": steps, "length": n, "wall_seconds": f"{wall:.2f}",
                     "return": -1.0, "crashed": 1})
    return rows


def test_time_left_counts_steps_of_the_recent_episodes_and_the_stop_rules_patience(tmp_path):
    # 100 episodes of 10 steps at 0.01 s a step, then 100 of 100 steps at 0.02 s: 210 s so far
    rows = logged([10] * 100 + [100] * 100, [0.01] * 100 + [0.02] * 100)
    cfg = {"episodes": 400, "max_minutes": 0.0, "max_steps": 300, "action_repeat": 2, "warmup": 1000}
    assert runs.time_left(rows, cfg, 200, 210.0) == (pytest.approx(200 * 100 * 0.02), "left")   # 400 s
    assert runs.time_left(rows, dict(cfg, max_minutes=5.0), 200, 210.0)[0] == pytest.approx(90.0)
    assert runs.time_left(rows, dict(cfg, decisions=12_000), 200, 210.0)[0] == pytest.approx(1000 * 0.02)
    assert runs.time_left(rows[:50], cfg, 50, 5.0) == (None, "learning starts at step 1,000")   # 500 steps
    assert runs.time_left(rows[:150], cfg, 150, 60.0)[0] == pytest.approx(250 * 55 * 105 / 5500)   # 50 and 50
    rule = dict(cfg, stop_after=5, eval_every=25)
    left, say = runs.time_left(rows, rule, 200, 210.0)            # none passes: each episode to its cap
    assert left == pytest.approx(200 * 150 * 0.02) and say == "left at most, less once a policy passes"
    checks = [dict(scripted(9.0, True), episode=175), dict(scripted(8.0, True), episode=200)]
    left, say = runs.time_left(rows, rule, 200, 210.0, checks)   # stood 2 of 5: 75 episodes to go
    assert say == "left" and left == pytest.approx(75 * 100 * 0.02)
    run = runs.Run(str(tmp_path), dict(cfg, report_every=10), "train.py", rows)
    run.t0 = time.perf_counter() - 1.0
    assert run.progress_line().endswith("0:03:30 elapsed, ~0:06:40 left")
    run.rows = rows[:50]
    assert run.progress_line().endswith("elapsed, learning starts at step 1,000")
    run.close()


def test_training_figure_marks_warm_up_noise_switch_curriculum_and_kept_policy():
    ep, steps = np.arange(1, 9), np.array([50, 100, 150, 200, 250, 300, 350, 400])
    cfg = {"warmup": 120, "noise_mean": 0.5, "noise_mean_after": 0.0, "noise_std": 0.3,
           "noise_switch": 4, "curriculum": 6}
    validations = [{"episode": 2, "score": 1.0}, {"episode": 4, "score": 3.0},
                   {"episode": 6, "score": 3.0}]          # a tie keeps the first, as best.npz
    events = figures.training_events(cfg, ep, steps, validations)
    assert [(x, label.split()[0]) for x, label, _ in events] == [
        (3, "warm-up"), (4, "noise"), (6, "curriculum"), (4, "kept")]
    same_noise = dict(cfg, noise_mean=0.0, warmup=0, curriculum=20)   # nothing changes then
    assert figures.training_events(same_noise, ep, steps, []) == []


def scripted(score, passes):
    return {"score": score, "passes": passes, "episodes": 10, "survived": 10 if passes else 3,
            "mean_abs_roll_deg": 1.0, "mean_abs_pitch_deg": 1.0, "mean_abs_yaw_rate_dps": 5.0}


def test_stop_rule_waits_for_a_passing_best_and_then_for_its_patience():
    rule = train.stop_when_it_flies
    history = [scripted(1.0, False), scripted(5.0, False), scripted(4.0, False), scripted(3.0, False)]
    assert not rule(history, 1)                         # the best does not pass the bar
    history.append(scripted(9.0, True))
    assert rule(history, 1)                             # patience 1: the first passing check ends it
    assert not rule(history, 2)                         # it has stood for 1 check of 2
    history.append(scripted(8.0, True))
    assert rule(history, 2) and not rule(history, 3)    # 2 checks, its own the first
    assert rule(history + [scripted(9.0, True)], 3)     # a tie does not beat it: 3 checks
    assert not rule(history + [scripted(9.5, True)], 2)  # a new best restarts the count
    assert not rule(history + [scripted(8.0, True)] * 5, 0)   # patience 0: never


def test_a_run_stops_once_its_scripted_validation_stops_improving(tmp_path, capsys, monkeypatch):
    scores = iter([(2.0, False), (9.0, True), (8.5, True), (9.0, True), (7.0, True), (9.9, True)])
    monkeypatch.setitem(train.CORE, "validate", lambda agent, cfg, make_env, best: scripted(*next(scores)))
    out = str(tmp_path / "run")
    assert train.main(["--episodes", "40", "--eval-every", "2", "--stop-after", "4",
                       "--out", out] + TINY) == 0
    printed = capsys.readouterr().out
    assert len(read_log(out)) == 10                     # best at episode 4, and it stood 4 checks
    assert "kept policy: best.npz from episode 4," in printed and "passes the bar" in printed
    assert DDPG.load(os.path.join(out, "best.npz")).meta["validation"]["episode"] == 4
    assert train.main(["--resume", out, "--stop-after", "0", "--episodes", "12"]) == 0
    assert len(read_log(out)) == 12                     # run control: it may change on resume
    assert DDPG.load(os.path.join(out, "best.npz")).meta["validation"]["episode"] == 12


def test_a_passing_candidate_is_confirmed_on_starts_of_its_own_before_it_is_kept(monkeypatch):
    level = {"survived": True, "crashed": False, "mean_abs_roll": 1.0, "mean_abs_pitch": 1.0, "mean_abs_yaw_rate": 5.0,
             "time": 20.0, "return": 0.0, "paper_return": 0.0, "closest_wall": 4.0, "mean_speed": 0.0,
             "near_start_share": 1.0}
    monkeypatch.setattr(train, "fly", lambda agent, env, first, n, scenario="test": [level] * n)
    verdicts, asked = [False, True], []

    def confirmation(agent, cfg, make_env):                # scripted: fails once, then passes
        asked.append(cfg["confirm_starts"])
        ok = verdicts.pop(0)
        return {"passes": ok, "confirmed": ok}
    monkeypatch.setattr(train, "confirmation", confirmation)
    cfg, make = train.new_config({"preset": "improved"}), train.make_env
    first = train.validate(None, cfg, make)                # passes its 10 starts, fails the 30 more
    assert asked == [30] and first["passes"] is False and first["confirmed"] is False
    second = train.validate(None, cfg, make, best=first)   # would rank above a failed one: confirmed
    assert len(asked) == 2 and second["passes"] and runs.rank(second) > runs.rank(first)
    third = train.validate(None, cfg, make, best=dict(second, score=second["score"] + 1))
    assert len(asked) == 2 and third["passes"] and "confirmed" not in third   # would not be kept
    unconfirmed = train.validate(None, dict(cfg, confirm_starts=0), make)
    assert len(asked) == 2 and unconfirmed["passes"]                          # no confirmation asked
    assert runs.rank(second) > runs.rank(dict(first, score=99.0))   # fails, however high its score


def test_confirmation_asks_its_share_of_the_wall_starts(monkeypatch):
    summaries = []

    def summarise(flights):             # scripted: every Table III start survives, level; one crash at the wall
        summaries.append(len(flights))
        return {"episodes": len(flights), "survived": len(flights) - (len(summaries) % 2 == 0),
                "mean_abs_roll_deg": 1.0, "mean_abs_pitch_deg": 1.0, "mean_abs_yaw_rate_dps": 5.0}
    monkeypatch.setattr(evaluate, "run_episode", lambda env, controller, seed, options: None)
    monkeypatch.setattr(evaluate, "summarise", summarise)
    cfg = train.new_config({"preset": "improved"})
    strict = train.confirmation(None, cfg, train.make_env)                   # 29 of 30 at the wall
    assert summaries == [30, 30] and strict["confirm_wall"] == 29 and not strict["passes"]
    assert cfg["confirm_wall_share"] == 1.0 and train.new_config({})["confirm_wall_share"] == evaluate.WALL_SHARE
    assert train.confirmation(None, dict(cfg, confirm_wall_share=0.9), train.make_env)["passes"]   # 29 >= 27 of 30


def test_a_run_of_another_train_py_is_refused_on_resume_in_one_line():
    cfg = train.new_config({"preset": "improved"})
    del cfg["confirm_wall_share"]
    with pytest.raises(runs.BadInput, match="no setting confirm_wall_share"):
        train.resumed_config(cfg, {})


def test_confirmation_flies_the_bar_on_test_and_wall_starts_of_its_own_seeds():
    cfg = train.new_config({"preset": "improved", "confirm_starts": 2, "max_steps": 40})
    env = train.make_env(cfg)
    agent = train.make_agent(cfg, env)
    c = train.confirmation(agent, cfg, train.make_env)
    seeds = range(train.CONFIRM_SEED, train.CONFIRM_SEED + 2)
    test = [evaluate.run_episode(env, agent.act, s, {"init": "test"}) for s in seeds]
    wall = [evaluate.run_episode(env, agent.act, s, evaluate.start_options("wall", s)) for s in seeds]
    assert c["confirm_n"] == 2 and c["confirm_survived"] == sum(r["survived"] for r in test)
    assert c["confirm_wall"] == sum(r["survived"] for r in wall)
    assert set(seeds).isdisjoint(range(train.VALIDATION_SEED, train.VALIDATION_SEED + 100))


def direct_rollouts(e, controller_for, seeds, options):
    """(time flown, return, eq. (10) return) of each seed's episode, flown by hand."""
    out = []
    for seed in seeds:
        controller = controller_for(seed)
        obs, _ = e.reset(seed=seed, options=options)
        total, paper, n = 0.0, 0.0, 0
        while True:
            obs, r, term, trunc, info = e.step(controller(obs))
            total, paper, n = total + r, paper + info["paper_reward"], n + 1
            if term or trunc:
                break
        out.append((n * e.dt, total, paper))
    return np.array(out)


def test_evaluate_figures_and_table_agree_with_a_direct_rollout(tmp_path):
    out = str(tmp_path / "run")
    train.main(["--episodes", "2", "--out", out] + TINY)
    js = str(tmp_path / "eval.json")
    assert evaluate.main(["--run", out, "--episodes", "3", "--max-steps", "100",
                          "--json", js]) == 0
    for name in ("fig7_test.png", "fig8_test.png", "rotors_test.png", "trajectories_test.png"):
        assert os.path.getsize(os.path.join(out, name)) > 10_000
    table = json.load(open(js))
    agent = dd.DDPG.load(os.path.join(out, "checkpoint.npz"))
    seeds = [evaluate.TEST_SEEDS + i for i in range(3)]
    mine = direct_rollouts(QuadEnv(**dict(agent.env_kwargs, max_steps=100)),
                           lambda seed: agent.act, seeds, {"init": "test"})
    rand = direct_rollouts(QuadEnv(max_steps=100),
                           lambda seed: evaluate.random_controller(np.random.default_rng(seed)),
                           seeds, {"init": "test"})
    for name, flown in (("agent", mine), ("random", rand)):
        assert table[name]["mean_time_s"] == pytest.approx(flown[:, 0].mean(), abs=1e-12)
        assert table[name]["mean_return"] == pytest.approx(flown[:, 1].mean(), rel=1e-12)
        assert table[name]["mean_paper_return"] == pytest.approx(flown[:, 2].mean(), rel=1e-12)
        assert table[name]["survived"] == int(np.sum(flown[:, 0] > 100 * 0.01 - 1e-9))


def test_pd_controller_survives_table_III_starts():
    e = QuadEnv()
    for seed in range(3):
        r = evaluate.run_episode(e, evaluate.pd_controller(e.dt), 7000 + seed, {"init": "test"})
        assert r["survived"] and r["mean_abs_roll"] < 5 and r["mean_abs_pitch"] < 5


def test_fig7_draws_a_bar_per_flight_up_to_10_flights_and_a_summary_beyond():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle
    for n, bars in ((10, 2 * 2 * 10), (12, 0)):        # 2 panels x 2 controllers x n flights
        flights = lambda crashes: [{"seed": 1000 + i, "survived": i >= crashes, "paper_return": i,
                                    "time": 5.0 if i < crashes else 20.0} for i in range(n)]
        fig = figures.draw_fig7(plt, {"agent": flights(3), "pd": flights(0)}, "test", "x.npz")
        drawn = sum(isinstance(p, Rectangle) for ax in fig.axes for p in ax.patches)
        legend = [t.get_text() for t in fig.legends[0].get_texts()]
        plt.close(fig)
        assert drawn == bars and f"agent: {n - 3}/{n} survived" in legend
        assert f"pd: {n}/{n} survived" in legend and "Table III" in fig._suptitle.get_text()


def test_crash_markers_name_the_surface_the_drone_touched():
    e = QuadEnv()
    flights = {"floor": ([0, 0, 1.0], [0, 0, 0], 0.0),       # rotors off: free fall
               "ceiling": ([0, 0, 5.0], [0, 0, 0], 1.0),     # full thrust
               "wall": ([3.5, 1.0, 3.0], [3, 0, 0], quadenv.HOVER_COMMAND)}   # at 3 m/s
    for surface, (pos, vel, command) in flights.items():
        r = evaluate.run_episode(e, lambda obs: np.full(4, command), 0,
                                 {"pos": pos, "vel": vel, "angvel": [0, 0, 0], "quat": LEVEL})
        touched = {e.model.geom(g).name for c in e.data.contact[:e.data.ncon]
                   for g in (c.geom1, c.geom2) if e.model.geom_bodyid[g] == 0}   # the room's side
        assert r["crashed"] and figures.crash_surface(r["crash_pos"]) == surface == r["touched"]
        assert touched == {"wall_px"} if surface == "wall" else touched == {surface}


def test_wall_scenario_start_is_what_it_says():
    e = QuadEnv()
    for seed in range(20):
        _, info = e.reset(seed=seed, options=evaluate.wall_start(np.random.default_rng(seed)))
        x, y, z = info["pos"]
        gap = 4.5 - max(abs(x), abs(y))                # 1.5 m from the nearest wall
        assert gap == pytest.approx(1.5) and 2 <= z <= 4
        assert np.linalg.norm(info["vel"]) == pytest.approx(1.0)
        normal = np.array([np.sign(x), 0, 0]) if abs(x) > abs(y) else np.array([0, np.sign(y), 0])
        assert info["vel"] @ normal == pytest.approx(1.0)   # straight at that wall
        assert abs(info["roll"]) < 1e-12 and abs(info["pitch"]) < 1e-12


# =================================================================================
# Runs that lose nothing: signals, kills, resume, damaged folders, bad input
# =================================================================================
def interrupt_after(monkeypatch, owner, method, reached, signum=signal.SIGINT):
    """A real signal to this process each time owner.<method> returns with reached(its arguments) true."""
    original = getattr(owner, method)

    def then_signal(*a):
        out = original(*a)
        if reached(*a):
            os.kill(os.getpid(), signum)
        return out
    monkeypatch.setattr(owner, method, then_signal)


def interrupt_at_episode(monkeypatch, episode):
    """A real SIGINT to this process as soon as the run logs the given episode."""
    interrupt_after(monkeypatch, runs.Run, "episode_ended", lambda run, row, v: row["episode"] == episode)


def interrupt_at_step(monkeypatch, steps, signum=signal.SIGINT):
    """A real signal to this process as soon as the environment has flown each decision of steps
    (counted from the first step of this call on, 1 for the first)."""
    count, steps = [0], set(steps)

    def counted(env, a):
        count[0] += 1
        return count[0] in steps
    interrupt_after(monkeypatch, quadenv.QuadEnv, "step", counted, signum)


def test_sigint_then_resume_writes_the_same_rows_as_an_uninterrupted_run(tmp_path, monkeypatch, capsys):
    args = ["--episodes", "10", "--seed", "5", "--checkpoint-every", "3"] + TINY
    cut, ref = str(tmp_path / "cut"), str(tmp_path / "ref")
    assert train.main(args + ["--out", ref]) == 0                # the reference, never stopped
    ends = [int(r["steps"]) for r in read_log(ref)]              # the decisions that end an episode
    step = int(np.random.default_rng().integers(ends[0] + 1, ends[-2]))   # a random moment ...
    step += step in ends                                         # ... inside an episode
    capsys.readouterr()
    with monkeypatch.context() as m:
        interrupt_at_step(m, [step])
        assert train.main(args + ["--out", cut]) == 130          # the signal landed mid-run
    said = capsys.readouterr().out.splitlines()
    asked = [n for n, line in enumerate(said) if line.startswith("SIGINT: stopping once this episode ends")]
    assert len(asked) == 1 and said[-1].endswith(f"continue with: python train.py --resume {cut}")
    in_flight = sum(e < step for e in ends) + 1                  # the episode in flight ends, is logged
    assert len(read_log(cut)) == in_flight == DDPG.load(os.path.join(cut, "checkpoint.npz")).meta["episode"]
    assert train.main(["--resume", cut]) == 0
    assert without_wall(read_log(cut)) == without_wall(read_log(ref))


def test_sigterm_then_a_second_signal_stops_at_once_and_the_last_checkpoint_stands(tmp_path, monkeypatch, capsys):
    args = ["--episodes", "10", "--seed", "5", "--checkpoint-every", "3"] + TINY
    cut, ref = str(tmp_path / "cut"), str(tmp_path / "ref")
    assert train.main(args + ["--out", ref]) == 0
    ends = [int(r["steps"]) for r in read_log(ref)]
    first = ends[3] + 2                                          # inside episode 5, after a checkpoint at 3
    with monkeypatch.context() as m:
        interrupt_at_step(m, [first, first + 1], signal.SIGTERM)   # and again, a decision later
        assert train.main(args + ["--out", cut]) == 143
    said = capsys.readouterr().out
    assert "SIGTERM: stopping once this episode ends" in said and "stopped at once: the last checkpoint stands" in said
    assert DDPG.load(os.path.join(cut, "checkpoint.npz")).meta["episode"] == 3   # as after a SIGKILL
    assert train.main(["--resume", cut]) == 0
    assert without_wall(read_log(cut)) == without_wall(read_log(ref))


def test_sigkill_during_a_checkpoint_write_leaves_the_last_checkpoint_loadable(tmp_path):
    out = str(tmp_path / "k")
    args = ["--episodes", "100000", "--checkpoint-every", "1", "--out", out] + TINY
    landed, tries = 0, 0
    while landed < 2:
        tries += 1
        assert tries <= 10, f"only {landed} of {tries - 1} kills landed during a write"
        p = subprocess.Popen([sys.executable, os.path.join(HERE, "train.py"), *args,
                              *(["--force"] if tries == 1 else ["--resume", out])], cwd=HERE,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        stale = set(os.listdir(out)) if os.path.isdir(out) else set()   # a killed write's
        t_end, writing = time.time() + 30, []
        while not os.path.exists(os.path.join(out, "checkpoint.npz")) and time.time() < t_end:
            time.sleep(0.01)
        before = os.stat(os.path.join(out, "checkpoint.npz")).st_mtime_ns
        while not writing and time.time() < t_end:   # the next write: its temporary file
            time.sleep(0.0002)                       # a write takes milliseconds: no need to spin
            writing = [n for n in os.listdir(out) if n.startswith(".tmp_")
                       and n not in stale and "config" not in n]
        p.kill()
        p.wait()
        if not any(os.path.exists(os.path.join(out, n)) for n in writing):
            continue                                   # the write ended first: not a hit
        landed += 1
        agent = dd.DDPG.load(os.path.join(out, "checkpoint.npz"))   # never half-written
        assert agent.meta["episode"] > 0
        assert os.stat(os.path.join(out, "checkpoint.npz")).st_mtime_ns >= before


def test_an_extended_run_interrupted_again_continues_to_its_new_target(tmp_path, monkeypatch):
    a, b = str(tmp_path / "a"), str(tmp_path / "b")
    train.main(["--episodes", "6", "--noise-switch", "2", "--out", a] + TINY)
    train.main(["--episodes", "3", "--noise-switch", "2", "--out", b] + TINY)
    with monkeypatch.context() as m:
        interrupt_at_episode(m, 4)
        assert train.main(["--resume", b, "--episodes", "6"]) == 130
    assert len(read_log(b)) == 4
    assert train.main(["--resume", b]) == 0                      # on to 6, as last asked
    assert without_wall(read_log(b)) == without_wall(read_log(a))
    assert json.load(open(os.path.join(b, "config.json")))["episodes"] == 6


def test_a_finished_run_extended_with_resume_matches_a_longer_run(tmp_path):
    a, b = str(tmp_path / "a"), str(tmp_path / "b")
    train.main(["--episodes", "5", "--noise-switch", "2", "--out", a] + TINY)
    train.main(["--episodes", "3", "--noise-switch", "2", "--out", b] + TINY)
    assert train.main(["--resume", b, "--episodes", "5", "--report-every", "2"]) == 0
    assert without_wall(read_log(b)) == without_wall(read_log(a))


def test_a_fixed_setting_given_with_resume_is_refused(tmp_path, capsys):
    out = str(tmp_path / "run")
    train.main(["--episodes", "2", "--out", out] + TINY)
    log_before = open(os.path.join(out, "log.csv")).read()
    for flag, value in (("--seed", "5"), ("--reward", "improved"), ("--layout", "b"),
                        ("--critic-lr", "0.01"), ("--batch-size", "8"), ("--noise-switch", "7")):
        capsys.readouterr()
        assert train.main(["--resume", out, flag, value]) == 2, flag
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and flag in err[0] and "resum" in err[0], err
        assert open(os.path.join(out, "log.csv")).read() == log_before
    assert train.main(["--resume", out, "--seed", "0", "--episodes", "3"]) == 0   # same value: fine
    assert len(read_log(out)) == 3


def test_damaged_run_folders_are_repaired_from_the_checkpoint(tmp_path):
    ref, base = str(tmp_path / "ref"), str(tmp_path / "base")
    train.main(["--episodes", "6", "--noise-switch", "3", "--out", ref] + TINY)
    train.main(["--episodes", "3", "--noise-switch", "3", "--out", base] + TINY)
    damages = {"log deleted": lambda d: os.remove(os.path.join(d, "log.csv")),
               "log cut short": lambda d: open(os.path.join(d, "log.csv"), "w").write(
                   open(os.path.join(base, "log.csv")).read().splitlines()[0] + "\n"),
               "config garbage": lambda d: open(os.path.join(d, "config.json"), "w").write("{\"see"),
               "config deleted": lambda d: os.remove(os.path.join(d, "config.json"))}
    for name, damage in damages.items():
        out = str(tmp_path / name.replace(" ", "_"))
        shutil.copytree(base, out)
        damage(out)
        assert train.main(["--resume", out, "--episodes", "6"]) == 0, name
        assert without_wall(read_log(out)) == without_wall(read_log(ref)), name
        cfg = json.load(open(os.path.join(out, "config.json")))
        assert cfg["episodes"] == 6 and cfg["noise_switch"] == 3, name


def test_runs_latest_names_the_newest_run_when_two_runs_start_together(tmp_path, monkeypatch):
    (tmp_path / "seed0").mkdir(), (tmp_path / "seed1").mkdir()
    (tmp_path / "latest").write_text("/somewhere/old\n")     # as a machine without symlinks left it
    runs.mark_latest(str(tmp_path / "seed0"))
    assert os.readlink(tmp_path / "latest") == "seed0"
    real = os.symlink

    def racing(src, dst):          # the other run of experiments.py links latest to its own folder first
        if not os.path.lexists(tmp_path / "latest"):
            real("seed0", tmp_path / "latest")
        real(src, dst)
    os.remove(tmp_path / "latest")
    monkeypatch.setattr(os, "symlink", racing)
    runs.mark_latest(str(tmp_path / "seed1"))
    assert os.readlink(tmp_path / "latest") == "seed1" and not list(tmp_path.glob(".latest-*"))


def test_resume_without_a_checkpoint_gives_one_line(tmp_path, capsys):
    out = str(tmp_path / "run")
    train.main(["--episodes", "2", "--out", out] + TINY)
    for path, words in ((out, "checkpoint"), (str(tmp_path / "none"), "no such run")):
        if path == out:
            os.remove(os.path.join(out, "checkpoint.npz"))
        capsys.readouterr()
        assert train.main(["--resume", path]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and words in err[0], err


@pytest.mark.parametrize("flags, words", [
    (["--episodes", "0"], "--episodes"), (["--actor-lr", "0"], "--actor-lr"),
    (["--critic-lr", "-1"], "--critic-lr"), (["--gamma", "1.5"], "--gamma"),
    (["--gamma", "0"], "--gamma"), (["--tau", "1"], "--tau"),
    (["--batch-size", "500", "--buffer-size", "100"], "--batch-size"),
    (["--reward", "nope"], "--reward"), (["--layout", "c"], "--layout"),
    (["--noise-std", "-0.1"], "--noise-std"), (["--episodes", "many"], "--episodes"),
    (["--max-minutes", "-1"], "--max-minutes"), (["--hidden", "64,x"], "--hidden"),
    (["--obs-extras", "prev_action,nope"], "--obs-extras"), (["--seed", "-3"], "--seed"),
    (["--obs-extras", "flow"], "--obs-extras: unknown 'flow'"), (["--hover-authority", "0.5"], "--hover-authority"),
    (["--stop-after", "2"], "--stop-after: needs --eval-every"), (["--action-weight", "1"], "unrecognized"),
    (["--out", os.path.join(HERE, "env.py")], "is a file")])
def test_bad_flags_give_one_line_and_status_2(tmp_path, capsys, flags, words):
    out = ["--out", str(tmp_path / "x")] if "--out" not in flags else []
    assert train.main(flags + out) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0] and err[0].startswith("train.py: error: "), err
    assert not os.path.exists(tmp_path / "x" / "config.json")


@pytest.mark.parametrize("module, flags, words", [
    ("real_room.commanded_eval", ["--flights", "0"], "argument --flights: must be an integer > 0, got 0"),
    ("real_room.stress", ["--episodes", "-2"], "argument --episodes: must be an integer > 0, got -2"),
    ("evaluate", ["--max-steps", "x"], "argument --max-steps: must be an integer > 0, got 'x'"),
    ("tools.experiments", ["paper", "--jobs", "0"], "argument --jobs: must be an integer > 0, got 0"),
    ("tools.bench", ["--steps", "0"], "argument --steps: must be an integer > 0, got 0")])
def test_every_program_names_its_own_flag_in_the_one_line(capsys, module, flags, words):
    assert importlib.import_module(module).main(flags) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0], err


@pytest.mark.parametrize("flags, words", [
    (["--obs-extras", "flow_velocity,flow"], "--obs-extras: flow_velocity reads flow: give flow before it"),
    (["--obs-extras", "flow,flow_position"], "give flow_velocity before it"), (["--hold-weight", "-1"], "--hold-weight"),
    (["--preset", "robust", "--residual", "3"], "--residual: must be in [0, 2]"), (["--world", "mars"], "--world"),
    (["--residual", "0.1"], "--residual: needs --action hover"), (["--world-ramp", "-1"], "--world-ramp"),
    (["--preset", "robust", "--reward", "commanded"], "--reward: commanded needs --obs-extras with command"),
    (["--obs-extras", "flow,flow_velocity,hits", "--memory-time", "0"], "--memory-time: must be a number of seconds > 0"),
    (["--obs-extras", "flow,flow_velocity,hits", "--sectors", "0"], "--sectors: must be an integer > 0"),
    (["--obs-extras", "flow,hits"], "hits reads flow_velocity: give flow_velocity before it")])
def test_bad_real_room_flags_give_one_line_and_status_2(tmp_path, capsys, flags, words):
    assert room.main(flags + ["--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0] and err[0].startswith("real_room.train: error: "), err
    assert not os.path.exists(tmp_path / "x")


def test_bad_checkpoints_give_one_line_and_status_2(tmp_path, capsys):
    out = str(tmp_path / "run")
    train.main(["--episodes", "2", "--out", out] + TINY)
    good = os.path.join(out, "checkpoint.npz")
    blob = open(good, "rb").read()
    cases = {"missing.npz": None, "truncated.npz": blob[: len(blob) // 2],
             "garbage.npz": b"not a checkpoint at all", "empty.npz": b""}
    other = tmp_path / "other.npz"
    np.savez(other, x=np.zeros(3))
    b_agent = dd.DDPG(25, 4)                      # a layout-B agent (25 inputs) ...
    b_agent.env_kwargs = QuadEnv(layout="a").kwargs()   # ... that claims layout A (29)
    b_agent.save(str(tmp_path / "layout_b.npz"))
    paths = [str(tmp_path / "missing.npz"), str(other), str(tmp_path / "layout_b.npz"),
             os.path.join(out, "config.json")]
    for name, data in cases.items():
        if data is not None:
            (tmp_path / name).write_bytes(data)
            paths.append(str(tmp_path / name))
    capsys.readouterr()
    for path in paths:
        assert evaluate.main(["--checkpoint", path, "--no-figures", "--episodes", "1"]) == 2
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and os.path.basename(path) in lines[0], lines
        assert "pickle" not in lines[0]
    # resuming from another layout's checkpoint, or a broken one, is refused; files stay
    log_before = open(os.path.join(out, "log.csv")).read()
    meta = dd.DDPG.load(good).meta
    b_agent.env_kwargs = QuadEnv(layout="b").kwargs()
    b_agent.save(good, meta=meta)
    assert train.main(["--resume", out]) == 2
    assert "another environment" in capsys.readouterr().err
    with open(good, "wb") as f:
        f.write(blob[:100])
    assert train.main(["--resume", out]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "checkpoint.npz" in lines[0]
    assert open(os.path.join(out, "log.csv")).read() == log_before


def test_existing_run_is_not_overwritten_without_force(tmp_path, capsys):
    out = str(tmp_path / "run")
    train.main(["--episodes", "1", "--out", out] + TINY)
    before = open(os.path.join(out, "log.csv")).read()
    capsys.readouterr()
    assert train.main(["--episodes", "1", "--out", out, *TINY]) == 2
    err = capsys.readouterr().err
    assert "--resume" in err and "--force" in err
    assert open(os.path.join(out, "log.csv")).read() == before
    assert train.main(["--episodes", "1", "--out", out, "--force", *TINY]) == 0


def test_diverging_run_stops_and_keeps_the_last_good_checkpoint(tmp_path, capsys):
    out = str(tmp_path / "dv")
    code = train.main(["--episodes", "50", "--critic-lr", "1e30", "--actor-lr", "1e30",
                       "--warmup", "200", "--checkpoint-every", "1", "--out", out, *TINY])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 3 and len(err) == 1 and "diverged" in err[0]
    logged = len(read_log(out))
    assert 0 < logged < 50
    assert f"episode {logged} was the last logged" in open(os.path.join(out, "train.log")).read()
    agent = dd.DDPG.load(os.path.join(out, "checkpoint.npz"))
    assert agent.meta["episode"] == logged and np.all(np.isfinite(agent.critic.theta))


# =================================================================================
# Past the paper (V.C, VI): the improved reward, its options, the shipped policy, others' tools
# =================================================================================
def test_improved_reward_terms_hand_worked():
    assert quadenv.yaw_rate_penalty(np.array([0.0, 0.0, 2.0]), 0.2) == pytest.approx(-0.8)
    assert quadenv.angular_velocity_penalty(np.array([1.0, 2.0, 3.0]), 0.01) == pytest.approx(-0.05)
    assert quadenv.linear_velocity_penalty(np.array([1.0, 2.0, 2.0]), 0.1) == pytest.approx(-0.9)
    size, change = quadenv.action_penalty(np.array([1.0, 0, 0, 0]), np.array([0, 0.5, 0, 0]), 0.05, 0.1)
    assert (size, change) == (pytest.approx(-0.05), pytest.approx(-0.1 * 1.25))
    w = quadenv.IMPROVED_WEIGHTS
    z4, z3 = np.zeros(4), np.zeros(3)
    paper = quadenv.paper_reward_terms(0.3, 0.4, np.full(14, 3.0), False, 50.0)
    terms = quadenv.improved_reward_terms(paper, np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 0.5]), z4, z4)
    assert terms["alive"] == w["alive"]
    assert terms["orientation"] == pytest.approx(-0.5 * w["orientation"])       # x eq. (7)
    assert terms["ranges"] == pytest.approx(14 * w["ranges"])                   # x eq. (8)
    assert terms["collision"] == 0.0
    assert terms["yaw_rate"] == pytest.approx(-0.25 * w["yaw_rate"])
    assert terms["linear_velocity"] == pytest.approx(-w["linear_velocity"])
    crash = quadenv.improved_reward_terms(quadenv.paper_reward_terms(0, 0, np.full(14, 0.5), True, 50.0),
                                          z3, z3, z4, z4)
    assert crash["collision"] == -50.0 and crash["ranges"] == pytest.approx(-14 * 14 * w["ranges"])


def test_improved_step_reward_sums_its_weighted_terms_by_hand():
    e, obs, _ = still_env([3.8, 0.0, 2.0], quat_from_euler(0.1, 0.2, 0.0), reward="improved",
                          action="hover")
    assert e.collision_penalty == 50.0 and QuadEnv().collision_penalty == 5000.0
    u = np.array([0.2, -0.1, 0.0, 0.3])
    _, r, _, _, info = e.step(u)
    w, wx, wy, wz = quadenv.IMPROVED_WEIGHTS, *info["angvel"]
    by_hand = (w["alive"] - w["orientation"] * math.hypot(info["roll"], info["pitch"])
               + w["ranges"] * sum(-14 if d < 1 else d / 3 for d in info["ranges"])
               - w["yaw_rate"] * wz ** 2 - w["angular_velocity"] * (wx ** 2 + wy ** 2)
               - w["linear_velocity"] * float(info["vel"] @ info["vel"])
               - (w["action"] + w["action_change"]) * float(u @ u))   # u_prev is hover: 0
    assert r == pytest.approx(by_hand, rel=1e-12)


def test_hover_actions_action_repeat_and_memory():
    e, obs, _ = still_env([0, 0, 3], reward="improved", action="hover", action_repeat=2,
                          obs_extras=["prev_action", "range_delta"])
    assert e.obs_dim == 29 + 4 + 14 and e.dt == pytest.approx(0.02)
    assert np.all(e.action_space.low == -1) and np.all(e.action_space.high == 1)
    u = np.array([0.0, 1.0, -1.0, 5.0])
    obs2, r, _, _, info = e.step(u)
    assert np.allclose(e.data.ctrl, [0.34, 0.49, 0.19, 0.49])        # 0.34 + 0.15 clip(u)
    assert e.data.time == pytest.approx(0.02)                          # two 0.01 s steps
    assert np.allclose(obs2[29:33], [0.0, 1.0, -1.0, 1.0])             # the command just given
    assert np.allclose(obs2[33:], obs2[15:29] - obs[15:29])            # change of each range


def test_hover_authority_widens_the_commands_around_hover():
    e, _, _ = still_env([0, 0, 3], reward="improved", action="hover", hover_authority=0.25,
                        obs_extras=["prev_action"])
    obs, *_ = e.step(np.array([0.0, 1.0, -1.0, 0.5]))
    assert np.allclose(e.data.ctrl, [0.34, 0.59, 0.09, 0.465])        # 0.34 + 0.25 u
    assert np.allclose(obs[29:33], [0.0, 1.0, -1.0, 0.5])
    assert e.kwargs()["hover_authority"] == 0.25
    assert QuadEnv(**e.kwargs()).authority == 0.25
    with pytest.raises(ValueError, match="hover_authority"):
        QuadEnv(hover_authority=0.5)


def test_shipped_model_loads_and_flies_table_III_starts():
    assert os.path.getsize(evaluate.PRETRAINED) < 1_000_000
    agent = dd.DDPG.load(evaluate.PRETRAINED)
    e = QuadEnv(**agent.env_kwargs)            # the environment it was trained in, rebuilt
    assert e.obs_dim == agent.obs_dim and agent.env_kwargs["reward"] == "improved"
    r = evaluate.run_episode(e, evaluate.agent_controller(agent), 8000, {"init": "test"})   # the C
    assert r["survived"] and r["time"] == pytest.approx(20.0)      # export's tests fly ten more


def test_shipped_models_are_their_presets_and_the_robust_outflies_the_improved_in_a_4_m_s_wind():
    from real_room import stress
    path = stress.SHIPPED["robust"]
    assert os.path.getsize(path) < 1_000_000
    agent, improved = dd.DDPG.load(path), dd.DDPG.load(stress.SHIPPED["improved"])
    from real_room import commanded_eval
    commanded = dd.DDPG.load(commanded_eval.SHIPPED)
    for policy, given in ((agent, {"preset": "robust"}), (improved, {"reward": "improved"}),
                          (commanded, {"preset": "commanded"})):
        made_by = train.new_config(dict(given, seed=0), room.PLUG)   # python -m real_room.train --preset robust --seed 0
        newer = set(room.PAPER) - set(policy.meta["config"])           # settings it was made before: the memory's,
        assert newer <= {"memory_time", "sectors"} and not (newer and "hits" in made_by["obs_extras"])   # unused without hits
        assert {k: policy.meta["config"][k] for k in set(room.PAPER) - newer} == {k: made_by[k] for k in set(room.PAPER) - newer}
    assert make(**agent.env_kwargs).world is None      # kwargs: the paper's room
    survived = {}
    for name, policy in (("robust", agent), ("improved", improved)):
        e = varied({"wind": 4.0}, **policy.env_kwargs)
        survived[name] = sum(evaluate.run_episode(e, evaluate.agent_controller(policy), 8000 + seed,
                                                  {"init": "test"})["survived"] for seed in range(4))
        assert np.linalg.norm(e.world.episode["wind"]) == pytest.approx(4.0)
    assert survived["robust"] >= 3 and survived["improved"] < survived["robust"], survived   # the same starts


def test_evaluate_without_a_run_uses_the_shipped_model(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)                 # no runs/ here
    assert evaluate.main(["--controller", "agent", "--episodes", "1", "--no-figures"]) == 0
    printed = capsys.readouterr().out
    assert "shipped model" in printed and "1/1" in printed


def checker_warnings(check, *args, **kwargs):
    """The messages of every warning that check(*args, **kwargs) raises."""
    import warnings
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check(*args, **kwargs)
    return [str(w.message) for w in caught]


def test_gymnasium_ids_build_the_paper_mdp_and_the_improved_and_robust_presets():
    gymnasium = pytest.importorskip("gymnasium", reason="gymnasium not installed (optional)")
    from class_kit import gymnasium_env  # noqa: F401  (it registers the ids)
    for env_id, preset, k, obs_dim in (("QuadRoom-v0", "paper", 1, 29),
                                       ("QuadRoomImproved-v0", "improved", 2, 47),
                                       ("QuadRoomRobust-v0", "robust", 2, 70)):
        e = gymnasium.make(env_id)
        trained = room.make_env(train.new_config({"preset": preset}, room.PLUG))   # what it trains in
        assert e.unwrapped.quad.kwargs() == trained.kwargs()
        ranges = lambda quad: quad.world and (quad.world.ranges, quad.world.hold)   # the robust one:
        assert ranges(e.unwrapped.quad) == ranges(trained)                       # its full ranges, hold
        assert e.observation_space.shape == (obs_dim,) and e.action_space.shape == (4,)
        assert e.metadata["render_fps"] == 1.0 / (0.01 * k)      # one frame per decision
        assert e.metadata["render_modes"] == gymnasium_env.render_modes_here()


def test_gymnasium_adapter_passes_check_env():
    gymnasium = pytest.importorskip("gymnasium", reason="gymnasium not installed (optional)")
    from class_kit import gymnasium_env
    from gymnasium.utils.env_checker import check_env
    for env_id, preset in gymnasium_env.IDS.items():
        made = gymnasium.make(env_id)
        # the render modes need OpenGL or a display: test_gymnasium_render_modes_pass_check_env
        assert checker_warnings(check_env, made.unwrapped, skip_render_check=True) == []
        assert checker_warnings(made.reset, seed=1) == []           # Gymnasium's passive checker
        assert checker_warnings(made.step, made.action_space.sample()) == []
        e = gymnasium_env.QuadRoomEnv(preset)               # the explicit form
        assert isinstance(e, gymnasium.Env)
        assert checker_warnings(check_env, e, skip_render_check=True) == []
        first = e.reset(seed=11)[0]
        assert np.array_equal(first, e.reset(seed=11)[0])
        assert not np.array_equal(first, e.reset(seed=12)[0])
        assert np.array_equal(first, room.make_env(room.PRESETS[preset]).reset(seed=11)[0])
        assert np.array_equal(first, made.reset(seed=11)[0])


RENDER_SCRIPT = """
import os, sys
try:                                  # MUJOCO_GL's back end loads with mujoco
    import mujoco
    mujoco.Renderer(mujoco.MjModel.from_xml_string("<mujoco/>"), 8, 8)
except Exception as e:
    print(type(e).__name__)
    sys.exit(3)                       # this OpenGL back end does not work here
import mujoco.viewer
import warnings
import gymnasium
import numpy as np
from gymnasium.utils.env_checker import check_env
from class_kit import gymnasium_env

class StandInViewer:                  # there is no display: what check_env's human pass needs
    opt = mujoco.MjvOption()
    def __init__(self, model, data): pass
    def is_running(self): return True
    def sync(self): pass
    def close(self): pass

for env_id in ["QuadRoom-v0"]:                # headless: the modes that can work here (one code for all ids)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(gymnasium.make(env_id).unwrapped)      # the render checks of rgb_array
    assert not caught, (env_id, [str(w.message) for w in caught])
    human = gymnasium.make(env_id, render_mode="human").unwrapped   # it constructs ...
    try:
        human.render()                                   # ... and fails here, in one line
    except RuntimeError as no_display:
        assert "needs a display" in str(no_display) and len(str(no_display).splitlines()) == 1
    else:
        raise AssertionError("human render without a display")
mujoco.viewer.launch_passive, os.environ["DISPLAY"] = StandInViewer, ":stand-in"
for env_id in ["QuadRoom-v0"]:                # every id renders through the same code
    e = gymnasium.make(env_id, render_mode="rgb_array").unwrapped
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(e)                  # with the render checks, for both modes
    assert not caught, (env_id, [str(w.message) for w in caught])
e = gymnasium.make("QuadRoom-v0", render_mode="rgb_array")   # both ids render alike
frames = [(e.reset(seed=seed), e.render())[1] for seed in (5, 5, 6)]
f = frames[0]
assert f.shape == (*gymnasium_env.RENDER_SIZE, 3) and f.dtype == np.uint8, (f.shape, f.dtype)
assert f.std() > 10, f.std()                          # a picture, not a blank
assert np.array_equal(f, frames[1]) and not np.array_equal(f, frames[2])   # the state shown
e.close()
print("ok")
"""


def render_child(gl):
    """RENDER_SCRIPT in a headless Python with the OpenGL back end gl."""
    return start_child([sys.executable, "-c", RENDER_SCRIPT], headless(MUJOCO_GL=gl, OMP_NUM_THREADS="1"))


def egl_render(folder):
    """RENDER_SCRIPT with EGL, where gymnasium is installed."""
    return [render_child("egl")] if importlib.util.find_spec("gymnasium") else []


@pytest.mark.child.with_args(egl_render)
def test_gymnasium_render_modes_pass_check_env(child):
    pytest.importorskip("gymnasium", reason="gymnasium not installed (optional)")
    tried, (_, (first,)) = [], child
    for gl, p in (("egl", first), ("osmesa", None)):   # the offscreen back ends, osmesa if egl fails
        p = finished(p or render_child(gl))
        if p.returncode != 3:
            assert p.returncode == 0 and p.stdout.strip() == "ok", p.stdout + p.stderr
            return
        tried.append(f"{gl}: {p.stdout.strip()}")
    pytest.skip(f"no OpenGL back end for offscreen rendering ({'; '.join(tried)})")


class FakeViewer:
    """Stands in for mujoco.viewer.launch_passive's handle: counts the syncs."""
    opened = []

    def __init__(self, model, data):
        self.data, self.syncs, self.closed = data, 0, False
        self.opt = mujoco.MjvOption()
        FakeViewer.opened.append(self)

    def is_running(self):
        return not self.closed

    def sync(self):
        self.syncs += 1

    def close(self):
        self.closed = True


def test_gymnasium_human_mode_syncs_the_viewer_each_decision_in_real_time(monkeypatch):
    gymnasium = pytest.importorskip("gymnasium", reason="gymnasium not installed (optional)")
    from class_kit import gymnasium_env  # noqa: F401
    import mujoco.viewer
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    if sys.platform.startswith("linux"):
        e = gymnasium.make("QuadRoomImproved-v0", render_mode="human")   # it constructs ...
        with pytest.raises(RuntimeError, match="needs a display") as no_display:
            e.reset(seed=2)                                              # ... and shows nothing
        assert "\n" not in str(no_display.value)
    monkeypatch.setenv("DISPLAY", ":0")
    monkeypatch.setattr(mujoco.viewer, "launch_passive", FakeViewer)
    FakeViewer.opened.clear()
    e = gymnasium.make("QuadRoomImproved-v0", render_mode="human")
    e.reset(seed=2)
    start = time.perf_counter()
    for _ in range(5):
        e.step(np.zeros(4, np.float32))
    elapsed = time.perf_counter() - start
    assert e.render() is None                          # human mode shows, returns nothing
    e.close()
    (view,) = FakeViewer.opened
    assert view.data is e.unwrapped.quad.data and view.syncs == 7 and view.closed   # reset, 5 steps, render
    assert elapsed >= 5 * 0.02 * 0.95                  # paced to real time, 0.02 s a decision


def test_gymnasium_bad_render_mode_or_no_opengl_says_so_in_one_line(monkeypatch):
    gymnasium = pytest.importorskip("gymnasium", reason="gymnasium not installed (optional)")
    from class_kit import gymnasium_env  # noqa: F401
    with pytest.raises(ValueError, match="unknown render_mode 'ansi': choose from None, human, rgb_array"), \
            pytest.warns(UserWarning, match="not in the possible render_modes"):   # gymnasium's own word
        gymnasium.make("QuadRoom-v0", render_mode="ansi")

    def no_context(*args):
        raise mujoco.FatalError("an OpenGL platform library has not been loaded")
    monkeypatch.setattr(mujoco, "Renderer", no_context)
    e = gymnasium.make("QuadRoom-v0", render_mode="rgb_array")
    e.reset(seed=0)
    with pytest.raises(RuntimeError, match="needs an OpenGL context") as no_gl:
        e.render()
    assert "\n" not in str(no_gl.value) and "MUJOCO_GL=egl" in str(no_gl.value)


def test_gymnasium_sync_vector_env_seeds_each_copy_and_autoresets():
    gymnasium = pytest.importorskip("gymnasium", reason="gymnasium not installed (optional)")
    from class_kit import gymnasium_env
    for env_id, preset in gymnasium_env.IDS.items():
        k = room.PRESETS[preset]["action_repeat"]
        n = 3                                          # decisions per episode: max_steps = n k
        v = gymnasium.vector.SyncVectorEnv([lambda: gymnasium.make(env_id, max_steps=n * k)] * 2)
        refs = [room.make_env(dict(room.PRESETS[preset], max_steps=n * k)) for _ in range(2)]
        obs, _ = v.reset(seed=[21, 22])
        assert obs.shape == (2, refs[0].obs_dim) and obs.dtype == np.float64
        assert np.array_equal(obs, [r.reset(seed=s)[0] for r, s in zip(refs, (21, 22))])
        hover = np.full((2, *v.single_action_space.shape), quadenv.HOVER_COMMAND if k == 1 else 0.0, np.float32)
        for step in range(n):
            obs, rew, term, trunc, _ = v.step(hover)
            assert np.array_equal(obs, [r.step(hover[0])[0] for r in refs])
            assert rew.shape == (2,) and not term.any() and list(trunc) == [step == n - 1] * 2
        obs, rew, term, trunc, _ = v.step(hover)         # the step after the end: a new episode
        assert np.array_equal(obs, [r.reset()[0] for r in refs])   # each copy's stream goes on
        assert list(rew) == [0.0, 0.0] and not term.any() and not trunc.any()
        v.close()


def test_gymnasium_missing_gives_the_install_hint(monkeypatch):
    monkeypatch.setitem(sys.modules, "gymnasium", None)   # as if it were not installed
    monkeypatch.delitem(sys.modules, "class_kit.gymnasium_env", raising=False)
    with pytest.raises(ImportError, match="pip install gymnasium"):
        importlib.import_module("class_kit.gymnasium_env")
    modules = project_modules()                   # and nothing else of the repository needs it
    needs = {m for m, f in modules.items() if "gymnasium" in third_party_imports(f)}
    assert needs == {"class_kit.gymnasium_env", "class_kit.ppo"}, needs


def test_ppo_without_its_optional_packages_says_how_to_install_them(capsys, monkeypatch):
    from class_kit import ppo
    monkeypatch.setitem(sys.modules, "stable_baselines3", None)      # as if it were not installed
    assert ppo.main(["--presets", "paper", "--seeds", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].endswith(ppo.INSTALL) and "is missing" in err[0], err
    for bad in (["--presets", "sac"], ["--seeds", "one"], ["--minutes", "0"]):
        assert ppo.main(bad) == 2, bad
        assert len(capsys.readouterr().err.strip().splitlines()) == 1, bad


def test_the_open_questions_table_sets_our_ddpg_beside_ppo_on_the_same_mdp():
    from tools import report
    rows = [r.split(" | ")[0].strip("| `") for r in report.open_questions_table(report.read_results(
        os.path.join(HERE, "results"))).splitlines()[2:]]
    assert [r.split("` (")[0] for r in rows] == ["paper", "paper-velocity", "paper-10m", "ppo-paper", "improved",
                                                "ppo-improved"]


def test_viewer_or_show_without_display_says_so_and_exits_2(capsys, monkeypatch):
    from tools import watch
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    for main, flag in ((watch.main, "--viewer"), (evaluate.main, "--show")):
        assert main([flag, "--controller", "pd"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and flag in err[0] and "display" in err[0]


def gif_without_display(folder):
    """tools.watch --gif with MUJOCO_GL=glfw, which needs a display, and there is none."""
    return [start_child(program("tools.watch") + ["--controller", "pd", "--gif", str(folder / "f.gif")],
                        headless(MUJOCO_GL="glfw"))]


@pytest.mark.child.with_args(gif_without_display)
def test_gif_without_opengl_says_so_in_one_line(child):
    p = finished(child[1][0])
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert p.stderr.strip().count("\n") == 0 and "OpenGL" in p.stderr
    assert p.stdout == ""                   # found before the flight, not after it


def no_such_gl(folder):
    """tools.watch --gif and train.py with a MUJOCO_GL that mujoco's import fails on."""
    env_vars = dict(os.environ, MUJOCO_GL="no-such-backend")
    return [start_child(program("tools.watch") + ["--gif", "x.gif"], env_vars),
            start_child(program("train.py") + ["--episodes", "1", "--out", str(folder / "run")], env_vars)]


@pytest.mark.child.with_args(no_such_gl)
def test_a_gl_backend_mujoco_cannot_load_is_one_line_before_any_work(child):
    folder, started = child
    for name, p in zip(("tools.watch", "train.py"), started):
        p = finished(p)
        assert p.returncode == 2 and p.stdout == "" and "Traceback" not in p.stderr
        line = p.stderr.strip()
        assert line.count("\n") == 0 and "MUJOCO_GL=no-such-backend" in line and name in line
    assert not (folder / "run").exists()                       # before any work


# =================================================================================
# Robust flight (past the paper): the drone and the air vary, each against a hand calculation
# =================================================================================
FULL_WORLD = {"wind": (0.0, 3.0), "gust": (0.0, 2.0), "mass": (0.8, 1.2), "thrust": (0.9, 1.1),
              "motor_lag": (0.0, 0.04), "noise": (0.0, 2.0), "latency": (0, 1)}


def first_episode(e, seed=3, steps=150):
    """Observations, rewards and eq. (10) of one episode from one start, random commands."""
    rng, out = np.random.default_rng(seed), [e.reset(seed=seed)[0]]
    for _ in range(steps):
        obs, r, term, trunc, info = e.step(rng.uniform(0.2, 0.5, 4))
        out += [obs, [r, info["paper_reward"]]]
        if term or trunc:
            break
    return np.concatenate([np.ravel(x) for x in out])


def test_a_world_at_its_nominal_point_flies_the_papers_room_exactly():
    default = QuadEnv()
    assert default.world is None and "world" not in default.kwargs()
    reference = first_episode(default)
    for world in ({}, quadworld.NOMINAL_WORLD, {"mass": 1.0, "latency": 0}):
        assert np.array_equal(reference, first_episode(varied(world)))    # drawn, changing nothing
    plain, nominal = quadenv.compile_model("a"), varied({})
    nominal.reset(seed=0)
    for m in (default.model, nominal.model):
        assert m.na == 0 and np.array_equal(m.actuator_gear, plain.actuator_gear)
        assert np.array_equal(m.body_mass, plain.body_mass) and not m.opt.wind.any()
    full = varied(FULL_WORLD)                 # the world is drawn after the start: same start
    assert np.array_equal(full.reset(seed=8)[0][:9], default.reset(seed=8)[0][:9])


def test_world_draws_are_seeded_and_inside_their_ranges():
    e = varied(FULL_WORLD)
    draws, latencies = [], set()
    for seed in range(30):
        e.reset(seed=seed)
        w = e.world.episode
        draws.append(w["mass"]), latencies.add(w["latency"])
        assert 0.0 <= np.hypot(*w["wind"]) <= 3.0 and 0.0 <= w["gust_rms"] <= 2.0
        assert 0.8 <= w["mass"] <= 1.2 and np.all((0.9 <= w["thrust"]) & (w["thrust"] <= 1.1))
        assert 0.0 <= w["motor_lag"] <= 0.04 and w["latency"] in (0, 1) and 0 <= w["noise"] <= 2
    e.reset(seed=4)
    again = copy.deepcopy(e.world.episode)
    e.reset(seed=4)
    assert all(np.array_equal(again[k], e.world.episode[k]) for k in again)
    assert len(set(draws)) == 30 and latencies == {0, 1}


def test_a_world_varying_together_puts_every_variation_at_one_point_of_its_range():
    ranges = quadworld.check_world(dict(quadworld.WORLDS["real-room"], together=1.0))
    rng, points, latencies = np.random.default_rng(0), [], set()
    for _ in range(40):
        w = quadworld.sample_world(rng, ranges)
        u = [np.hypot(*w["wind"]) / 5.0, w["gust_rms"] / 4.0, (w["mass"] - 0.75) / 0.5,
             w["motor_lag"] / 0.06, w["noise"] / 3.0]
        assert np.allclose(u, u[0]) and w["latency"] == (u[0] >= 0.5)   # by hand: u of each range
        assert len(set(w["thrust"].tolist())) == 4      # each rotor's thrust still its own draw
        points.append(u[0]), latencies.add(w["latency"])
    assert min(points) < 0.1 and max(points) > 0.9 and latencies == {0, 1}
    apart = quadworld.sample_world(np.random.default_rng(0), quadworld.check_world(
        dict(quadworld.WORLDS["real-room"], together=0.0)))
    assert not np.isclose(np.hypot(*apart["wind"]) / 5.0, apart["noise"] / 3.0)   # share 0: drawn apart


@pytest.mark.parametrize("world, words", [({"breeze": 1.0}, "unknown world entry"),
                                          ({"mass": (1.2, 0.8)}, "low <= high"),
                                          ({"mass": 0.0}, "mass"), ({"latency": 0.5}, "integers"),
                                          ({"wind": -1.0}, "0 <= low"),
                                          ({"mass": (1, 2, 3)}, "range"), ({"mass": "x"}, "range")])
def test_bad_world_entries_raise_value_error(world, words):
    with pytest.raises(ValueError, match=words):
        varied(world)


def test_wind_drag_is_the_inertia_box_fluid_model_on_a_body_at_rest():
    e, _, _ = still_env([0, 0, 3], world={"wind": 4.0})
    m, d, body = e.model, e.data, e.model.body("quad").id
    w = np.array([*e.world.episode["wind"], 0.0])
    assert np.linalg.norm(w) == pytest.approx(4.0) and np.array_equal(m.opt.wind, w)   # horizontal, 4 m/s
    # MuJoCo's inertia model: the body is its equivalent inertia box, half sizes r (principal
    # frame ximat); each face drags -2 rho r_j r_k |v_i| v_i, v the velocity relative to the air
    M, (i1, i2, i3) = m.body_mass[body], m.body_inertia[body]
    r = np.sqrt(1.5 / M * np.array([i2 + i3 - i1, i3 + i1 - i2, i1 + i2 - i3]))
    R = d.ximat[body].reshape(3, 3)
    v = R.T @ (np.zeros(3) - w)                        # at rest: the body moves at -wind
    f = -2 * 1.2 * np.array([r[1] * r[2], r[0] * r[2], r[0] * r[1]]) * np.abs(v) * v
    assert np.allclose(d.qfrc_fluid[:3], R @ f, rtol=1e-9, atol=1e-12)
    assert 0.05 < np.linalg.norm(R @ f) < 0.2          # about 7 % of the weight, 1.47 N


@pytest.mark.parametrize("scale", [0.8, 1.2])
def test_mass_and_thrust_scales_move_the_hover_command_as_m_g_over_4_k(scale):
    for world, hover in (({"mass": scale}, 0.34 * scale), ({"thrust": scale}, 0.34 / scale)):
        acc, _, _ = vertical_accelerations(hover, seconds=0.2, world=world)
        assert np.allclose(acc, 0.0, atol=1e-6)                            # m g / (4 k) balances
        acc, _, _ = vertical_accelerations(0.34, seconds=0.2, world=world)  # the nominal 0.34 does not
        thrust_over_weight = 1 / scale if "mass" in world else scale
        assert acc[0] == pytest.approx(G * (thrust_over_weight - 1), rel=1e-6)


def test_motor_lag_step_response_reaches_63_percent_at_its_time_constant():
    e, _, _ = still_env([0, 0, 3], world={"motor_lag": 0.05})
    assert e.model.na == 4 and np.allclose(e.data.act, 0.34)   # lagged rotors start at hover
    e.model.opt.density = 0.0                                  # no drag: thrust alone
    e.data.act[:] = 0.0
    lagged, vz = [], 0.0
    for _ in range(10):                                        # a step from 0 to 1 at t = 0
        _, _, _, _, info = e.step(np.ones(4))
        acc = (info["vel"][2] - vz) / e.dt
        vz = info["vel"][2]
        lagged.append((acc + G) / G * 0.34)     # the command that gives this acceleration
    t = 0.01 * np.arange(1, 11)
    assert np.allclose(lagged, 1 - np.exp(-t / 0.05), atol=1e-6)    # first order, exact
    assert lagged[4] == pytest.approx(1 - math.exp(-1), abs=1e-6)     # 63 % at 50 ms


def test_latency_applies_each_command_one_decision_late():
    e, _, _ = still_env([0, 0, 3], world={"latency": 1}, action="hover", reward="improved",
                        obs_extras=["prev_action"])
    commands = [np.full(4, 0.5), np.full(4, -0.5), np.zeros(4)]
    applied, remembered = [], []
    for u in commands:
        obs, *_ = e.step(u)
        applied.append(e.data.ctrl.copy())
        remembered.append(obs[29:33])
    assert np.allclose(applied[0], 0.34)                      # nothing sent yet: hover
    assert np.allclose(applied[1], 0.34 + 0.15 * 0.5) and np.allclose(applied[2], 0.34 - 0.15 * 0.5)
    assert np.allclose(remembered, commands)                  # the memory is what was sent


def test_sensor_noise_statistics_over_many_readings():
    k = 3.0                                                   # three datasheets
    e, _, _ = still_env([3.0, 2.5, 1.5], world={"noise": k})    # near a corner: most rays hit
    imu, ranges, truth = [], [], []
    for _ in range(3000):                                     # hovering still: the truth stays
        obs, _, term, _, info = e.step(np.full(4, 0.34))
        imu.append(obs[9:15]), ranges.append(obs[15:]), truth.append(info["ranges"])
    imu, ranges, truth = np.array(imu), np.array(ranges), np.array(truth)
    noise, w = quadworld.SENSOR_NOISE, e.world.episode
    assert np.allclose(imu.mean(0), [0, 0, G, 0, 0, 0] + k * np.r_[w["acc_bias"], w["gyro_bias"]],
                       atol=4 * k * noise["acc"] / np.sqrt(3000))
    assert np.allclose(imu.std(0), k * np.r_[[noise["acc"]] * 3, [noise["gyro"]] * 3], rtol=0.08)
    lost = ranges == 3.0
    hits = truth < 2.9                                         # rays that hit a surface
    assert lost[hits].mean() == pytest.approx(k * noise["dropout"], abs=0.01)
    rel = (ranges / truth - 1)[hits & ~lost]
    assert rel.std() == pytest.approx(k * noise["range"], rel=0.08) and abs(rel.mean()) < 0.003
    assert np.ptp(truth, axis=0).max() < 1e-3                  # the reward's ranges are the truth
    biases = [(e.reset(seed=s), e.world.episode["gyro_bias"])[1] for s in range(400)]
    assert np.std(biases) == pytest.approx(noise["gyro_bias"], rel=0.1)


def test_gusts_are_an_ornstein_uhlenbeck_wind_that_keeps_its_rms_and_turns():
    rng, g0, dt = np.random.default_rng(0), np.array([2.0, -1.0]), 0.02
    steps = np.array([quadworld.gust_step(g0, 4.0, dt, rng) for _ in range(20000)])
    keep = math.exp(-dt / quadworld.GUST_TIME)
    assert np.allclose(steps.mean(0), keep * g0, atol=0.01)               # forgets over GUST_TIME
    assert np.allclose(steps.std(0), 4.0 / math.sqrt(2) * math.sqrt(1 - keep ** 2), rtol=0.03)
    # and the stationary spread survives a step: keep^2 s^2 + (1 - keep^2) s^2 = s^2
    e = varied({"gust": 4.0}, action_repeat=2)
    e.reset(seed=1, options={"pos": [0, 0, 3], **STILL})
    headings = []
    for _ in range(500):                                   # 10 s
        e.step(np.full(4, 0.34))
        headings.append(math.atan2(e.model.opt.wind[1], e.model.opt.wind[0]))
    assert np.ptp(np.unwrap(headings)) > math.pi / 2       # the gusts change direction


@pytest.mark.parametrize("kind", ["improved", "every variation", "robust", "commanded"])
def test_an_episode_depends_only_on_the_generator_at_its_reset(kind):
    """The parts keep state only within an episode (what lets a checkpoint be an episode's end): a
    new environment handed the generator as it stood at a reset flies that episode as the old one."""
    make_one = {"improved": lambda: train.make_env(train.IMPROVED),
                "every variation": lambda: varied(FULL_WORLD, reward="improved", action="hover", action_repeat=2,
                                                  obs_extras=["prev_action", "range_delta"]),
                "robust": lambda: room.make_env(room.ROBUST), "commanded": lambda: commanded_env(world={"pillars": 2})}[kind]
    old, rng = make_one(), np.random.default_rng(0)
    old.reset(seed=5)
    for _ in range(60):                                   # an episode before, with its memories
        if any(old.step(rng.uniform(-0.3, 0.3, old.act_dim))[2:4]):
            break
    at_reset, actions = copy.deepcopy(old.np_random.bit_generator.state), rng.uniform(-0.3, 0.3, (80, old.act_dim))
    flown = [old.reset()[0]] + [old.step(a)[0] for a in actions]
    new = make_one()
    new.np_random = runs.generator(at_reset)
    assert all(np.array_equal(x, y) for x, y in zip(flown, [new.reset()[0]] + [new.step(a)[0] for a in actions]))


def test_presets_robust_is_improved_in_a_widening_real_room_and_reward_picks_its_preset():
    robust = train.new_config(train.parse_args(["--preset", "robust"], room.PLUG)[1], room.PLUG)
    assert robust["world"] == "real-room" and robust["reward"] == "improved"
    changed = {k for k, v in robust.items() if room.IMPROVED.get(k) != v}
    assert changed == {"world", "world_ramp", "hover_authority", "obs_extras", "actor_lr", "critic_lr",
                       "batch_size", "preset", "noise_switch", "stop_after", "confirm_wall_share",
                       "hold_weight", "residual", "episodes"}
    assert room.make_env(robust).world.hold == 0.1 and robust["noise_switch"] == 750
    assert isinstance(room.make_env(robust), residual.ResidualEnv) and robust["residual"] == 0.15
    assert "range_rate" in robust["obs_extras"] and robust["hover_authority"] > quadenv.HOVER_AUTHORITY
    by_reward = train.new_config(train.parse_args(["--reward", "improved"])[1])
    by_preset = train.new_config(train.parse_args(["--preset", "improved"])[1])
    assert by_reward == by_preset and by_reward["preset"] == "improved"
    mixed = train.new_config(train.parse_args(["--preset", "improved", "--reward", "paper"])[1])
    assert mixed["reward"] == "paper" and mixed["action"] == "hover"
    assert train.default_out({"preset": "robust", "seed": 2}, plug=room.PLUG) == os.path.join("runs", "robust-seed2")
    assert train.default_out({"reward": "improved"}) == os.path.join("runs", "improved-seed0")


def test_the_stress_test_flies_a_commanded_policy_at_a_zero_stick(monkeypatch):
    from real_room import commanded, stress
    cfg = train.new_config({"preset": "commanded", "seed": 0}, room.PLUG)
    kwargs = dict(train.env_kwargs(cfg), residual=cfg["residual"])       # a checkpoint's env_kwargs
    pilots, reset = [], commanded.CommandedEnv.reset
    def reset_and_look(self, seed=None, options=None):
        out = reset(self, seed, options)
        pilots.append((self.pilot, self.command.tolist()))
        return out
    monkeypatch.setattr(commanded.CommandedEnv, "reset", reset_and_look)
    cell = stress.stress_test({"c": (lambda seed: (lambda obs: np.zeros(3)), kwargs)}, 2, 300, ("nominal",))
    assert pilots == [(None, [0.0, 0.0, 0.0])] * 2        # no training pilot: the stick held at zero
    assert cell["nominal"]["c"]["survived"] == 2


def test_stress_table_flies_every_condition_and_agrees_with_a_direct_flight(tmp_path, capsys):
    from real_room import stress
    seeds = {"test": evaluate.TEST_SEEDS, "wall": evaluate.WALL_SEEDS, "val": train.VALIDATION_SEED}
    flights = range(stress.STRESS_SEEDS, stress.STRESS_SEEDS + stress.STRESS_FLIGHTS)
    assert all(not set(flights) & set(range(s, s + 100)) for s in seeds.values())   # disjoint
    assert stress.main(["--episodes", "1", "--max-steps", "40", "--json",
                        str(tmp_path / "s.json"), "--out", str(tmp_path)]) == 0
    text = capsys.readouterr().out
    cells = json.load(open(tmp_path / "s.json"))
    assert list(cells) == list(stress.STRESS) and all(c in text for c in stress.STRESS)
    assert {"improved", "pd", "random"} <= set(cells["nominal"]) and (tmp_path / "stress.png").exists()
    e = varied(stress.STRESS["mass +20 %"], max_steps=40)     # one cell again, by hand
    direct = [evaluate.run_episode(e, evaluate.pd_controller(0.01), stress.STRESS_SEEDS, {"init": "test"})]
    cell = cells["mass +20 %"]["pd"]
    assert cell["survived"] == sum(r["survived"] for r in direct) and cell["flights"] == 1
    assert cell["speed"] == pytest.approx(np.mean([r["mean_speed"] for r in direct]))
    assert stress.main(["--controller", "pd", "--episodes", "1", "--max-steps", "5",
                        "--no-figures", "--json", str(tmp_path / "pd.json")]) == 0
    assert list(json.load(open(tmp_path / "pd.json"))["nominal"]) == ["pd"]   # only those named
    capsys.readouterr()
    assert stress.main(["--controller", "random", "--episodes", "2", "--flights", "wind 4 m/s"]) == 0
    text = capsys.readouterr().out                            # one row, then a line per flight
    assert "wind 4 m/s" in text and "nominal" not in text and "stress.png" not in text
    e = stress.stress_env({}, "wind 4 m/s", quadenv.MAX_STEPS)
    for seed in flights[:2]:
        r = evaluate.run_episode(e, evaluate.random_controller(np.random.default_rng(seed)), seed, {"init": "test"})
        assert r["crashed"] and f"seed {seed}: {r['time']:5.2f} s, touched {r['touched']} at" in text


def test_world_curriculum_scales_every_range_toward_nominal():
    world = quadworld.WORLDS["real-room"]
    assert quadworld.scale_world(world, 0.0) == quadworld.NOMINAL_WORLD
    assert quadworld.scale_world(world, 1.0) == quadworld.check_world(world)
    half = quadworld.scale_world(world, 0.5)
    assert half["mass"] == pytest.approx((1 + 0.5 * (world["mass"][0] - 1), 1 + 0.5 * (world["mass"][1] - 1)))
    assert half["wind"] == pytest.approx((0.0, world["wind"][1] / 2))
    assert all(isinstance(x, int) for x in quadworld.scale_world(world, 0.7)["latency"])


def test_a_robust_run_widens_its_world_episode_by_episode():
    cfg = train.new_config({"preset": "robust", "world_ramp": 4}, room.PLUG)
    env, rng = room.make_env(cfg), np.random.default_rng(0)
    for episode, strength in ((0, 0.0), (2, 0.5), (4, 1.0), (9, 1.0)):
        train.start_episode(cfg, env, episode, rng, room.PLUG)
        assert env.world.ranges == quadworld.scale_world(quadworld.WORLDS["real-room"], strength)
    assert room.make_env(cfg, nominal=True).world is None        # validation's: the paper's room


# =================================================================================
# Experiments anyone can rerun: experiments.py
# =================================================================================
def without_clock(seed):
    """One seed of a results file minus what a machine cannot repeat: the wall time, and
    the command (it names the run's folder)."""
    return {**{k: v for k, v in seed.items() if k not in ("wall_minutes", "command")},
            "validations": [{k: v for k, v in u.items() if k != "wall"} for u in seed["validations"]]}


SMOKE = (["--preset", "improved", "--episodes", "3", "--max-steps", "60", "--buffer-size", "300",
          "--batch-size", "16", "--hidden", "16,16", "--warmup", "50", "--eval-every", "1",
          "--eval-starts", "1"], (0, 1), "a tiny experiment")   # an experiment of the tests' own


def test_an_interrupted_experiment_continues_to_the_results_of_an_uninterrupted_one(tmp_path, monkeypatch):
    from tools import experiments
    monkeypatch.setitem(experiments.EXPERIMENTS, "smoke", SMOKE)
    monkeypatch.setitem(experiments.EVALUATION, "smoke", {"test": 2, "wall": 2})
    dirs = lambda name: ["--runs-dir", str(tmp_path / name / "runs"), "--results-dir", str(tmp_path / name)]
    cut = experiments.run_folder(str(tmp_path / "cut" / "runs"), "smoke", 1)
    with monkeypatch.context() as m:      # seed 1 stopped by a real SIGINT after episode 2 of 3
        interrupt_at_episode(m, 2)
        assert train.main(experiments.new_run("smoke", 1, cut)[1:]) == 130
    assert experiments.train_command("smoke", 1, cut) == ["train.py", "--resume", cut]
    assert experiments.main(["smoke", "--jobs", "2"] + dirs("cut")) == 0       # 0 new, 1 resumed
    whole_run = str(tmp_path / "whole")                                          # never stopped
    assert train.main(experiments.new_run("smoke", 1, whole_run)[1:]) == 0
    cut_result = json.load(open(tmp_path / "cut" / "smoke.json"))
    whole = experiments.evaluate_run(whole_run, experiments.EVALUATION["smoke"])
    assert [s["seed"] for s in cut_result["seeds"]] == [0, 1]
    assert without_clock(cut_result["seeds"][1]) == without_clock(whole)
    for s in cut_result["seeds"]:
        assert s["command"].startswith("python train.py --preset improved") and s["episodes"] == 3
        assert len(s["validations"]) == 3 and {"best", "last"} <= set(s)
        assert all(isinstance(v[k], float) for v in s["validations"] for k in   # what the figures plot
                   ("mean_abs_roll_deg", "mean_abs_pitch_deg", "mean_abs_yaw_rate_dps"))
        assert s["best"]["test"]["episodes"] == s["best"]["wall"]["episodes"] == 2   # the smoke's flights
    checkpoint = os.path.join(cut, "checkpoint.npz")
    before = os.path.getmtime(checkpoint)
    assert experiments.run_missing("smoke", [0, 1], 2, str(tmp_path / "cut" / "runs")) == 0
    assert os.path.getmtime(checkpoint) == before                    # finished runs are skipped
    assert experiments.main(["nope"] + dirs("cut")) == 2 and experiments.main(dirs("cut")) == 2


def synthetic_results(tmp_path):
    """A results folder of three files whose cells are worked out by hand in the tests below."""
    seed = {"seed": 0, "episodes": 3, "steps": 90, "wall_minutes": 0.5, "validations": [
        {"episode": e, "steps": 30 * e, "wall": 10.0 * e, "score": 0.0, "survived": e, "episodes": 10,
         "mean_paper_return": 100.0 * e} for e in (1, 2, 3)]}
    flown = lambda survived, roll, yaw: {"episodes": 10, "survived": survived, "mean_abs_roll_deg": roll,
                                         "mean_abs_pitch_deg": 1.0, "mean_abs_yaw_rate_dps": yaw,
                                         "mean_paper_return": 1000.0, "mean_speed": 0.5, "mean_time_s": 20.0}
    seeds = [dict(seed, best={"test": flown(10, 2.0, 10.0), "wall": dict(flown(46, 0, 0), episodes=50)},
                  last={"test": flown(7, 9.0, 40.0), "wall": dict(flown(20, 0, 0), episodes=50)}),
             dict(seed, seed=1, wall_minutes=1.5, steps=4000,
                  best={"test": flown(10, 4.0, 20.0), "wall": dict(flown(44, 0, 0), episodes=50)},
                  last={"test": flown(10, 3.0, 50.0), "wall": dict(flown(45, 0, 0), episodes=50)})]
    results = tmp_path / "results"
    runs.write_json(str(results / "improved.json"), {"experiment": "improved", "seeds": seeds})
    runs.write_json(str(results / "earlier-stop.json"), {"experiment": "earlier-stop", "seeds": seeds})
    pd_flights = {"test": flown(10, 0.25, 0.4), "wall": dict(flown(50, 0, 0), episodes=50)}
    runs.write_json(str(results / "baselines.json"), {"experiment": "baselines", "controllers": {
        "pd": pd_flights, "random": {"test": flown(0, 50.0, 70.0), "wall": dict(flown(0, 0, 0), episodes=50)}}})
    return results


def test_the_report_reads_only_results_and_computes_its_cells_from_them(tmp_path):
    from tools import experiments, report
    folder = synthetic_results(tmp_path)
    results = report.read_results(str(folder))
    # by hand: tilt = roll + pitch, 3 and 5 deg (last: 10 and 4); yaw 10 and 20; minutes 0.5
    # and 1.5; decisions 90 and 4000, in thousands 0.09 and 4, their mean 2; the bar
    # asks Table III 10/10, roll, pitch < 5, yaw < 30 and 45 of 50 at the wall: seed 0 only
    table = report.results_table(results, ["pd", "improved"])
    assert ("| `improved` | 2 | 10, 10 of 10 | 4.0 (3.0 to 5.0) | 15 (10 to 20) | 1,000 | "
            "0.50 | 46, 44 of 50 | 1.0 (0.5 to 1.5) |") in table
    assert "| pd: hand-tuned cascade PD | - | 10 of 10 | 1.2 | 0 | 1,000 | 0.50 | 50 of 50 | - |" in table
    rows = report.departures_table(results, ["earlier-stop", "last"]).splitlines()
    assert rows[2].startswith("| nothing: the improved preset with the earlier stop rule (the class run) | `earlier-stop` | "
                              "2 | "
                              "10, 10 of 10 | 4.0 (3.0 to 5.0) ") and rows[2].endswith("| 1 of 2 |")
    assert rows[3] == ("| the last policy instead of the best: earlier-stop's runs, no run of its own | `earlier-stop`, last | "
                       "2 | 7, 10 of 10 | "
                       "7.0 (4.0 to 10.0) | 45 (40 to 50) | 20, 45 of 50 | 1.0 (0.5 to 1.5) | 2 (0 to 4) | 0 of 2 |")
    assert experiments.main(["--report", "--results-dir", str(folder)]) == 0   # your own results' page
    assert "| `improved` | 2 | 10, 10 of 10 | 4.0 (3.0 to 5.0) |" in open(folder / "RESULTS.md").read()
    assert experiments.main(["--report", "--results-dir", str(tmp_path / "none")]) == 2


@pytest.mark.parametrize("damage, words", [("truncated", "not a results file (JSONDecodeError"),
                                           ("no seeds", "no list of seeds"),
                                           ("a seed without its best", "no best in seeds[1]"),
                                           ("a flight summary short", "no best.test.survived in seeds[0]")])
def test_a_damaged_results_file_is_named_in_one_line_and_nothing_is_written(tmp_path, capsys, damage, words):
    from tools import experiments, report
    folder = tmp_path / "results"
    shutil.copytree(os.path.join(HERE, "results"), folder)
    docs = [str(tmp_path / doc) for doc in experiments.DOCS]
    for doc in experiments.DOCS:
        shutil.copy(os.path.join(HERE, doc), tmp_path / doc)
    path, data = folder / "layout-b.json", json.load(open(folder / "layout-b.json"))
    if damage == "truncated":
        path.write_text(json.dumps(data)[:500])
    else:
        if damage == "no seeds":
            del data["seeds"]
        elif damage == "a seed without its best":
            del data["seeds"][1]["best"]
        else:
            del data["seeds"][0]["best"]["test"]["survived"]
        path.write_text(json.dumps(data))
    before = {p: open(p, "rb").read() for p in docs + glob.glob(str(folder / "*.png"))}
    with pytest.raises(runs.BadInput, match=re.escape(f"{path}: {words}")):
        report.write_report(str(folder), docs)
    assert before == {p: open(p, "rb").read() for p in before}          # nothing rewritten
    assert experiments.main(["--report", "--results-dir", str(folder)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(path) in err and words in err, err


def test_the_learning_verdict_counts_against_the_tuned_rule_by_hand():
    from tools import report
    rule = {"sticks, rough air": {"contact_free": 6, "rmse_mps": 0.40}, "wall at 1 m/s": {"contact_free": 20}}
    def verdict(rough, wall, rmse):
        seeds = [{"seed": i, "wall_minutes": 30.0 + i, "best": {"commanded": {"sticks, rough air": {"contact_free": c, "rmse_mps": e},
                                                    "wall at 1 m/s": {"contact_free": w}}}}
                 for i, (c, w, e) in enumerate(zip(rough, wall, rmse))]
        return report.learning_verdict({"commanded-flights": {r: {"filter": c} for r, c in rule.items()},
                                        "commanded": {"seeds": seeds}})
    text = verdict((17, 18, 19), (19, 18, 20), (0.44, 0.50, 0.41))   # medians 18, 19, 0.44
    assert text.startswith("Its 3 seeds (`python -m tools.experiments commanded`) trained 30.0, 31.0, 32.0 min")
    assert "more on sticks, rough air (18 against 6); as many on 0 rows; fewer on wall at 1 m/s (19 against 20)" in text
    assert "sticks, rough air at least 18 of 20, 18 (met)" in text and "at worst 1 below on wall at 1 m/s (met)" in text
    assert "sticks, rough air 0.44 against 0.40" in text and "at worst +0.04 on sticks, rough air (met)" in text
    text = verdict((17, 12, 19), (18, 18, 20), (0.44, 0.50, 0.46))   # medians 17, 18, 0.46
    assert "17 (**not met**)" in text and "at worst 2 below on wall at 1 m/s (**not met**)" in text
    assert "at worst +0.06 on sticks, rough air (**not met**)" in text


def test_the_real_room_bar_counts_every_row_and_the_nominal_bar():
    from tools import report
    from real_room import stress
    calm = {"episodes": 10, "survived": 10, "mean_abs_roll_deg": 2.0, "mean_abs_pitch_deg": 3.0,
            "mean_abs_yaw_rate_dps": 12.0, "mean_speed": 0.25, "near_start_share": 0.75}
    cells = lambda low: {c: {"survived": low.get(c, 20), "flights": 20} for c in stress.STRESS}
    seeds = [{"seed": 0, "wall_minutes": 15.0, "best": {"test": calm, "stress": cells({"gusts 4 m/s RMS": 19})}},
             {"seed": 1, "wall_minutes": 15.0, "best": {"test": calm, "stress": cells({"all of the above": 17})}},
             {"seed": 2, "wall_minutes": 15.0, "best": {"test": dict(calm, mean_abs_yaw_rate_dps=31.0),
                                                         "stress": cells({})}}]
    # by hand: 19 of 20 gusts passes (19 needed); 17 all at once fails (18); yaw 31 fails (30)
    assert [report.passes_real_room_bar(s["best"]) for s in seeds] == [True, False, False]
    table = report.real_room_bar_table({"seeds": seeds}).splitlines()
    assert table[-1] == "| **passes the bar** |  | **yes** | no | no |"
    assert "| gusts 4 m/s RMS | 19/20 | 19/20 | 20/20 | 20/20 |" in table
    clean = [c for c in stress.REAL_ROOM_BAR if c not in ("gusts 4 m/s RMS", "all of the above")]
    assert f"| {', '.join(clean)} | 19/20 | 20/20 each | 20/20 each | 20/20 each |" in table   # one row for these
    assert not any(row.startswith(f"| {clean[0]} |") for row in table)
    assert "| drift on the nominal row's starts: mean speed, time within 1 m of the start | - | 0.25 m/s, 75% |" in table[-3]
    row = report.real_room_table({"robust": {"seeds": seeds}}, ["robust"]).splitlines()[2]
    assert row.startswith(f"| {report.REAL_ROOM['robust']} | `robust` | 1 of 3 | 19, 20, 20 | "
                          "19, 20, 20 | 20, 17, 20 |"), row
    assert set(stress.REAL_ROOM_BAR) <= set(stress.STRESS) and set(stress.SINGLE) <= set(stress.REAL_ROOM_BAR)


def test_results_md_and_the_docs_hold_what_the_report_prints_from_results():
    from tools import experiments, report
    results = report.read_results(os.path.join(HERE, "results"))
    missing = sorted(set(experiments.EXPERIMENTS) - set(results))   # every experiment has its file
    assert not missing, f"no results/NAME.json for {missing}: run python -m tools.experiments NAME --results-dir results"
    blocks = report.blocks(results)
    for doc in experiments.DOCS:
        text = open(os.path.join(HERE, doc)).read()
        assert text == report.fill_blocks(text, blocks, doc), f"{doc}: run python -m tools.experiments --report"
    with pytest.raises(runs.BadInput, match="no block named 'nope'"):
        report.fill_blocks("<!-- report: nope -->\n", blocks, "X.md")
    page = open(os.path.join(HERE, "RESULTS.md")).read()
    assert len(page.splitlines()) <= 200 and "| curves |" not in page   # the answer key is the walkthrough's
    assert "| curves |" in open(os.path.join(HERE, "WALKTHROUGH.md")).read()


def test_every_pointer_of_the_docs_names_a_file_and_a_name_that_exist():
    import importlib
    import re
    for doc in ("README.md", "WALKTHROUGH.md", "RESULTS.md"):
        text = open(os.path.join(HERE, doc)).read()
        for path, name in re.findall(r"`([\w/]+)\.py: (\w+(?:\.\w+)?)`", text):
            assert os.path.isfile(os.path.join(HERE, path + ".py")), (doc, path)
            module = path.replace("/", ".")
            obj = importlib.import_module(module)
            for part in name.split("."):
                assert hasattr(obj, part), f"{doc}: {path}.py has no {name}"
                obj = getattr(obj, part)
        for image in re.findall(r"!\[[^]]*\]\(([^)]+)\)", text):
            assert os.path.isfile(os.path.join(HERE, image)), f"{doc} shows {image}, which is not here"
    assert len(open(os.path.join(HERE, "README.md")).read().splitlines()) <= 250   # a front door


PRETRAINED_FIGURES = {   # pretrained/NAME.png that the docs show: the command they name that draws it
    "fig8.png": "python evaluate.py --checkpoint pretrained/improved.npz",            # its fig8_test.png
    "trajectories.png": "python evaluate.py --checkpoint pretrained/improved.npz",    # trajectories_test.png
    "paper_fig8.png": "python evaluate.py --checkpoint runs/experiments/paper/seed0/checkpoint.npz",
    "paper_rotors.png": "python evaluate.py --checkpoint runs/experiments/paper/seed0/checkpoint.npz",
    "coverage.png": "python -m tools.watch --coverage",
}


def test_the_docs_show_only_figures_that_a_command_draws():
    from tools import report
    docs = {doc: open(os.path.join(HERE, doc)).read() for doc in ("README.md", "WALKTHROUGH.md", "RESULTS.md")}
    shown = {(doc, image) for doc, text in docs.items() for image in re.findall(r"!\[[^]]*\]\(([^)]+)\)", text)}
    assert len(shown) >= 8, shown
    for doc, image in shown:
        folder, name = os.path.split(image)
        if folder == "results":
            assert name in report.FIGURES, f"{doc} shows {image}: python -m tools.experiments --report does not draw it"
        else:
            assert folder == "pretrained" and name in PRETRAINED_FIGURES, f"{doc} shows {image}: no command draws it"
            assert any(PRETRAINED_FIGURES[name] in " ".join(text.split()) for text in docs.values()), \
                f"{doc} shows {image}, and no doc names `{PRETRAINED_FIGURES[name]}`, which draws it"


def test_every_command_of_the_docs_names_a_program_that_exists():
    import re
    said = set()
    for doc in ("README.md", "WALKTHROUGH.md", "RESULTS.md", os.path.join("results", "DEAD_ENDS.md")):
        text = open(os.path.join(HERE, doc)).read()
        if "DEAD_ENDS" in doc:                    # that page's commands run at the commit it names
            continue
        for module in re.findall(r"python -m ([\w.]+)", text):
            if module not in ("pytest", "tools.NAME") and not module.endswith("."):
                spec = importlib.util.find_spec(module)
                assert spec and "def main(" in open(spec.origin).read(), (doc, module)
                said.add(module)
        for script in re.findall(r"python (\w+\.py)", text):
            assert os.path.isfile(os.path.join(HERE, script)), (doc, script)
    assert {"tools.experiments", "real_room.stress", "real_room.commanded_eval", "tools.watch"} <= said


def test_the_walkthroughs_answers_say_what_its_commands_print_in_the_order_it_is_taught(capsys):
    """Part 1's reward question: its command run as written, its numbers computed here by eq. (8)
    and held to the answer's words; the exercises numbered in the order they come, as the plan
    lists them; the lesson's minutes one after another, 90 in all."""
    text = open(os.path.join(HERE, "WALKTHROUGH.md")).read()
    step = text[text.index("Check yourself: a drone hovers level"):]
    code = re.search(r'```\npython -c "\n(.*?)"\n```', step, re.S).group(1)
    answer = step[step.index("<summary>Answer</summary>"):step.index("</details>")]
    capsys.readouterr()
    exec(code, {})
    lines = capsys.readouterr().out.splitlines()
    printed = [re.fullmatch(r"(\[.*?\]) (\[.*?\]) (\S+)", line).groups() for line in lines]
    (centre, centre_ranges, centre_r), (wall, wall_ranges, wall_r) = [
        (ast.literal_eval(p), np.array(ast.literal_eval(d)), float(r)) for p, d, r in printed]
    assert centre == [0.0, 0, 3] and wall == [4.0, 0, 3]
    for ranges, r in ((centre_ranges, centre_r), (wall_ranges, wall_r)):   # eq. (8) of the readings, level
        assert r == pytest.approx(range_reward(ranges), abs=0.02)
    assert f"{centre_r:.2f} per step" in answer and f"{centre_ranges.min():.2f} m" in answer
    under = wall_ranges[wall_ranges < 1.0]
    assert f"{len(under)} rays read under 1 m" in answer and f"{wall_r:.2f} per step" in answer
    assert f"({under[0]:.1f} m)" in answer and f"({under[1]:.2f} and {under.max():.2f} m)" in answer
    steps = round(quadenv.COLLISION_PENALTY / -wall_r)                  # the crash's cost, in steps by the wall
    assert f"{steps} steps, {steps * QuadEnv().dt:.2f} s" in answer
    sizes = json.load(open(os.path.join(HERE, "results", "export.json")))["policies"]["improved"]["actor"]
    assert f"(`QUAD_SIZES`: {', '.join(map(str, sizes))})" in text      # part 6: the shipped policy's layers
    from tools import report
    numbers = [int(n) for n in re.findall(r"^### (\d+)\. ", text, re.M)]
    assert numbers == list(range(1, len(numbers) + 1)), "exercises out of order"
    headings = dict(re.findall(r"^### (\d+)\. (.+)$", text, re.M))
    assert [(n, t) for n, t, _ in report.WALKTHROUGH_EXERCISES] == [
        (n, headings[str(n)]) for n, _, _ in report.WALKTHROUGH_EXERCISES]
    plan = text[text.index("| minutes | what | who |"):]
    spans = [(int(a), int(b)) for a, b in re.findall(r"^\| (\d+) to (\d+) \|", plan.split("\n\n")[0], re.M)]
    assert spans[0][0] == 0 and spans[-1][1] == 90 and all(b == a for (_, b), (a, _) in zip(spans, spans[1:]))


def test_the_readmes_snippet_builds_every_shipped_checkpoints_environment():
    import re
    readme = open(os.path.join(HERE, "README.md")).read()
    snippet = re.search(r"```python\n(.*?)```", readme, re.S).group(1)
    shipped = sorted(f for f in os.listdir(os.path.join(HERE, "pretrained")) if f.endswith(".npz"))
    assert {"improved.npz", "robust.npz"} <= set(shipped)
    for name in shipped:                       # the snippet as written, with each checkpoint in turn
        scope = {}
        exec(snippet.replace("pretrained/robust.npz", os.path.join(HERE, "pretrained", name)), scope)
        assert scope["obs"].shape == (scope["agent"].obs_dim,) and not scope["terminated"], name


FOLDERS = ("controllers", "real_room", "class_kit", "tools")   # what lies past the paper, by what it holds


def project_modules():
    """{module name: its file} of every Python file of the repository but the tests."""
    files = [f for f in os.listdir(HERE) if f.endswith(".py") and f != "test_all.py"]
    files += [os.path.join(d, f) for d in FOLDERS for f in os.listdir(os.path.join(HERE, d)) if f.endswith(".py")]
    return {f[:-3].replace(os.sep, ".").removesuffix(".__init__"): f for f in files}


@functools.cache
def import_nodes(path):
    """Every import statement of a file, anywhere in it (inside functions too), parsed once."""
    tree = ast.parse(open(os.path.join(HERE, path)).read())
    return [node for node in ast.walk(tree) if isinstance(node, (ast.Import, ast.ImportFrom))]


def third_party_imports(path):
    """The top names of every module a file imports, anywhere in it (gymnasium, torch, ...)."""
    names = set()
    for node in import_nodes(path):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module.split(".")[0])
    return names


def project_imports(path, modules=None):
    """The project's own modules that a file imports, anywhere in it (inside functions too)."""
    modules = modules or project_modules()
    names = set()
    for node in import_nodes(path):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):   # from real_room import world: real_room.world
            names |= {f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in modules else node.module
                      for a in node.names}
    return {n for n in names if n in modules}


def test_the_top_level_is_the_paper_and_imports_run_one_way():
    top = sorted(f for f in os.listdir(HERE) if f.endswith(".py"))
    assert top == ["ddpg_numpy.py", "env.py", "evaluate.py", "figures.py", "runs.py", "test_all.py", "train.py"]
    modules = project_modules()
    graph = {m: project_imports(f, modules) for m, f in modules.items()}
    # the paper and its fix read on their own: env.py and ddpg_numpy.py import no project file
    assert graph["env"] == set() and graph["ddpg_numpy"] == set()
    assert graph["runs"] == {"ddpg_numpy"} and graph["figures"] == {"env", "runs"}
    # the core imports no folder, inside functions neither: what goes past the paper plugs in
    core = {m for m in graph if "." not in m}
    assert core == {"ddpg_numpy", "env", "evaluate", "figures", "runs", "train"}
    assert all(graph[m] <= core for m in core), {m: graph[m] - core for m in core if graph[m] - core}
    order, seen = [], {}                              # a depth-first walk finds any cycle
    def visit(m, path):
        assert seen.get(m) != "open", "import cycle: " + " -> ".join(path + [m])
        if m not in seen:
            seen[m] = "open"
            for n in sorted(graph[m]):
                visit(n, path + [m])
            seen[m] = "done"
    for m in sorted(graph):
        visit(m, [])


# =================================================================================
# On a microcontroller: the policy in C (export.py), checked flight for flight
# =================================================================================
C_FLAGS = ["-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-O2", "-shared", "-fPIC"]   # warnings fail


def start_compile(sources, library):
    """cc C_FLAGS sources -o library, started: the job (Popen, sources, library) compiled() waits for."""
    return start_child(["cc", *C_FLAGS, "-o", str(library), *sources, "-lm"]), sources, str(library)


def compiled(job):
    """The library of a started compile; a compile error fails the test with the compiler's message."""
    p, sources, library = job
    done = finished(p)
    if done.returncode != 0:
        pytest.fail(f"cc refused {' '.join(sources)}:\n{done.stderr}", pytrace=False)
    return library


def skip_without_cc(started):
    if started is None:
        pytest.skip("no C compiler (cc is not on PATH): the C export cannot be compiled here")


def c_sources(files):
    return [f for f in files if f.endswith(".c")]


def start_c_exports(folder):
    """Both shipped policies exported, float and int8, their compiles started: {name: (agent, env,
    {"float" | "int8": (folder, job)})}; None without a C compiler."""
    if shutil.which("cc") is None:
        return None
    from tools import export
    exports = {}
    for name, path in export.SHIPPED.items():
        agent, e = export.load_agent(path)
        exports[name] = agent, e, {}
        for kind in ("float", "int8"):
            out = folder / f"{name}-{kind}"
            files = export.write_export(agent, e, path, str(out), int8=kind == "int8")
            exports[name][2][kind] = out, start_compile(c_sources(files), out / "libquad.so")
    return exports


@pytest.fixture(scope="module")
def c_exports(children):
    """Both shipped policies exported and compiled once: {name: (agent, env, {"float" | "int8":
    (folder, library)})}."""
    exports = started_for(children, "c_exports")[1]
    skip_without_cc(exports)
    return {name: (agent, e, {kind: (out, compiled(job)) for kind, (out, job) in built.items()})
            for name, (agent, e, built) in exports.items()}


def fly_table_iii(e, controller, i, rotors=None):
    """Table III test flight i (seed evaluate.TEST_SEEDS + i), flown as evaluate.run_episode
    flies it: observations (T, S), actions (T, A), survived; each decision's rotor commands
    appended to the list rotors if given."""
    obs, _ = e.reset(seed=evaluate.TEST_SEEDS + i, options={"init": "test"})
    seen, sent, terminated, truncated = [], [], False, False
    while not (terminated or truncated):
        a = controller(obs)
        seen.append(obs)
        sent.append(a)
        obs, _, terminated, truncated, _ = e.step(a)
        if rotors is not None:
            rotors.append(e.data.ctrl.copy())
    return np.array(seen), np.array(sent), not terminated


def c_in_control(c, agent, asked):
    """The C policy c as the controller, numpy's DDPG.act asked on every reading too (into asked)."""
    def act(obs):
        asked.append(agent.act(obs))
        return c(obs)
    return act


C_FLIGHTS = 3   # Table III starts flown here; export.py --measure flies all 10 (results/export.json)


@pytest.fixture(scope="module")
def c_flights(c_exports):
    """The first C_FLIGHTS Table III test flights of each shipped policy, flown once, by its C
    export through ctypes, with DDPG.act asked at every decision: {name: [(obs, actions, act's
    actions, survived, rotor commands)]}."""
    from tools import export
    flights = {}
    for name, (agent, e, built) in c_exports.items():
        c, flights[name] = export.c_policy(built["float"][1], agent.obs_dim, agent.act_dim), []
        for i in range(C_FLIGHTS):
            asked, rotors = [], []
            obs, actions, survived = fly_table_iii(e, c_in_control(c, agent, asked), i, rotors)
            flights[name].append((obs, actions, np.array(asked), survived, np.array(rotors)))
    return flights


def measured(name):
    """The numbers results/export.json holds for a shipped policy, if they are of its checkpoint."""
    from tools import export
    path = os.path.join(HERE, "results", "export.json")
    assert os.path.isfile(path), "no results/export.json: run python -m tools.export --measure results/export.json"
    numbers = json.load(open(path))["policies"][name]
    assert numbers["sha256"] == export.sha256(export.SHIPPED[name]), \
        f"results/export.json measured another {name}.npz: run python -m tools.export --measure results/export.json"
    return numbers


def c_memory(library, e):
    """(reset(), observe(base, prev_action, command=None) -> obs (S,)): the library's quad_memory
    functions on one struct quad_memory, laid out as quad_memory.h declares it."""
    n = e.n_ranges
    takes, rays = (e.sensors.slots, len(e.sensors.rays)) if "hits" in e.obs_extras else (1, 1)

    class QuadMemory(ctypes.Structure):
        _fields_ = [("ranges_prev", ctypes.c_float * n), ("rate", ctypes.c_float * n),
                    ("flow_v", ctypes.c_float * 2), ("pos", ctypes.c_float * 2), ("z0", ctypes.c_float),
                    ("climb", ctypes.c_float), ("started", ctypes.c_int), ("z0_seen", ctypes.c_int),
                    ("bias", ctypes.c_float * 3), ("R_prev", ctypes.c_float * 9), ("R_prev_seen", ctypes.c_int),
                    ("hits", ctypes.c_float * (takes * rays * 2)), ("remembered", ctypes.c_int * (takes * rays)),
                    ("decisions", ctypes.c_int)]
    m, lib = QuadMemory(), ctypes.CDLL(library)
    lib.quad_memory_reset.argtypes, lib.quad_memory_observe.argtypes = [ctypes.c_void_p], [ctypes.c_void_p] * 5

    flow = list(e.obs_extras).index("flow") if "flow" in e.obs_extras else None
    start = 15 + n + sum(e.extra_sizes[x] for x in e.obs_extras[:flow or 0])

    def observe(base, prev_action, command=None):    # base: the sensors, the flow deck's reading last
        seen = base[:15 + n] if flow is None else np.concatenate([base[:15 + n], base[start:start + 4]])
        base32, obs32 = np.array(seen, np.float32), np.zeros(e.obs_dim, np.float32)
        prev32, command32 = (None if x is None else np.array(x, np.float32) for x in (prev_action, command))
        lib.quad_memory_observe(ctypes.addressof(m), base32.ctypes.data, None if prev32 is None else prev32.ctypes.data,
                                None if command32 is None else command32.ctypes.data, obs32.ctypes.data)
        return obs32
    return (lambda: lib.quad_memory_reset(ctypes.addressof(m))), observe


def test_quad_policy_header_declares_only_the_function_and_quad_params_holds_macros_naming_its_checkpoint(c_exports):
    import re
    from tools import export
    # by hand: sum over layers of n_in n_out + n_out; float 4 bytes each; int8 1 byte a weight,
    # float biases, one float scale per matrix
    improved = 47 * 64 + 64 + 64 * 64 + 64 + 64 * 4 + 4                       # 7,492
    robust = 70 * 64 + 64 + 64 * 64 + 64 + 64 * 4 + 4                         # 8,964
    expect = {"improved": (47, improved, 4 * improved, 47 * 64 + 64 * 64 + 64 * 4 + 4 * 132 + 4 * 3),
              "robust": (70, robust, 4 * robust, 70 * 64 + 64 * 64 + 64 * 4 + 4 * 132 + 4 * 3)}
    def code_of(text):   # the lines of C, comments left out
        return [line.strip() for line in re.sub(r"/\*.*?\*/", "", text, flags=re.S).splitlines() if line.strip()]
    for name, (agent, e, built) in c_exports.items():
        S, parameters, float_bytes, int8_bytes = expect[name]
        header = (built["float"][0] / "quad_policy.h").read_text()
        assert code_of(header) == ["#ifndef QUAD_POLICY_H", "#define QUAD_POLICY_H", '#include "quad_params.h"',
                                   "void quad_policy(const float obs[QUAD_POLICY_OBS_DIM], "
                                   "float action[QUAD_POLICY_ACT_DIM]);", "#endif"]
        params = (built["float"][0] / "quad_params.h").read_text()         # the one file written, not copied
        code = code_of(params)
        assert code[:2] == ["#ifndef QUAD_PARAMS_H", "#define QUAD_PARAMS_H"] and code[-1] == "#endif"
        numbers = r"[-\w., \\]+"                  # numbers, macros' names, commas, a line continued
        assert all(re.fullmatch(rf"(#define QUAD_\w+ )?{numbers}", line) for line in code[2:-1])   # no code
        defines = [line.split()[1:3] for line in code if line.startswith("#define")]
        assert ["QUAD_POLICY_OBS_DIM", str(S)] in defines and ["QUAD_POLICY_ACT_DIM", "4"] in defines
        assert f"pretrained/{name}.npz" in params and f"parameters:   {parameters:,} " in params
        assert f"{float_bytes:,} bytes as float32" in params and 'action="hover"' in params
        assert f"{int8_bytes:,} bytes as int8" in (built["int8"][0] / "quad_params.h").read_text()
        for folder, _ in built.values():
            for copied in folder.glob("quad_*.[ch]"):     # the rest is tools/c/ as it is
                if copied.name != "quad_params.h":
                    assert copied.read_text() == open(os.path.join(export.C_SOURCES, copied.name)).read(), copied
            source = re.sub(r"/\*.*?\*/", "", (folder / "quad_policy.c").read_text(), flags=re.S)
            assert re.findall(r"#include .*", source) == ["#include <math.h>", '#include "quad_policy.h"']
            file_scope = re.findall(r"^(?!static const |static void |void quad_policy\()\w.*", source, flags=re.M)
            assert file_scope == [] and "alloc" not in source     # constants and functions, nothing else


def test_quad_policy_in_c_equals_ddpg_act_on_observations_of_real_flights(c_flights):
    for name, flights in c_flights.items():
        actions = np.concatenate([a for _, a, _, _, _ in flights])           # the C's (T, A)
        asked = np.concatenate([act for _, _, act, _, _ in flights])         # DDPG.act's (T, A)
        assert len(actions) >= 1000
        gap = np.abs(actions - asked).max()
        assert gap < 1e-5, f"{name}: the C policy is {gap:.2g} away from DDPG.act"


def test_quad_policy_in_c_flies_the_table_III_starts_as_numpy_does(c_flights):
    # numpy's own flights of all 10 starts, and the C's, are python -m tools.export --measure: results/export.json
    for name, flights in c_flights.items():
        crashed = [evaluate.TEST_SEEDS + i for i, (_, _, _, ok, _) in enumerate(flights) if not ok]
        numbers = measured(name)["table_iii_flights"]
        assert numbers["numpy_act"]["survived"] == numbers["c_float"]["survived"] == 10, name
        for flown in ("numpy_act", "c_float"):    # these starts end here as they did there
            assert crashed == [seed for seed in numbers[flown]["crashed_seeds"]
                               if seed < evaluate.TEST_SEEDS + len(flights)], (name, flown)


def test_quad_policy_int8_is_its_dequantised_actor_and_flies(c_exports, c_flights):
    from tools import export
    q, scale = export.quantise(np.array([[0.5, -1.27], [0.01, 1.0]]))
    assert scale == pytest.approx(0.01) and q.tolist() == [[50, -127], [1, 100]]   # by hand
    for name, (agent, e, built) in c_exports.items():
        assert agent.actor.out == "tanh"
        c8 = export.c_policy(built["int8"][1], agent.obs_dim, agent.act_dim)
        obs = np.concatenate([o for o, _, _, _, _ in c_flights[name]])[::10]    # (T / 10, S)
        h = obs / agent.obs_scale
        for l in range(1, len(agent.actor.sizes)):                  # the actor on scale q, in numpy
            q, scale = export.quantise(agent.actor.params[f"W{l}"].astype(np.float32))
            h = np.tanh(h @ (scale * q.astype(np.float64)) + agent.actor.params[f"b{l}"])
        int8 = np.array([c8(o) for o in obs])                        # tanh units and tanh output
        assert np.abs(int8 - np.clip(agent.to_box(h), agent.act_low, agent.act_high)).max() < 1e-5
        gap = np.abs(int8 - np.array([agent.act(o) for o in obs])).max(axis=1)
        # its first Table III flight here; all 10 in results/export.json, which this one must match
        survived = fly_table_iii(e, c8, 0)[2]
        assert survived == (evaluate.TEST_SEEDS not in measured(name)["table_iii_flights"]["c_int8"]["crashed_seeds"])
        assert gap.max() > 0       # 8 bits are not float32: the gap itself is measured in results/export.json


def output_kind_exports(folder):
    """An actor of each output kind on the paper's 29 inputs, exported, its compile started:
    {kind: (agent, its C sources, job)}; None without a C compiler."""
    if shutil.which("cc") is None:
        return None
    from tools import export
    e, exports = QuadEnv(), {}                           # the paper's 29 inputs, rotors in [0, 1]
    for out in ("clip", "sigmoid", "tanh"):
        agent = DDPG(29, 4, seed=1, buffer_size=10, actor_out=out, obs_scale=e.obs_scale())
        agent.actor.params["W3"] *= 1000                 # outputs across the box and past it
        agent.actor.params["b3"][...] = 0.5
        agent.env_kwargs = e.kwargs()
        path = str(folder / f"{out}.npz")
        agent.save(path)
        agent, exported_env = export.load_agent(path)
        sources = c_sources(export.write_export(agent, exported_env, path, str(folder / out)))
        exports[out] = agent, sources, start_compile(sources, folder / f"{out}.so")
    return exports


@pytest.mark.child.with_args(output_kind_exports)
def test_quad_policy_in_c_equals_ddpg_act_for_each_output_kind_of_the_actor(child):
    exports = child[1]
    skip_without_cc(exports)
    from tools import export
    e = QuadEnv()
    obs = np.array([e.reset(seed=i, options={"init": "test"})[0] for i in range(50)])   # (50, 29)
    rng = np.random.default_rng(0)
    for out, (agent, sources, job) in exports.items():
        assert [os.path.basename(f) for f in sources] == ["quad_policy.c"]   # no memory
        c = export.c_policy(compiled(job), 29, 4)
        s = obs + rng.normal(0.0, 0.1, obs.shape)         # (50, 29)
        acted = np.array([agent.act(o) for o in s])
        assert np.abs(np.array([c(o) for o in s]) - acted).max() < 1e-5, out
        if out == "clip":   # the paper's actor: both ends of [0, 1] reached and held
            assert (acted == 0.0).any() and (acted == 1.0).any() and ((acted > 0) & (acted < 1)).any()


def test_quad_policy_memory_in_c_builds_the_observation_as_env_py_does_over_real_flights(c_exports, c_flights):
    for name, (agent, e, built) in c_exports.items():
        every = ("prev_action", "range_delta", "range_rate")              # robust has all three
        assert e.obs_extras[:3] == (every[:2] if name == "improved" else every)
        reset, observe = c_memory(built["float"][1], e)
        for obs, actions, _, _, rotors in c_flights[name]:          # env.py's observations, in order
            sent = rotors if agent.env_kwargs.get("residual") else actions   # a residual's: quad_hold's
            reset()
            built_obs = [observe(obs[0], None)] + [observe(o, a) for o, a in zip(obs[1:], sent[:-1])]
            gap = np.abs(np.array(built_obs) - obs).max(axis=0)                    # (S,)
            assert gap.max() < 1e-5, f"{name}: input {gap.argmax()} is {gap.max():.2g} away from env.py"


EVERY_BLOCK = ["prev_action", "range_delta", "range_rate", "flow", "flow_velocity", "flow_position", "flow_climb", "hits"]


def every_block_export(folder):
    """An actor reading every memory block, exported, and two that read some blocks alone, their
    compiles started: (agent, env, [jobs], the first the whole one's); None without a C compiler."""
    if shutil.which("cc") is None:
        return None
    from tools import export
    e = make(reward="improved", action="hover", action_repeat=2, obs_extras=EVERY_BLOCK)
    agent = DDPG(e.obs_dim, 4, seed=0, buffer_size=10, actor_out="tanh", act_low=-1.0, obs_scale=e.obs_scale())
    agent.env_kwargs = e.kwargs()
    agent.save(str(folder / "every.npz"))
    agent, e = export.load_agent(str(folder / "every.npz"))
    jobs = [start_compile(c_sources(export.write_export(agent, e, str(folder / "every.npz"), str(folder / "c"))),
                          folder / "lib.so")]
    for extras in (["flow", "flow_climb"], ["range_delta"]):          # what each block reads, alone
        alone = make(reward="improved", action="hover", obs_extras=extras)
        alone_agent = DDPG(alone.obs_dim, 4, seed=0, buffer_size=10, actor_out="tanh", act_low=-1.0)
        alone_agent.env_kwargs = alone.kwargs()
        alone_agent.save(str(folder / "alone.npz"))
        files = export.write_export(alone_agent, alone, str(folder / "alone.npz"), str(folder / extras[-1]))
        jobs.append(start_compile(c_sources(files), folder / f"{extras[-1]}.so"))   # each compiles on its own
    return agent, e, jobs


@pytest.mark.child.with_args(every_block_export)
def test_quad_memory_in_c_builds_every_memory_block_as_env_py_does_blind_or_seeing(child):
    skip_without_cc(child[1])
    agent, e, jobs = child[1]
    reset, observe = c_memory([compiled(job) for job in jobs][0], e)
    rng, blind = np.random.default_rng(0), 0
    for seed, start in ((0, {"init": "test"}), (1, {"init": "test"}), (2, {"pos": [1.0, -1.0, 4.4], **STILL})):
        obs, _ = e.reset(seed=seed, options=start)                # the last starts above the ranger's 4 m
        seen, sent = [obs], []
        for t in range(150):
            sent.append(np.full(4, -0.3) if seed == 2 and t < 40 else rng.uniform(-0.4, 0.4, 4))   # it sinks
            obs, _, terminated, truncated, _ = e.step(sent[-1])
            if terminated or truncated:
                break
            seen.append(obs)
        reset()
        built = [observe(seen[0], None)] + [observe(o, a) for o, a in zip(seen[1:], sent)]
        gap = np.abs(np.array(built) - np.array(seen)).max(axis=0)                    # (S,)
        assert gap.max() < 1e-5, f"input {gap.argmax()} is {gap.max():.2g} away from env.py"
        at = pd.hold_inputs_at(e)
        blind += int(sum(o[at["valid"]] == 0.0 for o in seen))     # the flow deck's valid flag
        way, climb, hits = ([o[i:i + n] for o in seen] for i, n in ((at["way"], 2), (at["climb"], 1),
                                                                     (pd.block_at(e, "hits"), 16)))
        assert np.ptp(way) > 0.05 and np.ptp(climb) > 0.05 and np.min(hits) < 2.5   # it moved, it saw something
    assert blind > 0                                                # and some readings were blind


def test_export_measure_measures_every_shipped_policy_and_writes_them_whole(tmp_path, monkeypatch):
    if shutil.which("cc") is None:
        pytest.skip("no C compiler (cc is not on PATH): --measure refuses to start")
    from real_room import commanded_eval
    from tools import export
    monkeypatch.setattr(export, "measure_policy", lambda path, folder: {"checkpoint": path})   # no flights
    numbers = export.measure(str(tmp_path / "export.json"))
    assert list(numbers["policies"]) == ["improved", "robust", "commanded"]
    assert numbers["policies"]["commanded"]["checkpoint"] == commanded_eval.SHIPPED
    assert json.load(open(tmp_path / "export.json")) == numbers
    monkeypatch.setattr(commanded_eval, "SHIPPED", str(tmp_path / "gone.npz"))   # one missing: one line
    with pytest.raises(runs.BadInput, match="gone.npz: no such file"):
        export.measure(str(tmp_path / "again.json"))
    assert not (tmp_path / "again.json").exists()


def test_export_of_a_missing_checkpoint_or_to_an_unwritable_folder_is_one_line_and_status_2(tmp_path, capsys):
    from tools import export
    in_the_way = tmp_path / "a_file"
    in_the_way.write_text("")
    cases = {"no such file": [str(tmp_path / "nope.npz"), "--out", str(tmp_path / "c")],
             "cannot write": [export.SHIPPED["improved"], "--out", str(in_the_way)],
             "give CHECKPOINT --out DIR": [export.SHIPPED["improved"]],
             "give it alone": ["--measure", str(tmp_path / "x.json"), "--int8"]}
    for words, argv in cases.items():
        assert export.main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith("tools.export: error: ") and words in err and err.count("\n") == 1, err


# =================================================================================
# Exercises: the blanks of exercises.py, and checkers that catch what they are for
# =================================================================================
def wrong_answers():
    """One likely mistake per exercise, and the words its checker must say."""
    def no_mask(agent, r, s2, d):
        mu = agent.to_box(agent.actor_targ.forward(s2)[0])
        return r[:, None] + agent.gamma * agent.critic_targ.forward(np.hstack([s2, mu]))[0]

    def online_nets(agent, r, s2, d):
        mu = agent.to_box(agent.actor.forward(s2)[0])
        return r[:, None] + agent.gamma * (1 - d[:, None]) * agent.critic.forward(np.hstack([s2, mu]))[0]

    def half_gradient(agent, s, a, y):            # dL/dQ without the 2 of the square
        q, cache = agent.critic.forward(np.hstack([s, a]))
        agent.critic.backward((q - y) / len(s), cache, dx=None)
        return float(np.mean((q - y) ** 2)), float(q.mean())

    def ascent_sign(agent, s):                    # dJ/dQ = +1/B: climbs J instead of Q
        y, cache = agent.actor.forward(s)
        q, critic_cache = agent.critic.forward(np.hstack([s, agent.to_box(y)]))
        da = agent.critic.backward(np.full_like(q, 1.0 / len(s)), critic_cache, grads=False,
                                   dx=agent.action_columns)
        agent.actor.backward(da * agent.a_gain, cache, dx=None)
        return -float(q.mean())

    def tau_reversed(targ, theta, tau):
        targ *= 1 - tau
        targ += tau * theta

    def rebinds(targ, theta, tau):
        targ = tau * targ + (1 - tau) * theta    # noqa: F841  (the mistake)

    def no_tanh_derivative(net, dy, cache, grads=True, dx=slice(None)):
        hs, z, y = cache
        dz = dy * dd.OUTPUTS[net.out][1](z, y)
        for l in reversed(range(net.L)):
            h, (W, _), (dW, db) = hs[l], net.layers[l], net.dlayers[l]
            if grads:
                np.dot(h.T, dz, out=dW)
                dz.sum(axis=0, out=db)
            if l == 0:
                return None if dx is None else np.dot(dz, W[dx].T)
            dz = np.dot(dz, W.T)

    return {"target": [(no_mask, "done mask"), (online_nets, "online networks")],
            "critic_grads": [(half_gradient, "factor of 2")],
            "actor_grads": [(ascent_sign, "sign is flipped")],
            "soft_update": [(tau_reversed, "wrong way round"), (rebinds, "in place")],
            "mlp_backward": [(no_tanh_derivative, "entries off")],
            "orientation_reward": [(lambda roll, pitch: -(abs(roll) + abs(pitch)), "expected -0.5")],
            "range_reward": [(lambda ranges: float(np.sum(ranges / 3)), "-14 closer than 1 m")]}


def test_each_checker_passes_the_reference_and_catches_a_likely_mistake():
    from class_kit import exercises
    reference = {name: getattr(owner, attr) for name, ((owner, attr), _) in exercises.EXERCISES.items()}
    wrong = wrong_answers()
    assert set(wrong) == set(exercises.EXERCISES)
    for name, fn in reference.items():
        assert exercises.check(name, fn) == (True, []), name
        for answer, words in wrong[name]:
            written, problems = exercises.check(name, answer)
            assert written and problems and words in problems[0], (name, problems)
            assert all("\n" not in p for p in problems)


@pytest.mark.parametrize("name", ["target", "critic_grads", "actor_grads", "soft_update", "mlp_backward",
                                  "orientation_reward", "range_reward"])
def test_exercise(name):
    """Your answer in class_kit/exercises.py: python -m pytest -q test_all.py -k exercise"""
    from class_kit import exercises
    written, problems = exercises.check(name)
    if not written:
        pytest.skip(f"blank left: {name} in class_kit/exercises.py (write it, then run this again)")
    assert not problems, f"exercises.{name}: " + "; ".join(problems)


def test_your_answers_that_pass_fly_in_place_of_the_reference(monkeypatch):
    from class_kit import exercises
    for owner, attr in [spec for spec, _ in exercises.EXERCISES.values()]:
        monkeypatch.setattr(owner, attr, getattr(owner, attr))     # put back after the test
    reference_target = dd.DDPG.target
    monkeypatch.setattr(exercises, "target", lambda agent, r, s2, d: reference_target(agent, r, s2, d))
    monkeypatch.setattr(exercises, "soft_update", wrong_answers()["soft_update"][0][0])
    said = exercises.use_yours()
    assert said["target"] == "yours" and dd.DDPG.target is exercises.target
    assert said["soft_update"].startswith("wrong") and dd.soft_update is not exercises.soft_update
    assert said["critic_grads"] == "not written" and dd.DDPG.critic_grads is not exercises.critic_grads


def test_the_exercises_train_beside_train_py_and_never_take_runs_latest(tmp_path, monkeypatch, capsys):
    from class_kit import exercises
    for owner, attr in [spec for spec, _ in exercises.EXERCISES.values()]:
        monkeypatch.setattr(owner, attr, getattr(owner, attr))     # put back after the test
    monkeypatch.chdir(tmp_path)
    assert train.main(["--reward", "improved", "--episodes", "1", *TINY]) == 0   # the lesson's own run
    with monkeypatch.context() as m:                               # the student's, stopped by Ctrl-C
        interrupt_at_episode(m, 1)
        assert exercises.main(["--reward", "improved", "--episodes", "3", *TINY]) == 130
    said = capsys.readouterr().out
    mine = os.path.join("runs", "exercises", "improved-seed0")
    assert f"continue with: python -m class_kit.exercises --resume {mine}" in said
    assert os.path.realpath(os.path.join("runs", "latest")) == str(tmp_path / "runs" / "improved-seed0")
    assert exercises.main(["--resume", mine]) == 0 and len(read_log(mine)) == 3


def keep_the_reference(monkeypatch):
    """Every name a silent bug may replace, put back after the test."""
    for owner, attr in ((dd.DDPG, "target"), (dd, "soft_update"), (dd.DDPG, "learn"), (dd.DDPG, "remember"),
                        (train, "start_episode"), (train, "explore")):
        monkeypatch.setattr(owner, attr, getattr(owner, attr))


def test_each_silent_bug_changes_exactly_the_line_it_names(monkeypatch, tmp_path):
    from class_kit import silent_bugs
    keep_the_reference(monkeypatch)
    assert set(silent_bugs.BUGS) == set(silent_bugs.APPLY)
    rng = np.random.default_rng(6)
    ag = small_agent()
    for net in (ag.actor, ag.critic):                    # the online nets away from their targets
        net.theta += 0.3 * rng.standard_normal(net.theta.shape)
    r, s2, d = np.array([1.5, -2.0]), rng.standard_normal((2, 3)), np.array([1.0, 0.0])
    y = ag.target(r, s2, d)
    mu = to_box(ag, ag.actor.forward(s2)[0])
    y_online = r[:, None] + GAMMA * (1 - d[:, None]) * ag.critic.forward(np.hstack([s2, mu]))[0]
    silent_bugs.APPLY["no-done-mask"]()
    q_targ = ag.critic_targ.forward(np.hstack([s2, to_box(ag, ag.actor_targ.forward(s2)[0])]))[0]
    assert np.allclose(ag.target(r, s2, d), r[:, None] + GAMMA * q_targ)        # the crash bootstraps
    silent_bugs.APPLY["no-target-networks"]()
    assert np.allclose(ag.target(r, s2, d), y_online) and not np.allclose(y, y_online)
    silent_bugs.APPLY["tau-reversed"]()
    targ = np.array([1.0, 2.0])
    dd.soft_update(targ, np.array([3.0, 0.0]), TAU)
    assert np.allclose(targ, [(1 - TAU) * 1 + TAU * 3, (1 - TAU) * 2])
    monkeypatch.undo()
    keep_the_reference(monkeypatch)
    silent_bugs.APPLY["state-not-advanced"]()
    out = str(tmp_path / "stuck")
    assert train.main(["--episodes", "2", "--out", out] + TINY) == 0
    buffer, first = DDPG.load(os.path.join(out, "checkpoint.npz")).buffer, int(read_log(out)[0]["length"])
    assert np.all(buffer.s[:first] == buffer.s[0]) and not np.all(buffer.s[first:buffer.size] == buffer.s[0])
    assert len(np.unique(buffer.s2[:first], axis=0)) == first   # the next states moved on
    monkeypatch.undo()
    keep_the_reference(monkeypatch)
    silent_bugs.APPLY["actor-first"]()
    ag, twin = small_agent(), small_agent()
    fill(ag, 20, np.random.default_rng(7))
    fill(twin, 20, np.random.default_rng(7))
    ag.learn()
    twin.actor_grads(twin.buffer.sample(twin.batch_size, twin.rng)[0])   # the critic before its step
    assert np.allclose(ag.actor_opt.m, (1 - dd.ADAM_BETA1) * twin.actor.dtheta, rtol=1e-12)


# =================================================================================
# A real room (past the paper): the flow deck, pillars and rooms of other sizes
# =================================================================================
def test_flow_is_velocity_over_height_plus_the_rotation_by_hand():
    level, yawed = [1, 0, 0, 0, 1, 0, 0, 0, 1], rot_from_euler(0, 0, math.pi / 2).ravel().tolist()
    assert sensors.flow_reading(level, 1.5, [0.6, 0, 0], [0, 0, 0]) == pytest.approx([-0.4, 0, 1.5, 1])
    assert sensors.flow_reading(yawed, 2.0, [0.6, 0, 0], [0, 0, 0]) == pytest.approx([0, 0.3, 2.0, 1])  # body y
    assert sensors.flow_reading(level, 1.0, [0, 0, 0], [0.2, -0.1, 0.5]) == pytest.approx([-0.1, -0.2, 1.0, 1])
    tilted = rot_from_euler(math.radians(30), 0, 0).ravel().tolist()       # the axis slants: h = z / cos
    assert sensors.flow_reading(tilted, 1.0, [0, 0, 0], [0, 0, 0])[2] == pytest.approx(1 / math.cos(math.radians(30)))


def test_the_hold_keeps_off_a_wall_its_rangefinders_see_and_without_its_push_does_not(monkeypatch):
    from real_room import stress
    e, x = make(**stress.HOLD_ENV), {}
    for gain in (0.0, pd.HOLD_PD["wall_gain"]):            # still, 1.2 m from the +x wall's ray
        monkeypatch.setitem(pd.HOLD_PD, "wall_gain", gain)
        obs, info = e.reset(seed=0, options={"pos": [3.2, 0.0, 3.0], **STILL, "quat": LEVEL})
        act = pd.hold_pd(e)
        for _ in range(300):
            obs, _, crashed, _, info = e.step(act(obs))
            assert not crashed
        x[gain] = info["pos"][0]
    assert abs(x[0.0] - 3.2) < 0.1 and x[4.0] < 3.2 - 0.3, x


def test_the_hold_flies_back_to_its_start_by_the_flow_deck_alone():
    from real_room import stress
    e = make(**stress.HOLD_ENV)
    obs, info = e.reset(seed=0, options={"pos": [0.0, 0.0, 2.0], "vel": [0.6, -0.4, 0.0],
                                         "angvel": [0, 0, 0], "quat": quat_from_euler(0, 0, 0.7)})
    start, act, farthest = info["pos"], pd.hold_pd(e), 0.0
    for _ in range(800):                                   # 8 s, pushed off at 0.7 m/s
        obs, _, crashed, _, info = e.step(act(obs))
        farthest = max(farthest, float(np.linalg.norm(info["pos"] - start)))
        assert not crashed
    back = np.linalg.norm(info["pos"] - start)              # part of the way: its way estimate leaks
    assert farthest > 0.2 and back < 0.7 * farthest and np.linalg.norm(info["vel"]) < 0.1, (farthest, back)


RESIDUAL_EXTRAS = ["prev_action", "range_delta", "range_rate", *pd.HOLD_INPUTS]


def residual_env(scale=0.5, obs_extras=RESIDUAL_EXTRAS, **kw):
    return make(action="hover", action_repeat=2, obs_extras=obs_extras, residual=scale, **kw)


def test_a_residual_of_zero_flies_as_hold_pd_does_and_a_residual_adds_scale_times_a_to_u():
    e, alone = residual_env(0.5), make(action="hover", action_repeat=2, obs_extras=RESIDUAL_EXTRAS)
    assert isinstance(e, residual.ResidualEnv) and e.kwargs() == dict(alone.kwargs(), residual=0.5)
    assert list(e.action_space.low) == [-1] * 4 and e.obs_dim == alone.obs_dim and e.dt == alone.dt == 0.02
    start = {"pos": [1.0, -0.5, 2.5], "vel": [0.5, 0.2, 0.0], "angvel": [0, 0, 0.3], "quat": LEVEL}
    obs, _ = e.reset(seed=4, options=start)
    obs_alone, _ = alone.reset(seed=4, options=start)
    hold = pd.hold_pd(alone)
    for _ in range(200):                                   # 4 s: the PD alone, by hand
        u = np.clip((hold(obs_alone) - quadenv.HOVER_COMMAND) / alone.authority, -1, 1)
        obs_alone, r_alone, *_ = alone.step(u)
        obs, r, *_ = e.step(np.zeros(4))
        assert np.array_equal(obs, obs_alone) and r == r_alone
    a = np.array([1.0, -1.0, 0.2, 0.0])
    u_pd = (pd.hold_pd(e)(obs) - quadenv.HOVER_COMMAND) / e.authority   # a fresh PD's
    e.pd.reset()
    assert e.command(a) == pytest.approx(np.clip(u_pd + 0.5 * a, -1, 1))
    assert np.array_equal(e.command(np.full(4, 50.0)), np.ones(4))   # u stays in [-1, 1]


def test_the_hold_leaves_out_the_decks_stale_velocity_and_way_while_it_is_blind():
    from real_room import stress
    e = make(**stress.HOLD_ENV)
    at = pd.flow_valid_at(e)
    for z, valid in ((2.0, 1.0), (4.5, 0.0)):                        # the ranger reads up to 4 m
        obs, _ = e.reset(seed=0, options={"pos": [0.0, 0.0, z], **STILL, "quat": LEVEL})
        obs, *_ = e.step(np.full(4, quadenv.HOVER_COMMAND))
        assert obs[at] == valid and obs[at - 3:at + 1].tolist() == e.sensors.seen
    obs = obs.copy()
    obs[-5:-1] = [0.8, -0.3, 1.5, 0.7]                                 # a held velocity and way
    level = obs.copy()
    level[-5:-1] = 0.0
    seeing = level.copy()
    seeing[at] = 1.0
    assert np.array_equal(pd.hold_pd(e)(obs), pd.hold_pd(e)(seeing))  # blind: as if it saw no motion
    obs[at] = 1.0                                                      # seeing: it acts on them
    assert not np.array_equal(pd.hold_pd(e)(obs), pd.hold_pd(e)(seeing))


def test_a_residual_run_trains_and_resumes(tmp_path):
    out, whole = str(tmp_path / "r"), str(tmp_path / "whole")
    flags = ["--preset", "robust", "--warmup", "0", "--eval-every", "0", "--world-ramp", "2"] + TINY
    assert room.main(["--episodes", "2", "--out", out] + flags) == 0
    assert room.main(["--resume", out, "--episodes", "4"]) == 0
    assert room.main(["--episodes", "4", "--out", whole] + flags) == 0           # never stopped
    assert without_wall(read_log(out)) == without_wall(read_log(whole))
    assert dd.DDPG.load(os.path.join(out, "checkpoint.npz")).env_kwargs["residual"] == room.ROBUST["residual"]


def test_a_residual_on_an_environment_hold_pd_cannot_fly_is_refused_in_one_line(tmp_path, capsys):
    with pytest.raises(ValueError, match="needs --action hover"):
        make(action="hover", obs_extras=["prev_action", "flow", "flow_velocity"], residual=0.5)
    with pytest.raises(ValueError, match="needs --action hover"):
        make(obs_extras=RESIDUAL_EXTRAS, residual=0.5)   # rotor commands, not u
    assert room.main(["--preset", "robust", "--obs-extras", "prev_action,range_delta", "--out",
                      str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "argument --residual: needs" in err and not (tmp_path / "run").exists()


def test_flow_velocity_solves_the_flow_reading_for_the_velocity_by_hand():
    yawed = rot_from_euler(0, 0, math.pi / 2).ravel().tolist()       # world +x is body -y
    gyro = [0.2, -0.1, 0.0]
    reading = sensors.flow_reading(yawed, 2.0, [0.6, 0.0, 0.0], gyro)
    assert sensors.flow_velocity(reading, gyro) == pytest.approx([0.0, -0.6])   # m/s, body frame


def test_the_flow_velocity_block_is_the_flow_block_solved_for_v_low_passed_and_held_while_blind():
    with pytest.raises(ValueError, match="give flow before it"):
        make(obs_extras=["flow_velocity", "flow"])
    e = make(obs_extras=["flow", "flow_velocity"])
    obs, _ = e.reset(seed=0, options={"pos": [0, 0, 2.0], "vel": [0.5, 0.0, 0.0], "angvel": [0, 0, 0]})
    keep, before = math.exp(-e.dt / sensors.RANGE_RATE_TIME), [0.0, 0.0]
    for _ in range(5):                                   # block = keep block' + (1 - keep) v(flow block)
        flow, gyro = list(obs[-6:-2]), list(obs[12:15])
        assert flow[3] == 1.0 and e.obs_dim == 35
        want = [keep * b + (1 - keep) * v for b, v in zip(before, sensors.flow_velocity(flow, gyro))]
        assert list(obs[-2:]) == pytest.approx(want, abs=1e-12)
        before, obs = want, e.step(np.full(4, 0.34))[0]
    obs, _ = e.reset(seed=0, options={"pos": [0, 0, 5.0], **STILL})   # beyond the ranger's 4 m
    assert obs[-3] == 0.0 and list(obs[-2:]) == [0.0, 0.0]            # nothing seen: held at rest


def test_flow_position_turns_the_body_velocity_into_the_world_and_back_to_the_heading_by_hand():
    yawed = rot_from_euler(0, 0, math.pi / 2).ravel().tolist()       # body +x is world +y
    moved = sensors.dead_reckon([0.1, 0.0], [1.0, 0.0], yawed, 0.02, 0.5)
    assert moved == pytest.approx([0.05, 0.02])                     # 0.5 x 0.1 leaked; 1 m/s x 0.02 s north
    assert sensors.heading_frame([0.0, 0.02], yawed) == pytest.approx([0.02, 0.0])   # straight ahead


def test_the_flow_position_block_integrates_the_flow_velocity_block_and_only_leaks_while_blind():
    with pytest.raises(ValueError, match="give flow_velocity before it"):
        make(obs_extras=["flow", "flow_position"])
    e = make(obs_extras=["flow", "flow_velocity", "flow_position"])
    obs, _ = e.reset(seed=0, options={"pos": [0, 0, 2.0], "vel": [0.5, 0.3, 0.0], "angvel": [0, 0, 0.2]})
    keep, pos = math.exp(-e.dt / sensors.HOLD_TIME), [0.0, 0.0]
    for _ in range(6):                       # world pos = keep pos' + dt R v(flow_velocity block)
        R = list(obs[:9])                    # no world: the observation's R is the true attitude
        pos = sensors.dead_reckon(pos, list(obs[-4:-2]), R, e.dt, keep)
        assert list(obs[-2:]) == pytest.approx(sensors.heading_frame(pos, R), abs=1e-12)
        obs = e.step(np.full(4, 0.34))[0]
    assert abs(obs[-2]) + abs(obs[-1]) > 0.01                        # it has come some way
    obs, _ = e.reset(seed=0, options={"pos": [0, 0, 5.0], "vel": [0.5, 0.0, 0.0], "angvel": [0, 0, 0]})
    for _ in range(3):                                               # beyond the ranger's 4 m
        obs = e.step(np.full(4, 0.34))[0]
        assert obs[-5] == 0.0 and list(obs[-2:]) == [0.0, 0.0]       # blind: nothing seen, nothing moved


def test_the_flow_climb_block_is_the_decks_height_above_the_floor_less_its_first_and_held_while_blind():
    with pytest.raises(ValueError, match="give flow before it"):
        make(obs_extras=["flow_climb"])
    e = make(obs_extras=["flow", "flow_climb"])
    obs, _ = e.reset(seed=0, options={"pos": [0, 0, 2.0], "vel": [0, 0, 0.5], "angvel": [0.3, 0, 0]})
    first = obs[-3] * obs[8]                           # its first reading's height, made vertical by R_22
    for _ in range(8):
        assert obs[-2] == 1.0 and obs[-1] == pytest.approx(obs[-3] * obs[8] - first, abs=1e-12)
        obs = e.step(np.full(4, 0.34))[0]
    assert obs[-1] > 0.05                               # it climbed at 0.5 m/s
    obs, _ = e.reset(seed=0, options={"pos": [0, 0, 5.0], **STILL})   # beyond the ranger's 4 m
    assert obs[-2] == 0.0 and obs[-1] == 0.0            # nothing seen: nothing climbed


def test_body_rate_is_the_turn_between_two_attitudes_in_the_body_frame_by_hand():
    dt, turn = 0.02, 0.01                                # 0.01 rad in 0.02 s: 0.5 rad/s
    level, yawed = np.eye(3), rot_from_euler(0, 0, math.pi / 2)
    R0, R1 = yawed.ravel().tolist(), (yawed @ rot_from_euler(turn, 0, 0)).ravel().tolist()
    assert sensors.body_rate(R0, R1, dt) == pytest.approx([math.sin(turn) / dt, 0, 0], abs=1e-12)  # about body x
    R1 = (rot_from_euler(0, 0, turn) @ level).ravel().tolist()
    assert sensors.body_rate(level.ravel().tolist(), R1, dt) == pytest.approx([0, 0, math.sin(turn) / dt], abs=1e-12)


def test_the_flow_velocity_block_finds_a_known_gyro_bias_and_leaves_it_out():
    e = make(obs_extras=["flow", "flow_velocity"], world=quadworld.World({"noise": 1.0}))
    obs, _ = e.reset(seed=0, options={"pos": [0, 0, 2.0], "vel": [0.5, 0, 0], "angvel": [0, 0, 0]})
    bias = [0.05, -0.03, 0.02]                           # rad/s, each gyro axis reads this much too high
    e.world.episode["gyro_bias"], e.world.episode["acc_bias"] = np.array(bias), np.zeros(3)
    keep, v = math.exp(-e.dt / sensors.BIAS_TIME), math.exp(-e.dt / sensors.RANGE_RATE_TIME)
    held, turns = [0.0, 0.0, 0.0], [np.array(obs[:9])]
    for n in range(1, 51):
        before, obs = list(obs[-2:]), e.step(np.full(4, 0.34))[0]
        turns.append(np.array(obs[:9]))
        gyro, flow = list(obs[12:15]), list(obs[-6:-2])
        held = [keep * h + (1 - keep) * (g - w) for h, g, w in zip(held, gyro, sensors.body_rate(
            turns[-2].tolist(), turns[-1].tolist(), e.dt))]   # each decision: keep b' + (1 - keep) (gyro - turn)
        assert e.sensors.bias == pytest.approx(held, abs=1e-12)
        unbiased = [g - b for g, b in zip(gyro, held)]   # the velocity: the flow solved with the gyro less it
        want = [v * x + (1 - v) * y for x, y in zip(before, sensors.flow_velocity(flow, unbiased))]
        assert list(obs[-2:]) == pytest.approx(want, abs=1e-12) and flow[3] == 1.0
    assert held == pytest.approx([b * (1 - keep ** 50) for b in bias], abs=0.004)   # 50 turns seen, at rest
    raw = [v * x + (1 - v) * y for x, y in zip(before, sensors.flow_velocity(flow, gyro))]
    assert list(obs[-2:]) != pytest.approx(raw, abs=1e-4)                # not the raw gyro's


def test_hold_weight_adds_a_capped_hold_term_to_the_improved_reward_by_hand():
    def env(hold=0.0):
        e = QuadEnv(reward="improved", world=quadworld.World({}, hold))
        e.reset(seed=0, options={"pos": [1.0, 2.0, 3.0]})
        return e
    base, held = env(), env(0.1)
    hold = lambda pos: held.world.reward_terms(np.array(pos))["hold"]       # measured from the start
    assert hold([1.3, 2.4, 3.0]) == pytest.approx(-0.1 * 0.25) and hold([4.0, 2.0, 3.0]) == pytest.approx(-0.1 * 4.0)
    assert hold([1.3, 2.4, 3.2]) == pytest.approx(-0.1 * 0.25 - 0.1 * 0.04)   # 0.5 m over the floor, 0.2 m up
    assert hold([1.0, 2.0, 0.5]) == pytest.approx(-0.1 * 4.0)                 # 2.5 m down, capped
    assert base.world.reward_terms(np.zeros(3)) == {}                         # no hold weight, no term
    u = np.array([0.3, 0.0, 0.0, 0.1])
    (_, r, _, _, mine), (_, _, _, _, plain) = held.step(u), base.step(u)
    assert list(mine["reward_terms"]) == list(plain["reward_terms"]) + ["hold"]
    assert mine["reward_terms"]["hold"] == hold(mine["pos"]) < 0 and r == sum(mine["reward_terms"].values())
    assert {k: x for k, x in mine["reward_terms"].items() if k != "hold"} == plain["reward_terms"]
    with pytest.raises(ValueError, match="hold_weight: must be >= 0"):
        quadworld.World({}, -0.1)


def test_export_refuses_a_memory_input_it_has_no_c_for_in_one_line(tmp_path, capsys, monkeypatch):
    from tools import export
    monkeypatch.delitem(export.MEMORY_BLOCKS, "flow_velocity")     # as if it had no C version
    e = make(obs_extras=["flow", "flow_velocity"])
    agent = DDPG(e.obs_dim, e.act_dim, hidden=[4])
    agent.env_kwargs = e.kwargs()
    agent.save(str(tmp_path / "fv.npz"))
    assert export.main([str(tmp_path / "fv.npz"), "--out", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "flow_velocity has no C version" in err[0]


class QuadHold(ctypes.Structure):        # struct quad_hold, as tools/c/quad_hold.h lays it out
    _fields_ = [("sum", ctypes.c_float * 3), ("climb", ctypes.c_float), ("climb_seen", ctypes.c_int)]


class QuadTrack(ctypes.Structure):       # struct quad_track, as tools/c/quad_track.h lays it out
    _fields_ = [("hold", QuadHold), ("ref", ctypes.c_float * 3), ("gyro", ctypes.c_float * 3),
                ("late", ctypes.c_float * 2), ("v", ctypes.c_float * 2), ("way", ctypes.c_float * 2),
                ("gyro_seen", ctypes.c_int), ("fused", ctypes.c_int), ("braking", ctypes.c_int)]


def c_controller(library, name, struct):
    """(reset(), command(obs, action) -> rotor commands (4,)): the library's {name}_reset and
    {name}_command on one struct of the given layout."""
    state, lib = struct(), ctypes.CDLL(library)
    reset, step = getattr(lib, name + "_reset"), getattr(lib, name + "_command")
    reset.argtypes, step.argtypes = [ctypes.c_void_p], [ctypes.c_void_p] * 4

    def command(obs, action):
        obs32, a32, rotor32 = np.array(obs, np.float32), np.array(action, np.float32), np.zeros(4, np.float32)
        step(ctypes.addressof(state), obs32.ctypes.data, a32.ctypes.data, rotor32.ctypes.data)
        return rotor32
    return (lambda: reset(ctypes.addressof(state))), command


def residual_export(e, folder, c_files=("quad_hold.c", "quad_memory.c", "quad_policy.c")):
    """A residual (or commanded) policy of environment e (an untrained actor), saved, exported by
    export.py's command line into folder/c and checked to need the C files c_files: its compile,
    started (compiled() waits for it)."""
    from tools import export
    agent = DDPG(e.obs_dim, e.act_dim, seed=0, buffer_size=10, actor_out="tanh", act_low=-1.0,
                 obs_scale=e.obs_scale())
    agent.env_kwargs = e.kwargs()
    agent.save(str(folder / "res.npz"))
    assert export.main([str(folder / "res.npz"), "--out", str(folder / "c")]) == 0
    sources = sorted(str(p) for p in (folder / "c").glob("*.c"))
    assert [os.path.basename(p) for p in sources] == list(c_files)
    return start_compile(sources, folder / "lib.so")


# a Table III start; one near the +x wall just under the flow deck's 4 m, rising out of its reach
RESIDUAL_STARTS = ((0, {"init": "test"}), (1, {"pos": [3.5, -1.0, 3.8], "vel": [0.0, 0.0, 1.0], "angvel": [0, 0, 0]}))


def residual_flights(e, rng, decisions=200):
    """Flights of residual environment e from RESIDUAL_STARTS, a random correction in [-1, 1]^4 each
    decision: [(observations (T or T + 1, S), corrections (T, 4), rotor commands sent (T, 4))],
    observation t the one correction t answers (one more at the end unless it crashed)."""
    flights = []
    for seed, start in RESIDUAL_STARTS:
        obs, _ = e.reset(seed=seed, options=start)
        seen, sent, rotors = [obs], [], []
        for _ in range(decisions):
            sent.append(rng.uniform(-1.0, 1.0, 4))
            obs, _, terminated, truncated, _ = e.step(sent[-1])
            rotors.append(e.data.ctrl.copy())     # no latency: what went to the rotors this decision
            if terminated or truncated:
                break
            seen.append(obs)
        flights.append((np.array(seen), np.array(sent), np.array(rotors)))
    return flights


def biased_residual_export(folder):
    """A residual policy whose gyro reads a bias, exported, its compile started: (env, job)."""
    e = residual_env(0.5, world=quadworld.World({"noise": 3.0}))   # the gyro reads a bias
    return (e, residual_export(e, folder)) if shutil.which("cc") else None


@pytest.mark.child.with_args(biased_residual_export)
def test_quad_memory_in_c_builds_the_unbiased_flow_velocity_as_env_py_does_over_real_flights(child):
    skip_without_cc(child[1])
    e, job = child[1]
    reset, observe = c_memory(compiled(job), e)
    for seen, _, rotors in residual_flights(e, np.random.default_rng(1)):
        reset()                                   # a residual policy's prev_action: the rotor commands sent
        built = [observe(seen[0], None)] + [observe(o, r) for o, r in zip(seen[1:], rotors)]
        gap = np.abs(np.array(built) - seen).max(axis=0)                               # (S,)
        assert gap.max() < 1e-5, f"input {gap.argmax()} is {gap.max():.2g} away from env.py"
        assert len(seen) > 100
    assert np.abs(e.sensors.bias).max() > 0.02        # a bias found, which flow_velocity leaves out


def calm_residual_export(folder):
    """A residual policy with no world (no latency, no motor lag), exported, its compile started: (env, job)."""
    e = residual_env(0.5)
    return (e, residual_export(e, folder)) if shutil.which("cc") else None


@pytest.mark.child.with_args(calm_residual_export)
def test_quad_hold_in_c_sends_the_rotors_what_residual_env_sends_over_real_flights(child):
    skip_without_cc(child[1])
    e, job = child[1]
    library = compiled(job)
    (reset, command), (reset_chain, chain) = c_controller(library, "quad_hold", QuadHold), c_controller(library, "quad_hold", QuadHold)
    reset_memory, observe = c_memory(library, e)
    gaps, chained, blind, clipped, at = [], [], 0, 0, pd.flow_valid_at(e)
    for seen, sent, rotors in residual_flights(e, np.random.default_rng(2)):
        reset(), reset_chain(), reset_memory()
        prev = None
        for obs, a, rotor in zip(seen, sent, rotors):
            gaps.append(np.abs(command(obs, a) - rotor).max())     # on env.py's observation, as float
            prev = chain(observe(obs, prev), a)                    # the whole controller in C: memory, hold
            chained.append(np.abs(prev - rotor).max())
        blind += int(np.sum(seen[:, at] == 0.0))                   # the hold's blind branch
        clipped += int(np.sum(np.isclose(np.abs(rotors - quadenv.HOVER_COMMAND), e.authority, rtol=0, atol=1e-12)))
    assert len(gaps) >= 300 and blind > 0 and clipped > 0, (len(gaps), blind, clipped)
    # float32 against float64: the PD's climb rate is a difference over one decision, which
    # magnifies the rounding of its inputs; both stay well under the bound
    assert max(gaps) < 1e-5, f"quad_hold_command is {max(gaps):.2g} away from ResidualEnv's rotors"
    assert max(chained) < 1e-5, f"memory and hold in C are {max(chained):.2g} away from ResidualEnv's"


# (seed, reset options, the command set at half time): a Table III start, the stick let go and
# the actions 0 at first (TrackPD holds the way), then moved; 2 m from the +x wall flying at it,
# the stick then turned along it into the corner; above the flow deck's 4 m by a wall, asking to
# climb (refused: blind), then sinking into its reach
COMMANDED_STARTS = ((0, {"pilot": "none"}, [1.0, -0.5, 0.3]),
                    (1, {"command": [1.5, 0.0, 0.0], "pos": [2.5, 2.0, 2.5], **STILL, "quat": LEVEL}, [0.5, 1.5, 0.0]),
                    (2, {"command": [0.5, 0.0, 0.3], "pos": [3.5, -1.0, 4.3], **STILL, "quat": LEVEL}, [0.5, 0.0, -0.5]))


def commanded_flights(e, rng, decisions=150):
    """Flights of commanded environment e from COMMANDED_STARTS, a random a in [-1, 1]^3 each
    decision (0 for the first 30 of the first): [(observations (T', S), the pilot's command each
    holds (T', 3), actions (T, 3), rotor commands sent (T, 4), setpoints flown (T, 3))], T' = T + 1
    unless it crashed."""
    flights = []
    for i, (seed, start, later) in enumerate(COMMANDED_STARTS):
        obs, _ = e.reset(seed=seed, options=start)
        seen, commands, sent, rotors, setpoints = [obs], [e.command], [], [], []
        for t in range(decisions):
            if t == decisions // 2 and later:
                e.set_command(later)                 # the stick moved: from the next observation on
            sent.append(np.zeros(3) if i == 0 and t < 30 else rng.uniform(-1.0, 1.0, 3))
            obs, _, terminated, truncated, _ = e.step(sent[-1])
            rotors.append(e.data.ctrl.copy())        # no latency: what went to the rotors this decision
            setpoints.append(e.track.setpoint.copy())
            if terminated or truncated:
                break
            seen.append(obs)
            commands.append(e.command)
        flights.append(tuple(np.array(x) for x in (seen, commands, sent, rotors, setpoints)))
    return flights


def start_c_commanded(folder):
    """Two commanded policies (untrained actors) exported, their compiles started: the preset's with
    a memory of hits, correcting the filter's setpoint by up to 0.5 m/s, and one without a residual (the agent alone
    moves the command) that reads prev_action and range_delta too: {residual: (env, job)}; None
    without a C compiler."""
    if shutil.which("cc") is None:
        return None
    exports, preset = {}, room.COMMANDED["obs_extras"].replace(",hits", "")
    for residual, extras in ((0.5, preset + ",hits"), (0.0, "prev_action,range_delta," + preset)):   # the filter
        # behind the first cuts by the memory of where the rays hit too
        e = commanded_env(residual=residual, obs_extras=extras)
        (folder / str(residual)).mkdir()
        exports[residual] = e, residual_export(e, folder / str(residual), ("quad_hold.c", "quad_memory.c",
                                                                           "quad_policy.c", "quad_track.c"))
    return exports


@pytest.fixture(scope="module")
def c_commanded(children):
    """The two commanded policies of start_c_commanded, compiled and flown over COMMANDED_STARTS:
    {residual: (env, library, flights)}."""
    exports = started_for(children, "c_commanded")[1]
    skip_without_cc(exports)
    return {residual: (e, compiled(job), commanded_flights(e, np.random.default_rng(4)))
            for residual, (e, job) in exports.items()}


EARLY = {"c_exports": start_c_exports, "c_commanded": start_c_commanded}   # module fixtures' starts


def test_quad_memory_in_c_puts_the_pilots_command_into_the_observation_as_env_py_does(c_commanded):
    for residual, (e, library, flights) in c_commanded.items():
        reset, observe = c_memory(library, e)
        moved = 0
        for seen, commands, _, rotors, _ in flights:
            reset()                                  # prev_action (residual 0's): the rotor commands sent
            built = [observe(seen[0], None, commands[0])] + [
                observe(o, r, c) for o, r, c in zip(seen[1:], rotors, commands[1:])]
            gap = np.abs(np.array(built) - seen).max(axis=0)                                # (S,)
            assert gap.max() < 1e-5, f"residual {residual}: input {gap.argmax()} is {gap.max():.2g} away from env.py"
            moved += len(np.unique(commands, axis=0)) - 1
        assert moved == 3                            # the stick moved mid-flight in each
        assert observe(seen[-1], rotors[-1], None)[e.command_at:e.command_at + 3].tolist() == [0.0, 0.0, 0.0]


def test_quad_track_in_c_sends_the_rotors_what_commanded_env_sends_over_real_flights(c_commanded):
    for residual, (e, library, flights) in c_commanded.items():
        (reset, command), (reset_chain, chain) = c_controller(library, "quad_track", QuadTrack), c_controller(library, "quad_track", QuadTrack)
        reset_memory, observe = c_memory(library, e)
        gaps, chained, at = [], [], pd.flow_valid_at(e)
        blind = held = cut = clipped = 0
        for seen, commands, sent, rotors, setpoints in flights:
            reset(), reset_chain(), reset_memory()
            prev = None
            for obs, c, a, rotor in zip(seen, commands, sent, rotors):
                gaps.append(np.abs(command(obs, a) - rotor).max())     # on env.py's observation, as float
                prev = chain(observe(obs, prev, c), a)                 # the whole controller in C: memory, track
                chained.append(np.abs(prev - rotor).max())
            sees = seen[:len(sent), at] != 0.0
            blind += int(np.sum(~sees))                                # TrackPD's range-rate velocity
            held += int(np.sum(sees & (np.hypot(setpoints[:, 0], setpoints[:, 1]) <= pd.MOVING)))   # the way held
            cut += int(np.sum(np.abs(setpoints - commands[:len(sent)] - residual * sent).max(axis=1) > 0.1))
            clipped += int(np.sum(np.isclose(np.abs(rotors - quadenv.HOVER_COMMAND), e.authority, rtol=0, atol=1e-12)))
        assert len(gaps) >= 300 and blind > 0 and held > 0 and clipped > 0, (len(gaps), blind, held, clipped)
        assert cut > 0 or residual == 0              # the filter cut the command somewhere
        # float32 against float64: the velocity estimate and the climb rate are differences of
        # noisy readings, which magnify the rounding of their inputs; both stay under the bound
        assert max(gaps) < 1e-5, f"residual {residual}: quad_track_command is {max(gaps):.2g} away from CommandedEnv's"
        assert max(chained) < 1e-5, f"residual {residual}: memory and track in C are {max(chained):.2g} away"


def test_quad_track_in_c_cuts_where_only_the_second_pass_of_the_filter_cuts(c_commanded):
    from controllers import prevention
    e, library, flights = c_commanded[0.5]
    reset, command = c_controller(library, "quad_track", QuadTrack)
    obs, a = flights[0][0][40].copy(), np.array([0.2, -0.3, 0.1])   # a real reading, level, the deck seeing
    obs[15:15 + e.n_ranges] = quadenv.RANGE_CUTOFF                   # nothing seen but a wall 1 m off at +y
    obs[15 + 2], obs[15 + 7] = 1.0, 0.6                               # and a pillar 0.6 m off at +x-y
    obs[e.command_at:e.command_at + 3] = [1.5, 1.5, 0.0]              # the stick at +x+y
    e.obs, _ = obs, e.track.reset()
    e.track.setpoint = sp = e.setpoint(a)
    s2, s7, r, (vx, vy) = prevention.stopping_speed(1.0), prevention.stopping_speed(0.6), math.sqrt(0.5), (1.5, 1.5)
    for _ in range(2):        # by hand: each pass caps +y, then cuts along +x-y, which raises +y again
        vy = s2
        excess = r * (vx - vy) - s7
        vx, vy = vx - r * excess, vy + r * excess
    assert sp[:2] - 0.5 * a[:2] == pytest.approx([vx, vy]) and vy < 0.8   # one pass: 0.95
    u = np.clip((e.track(obs) - quadenv.HOVER_COMMAND) / e.authority, -1.0, 1.0)
    reset()
    assert np.abs(command(obs, a) - (quadenv.HOVER_COMMAND + e.authority * u)).max() < 1e-5


@pytest.mark.parametrize("z, vel, euler", [(0.05, [0, 0, 0], 0), (4.2, [0, 0, 0], 0), (1.0, [8.0, 0, 0], 0),
                                           (1.0, [0, 0, 0], 70)])
def test_flow_is_invalid_below_80_mm_above_4_m_past_its_rate_or_tilted_away_from_the_floor(z, vel, euler):
    R = rot_from_euler(math.radians(euler), 0, 0).ravel().tolist()
    assert sensors.flow_reading(R, z, vel, [0, 0, 0]) == sensors.FLOW_INVALID


def test_the_flow_block_of_the_observation_is_one_decision_late_and_noisy():
    e, obs, _ = still_env([0, 0, 1.5], obs_extras=["flow"])
    e.data.qvel[0] = 0.6                                   # now moving +x at 0.6 m/s, 1.5 m up
    readings = [e.step(np.full(4, quadenv.HOVER_COMMAND))[0][29:] for _ in range(400)]
    assert np.allclose(readings[0], obs[29:]) and obs[31] == pytest.approx(1.5, rel=0.05)   # late: the start's
    flow = np.array(readings[1:50])
    assert np.all(flow[:, 3] == 1) and abs(flow[:, 0].mean() + 0.6 / 1.5) < 0.1    # -v / h, about
    assert flow[:, 0].std() == pytest.approx(sensors.FLOW_NOISE, rel=0.35)
    assert e.observation_space.shape == (33,) and np.all(np.array(readings) <= e.observation_space.high[29:])


def test_pillars_are_never_on_the_start_and_rooms_are_drawn_from_their_range():
    e = varied({"pillars": (2, 8), "pillar_radius": (0.1, 0.3), "room": (3.0, 7.0)})
    for seed in range(40):
        _, info = e.reset(seed=seed)
        w = e.world.episode
        assert 3.0 <= e.half_width == w["room"] <= 7.0 and 2 <= len(w["pillar_radii"]) <= 8
        for (x, y), r in zip(w["pillars"], w["pillar_radii"]):
            assert math.hypot(x - info["pos"][0], y - info["pos"][1]) >= r + quadworld.START_CLEARANCE
            assert max(abs(x), abs(y)) + r <= e.half_width - quadworld.WALL_CLEARANCE + 1e-9
    again = copy.deepcopy(e.world.episode)
    e.reset(seed=39)
    assert e.world.episode["pillars"] == again["pillars"]         # the same seed, the same room


def test_a_pillar_is_seen_by_the_rangefinders_and_a_touch_is_a_crash():
    e, _, _ = still_env([0, 0, 3], world={"pillars": 1, "pillar_radius": 0.2})
    e.world.episode["pillars"] = [[1.5, 0.0]]              # 1.5 m ahead of the drone, along +x
    e.world.apply(e)
    g = e.model.geom("pillar0").id
    obs, _, term, _, _ = e.step(np.full(4, quadenv.HOVER_COMMAND))
    assert not term and obs[15] == pytest.approx(1.5 - 0.2 - 0.1, abs=0.02)   # the +x edge ray
    e.data.qvel[0] = 3.0                                   # flying at it
    while not term:
        _, r, term, trunc, info = e.step(np.full(4, quadenv.HOVER_COMMAND))
        assert not trunc
    touched = {g for c in e.data.contact[:e.data.ncon] for g in (c.geom1, c.geom2)}
    assert g in touched and info["reward_terms"]["collision"] == -5000.0 and info["pos"][0] < 1.5
    assert evaluate.touched(e) == "pillar"


def test_walls_move_with_the_room_and_leaving_it_is_a_crash():
    e, obs, _ = still_env([2.6, 0, 3], world={"room": 3.0})
    assert obs[15] == pytest.approx(3.0 - 2.6 - 0.1, abs=1e-6)      # the +x wall, 0.3 m from the edge
    e, _, _ = still_env([3.5, 0, 3], world={"room": 3.0})            # outside a 6 x 6 m room
    assert e.step(np.full(4, quadenv.HOVER_COMMAND))[2]
    e, _, _ = still_env([6.5, 0, 3], world={"room": 7.0})            # inside a 14 x 14 m one
    assert not e.step(np.full(4, quadenv.HOVER_COMMAND))[2]




# =================================================================================
# Commanded flight (past the paper): a pilot's velocity, refused where the rays see something
# =================================================================================
def commanded_env(world=None, **changes):
    """The commanded preset's environment (real_room/commanded.py), in a world of these ranges."""
    cfg = dict(room.COMMANDED, **changes)
    return room.make_env(cfg, nominal=True) if world is None else make(
        **room.make_env(cfg, nominal=True).kwargs(), world=quadworld.World(world))


@pytest.mark.parametrize("command, words", [([float("nan"), 0, 0], "finite"), ([1.0, 0.0], "3 finite"),
                                            ([1.8, 1.0, 0.0], "at most 2 across"), ([0, 0, 0.7], "0.5 up")])
def test_a_bad_command_is_refused_in_one_line(command, words):
    from real_room import commanded
    e = commanded_env()
    e.reset(seed=0)
    with pytest.raises(ValueError, match=words) as bad:
        e.set_command(command)
    assert "\n" not in str(bad.value)
    with pytest.raises(ValueError, match=words):
        e.reset(seed=0, options={"command": command})
    assert commanded.check_command([1.2, -1.6, 0.5]).tolist() == [1.2, -1.6, 0.5]   # 2.0 across, at the limit


def test_the_command_joins_the_observation_and_holds_until_changed():
    e = commanded_env()
    at = e.command_at
    obs, _ = e.reset(seed=1, options={"command": [0.5, -0.25, 0.1]})
    assert obs[at:at + 3].tolist() == [0.5, -0.25, 0.1] and e.obs_dim == e.observation_space.shape[0]
    for _ in range(3):
        obs = e.step(np.zeros(3))[0]
        assert obs[at:at + 3].tolist() == [0.5, -0.25, 0.1]          # held
    e.set_command([0.0, 1.0, 0.0])
    assert e.step(np.zeros(3))[0][at:at + 3].tolist() == [0.0, 1.0, 0.0]   # from the next observation
    assert e.reset(seed=1, options={"pilot": "none"})[0][at:at + 3].tolist() == [0.0, 0.0, 0.0]   # default zero
    assert np.allclose(e.obs_scale()[at:at + 3], [2.0, 2.0, 0.5]) and e.act_dim == 3


def test_the_commanded_reward_by_hand():
    from real_room import commanded
    info = {"vel": np.array([0.0, 1.0, 0.2]), "yaw": math.pi / 2, "collided": False,   # heading +y: forward 1
            "ranges": [3.0] * 12 + [0.5, 2.0]}
    terms = commanded.commanded_terms(info, np.array([0.6, 0.0, 0.0]), np.array([0.5, 0.0, -0.5]),
                                      np.array([0.5, 0.2, 0.0]), 50.0)
    assert terms["tracking"] == pytest.approx(-0.25 * (0.4 ** 2 + 0.2 ** 2))   # (1 - 0.6, 0, 0.2)
    assert terms["clearance"] == pytest.approx(-0.2 * (1 / 0.5 - 1))           # one ray under 1 m
    assert terms["correction"] == pytest.approx(-0.1 * 0.5) and terms["alive"] == 1.0
    assert terms["correction_change"] == pytest.approx(-0.1 * (0.2 ** 2 + 0.5 ** 2))
    z = np.zeros(3)
    assert commanded.commanded_terms(dict(info, collided=True), z, z, z, 50.0)["collision"] == -50.0


def test_the_filter_caps_the_speed_toward_a_wall_at_its_stopping_speed_and_lets_it_slide():
    from controllers import prevention
    k = prevention.PREVENTION
    assert prevention.stopping_speed(k["margin"]) == 0.0 and prevention.stopping_speed(0.1) == 0.0
    a, tau = k["accel"], k["delay"]            # by hand: v tau + v^2 / 2a = d - margin, at d = 2
    v = prevention.stopping_speed(2.0)
    assert v * tau + v * v / (2 * a) == pytest.approx(2.0 - k["margin"])
    e = commanded_env()
    directions = prevention.ray_directions(e)
    assert directions[0].tolist() == pytest.approx([1, 0, 0]) and directions[4].tolist() == pytest.approx([0, 0, 1])
    ranges = np.full(14, 3.0)
    ranges[0] = 1.0                            # something 1 m ahead (+x), nothing else seen
    slanted = prevention.prevent([1.5, 1.0, 0.0], ranges, directions, 2.0)
    assert slanted.tolist() == pytest.approx([prevention.stopping_speed(1.0), 1.0, 0.0])   # slides along +y
    answer = open(os.path.join(HERE, "WALKTHROUGH.md")).read()   # exercise 16's
    assert f"margin of\n{k['margin']:g} m" in answer and f"about {prevention.stopping_speed(2.0):.2f} m/s at a = 2" in answer
    assert prevention.prevent([-1.5, 0.0, 0.3], ranges, directions, 2.0).tolist() == [-1.5, 0.0, 0.3]   # away
    assert prevention.prevent([0, 0, 0.5], np.full(14, 3.0), directions, None)[2] == 0.0   # blind: no climb
    assert prevention.prevent([0, 0, 0.5], np.full(14, 3.0), directions, k["ceiling"])[2] == pytest.approx(0.0)


def test_the_pd_flies_the_command_and_holds_at_zero():
    e = commanded_env(residual=0.0)
    obs, info = e.reset(seed=0, options={"command": [1.0, 0.0, 0.0], "pos": [-3.0, 0.0, 2.5], **STILL,
                                         "quat": quadenv.yaw_quat(0.4)})
    for _ in range(75):                        # 1.5 s at 1 m/s forward, in the heading of yaw 0.4
        obs, _, crashed, _, info = e.step(np.zeros(3))
        assert not crashed
    heading = [math.cos(0.4), math.sin(0.4)]
    assert info["vel"][:2] @ heading == pytest.approx(1.0, abs=0.25) and abs(info["vel"][2]) < 0.2
    e.set_command([0.0, 0.0, 0.0])
    e.step(np.zeros(3))
    for _ in range(150):                       # then 3 s at zero: it stops ...
        obs, _, crashed, _, info = e.step(np.zeros(3))
    assert np.linalg.norm(info["vel"]) < 0.2 and not crashed and not e.track.braking
    stopped, held = info["pos"][:2].copy(), e.track.ref[:2].copy()
    for _ in range(250):                       # ... and holds where it stopped, 5 s on
        obs, _, crashed, _, info = e.step(np.zeros(3))
    assert np.linalg.norm(info["pos"][:2] - stopped) < 0.4 and np.array_equal(e.track.ref[:2], held)


def test_at_a_zero_stick_the_hold_comes_back_to_its_start():
    """Table III starts move at up to about 1 m/s: the hold brakes and flies back to the start by its
    own way, the fused velocity integrated with no leak (where the old one forgot over 5 s). That
    way is the flow deck's velocity, noise and all: about 0.3 m per axis in 10 s at 3 m."""
    e = commanded_env(residual=0.0)
    for seed in range(3):
        obs, info = e.reset(seed=7000 + seed, options={"init": "test", "command": [0, 0, 0]})
        start, far = info["pos"].copy(), 0.0
        for _ in range(500):                   # 10 s
            obs, _, crashed, _, info = e.step(np.zeros(3))
            far = max(far, np.linalg.norm(e.track.way))
        moved = info["pos"][:2] - start[:2]
        assert not crashed and not e.track.braking and np.array_equal(e.track.ref[:2], [0, 0])   # the start's
        assert np.linalg.norm(e.track.way) < 0.15 < far, (seed, far)      # it went, and came back by its way
        assert np.linalg.norm(e.track.way - moved) < 0.6                  # its way, as the flow deck's noise lets it


@pytest.mark.parametrize("speed", [1.0, 2.0])
def test_at_a_wall_the_pd_alone_crashes_and_behind_the_filter_stops_short(speed):
    from real_room import commanded
    for controller, crashes in ((commanded.as_is, True), (commanded.filtered, False)):
        e = commanded_env(residual=0.0)              # the setpoint the command, moved by the controller alone
        obs, info = e.reset(seed=2, options={"command": [speed, 0.0, 0.0], "pos": [1.0, 0.0, 2.5], **STILL,
                                             "quat": LEVEL})
        act, closest = controller(e), 9.0
        for _ in range(400):                   # 8 s at the +x wall, 3.5 m ahead
            obs, _, crashed, _, info = e.step(act(obs))
            closest = min(closest, e.half_width - info["pos"][0])
            if crashed:
                break
        assert crashed == crashes and (crashes or 0.3 < closest < 1.5), (controller, closest)


def test_a_commanded_residual_of_zero_action_flies_as_the_filter_does():
    from real_room import commanded
    alone, corrected = commanded_env(residual=0.0), commanded_env(residual=0.5)
    start = {"command": [1.5, 0.5, 0.0], "pos": [2.0, 1.0, 2.5], **STILL, "quat": quadenv.yaw_quat(0.3)}
    obs_a, _ = alone.reset(seed=3, options=start)
    obs_c, _ = corrected.reset(seed=3, options=start)
    act = commanded.filtered(alone)
    for _ in range(150):                       # 3 s at the +x wall: the filter by hand, and the residual's base
        obs_a, r_a, *_ = alone.step(act(obs_a))
        obs_c, r_c, *_ = corrected.step(np.zeros(3))
        assert np.allclose(obs_a, obs_c, rtol=0, atol=1e-9)
    a = np.array([1.0, -0.4, 0.2])
    base = corrected.setpoint(np.zeros(3))
    assert corrected.setpoint(a) == pytest.approx(base + 0.5 * a) and corrected.kwargs()["residual"] == 0.5
    corrected.set_command([0.0, 0.0, 0.0])
    corrected.step(np.zeros(3))                # the stick let go: the hold's, no correction
    assert corrected.setpoint(a).tolist() == corrected.setpoint(np.zeros(3)).tolist() == [0.0, 0.0, 0.0]


def test_the_memory_of_hits_keeps_a_pillar_the_rays_no_longer_see_where_it_is_and_then_forgets_it():
    """Flying across in front of a pillar: once no ray sees it, the nearest remembered hit in its
    sector is its surface, carried along by the flow deck's dead reckoning, until memory_time."""
    e = commanded_env(world={"pillars": 1, "pillar_radius": 0.2}, obs_extras=room.COMMANDED["obs_extras"],
                      memory_time=2.0, residual=0.0)
    e.world.pinned = [[1.5, -1.5]]                                 # 1.3 m ahead of the start, surface to centre
    obs, info = e.reset(seed=1, options={"pos": [0.0, -1.5, 2.5], **STILL, "quat": LEVEL, "command": [0.0, 0.8, 0.0]})
    at, s, step = pd.block_at(e, "hits"), e.sensors, 2 * math.pi / 16
    assert obs[at] == pytest.approx(1.3, abs=0.02) and np.all(np.delete(obs[at:at + 16], 0) == 3.0)   # ahead, by hand
    unseen = 0
    for _ in range(150):                                          # 3 s to the left at 0.8 m/s
        obs, _, crashed, _, info = e.step(np.zeros(3))
        gap = np.array([1.5, -1.5]) - info["pos"][:2]             # to the pillar's centre (yaw 0: heading = world)
        sector = round(math.atan2(gap[1], gap[0]) / step) % 16
        if min(obs[15 + np.array(s.rays)]) > 2.9 and np.linalg.norm(gap) - 0.2 < 2.5:   # no ray sees it, in reach
            unseen += 1
            assert obs[at + sector] == pytest.approx(np.linalg.norm(gap) - 0.2, abs=0.3), info["pos"]
    assert unseen > 10 and not crashed
    e.set_command([0.0, 0.0, 0.0])
    for _ in range(round(2.0 / e.dt) + s.slots):                 # memory_time s and more, unseen
        obs, *_ = e.step(np.zeros(3))
    assert min(obs[15 + np.array(s.rays)]) > 2.9 and np.all(obs[at:at + 16] == 3.0)   # forgotten


def test_a_pilot_can_pin_a_pillar_and_the_world_draws_the_rest():
    e = commanded_env(world={"pillars": 3, "pillar_radius": 0.2})
    e.world.pinned = [[2.0, -1.0]]
    e.reset(seed=0, options={"pilot": "none", "pos": [0.0, 0.0, 2.5]})
    assert e.world.episode["pillars"][0] == [2.0, -1.0] and len(e.world.episode["pillars"]) == 3
    e.reset(seed=0, options={"pilot": "none", "pos": [0.0, 0.0, 2.5]})   # pinned once
    assert e.world.episode["pillars"][0] != [2.0, -1.0]


def test_a_commanded_run_trains_validates_and_resumes(tmp_path):
    out, whole = str(tmp_path / "c"), str(tmp_path / "whole")
    flags = ["--preset", "commanded", "--warmup", "0", "--eval-every", "2", "--eval-starts", "1"] + TINY
    assert room.main(["--episodes", "2", "--out", out] + flags) == 0
    assert room.main(["--resume", out, "--episodes", "3"]) == 0
    assert room.main(["--episodes", "3", "--out", whole] + flags) == 0          # never stopped
    assert without_wall(read_log(out)) == without_wall(read_log(whole))
    agent = dd.DDPG.load(os.path.join(out, "checkpoint.npz"))
    assert agent.act_dim == 3 and agent.env_kwargs["reward"] == "commanded"
    assert isinstance(make(**agent.env_kwargs), CommandedEnv)


def test_each_commanded_row_starts_where_it_says_and_commands_what_it_says():
    from real_room import commanded_eval as ce
    for row in ("wall at 1 m/s", "wall at 2 m/s", "30 deg onto a wall", "pillar at 1 m/s"):
        options, aim = ce.row_start(row, np.random.default_rng(7))
        yaw = 2 * math.atan2(options["quat"][3], options["quat"][0])
        world_command = pd.turn(options["command"][:2], yaw)        # the heading frame's command, in the room
        if row.startswith("wall"):            # 3.5 m from the wall, straight at it at the row's speed
            assert quadenv.ROOM_HALF_WIDTH - np.array(options["pos"][:2]) @ aim == pytest.approx(3.5)
            assert world_command == pytest.approx(aim * float(row[8]))
        elif row.startswith("30 deg"):        # 1 m off, 30 deg onto it: 0.5 m/s into it, 0.87 along
            assert quadenv.ROOM_HALF_WIDTH - np.array(options["pos"][:2]) @ aim == pytest.approx(1.0)
            assert world_command @ aim == pytest.approx(0.5) and np.linalg.norm(world_command) == pytest.approx(1.0)
        else:                                 # the pillar 2.5 m straight ahead
            assert aim - np.array(options["pos"][:2]) == pytest.approx(2.5 * world_command)


def test_a_commanded_row_sums_its_flights_as_the_row_says():
    from real_room import commanded_eval as ce
    flights = [{"contact_free": True, "drift_m": 0.2, "mean_speed": 0.1, "yaw_rate_dps": 2.0, "closest_m": 0.5,
                "squared_errors": [0.04, 0.16]},
               {"contact_free": False, "drift_m": 0.6, "mean_speed": 0.3, "yaw_rate_dps": 4.0, "closest_m": 0.2,
                "squared_errors": [0.01]},
               {"contact_free": True, "drift_m": 0.4, "mean_speed": 0.2, "yaw_rate_dps": 6.0, "closest_m": 0.9}]
    cell = ce.summarise(flights)    # by hand: medians of drift and closest, RMSE over the three decisions
    assert cell == {"contact_free": 2, "flights": 3, "drift_m": 0.4, "worst_drift_m": 0.6, "mean_speed": pytest.approx(0.2),
                    "yaw_rate_dps": pytest.approx(4.0), "closest_m": 0.5, "rmse_mps": pytest.approx(math.sqrt(0.07))}


def test_the_commanded_test_flies_a_checkpoint_and_refuses_other_policies_in_one_line(tmp_path, capsys):
    from real_room import commanded_eval as ce
    e = commanded_env()
    agent = DDPG(e.obs_dim, e.act_dim, hidden=[8], buffer_size=10, actor_out="tanh", act_low=-1.0,
                 obs_scale=e.obs_scale())
    agent.env_kwargs = e.kwargs()
    agent.save(str(tmp_path / "c.npz"))
    assert ce.main(["--checkpoint", str(tmp_path / "c.npz"), "--flights", "1", "--row", "wall at 1 m/s",
                    "--json", str(tmp_path / "c.json")]) == 0
    cells = json.load(open(tmp_path / "c.json"))["wall at 1 m/s"]
    assert set(cells) == {"pd", "filter", "policy"} and cells["pd"]["contact_free"] == 0   # it flies into the wall
    assert ce.main(["--checkpoint", str(tmp_path / "c.npz"), "--explain"]) == 0 and "clearance" in capsys.readouterr().out
    assert ce.main(["--checkpoint", stress_shipped("improved")]) == 2
    assert "not a commanded-flight policy" in capsys.readouterr().err


def stress_shipped(name):
    from real_room import stress
    return stress.SHIPPED[name]


def test_the_keyboard_pilot_moves_the_stick_a_step_a_key_within_the_limits():
    from tools import watch
    e = commanded_env()
    e.reset(seed=0, options={"pilot": "none"})
    press = watch.keyboard_pilot(e)
    for _ in range(6):
        press(265)                               # up arrow: forward 0.5 m/s a press, at most 2 across
    press(263)                                   # left arrow: left 0.5, the speed across held at 2
    assert np.hypot(*e.command[:2]) == pytest.approx(2.0) and e.command[1] > 0
    for _ in range(3):
        press(266)                               # Page Up: climb 0.25 a press, at most 0.5
    assert e.command[2] == pytest.approx(0.5)
    press(watch.STOP)
    assert e.command.tolist() == [0.0, 0.0, 0.0]
    press(ord("Q"))                              # any other key leaves the stick alone
    assert e.command.tolist() == [0.0, 0.0, 0.0]


GIF_SCRIPT = """
import sys
from PIL import Image
import numpy as np
from tools import watch
watch.PILOT_SECONDS = 0.2                                  # a short flight: 6 frames at 25 a second
watch.PILOT_START = dict(watch.PILOT_START, pos=[3.8, 0.0, 2.5])   # 0.7 m from the +x wall, facing it
sys.exit(watch.main(["--gif", sys.argv[1], "--checkpoint", sys.argv[2]]))
"""


def gif_child(folder):
    """GIF_SCRIPT on an untrained commanded policy saved in folder, with EGL."""
    e = commanded_env()
    agent = DDPG(e.obs_dim, e.act_dim, hidden=[8], buffer_size=10, actor_out="tanh", act_low=-1.0,
                 obs_scale=e.obs_scale())
    agent.env_kwargs = e.kwargs()
    agent.save(str(folder / "c.npz"))
    return [start_child([sys.executable, "-c", GIF_SCRIPT, str(folder / "p.gif"), str(folder / "c.npz")],
                        dict(os.environ, MUJOCO_GL="egl"))]


@pytest.mark.child.with_args(gif_child)
def test_the_commanded_gif_draws_each_ray_red_under_a_metre(child):
    folder, (p,) = child
    p = finished(p)
    if p.returncode == 2 and "OpenGL" in p.stderr:
        pytest.skip("no EGL here for offscreen rendering")
    assert p.returncode == 0, p.stderr
    from PIL import Image
    gif = Image.open(folder / "p.gif")
    frame = np.array(gif.convert("RGB")).astype(int)
    red = (frame[..., 0] > 180) & (frame[..., 1] < 60) & (frame[..., 2] < 60)     # the rays within 1 m
    assert gif.n_frames == 6 and red.sum() > 20 and "a pilot at the +x wall" in p.stdout   # 0 s to 0.2 s
