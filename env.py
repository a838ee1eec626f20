"""The paper's flying room (IV.A) as a plain-numpy environment around MuJoCo.

QuadEnv follows Gymnasium's calling convention (reset -> (obs, info), step ->
(obs, r, terminated, truncated, info)) without depending on Gymnasium.
"""
import math
import os

import mujoco
import numpy as np

XML_PATH = os.path.join(os.path.dirname(os.path.abspath(__file__)), "quad.xml")

# ---- every number of the room, its sensors and its MDP (IV.A, V.B, Tables II, III)
ROOM_HALF_WIDTH = 4.5         # m, walls at x, y = +-4.5 (IV.A: 9 m x 9 m)
ROOM_HEIGHT = 6.0             # m, floor z = 0, ceiling z = 6 (IV.A)
RANGE_CUTOFF = 3.0            # m, rangefinder cut-off (IV.A)
NEAR = 1.0 / 3.0              # normalised reading below which eq. (8) substitutes
NEAR_VALUE = -14.0            # eq. (8): the substitute for a reading closer than 1 m
COLLISION_PENALTY = 5000.0    # eq. (9); the paper used 10,000 for its first 8,000 episodes
HOVER_COMMAND = 0.34          # V.B: all four rotors at 0.34 balance gravity (quad.xml)
MAX_STEPS = 2000              # 20 s episodes, the authors' cap
DT = 0.01                     # s, one control step (100 Hz, the authors' code)

INIT_TRAIN = {"xy_std": 2.0, "z": (2.0, 4.0), "vel_std": 1.0, "angvel_std": 1.0}  # Table II
INIT_TEST = {"xy_std": 0.5, "z": (2.0, 4.0), "vel_std": 0.5, "angvel_std": 0.5}   # Table III

# Rangefinders by layout, in observation order (sensor names of quad.xml).
EDGES_TOP_BOTTOM = ("rf_edge_px", "rf_edge_nx", "rf_edge_py", "rf_edge_ny", "rf_top", "rf_bottom")
LAYOUTS = {
    "a": EDGES_TOP_BOTTOM + tuple(f"rf_arm{k}_{s}" for k in (1, 2, 3, 4) for s in "lr"),  # Fig. 3a
    "b": EDGES_TOP_BOTTOM + tuple(f"rf_tip{k}" for k in (1, 2, 3, 4)),                   # Fig. 3b
}
REWARDS = ("paper",)

# Fixed input scaling used by the agent instead of the authors' BatchNorm (PAPER.md):
# R is already in [-1, 1]; acceleration / 10 m/s^2; angular velocity / 10 rad/s;
# ranges / 3 m (the same normalisation as eq. (8)).
OBS_SCALE_BLOCKS = {"R": 1.0, "acc": 10.0, "gyro": 10.0, "ranges": RANGE_CUTOFF}


# ---- reward terms, eq. (7) to (10): one function each; the total is their sum
def orientation_reward(roll, pitch):
    """eq. (7): minus the Euclidean norm of (roll, pitch), in radians; yaw is free."""
    return -math.hypot(roll, pitch)  # eq. (7)


def range_reward(ranges):
    """eq. (8): ranges (n,) m -> sum of readings / 3, each closer than 1 m counted as -14."""
    return sum(NEAR_VALUE if d < NEAR else d for d in (ranges / RANGE_CUTOFF).tolist())  # eq. (8)


def collision_reward(collided, penalty=COLLISION_PENALTY):
    """eq. (9): -penalty when the simulation has a contact (ncon > 0), else 0."""
    return -penalty if collided else 0.0  # eq. (9)


def paper_reward_terms(roll, pitch, ranges, collided, penalty):
    """The three terms of eq. (10), by name."""
    return {"orientation": orientation_reward(roll, pitch),
            "ranges": range_reward(ranges),
            "collision": collision_reward(collided, penalty)}


# ---- small pure helpers
def euler_zyx(R):
    """Roll, pitch, yaw (rad) of a body-to-world rotation R (3, 3), R = Rz(yaw) Ry(pitch) Rx(roll)."""
    roll = math.atan2(R[2, 1], R[2, 2])
    pitch = math.asin(max(-1.0, min(1.0, -R[2, 0])))
    yaw = math.atan2(R[1, 0], R[0, 0])
    return roll, pitch, yaw


def yaw_quat(yaw):
    """Unit quaternion (w, x, y, z) of a level attitude with heading yaw."""
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def readings_to_ranges(raw):
    """Rangefinder sensor values (n,) -> ranges (n,) in m, capped at 3 m.

    A miss (no geom along the ray within reach) is -1 in MuJoCo; it means "farther
    than the cut-off", so it reads as the 3 m cut-off. The one place this is handled.
    """
    return np.where(raw < 0.0, RANGE_CUTOFF, raw)


