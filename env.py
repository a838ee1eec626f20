"""The paper's flying room (IV.A) as a plain-numpy environment around MuJoCo, with Gymnasium's
calling convention (reset -> (obs, info), step -> (obs, r, terminated, truncated, info)).

Reading order: the numbers of IV.A, the reward terms of eq. (7) to (10) and the improved ones,
small helpers, QuadEnv. A world that varies and more sensors are objects QuadEnv is handed (the
interface is in its docstring; real_room/ holds the real room's); nothing past the paper is
imported here."""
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
IMPROVED_COLLISION_PENALTY = 50.0  # eq. (9) rescaled for the improved reward (order-1 rewards)
HOVER_COMMAND = 0.34          # V.B: all four rotors at 0.34 balance gravity (quad.xml)
MAX_STEPS = 2000              # 20 s episodes, the authors' cap

INIT_TRAIN = {"xy_std": 2.0, "z": (2.0, 4.0), "vel_std": 1.0, "angvel_std": 1.0}  # Table II
INIT_TEST = {"xy_std": 0.5, "z": (2.0, 4.0), "vel_std": 0.5, "angvel_std": 0.5}   # Table III

# Rangefinders by layout, in observation order (sensor names of quad.xml).
EDGES_TOP_BOTTOM = ("rf_edge_px", "rf_edge_nx", "rf_edge_py", "rf_edge_ny", "rf_top", "rf_bottom")
LAYOUTS = {
    "a": EDGES_TOP_BOTTOM + tuple(f"rf_arm{k}_{s}" for k in (1, 2, 3, 4) for s in "lr"),  # Fig. 3a
    "b": EDGES_TOP_BOTTOM + tuple(f"rf_tip{k}" for k in (1, 2, 3, 4)),                   # Fig. 3b
}
REWARDS = ("paper", "improved", "paper-velocity")   # the last: eq. (10) and V.C's velocity penalties alone
ACTIONS = ("rotor", "hover")  # rotor: a in [0, 1] (IV.A); hover: u in [-1, 1] around hover
OBS_EXTRAS = ("prev_action", "range_delta")   # optional memory after the 29 (a Sensors object adds more)

# The IMU saturates like a real one at its widest full-scale setting: +-16 g and
# +-2000 deg/s (InvenSense MPU-6000/6050 and TDK ICM-42688-P datasheets). Readings
# beyond are clipped, so every observation has a finite bound.
ACC_RANGE = 16 * 9.81                 # m/s^2
GYRO_RANGE = math.radians(2000.0)     # rad/s
IMU_FULL_SCALE = [ACC_RANGE] * 3 + [GYRO_RANGE] * 3
UNIT = [1.0] * 4                      # action="hover": each u is clipped to [-1, 1]

# ---- past the paper (V.C, VI): weights of the improved reward, per decision
IMPROVED_WEIGHTS = {
    "alive": 1.0,              # + per decision survived: a crash then costs the future
    "orientation": 3.0,        # x eq. (7)
    "ranges": 0.05,            # x eq. (8): -0.7 per ray within 1 m instead of -14
    "yaw_rate": 0.2,           # x omega_z^2 (V.C: yaw was left free and the agent spun)
    "angular_velocity": 0.01,  # x (omega_x^2 + omega_y^2) (V.C)
    "linear_velocity": 0.1,    # x |v|^2 (V.C)
    "action": 0.05,            # x |u|^2: stay near hover
    "action_change": 0.1,      # x |u - u_prev|^2: no bang-bang
}
HOVER_AUTHORITY = 0.15         # action="hover": rotor = 0.34 + 0.15 u, u in [-1, 1] (default)
# reward="paper-velocity": eq. (10) minus V.C's "penalty on the basis of linear and angular
# velocities" alone; at weights of 1, sqrt(14) m/s or rad/s costs what eq. (8) pays (+14)
VELOCITY_WEIGHTS = {"linear_velocity": 1.0, "angular_velocity": 1.0}   # x |v|^2, x |omega|^2

# Fixed input scaling instead of the authors' BatchNorm (README, Departures): R is in [-1, 1];
# acceleration / 10 m/s^2, angular velocity / 10 rad/s, ranges / 3 m (as eq. (8) normalises).
OBS_SCALE_BLOCKS = {"R": 1.0, "acc": 10.0, "gyro": 10.0, "ranges": RANGE_CUTOFF}

