"""Commanded flight in the real room (past the paper): a pilot commands a velocity, (forward, left,
up) m/s in the drone's heading frame, and the drone flies it, refusing what its rangefinders see.
real_room/commanded_eval.py flies the evaluation of RESULTS.md.

CommandedEnv wraps a QuadEnv of the real room: the command joins the observation (real_room/
sensors.py's "command" block) and controllers/pd.py's TrackPD flies a velocity setpoint. The
agent's action a in [-1, 1]^3 moves the setpoint away from the command, on its own or as a
correction of up to `residual` m/s on the rule-based filter's (controllers/prevention.py) while
the stick is moved (let go, the drone holds where it is, uncorrected):

    setpoint = command + SETPOINT_REACH * a,        or     setpoint = prevent(command) + residual * a,

so an agent whose actions are near 0 (ddpg_numpy's actor at its start) flies the command as it
is, into any wall, or as the filter flies it. The reward (commanded_terms) pays for each
decision flown, charges the squared error between the drone's velocity and the command
(tracking), each ray nearer than 1 m (clearance, growing without bound at contact), the size of
the correction and its change; a contact ends the episode at -penalty. In training a pilot of
PILOTS flies each episode.
"""
import math

import numpy as np

import env as quadenv
from controllers import pd, prevention
from real_room import sensors
from real_room.residual import Wrapper, residual_cap

SETPOINT_REACH = np.array([2.5, 2.5, 1.0])   # m/s: how far the agent may move the setpoint
WEIGHTS = {"alive": 1.0,           # + per decision flown: a crash costs the future
           "tracking": 0.25,       # x |v - command|^2, m/s, heading frame
           "clearance": 0.2,       # x sum over the rays of max(0, 1 / d - 1 / CLEAR), d in m
           "correction": 0.1,      # x |a|^2: fly the command as it is where nothing is near
           "correction_change": 0.1}   # x |a - a_prev|^2: no jitter
CLEAR = 1.0                        # m: a ray reading more than this costs nothing
PILOTS = {"sticks": 0.5, "straight": 0.3, "pillar": 0.1, "vertical": 0.1}   # training: share of episodes
HOLD_S = (1.0, 3.0)                # s: a stick is held this long before it moves


def check_command(command):
    """command (3,) as floats, or ValueError in one line: finite, (forward, left, up), within
    sensors.COMMAND_LIMIT (across, up)."""
    c = np.asarray(command, dtype=float)
    across, up = sensors.COMMAND_LIMIT
    if c.shape != (3,) or not np.all(np.isfinite(c)) or math.hypot(c[0], c[1]) > across + 1e-9 \
            or abs(c[2]) > up + 1e-9:
        raise ValueError(f"a command is 3 finite numbers (forward, left, up) m/s, at most {across:g} across "
                         f"and {up:g} up or down, got {command!r}")
    return c


def heading_velocity(vel, yaw):
    """The world velocity (3,) seen from the heading: (forward, left, up)."""
    return np.array([*pd.turn(vel[:2], -yaw), vel[2]])


def commanded_terms(info, command, a, a_prev, penalty, w=WEIGHTS):
    """The reward's terms by name, from a step's info (its true velocity, yaw and ranges), the
    command the action answered and the action a (3,), the last one a_prev."""
    error = heading_velocity(info["vel"], info["yaw"]) - command
    near = sum(max(0.0, 1.0 / max(d, 1e-3) - 1.0 / CLEAR) for d in info["ranges"])
    return {"alive": w["alive"], "tracking": -w["tracking"] * float(error @ error),
            "clearance": -w["clearance"] * near, "correction": -w["correction"] * float(a @ a),
            "correction_change": -w["correction_change"] * float((a - a_prev) @ (a - a_prev)),
            "collision": -penalty if info["collided"] else 0.0}


# ---- pilots: who moves the stick, in training and in the evaluation
def random_stick(rng):
    """A stick position: a speed across of up to 2 m/s in a random direction, up to 0.5 up or
    down; one in five a stick let go (zero)."""
    across, up = sensors.COMMAND_LIMIT
    if rng.uniform() < 0.2:
        return np.zeros(3)
    heading, speed = rng.uniform(-math.pi, math.pi), rng.uniform(0.0, across)
    return np.array([speed * math.cos(heading), speed * math.sin(heading), rng.uniform(-up, up)])


class Pilot:
    """A pilot's commands over an episode: kind "sticks", a stick moved every HOLD_S; "held", one
    command throughout. Its randomness is the environment's generator."""

    def __init__(self, kind, rng, command=None):
        self.kind, self.rng, self.left = kind, rng, 0.0
        self.command = np.zeros(3) if command is None else check_command(command)

    def next(self, dt):
        """The command for the next decision, dt s on."""
        if self.kind == "sticks":
            self.left -= dt
            if self.left <= 0.0:
                self.command, self.left = random_stick(self.rng), self.rng.uniform(*HOLD_S)
        return self.command


def training_pilot(rng, env):
    """One episode's pilot of PILOTS and its reset options: random sticks; one command held; one
    held at a pillar placed 1.5 to 3.5 m ahead of the start (where the world has pillars); or a
    climb or a sink at up to 0.5 m/s."""
    kind = rng.choice(list(PILOTS), p=list(PILOTS.values()))
    across, up = sensors.COMMAND_LIMIT
    start = quadenv.sample_initial_state(rng, quadenv.INIT_TEST)
    heading = rng.uniform(-math.pi, math.pi)
    if kind == "vertical":
        command = np.array([0.3 * math.cos(heading), 0.3 * math.sin(heading), rng.choice([-up, up])])
    else:
        speed = rng.uniform(0.5, across)
        command = np.array([speed * math.cos(heading), speed * math.sin(heading), 0.0])
    if kind == "pillar" and env.world is not None and env.world.ranges["pillars"][1] > 0:
        yaw = 2 * math.atan2(start["quat"][3], start["quat"][0])     # Table III's starts are level
        ahead = pd.turn(command[:2] / np.linalg.norm(command[:2]), yaw) * rng.uniform(1.5, 3.5)
        env.world.pinned = [start["pos"][:2] + ahead]
    return Pilot("sticks" if kind == "sticks" else "held", rng, command), start