def inside_room(pos):
    """True while the body centre is within the room's volume (Table II can start outside)."""
    return (abs(pos[0]) < ROOM_HALF_WIDTH and abs(pos[1]) < ROOM_HALF_WIDTH
            and 0.0 < pos[2] < ROOM_HEIGHT)


def sample_initial_state(rng, init):
    """Table II / III: pos (3), vel (3), angvel (3) and a level quat (4) of random yaw."""
    pos = np.array([rng.normal(0.0, init["xy_std"]), rng.normal(0.0, init["xy_std"]),
                    rng.uniform(*init["z"])])
    vel = rng.normal(0.0, init["vel_std"], 3)
    angvel = rng.normal(0.0, init["angvel_std"], 3)
    quat = yaw_quat(rng.uniform(-math.pi, math.pi))
    return {"pos": pos, "vel": vel, "angvel": angvel, "quat": quat}


def compile_model(layout):
    """quad.xml with only the rangefinders of one layout, so no unused ray is cast."""
    spec = mujoco.MjSpec.from_file(XML_PATH)
    for sensor in list(spec.sensors):
        if sensor.type == mujoco.mjtSensor.mjSENS_RANGEFINDER and sensor.name not in LAYOUTS[layout]:
            spec.delete(sensor)
    return spec.compile()


class Box:
    """The bounds of a space: shape, low, high (what Gymnasium's Box exposes)."""

    def __init__(self, low, high):
        self.low, self.high = np.asarray(low, float), np.asarray(high, float)
        self.shape = self.low.shape

    def sample(self, rng):
        return rng.uniform(self.low, self.high)