# ---- reward terms, eq. (7) to (10): one function each; the total is their sum
def orientation_reward(roll, pitch):
    """eq. (7): minus the Euclidean norm of (roll, pitch), in radians; yaw is free."""
    return -math.hypot(roll, pitch)  # eq. (7)


def range_reward(ranges):
    """eq. (8): ranges (n floats) m -> sum of readings / 3, each closer than 1 m counted as -14."""
    return sum([NEAR_VALUE if (x := d / RANGE_CUTOFF) < NEAR else x for d in ranges])  # eq. (8)


def collision_reward(collided, penalty=COLLISION_PENALTY):
    """eq. (9): -penalty when the simulation has a contact (ncon > 0), else 0."""
    return -penalty if collided else 0.0  # eq. (9)


def paper_reward_terms(roll, pitch, ranges, collided, penalty=COLLISION_PENALTY):
    """The three terms of eq. (10), by name (the paper's penalty of a crash, or another)."""
    return {"orientation": orientation_reward(roll, pitch),
            "ranges": range_reward(ranges),
            "collision": collision_reward(collided, penalty)}


# ---- the improved reward (past the paper): the paper's terms rescaled, plus V.C's fixes
def yaw_rate_penalty(angvel, w):
    """V.C: yaw was not in eq. (7) and the agent spun; penalise the yaw rate (rad/s)."""
    return -w * angvel[2] ** 2


def angular_velocity_penalty(angvel, w):
    """V.C: penalise roll and pitch rates (rad/s, body frame)."""
    return -w * (angvel[0] ** 2 + angvel[1] ** 2)


def linear_velocity_penalty(vel, w):
    """V.C: penalise speed (m/s): a calm hover, not a wanderer."""
    return -w * (vel[0] ** 2 + vel[1] ** 2 + vel[2] ** 2)


def action_penalty(u, u_prev, w_size, w_change):
    """Size of the command around hover (4 floats) and its change since the last decision."""
    change = [(x - y) * (x - y) for x, y in zip(u, u_prev)]
    return -w_size * sum([x * x for x in u]), -w_change * sum(change)


def improved_reward_terms(paper, vel, angvel, u, u_prev, w=IMPROVED_WEIGHTS):
    """The improved reward's terms by name, from the paper's terms (paper_reward_terms, with the
    improved crash penalty) rescaled and V.C's penalties; their sum is the reward (weights w)."""
    size, change = action_penalty(u, u_prev, w["action"], w["action_change"])
    return {"alive": w["alive"],
            "orientation": w["orientation"] * paper["orientation"],
            "ranges": w["ranges"] * paper["ranges"],
            "collision": paper["collision"],
            "yaw_rate": yaw_rate_penalty(angvel, w["yaw_rate"]),
            "angular_velocity": angular_velocity_penalty(angvel, w["angular_velocity"]),
            "linear_velocity": linear_velocity_penalty(vel, w["linear_velocity"]),
            "action": size, "action_change": change}


# ---- small pure helpers
def clip(x, lo, hi):
    """x (a Python float) limited to [lo, hi]; cheaper than min(max(x, lo), hi) and numpy."""
    return lo if x < lo else hi if x > hi else x


def saturate(values, limits):
    """Each of values (floats) limited to +-its limit (floats): clip() for a list, in one pass."""
    return [-lim if x < -lim else lim if x > lim else x for x, lim in zip(values, limits)]


def euler_zyx(R):
    """Roll, pitch, yaw (rad) of a body-to-world rotation R = Rz(yaw) Ry(pitch) Rx(roll),
    given as its 9 entries row-major (Python floats are the cheapest to index)."""
    roll = math.atan2(R[7], R[8])         # atan2(R21, R22)
    pitch = math.asin(clip(-R[6], -1.0, 1.0))       # -asin(R20)
    yaw = math.atan2(R[3], R[0])          # atan2(R10, R00)
    return roll, pitch, yaw


def yaw_quat(yaw):
    """Unit quaternion (w, x, y, z) of a level attitude with heading yaw."""
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def readings_to_ranges(raw):
    """Rangefinder sensor values (n floats) -> ranges [n floats] in m, capped at 3 m: MuJoCo's -1
    for a miss (no geom within reach) means "farther than the cut-off" (the one place for it)."""
    return [RANGE_CUTOFF if x < 0.0 else x for x in raw]