# ---- the environment
def commanded_problem(env):
    """Why a QuadEnv cannot be flown by command, or None."""
    if "command" not in env.obs_extras or "range_rate" not in env.obs_extras:
        return "needs --obs-extras with command and range_rate"
    return pd.hold_problem(env.action_kind, env.obs_extras)


class CommandedEnv(Wrapper):
    """env (a QuadEnv that commanded_problem accepts) flown by TrackPD at the command the
    observation holds (with a residual, filtered), moved by the agent's action (3,).
    set_command(c) sets the command, which holds until changed; reset(options={"command": c})
    starts with one (default: a training pilot's, drawn from PILOTS; "pilot": "none" keeps the
    command fixed)."""

    def __init__(self, env, residual=0.0):
        reason = commanded_problem(env)
        if reason:
            raise ValueError(f"reward: commanded {reason}")
        residual = residual_cap(residual)          # m/s
        self.env, self.track, self.obs, self.pilot = env, pd.track_pd(env), None, None
        self.residual, self.command_at = float(residual), pd.block_at(env, "command")
        self.prevent = filtered(self) if residual else None      # the rule-based filter, as an action
        self.act_dim = 3
        self.action_space = quadenv.Box(-np.ones(3), np.ones(3))

    @property
    def command(self):
        return np.array(self.env.sensors.command)

    def set_command(self, command):
        """The command from the next observation on, held until changed: (forward, left, up) m/s."""
        self.env.sensors.command = check_command(command).tolist()
        self.pilot = None

    def reset(self, seed=None, options=None):
        options = dict(options or {})
        if seed is not None or self.env.np_random is None:
            self.env.np_random = np.random.default_rng(seed)
        command, fixed = options.pop("command", None), options.pop("pilot", None) == "none"
        if command is not None or fixed:                     # the caller's command, held
            self.pilot, start = None, {}
            self.env.sensors.command = check_command(np.zeros(3) if command is None else command).tolist()
        else:                                                # a training pilot's, from Table III's starts
            self.pilot, start = training_pilot(self.env.np_random, self.env)
            self.env.sensors.command = self.pilot.command.tolist()
        options = {**start, **options} if start else dict({"init": "test"}, **options)
        self.track.reset()
        self.obs, info = self.env.reset(options=options)
        self.a_prev = np.zeros(3)
        info["reward_terms"] = commanded_terms(info, self.command, self.a_prev, self.a_prev, self.collision_penalty)
        return self.obs, info

    def setpoint(self, a):
        """The velocity setpoint TrackPD flies: the command the observation holds, moved by a, or
        the filter's setpoint corrected by a."""
        command, a = self.obs[self.command_at:self.command_at + 3], np.clip(a, -1.0, 1.0)
        if self.prevent is None:
            return command + SETPOINT_REACH * a
        moving = float(np.any(command != 0.0))               # a stick let go is the hold's, uncorrected
        # prevent(command), through the filter's action as its baseline flies it (the same to the last bit)
        filtered_setpoint = command + SETPOINT_REACH * self.prevent(self.obs)
        return filtered_setpoint + moving * self.residual * a

    def step(self, action):
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (3,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be 3 finite numbers, got {action!r}")
        command = self.obs[self.command_at:self.command_at + 3].copy()   # what the action answered
        self.track.setpoint = self.setpoint(a)
        u = (self.track(self.obs) - quadenv.HOVER_COMMAND) / self.env.authority
        if self.pilot is not None:                           # the stick for the next decision
            self.env.sensors.command = self.pilot.next(self.env.dt).tolist()
        self.obs, _, terminated, truncated, info = self.env.step(np.clip(u, -1.0, 1.0))
        info["reward_terms"] = terms = commanded_terms(info, command, a, self.a_prev, self.collision_penalty)
        self.a_prev = a
        info["command"] = command
        return self.obs, sum(terms.values()), terminated, truncated, info

    def kwargs(self):
        return dict(self.env.kwargs(), reward="commanded", residual=self.residual)


# ---- the two hand-written ways: the PD flying the command as it is, and the PD behind the filter
def as_is(env):
    """No prevention: the command as it is (a = 0)."""
    return lambda obs: np.zeros(3)


def filtered(env, k=prevention.PREVENTION):
    """The rule-based filter (controllers/prevention.py, with the numbers k) on the command, as an
    action of env; the remembered hits ("hits", real_room/sensors.py) are rays of it too."""
    directions, flow = prevention.ray_directions(env), pd.block_at(env, "flow")
    rays = [(15, env.n_ranges)]                              # (where in obs, how many): the rays
    if "hits" in env.obs_extras:                             # and each sector's nearest remembered hit
        rays.append((pd.block_at(env, "hits"), env.sensors.sectors))
        directions = np.concatenate([directions, env.sensors.sector_pointing])
    at = env.command_at

    def act(obs):
        command, (_, _, h, valid) = obs[at:at + 3], obs[flow:flow + 4]
        height = h * obs[8] if valid else None               # the deck's height, made vertical by R_22
        ranges = np.concatenate([obs[i:i + n] for i, n in rays])
        return (prevention.prevent(command, ranges, directions, height, k) - command) / SETPOINT_REACH
    return act