class QuadEnv:
    """Quadrotor in the 9 x 9 x 6 m room; obs s = {R, alpha, omega, d_r} (IV.A), a = rotor commands."""

    def __init__(self, reward="paper", layout="a", max_steps=MAX_STEPS,
                 collision_penalty=COLLISION_PENALTY):
        if reward not in REWARDS:
            raise ValueError(f"unknown reward {reward!r}: choose from {', '.join(REWARDS)}")
        if layout not in LAYOUTS:
            raise ValueError(f"unknown layout {layout!r}: choose from {', '.join(LAYOUTS)}")
        if int(max_steps) < 1:
            raise ValueError(f"max_steps must be >= 1, got {max_steps}")
        self.reward_kind, self.layout = reward, layout
        self.max_steps, self.collision_penalty = int(max_steps), float(collision_penalty)
        self.model = compile_model(layout)
        self.data = mujoco.MjData(self.model)
        self.dt = self.model.opt.timestep
        self._body = self.model.body("quad").id
        self._acc = self.model.sensor("accel").adr[0]
        self._gyro = self.model.sensor("gyro").adr[0]
        self._ranges = np.array([self.model.sensor(n).adr[0] for n in LAYOUTS[layout]])
        self.n_ranges = len(self._ranges)
        # compile_model keeps the sensors in observation order: accel, gyro, ranges,
        # so one slice of sensordata is the IMU-and-ranges part of the observation
        assert (self._gyro == self._acc + 3 and self._ranges[0] == self._acc + 6
                and np.all(np.diff(self._ranges) == 1)), "quad.xml sensor order changed"
        self.obs_dim, self.act_dim = 9 + 3 + 3 + self.n_ranges, self.model.nu  # 29, 4
        big = np.full(self.obs_dim, np.inf)
        self.observation_space = Box(-big, big)
        self.action_space = Box(np.zeros(self.act_dim), np.ones(self.act_dim))
        self.np_random = None
        self.t = 0

    # ---- named getters on the physics (current state: see _advance)
    def position(self):
        return self.data.qpos[0:3].copy()

    def velocity(self):
        return self.data.qvel[0:3].copy()          # world frame, m/s

    def angular_velocity(self):
        return self.data.qvel[3:6].copy()          # body frame, rad/s

    def rotation(self):
        return self.data.xmat[self._body].reshape(3, 3)

    def angles(self):
        return euler_zyx(self.rotation())

    def ranges(self):
        """Rangefinder readings (n,) in m, capped at 3 m."""
        return readings_to_ranges(self.data.sensordata[self._ranges])

    def obs_scale(self):
        """Per-input divisors (obs_dim,) that bring each observation block to about [-1, 1]."""
        b = OBS_SCALE_BLOCKS
        return np.concatenate([np.full(9, b["R"]), np.full(3, b["acc"]), np.full(3, b["gyro"]),
                               np.full(self.n_ranges, b["ranges"])])

    def kwargs(self):
        """The constructor arguments that rebuild this environment: QuadEnv(**env.kwargs())."""
        return {"reward": self.reward_kind, "layout": self.layout, "max_steps": self.max_steps,
                "collision_penalty": self.collision_penalty}

    # ---- Gymnasium-style API
    def reset(self, seed=None, options=None):
        """Start an episode from Table II (default) or Table III (options={"init": "test"})."""
        if seed is not None or self.np_random is None:
            self.np_random = np.random.default_rng(seed)
        options = dict(options or {})
        init = {"train": INIT_TRAIN, "test": INIT_TEST}[options.pop("init", "train")]
        state = sample_initial_state(self.np_random, init)
        for key, value in options.items():
            if key not in state:
                raise ValueError(f"unknown reset option {key!r}: choose from init, {', '.join(state)}")
            state[key] = np.asarray(value, float).reshape(state[key].shape)
        d = self.data
        mujoco.mj_resetData(self.model, d)
        d.qpos[0:3], d.qpos[3:7] = state["pos"], state["quat"] / np.linalg.norm(state["quat"])
        d.qvel[0:3], d.qvel[3:6] = state["vel"], state["angvel"]
        mujoco.mj_forward(self.model, d)
        self.t = 0
        obs = self._observation()
        return obs, self._info(obs, collided=False, unstable=False)

    def step(self, action):
        """Apply rotor commands (4,) in [0, 1] for one control step of 0.01 s."""
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (self.act_dim,):
            raise ValueError(f"action must have shape ({self.act_dim},), got {a.shape}")
        if not math.isfinite(a.sum()):
            raise ValueError(f"action must be finite, got {a}")
        np.minimum(np.maximum(a, 0.0), 1.0, out=self.data.ctrl)
        unstable = not self._advance()
        self.t += 1
        if unstable:  # a diverged state is never returned: keep the last good reading
            obs, collided = self._last_obs, True
        else:
            obs = self._observation()
            collided = self.data.ncon > 0 or not inside_room(self.data.qpos)
        info = self._info(obs, collided, unstable)
        reward = sum(info["reward_terms"].values())  # eq. (10) = (7) + (8) + (9)
        terminated = collided
        truncated = self.t >= self.max_steps and not terminated
        return obs, reward, terminated, truncated, info

    # ---- internals
    def _advance(self):
        """Integrate one physics step and leave every derived quantity at the NEW state.

        mj_step computes sensors and contacts before it integrates, so they would be one
        step stale. Instead: mj_step2 (actuation, acceleration, Euler step) then mj_step1
        (kinematics, contacts, rangefinders, gyro of the new state), then the
        acceleration stage again so the accelerometer belongs to the new state too.
        Together this equals mj_step followed by mj_forward, for about one step's cost.
        """
        m, d = self.model, self.data
        mujoco.mj_step2(m, d)
        mujoco.mj_step1(m, d)
        mujoco.mj_forwardSkip(m, d, mujoco.mjtStage.mjSTAGE_VEL, 0)
        # quad.xml disables MuJoCo's auto-reset, so a diverged state shows as non-finite
        # or absurd velocities (MuJoCo's own warning threshold is 1e10)
        v = d.qvel
        return bool(v @ v < 1e12)  # False for NaN too

    def _observation(self):
        """s = {R (9, row-major), alpha (3), omega (3), d_r (n)}, IV.A; SI units."""
        d = self.data
        obs = np.concatenate((d.xmat[self._body], d.sensordata[self._acc:]))  # (9 + 3 + 3 + n,)
        obs[15:] = readings_to_ranges(obs[15:])
        self._last_obs = obs  # kept so that a diverged step can report the last finite reading
        return obs

    def _info(self, obs, collided, unstable):
        roll, pitch, yaw = euler_zyx(obs[:9].reshape(3, 3))
        ranges = obs[15:]
        terms = paper_reward_terms(roll, pitch, ranges, collided, self.collision_penalty)
        if unstable:  # the physics holds NaN: report where it last was
            pos, vel, angvel = (self._last_info[k] for k in ("pos", "vel", "angvel"))
        else:
            pos, vel, angvel = self.position(), self.velocity(), self.angular_velocity()
        self._last_info = {"reward_terms": terms, "roll": roll, "pitch": pitch, "yaw": yaw,
                "ranges": ranges, "pos": pos, "vel": vel, "angvel": angvel,
                "collided": bool(collided),
                "unstable": bool(unstable), "ncon": int(self.data.ncon), "t": self.t}
        return self._last_info