def inside_room(pos, half_width=ROOM_HALF_WIDTH):
    """True while the body centre is within the room's volume (Table II can start outside)."""
    return abs(pos[0]) < half_width and abs(pos[1]) < half_width and 0.0 < pos[2] < ROOM_HEIGHT


def sample_initial_state(rng, init):
    """Table II / III: pos (3), vel (3), angvel (3) and a level quat (4) of random yaw."""
    pos = np.array([rng.normal(0.0, init["xy_std"]), rng.normal(0.0, init["xy_std"]),
                    rng.uniform(*init["z"])])
    vel = rng.normal(0.0, init["vel_std"], 3)
    angvel = rng.normal(0.0, init["angvel_std"], 3)
    quat = yaw_quat(rng.uniform(-math.pi, math.pi))
    return {"pos": pos, "vel": vel, "angvel": angvel, "quat": quat}


def compile_model(layout, world=None):
    """quad.xml with only the rangefinders of one layout, so no unused ray is cast; a world
    (world.py) compiles it with what it adds."""
    spec = mujoco.MjSpec.from_file(XML_PATH)
    for sensor in list(spec.sensors):
        if sensor.type == mujoco.mjtSensor.mjSENS_RANGEFINDER and sensor.name not in LAYOUTS[layout]:
            spec.delete(sensor)
    return spec.compile() if world is None else world.compile(spec)


class Box:
    """The bounds of a space: shape, low, high (what Gymnasium's Box exposes)."""

    def __init__(self, low, high):
        self.low, self.high = np.asarray(low, float), np.asarray(high, float)
        self.shape = self.low.shape


class QuadEnv:
    """Quadrotor in the 9 x 9 x 6 m room; obs s = {R, alpha, omega, d_r} (IV.A), a = rotor commands.
    The defaults are the paper's MDP; the improved path adds action_repeat (a decision every
    k x 0.01 s), action="hover" (u in [-1, 1] around hover) and obs_extras (memory after the 29
    inputs). info["paper_reward"] is eq. (10) of each decision, whatever the reward.

    What goes past the paper is handed in, and asked only this (real_room/ holds the real room's):
      world    compile(spec) -> the model, once; reset(env) each episode, after the start is drawn
               (it may move the walls: env.half_width); command(ctrl) -> the rotor commands applied
               now, and step(env) before the physics, each decision; sense(truth, rng) -> what the
               sensors report of the true readings; reward_terms(pos) -> its own reward terms
               (reward="improved"). None: the paper's room.
      sensors  names: the obs_extras blocks it makes; attach(env): then .sizes, .bounds (low list,
               high list) and .scale of each block; reset() each episode; block(name, env, ranges,
               delta, imu) -> the block's list; settings() -> what else rebuilds it (kwargs()
               keeps it). None: the paper's inputs and OBS_EXTRAS alone.
    Either keeps state only within an episode."""

    def __init__(self, reward="paper", layout="a", max_steps=MAX_STEPS,
                 collision_penalty=None, action_repeat=1, action="rotor",
                 obs_extras=(), world=None, hover_authority=HOVER_AUTHORITY, sensors=None):
        for name, value, allowed in (("reward", reward, REWARDS), ("layout", layout, LAYOUTS),
                                     ("action", action, ACTIONS)):
            if value not in allowed:
                raise ValueError(f"{name}: unknown {value!r} (choose from {', '.join(allowed)})")
        known = OBS_EXTRAS + (sensors.names if sensors else ())
        for extra in obs_extras:
            if extra not in known:
                raise ValueError(f"obs_extras: unknown {extra!r} (choose from {', '.join(known)})")
        for name, value in (("max_steps", max_steps), ("action_repeat", action_repeat)):
            if int(value) < 1:
                raise ValueError(f"{name}: must be an integer > 0, got {value}")
        if not 0.0 < float(hover_authority) <= HOVER_COMMAND:
            raise ValueError(f"hover_authority: must be in (0, {HOVER_COMMAND}], got {hover_authority}")
        self.world = world                    # None: the paper's room
        self.reward_kind, self.layout, self.action_kind = reward, layout, action
        if collision_penalty is None:   # eq. (9)'s 5000, or its rescaled 50 for the improved reward
            collision_penalty = IMPROVED_COLLISION_PENALTY if reward == "improved" else COLLISION_PENALTY
        self.max_steps, self.collision_penalty = int(max_steps), float(collision_penalty)
        self.action_repeat, self.obs_extras = int(action_repeat), tuple(obs_extras)
        self.authority = float(hover_authority)     # action="hover": rotor = 0.34 + authority u
        self.model = compile_model(layout, world)
        self.data = mujoco.MjData(self.model)
        self.dt = self.model.opt.timestep * self.action_repeat   # s per decision
        self._body, self._acc = self.model.body("quad").id, self.model.sensor("accel").adr[0]
        self._gyro = self.model.sensor("gyro").adr[0]
        self._ranges = np.array([self.model.sensor(n).adr[0] for n in LAYOUTS[layout]])
        self.n_ranges = len(self._ranges)
        # compile_model keeps the sensors in observation order: accel, gyro, ranges,
        # so one slice of sensordata is the IMU-and-ranges part of the observation
        assert (self._gyro == self._acc + 3 and self._ranges[0] == self._acc + 6
                and np.all(np.diff(self._ranges) == 1)), "quad.xml sensor order changed"
        # views into MjData, made once (they follow every step): the body's R, the sensors,
        # the free joint's position and velocity (and their parts), the rotor commands
        self._R, self._sensors = self.data.xmat[self._body], self.data.sensordata[self._acc:]
        self._qpos, self._qvel, self._ctrl = self.data.qpos, self.data.qvel, self.data.ctrl
        self._pos, self._vel, self._angvel = self._qpos[0:3], self._qvel[0:3], self._qvel[3:6]
        self.act_dim = self.model.nu                                           # 4
        self.sensors = sensors
        if sensors:
            sensors.attach(self)
        self.extra_sizes = {"prev_action": self.act_dim, "range_delta": self.n_ranges,
                            **(sensors.sizes if sensors else {})}
        self.obs_dim = 9 + 3 + 3 + self.n_ranges + sum(self.extra_sizes[e] for e in self.obs_extras)  # 29
        self.observation_space = Box(*self._observation_bounds())
        low = 0.0 if action == "rotor" else -1.0
        self.action_space = Box(np.full(self.act_dim, low), np.ones(self.act_dim))
        self.np_random = None
        self.half_width = ROOM_HALF_WIDTH   # the walls' distance from the centre (a world may move them)
        self.t = 0

    def _observation_bounds(self):
        """low, high (obs_dim,): R in [-1, 1], the IMU within its full scale, ranges in [0, 3] m,
        then each extra block's (low list, high list)."""
        n, a, k = self.n_ranges, self.act_dim, self.authority
        extra = {"prev_action": ([-HOVER_COMMAND / k] * a, [(1 - HOVER_COMMAND) / k] * a),
                 "range_delta": ([-RANGE_CUTOFF] * n, [RANGE_CUTOFF] * n),
                 **(self.sensors.bounds if self.sensors else {})}
        r = 1.0 + 1e-9   # rotation entries are cosines; the slack covers rounding
        imu = np.array(IMU_FULL_SCALE)
        lo = [[-r] * 9, -imu, [0.0] * n] + [extra[e][0] for e in self.obs_extras]
        hi = [[r] * 9, imu, [RANGE_CUTOFF] * n] + [extra[e][1] for e in self.obs_extras]
        return np.concatenate(lo), np.concatenate(hi)

    def rotor_commands(self, a):
        """The agent's action, 4 Python floats -> rotor commands [4 floats] in [0, 1]."""
        if self.action_kind == "hover":   # within [0, 1], since authority <= 0.34
            return [HOVER_COMMAND + self.authority * x for x in saturate(a, UNIT)]
        return [clip(x, 0.0, 1.0) for x in a]

    def obs_scale(self):
        """Per-input divisors (obs_dim,) that bring each observation block to about [-1, 1]."""
        b = OBS_SCALE_BLOCKS
        blocks = [np.full(9, b["R"]), np.full(3, b["acc"]), np.full(3, b["gyro"]),
                  np.full(self.n_ranges, b["ranges"])]
        extra = {"prev_action": np.ones(self.act_dim), "range_delta": np.full(self.n_ranges, 0.05),
                 **(self.sensors.scale if self.sensors else {})}
        return np.concatenate(blocks + [np.asarray(extra[e], float) for e in self.obs_extras])

    def kwargs(self):
        """The constructor arguments that rebuild this environment, its world left out:
        QuadEnv(**env.kwargs()) flies the paper's room (with sensors, real_room/train.py's env_of)."""
        return {"reward": self.reward_kind, "layout": self.layout, "max_steps": self.max_steps,
                "collision_penalty": self.collision_penalty, "action_repeat": self.action_repeat,
                "action": self.action_kind, "obs_extras": list(self.obs_extras),
                "hover_authority": self.authority, **(self.sensors.settings() if self.sensors else {})}

    # ---- Gymnasium-style API
    def reset(self, seed=None, options=None):
        """Start an episode from Table II (default) or Table III (options={"init": "test"}).

        options may also fix "pos" (3), "vel" (3), "angvel" (3, body frame), "quat" (4).
        """
        if seed is not None or self.np_random is None:
            self.np_random = np.random.default_rng(seed)
        options = dict(options or {})
        init = options.pop("init", "train")
        if init not in ("train", "test"):
            raise ValueError(f"unknown init {init!r}: choose from train, test")
        state = sample_initial_state(self.np_random, INIT_TRAIN if init == "train" else INIT_TEST)
        for key, value in options.items():
            if key not in state:
                raise ValueError(f"unknown reset option {key!r}: choose from init, {', '.join(state)}")
            state[key] = np.asarray(value, float).reshape(state[key].shape)
        d = self.data
        mujoco.mj_resetData(self.model, d)
        d.qpos[0:3], d.qpos[3:7] = state["pos"], state["quat"] / np.linalg.norm(state["quat"])
        d.qvel[0:3], d.qvel[3:6] = state["vel"], state["angvel"]
        if self.world:               # this episode's drone and air, drawn after the start
            self.world.reset(self)
        mujoco.mj_forward(self.model, d)
        self.t = 0
        self._u_prev = [0.0] * self.act_dim     # as if the last command were hover
        self._seen_prev = None                  # so the first range_delta is 0
        if self.sensors:
            self.sensors.reset()
        obs = self._observation(self._u_prev)
        self._last_info = self._info(self._u_prev, collided=False, unstable=False, paper_inside=0.0)
        return obs, self._last_info

    def step(self, action):
        """Apply an action (4,) for action_repeat x 0.01 s: rotor commands in [0, 1]
        (action="rotor", the paper) or u in [-1, 1] around hover (action="hover")."""
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (self.act_dim,):
            raise ValueError(f"action must have shape ({self.act_dim},), got {a.shape}")
        values = a.tolist()                   # 4 Python floats: cheaper than numpy calls
        if not math.isfinite(sum(values)):
            raise ValueError(f"action must be finite, got {a}")
        command = self.rotor_commands(values)
        if self.world:               # a command sent earlier (latency), and the gusts move on
            self._ctrl[:] = self.world.command(command)
            self.world.step(self)
        else:
            self._ctrl[:] = command
        # the command just sent, around hover, for the improved reward and the prev_action memory
        u = [(c - HOVER_COMMAND) / self.authority for c in command]
        collided = unstable = False
        paper_inside = 0.0   # eq. (10) summed over the 0.01 s steps inside this decision
        for k in range(self.action_repeat):
            unstable = not self._advance()
            collided = unstable or self.data.ncon > 0 or not inside_room(self._pos.tolist(), self.half_width)
            if collided:
                break
            if k < self.action_repeat - 1:
                paper_inside += self._paper_reward_inside()
        if not unstable:   # the acceleration stage again, so that the accelerometer reads the state
            mujoco.mj_forwardSkip(self.model, self.data, mujoco.mjtStage.mjSTAGE_VEL, 0)
        self.t += 1
        # a diverged state is never returned: keep the last good reading
        obs = self._last_obs if unstable else self._observation(u)
        info = self._last_info = self._info(u, collided, unstable, paper_inside)
        reward = sum(info["reward_terms"].values())  # eq. (10) = (7) + (8) + (9), or the improved terms
        terminated = collided
        truncated = self.t * self.action_repeat >= self.max_steps and not terminated
        return obs, reward, terminated, truncated, info

    # ---- internals
    def _advance(self):
        """One physics step, contacts and sensors at the NEW state, where mj_step leaves them a step
        stale: mj_step2 (actuation, acceleration, Euler step), then mj_step1 (kinematics, contacts,
        rays, gyro). The accelerometer waits for step's mj_forwardSkip, once per decision."""
        m, d = self.model, self.data
        mujoco.mj_step2(m, d)
        mujoco.mj_step1(m, d)
        # quad.xml disables MuJoCo's auto-reset, so a diverged state shows as non-finite
        # or absurd velocities (MuJoCo's own warning threshold is 1e10)
        v = self._qvel
        return bool(v.dot(v) < 1e12)  # False for NaN too

    def _kinematics(self):
        """Copies of pos (3,) m, vel (3,) m/s (world frame) and angvel (3,) rad/s (body frame)."""
        return self._pos.copy(), self._vel.copy(), self._angvel.copy()

    def _paper_reward_inside(self):
        """eq. (10) of a physics step inside a decision (no contact there): info["paper_reward"],
        the yardstick of every controller whatever reward it trains on, sums these."""
        roll, pitch, _ = euler_zyx(self._R.tolist())
        return orientation_reward(roll, pitch) + range_reward(readings_to_ranges(self._sensors.tolist()[6:]))

    def _read(self):
        """The true readings of the current state: R (9, row-major), alpha (3), omega (3),
        d_r (n), as Python floats (cheaper than numpy calls for these few numbers)."""
        raw = self._sensors.tolist()                                  # IMU, then the rangefinders
        return self._R.tolist() + raw[:6] + readings_to_ranges(raw[6:])

    def _observation(self, u):
        """s = {R (9, row-major), alpha (3), omega (3), d_r (n)}, IV.A, SI units; then extras.
        u (4 floats): the command just sent, around hover (for the prev_action memory).
        Built as one list of Python floats, made an array once."""
        self._truth = self._read()                                     # what the reward sees
        reported = self._truth if self.world is None else \
            self.world.sense(np.array(self._truth), self.np_random).tolist()   # what the sensors say
        imu = saturate(reported[9:15], IMU_FULL_SCALE)                  # the IMU's full scale
        ranges = reported[15:]
        obs = reported[:9] + imu + ranges
        if self.obs_extras:     # memory after the 29 (the paper has none); sensors.py's blocks
            prev = ranges if self._seen_prev is None else self._seen_prev
            delta = [x - y for x, y in zip(ranges, prev)]              # m, since the last decision
            own = {"prev_action": u, "range_delta": delta}            # u: the command just sent
            for e in self.obs_extras:
                obs += own[e] if e in own else self.sensors.block(e, self, ranges, delta, imu)
        self._seen_prev = ranges
        self._last_obs = np.array(obs, dtype=np.float64)   # kept: a diverged step reports the last finite one
        return self._last_obs

    def _reward_terms(self, paper, vel, angvel, u, u_prev, pos):
        """This environment's reward terms by name, from eq. (10)'s terms `paper` (with this
        environment's crash penalty): those alone, with V.C's velocity penalties, or the improved
        set and the world's (pos (3,))."""
        if self.reward_kind == "paper":
            return paper
        if self.reward_kind == "paper-velocity":
            w = VELOCITY_WEIGHTS
            return dict(paper, linear_velocity=linear_velocity_penalty(vel, w["linear_velocity"]),
                        angular_velocity=angular_velocity_penalty(angvel, w["angular_velocity"]),
                        yaw_rate=yaw_rate_penalty(angvel, w["angular_velocity"]))   # all of omega
        terms = improved_reward_terms(paper, vel, angvel, u, u_prev)
        if self.world:
            terms.update(self.world.reward_terms(pos))
        return terms

    def _info(self, u, collided, unstable, paper_inside):
        """Angles, ranges, kinematics and the reward terms of this step; u (4,) around hover;
        eq. (10) of the decision: paper_inside, its inner steps', and the state's."""
        roll, pitch, yaw = euler_zyx(self._truth[:9])   # the reward sees the truth, not the sensors
        ranges = self._truth[15:]
        if unstable:  # the physics holds NaN: report where it last was
            pos, vel, angvel = (self._last_info[k] for k in ("pos", "vel", "angvel"))
        else:
            pos, vel, angvel = self._kinematics()
        paper = paper_reward_terms(roll, pitch, ranges, collided, self.collision_penalty)
        terms = self._reward_terms(paper, vel.tolist(), angvel.tolist(), u, self._u_prev, pos)
        self._u_prev = u
        yardstick = paper["orientation"] + paper["ranges"] + collision_reward(collided)   # eq. (10), -5000
        return {"reward_terms": terms, "roll": roll, "pitch": pitch, "yaw": yaw,
                "ranges": ranges, "pos": pos, "vel": vel, "angvel": angvel,
                "collided": bool(collided), "unstable": bool(unstable),
                "ncon": int(self.data.ncon), "t": self.t, "paper_reward": paper_inside + yardstick}
