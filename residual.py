"""A learned correction on a hand-written controller (past the paper; residual reinforcement
learning, as Johannink et al. 2019 and Silver et al. 2018 pose it). HoldPD is stress.py's
pd-hold family: the PD's inner loop steered back to its start by the flow deck alone (a PID on
the way and the climb since the start, the flow velocity its damping), pushed off whatever the
rangefinders see near (pd-hold-walls), and acting on the deck only while it sees
(pd-hold-sighted). ResidualEnv flies a QuadEnv with one of these: the agent's action
a in [-1, 1]^4 adds `scale * a` to HoldPD's command, both around hover (action="hover"'s u),

    u = clip(u_pd(s) + scale * a, -1, 1),        rotor = 0.34 + authority * u,

so an agent whose actions are near 0 (ddpg_numpy's actor at its start) flies as the PD does,
and learns only what the PD gets wrong. The reward, the observation and the world are the
QuadEnv's; prev_action holds u, the command sent. sensors.make_env(residual=scale) builds one;
env.py and ddpg_numpy.py never import this file.
"""
import numpy as np

import env as quadenv
import evaluate

# HoldPD's gains: a first guess, kept when a few others flew stress.py's "all of the above" no
# better; the walls' two: the second pair tried
HOLD_PD = {"p": 1.0, "d": 1.5, "i": 0.3, "max_tilt": 0.6, "z_p": 2.0, "z_d": 2.0, "z_i": 1.0,
           "wall_gain": 4.0, "wall_reach": 2.0}
HOLD_INPUTS = ("flow_velocity", "flow_position", "flow_climb")   # its last 5 inputs: v (2), way (2), climb
GRAVITY = 9.81       # m/s^2: an acceleration asked for over GRAVITY is the tilt that gives it
UPRIGHT_FLOOR = 0.5  # R22 below which the collective's tilt boost 1 / R22 grows no more (2x at most)


class HoldPD:
    """pd-hold's controller, obs (S,) -> rotor commands (4,), a decision every dt s: PID on the
    flow deck's way and climb since the start (the observation's last 5 inputs), its velocity
    the damping, the climb's rate the height's; the tilt it asks for capped at
    HOLD_PD["max_tilt"]. walls: pushed off anything the +-x, +-y, top and bottom rays
    (obs[15:21], layout a or b) see nearer than wall_reach, wall_gain m/s^2 per m nearer.
    blind_at: where the flow deck's valid flag sits in obs (flow_valid_at), or None. While it
    is 0 (above the ranger's 4 m, tilted past the camera's view) the velocity and the way are
    the last ones seen, stale, and acting on them can run the drone away; with blind_at the PD
    leaves them out then: it levels, and holds its height and the walls' push."""

    def __init__(self, dt, walls=False, blind_at=None):
        self.dt, self.walls, self.blind_at = dt, walls, blind_at
        self.reset()

    def reset(self):
        self.sum, self.climb = np.zeros(3), None      # the error summed over time (m s); the last climb

    def push(self, r):
        """m/s^2 away from something r m away."""
        k = HOLD_PD
        return k["wall_gain"] * max(0.0, k["wall_reach"] - r) if self.walls else 0.0

    def __call__(self, obs):
        k, g = HOLD_PD, GRAVITY
        v, error = obs[-5:-3], obs[-3:]                       # v (2) m/s; way (2), climb (1) m
        if self.blind_at is not None and obs[self.blind_at] == 0.0:   # the deck sees nothing now
            v, error = np.zeros(2), np.array([0.0, 0.0, error[2]])
        vz = 0.0 if self.climb is None else (error[2] - self.climb) / self.dt
        self.climb, self.sum = error[2], self.sum + self.dt * error
        ax, ay = -k["p"] * error[:2] - k["d"] * v - k["i"] * self.sum[:2]
        az = -k["z_p"] * error[2] - k["z_d"] * vz - k["z_i"] * self.sum[2]
        px, nx, py, ny, top, bottom = obs[15:21]              # m, body frame: +x, -x, +y, -y, up, down
        push = self.push
        ax, ay, az = ax + push(nx) - push(px), ay + push(ny) - push(py), az + push(bottom) - push(top)
        pitch_ref = np.clip(ax / g, -k["max_tilt"], k["max_tilt"])   # +pitch tilts thrust to +x
        roll_ref = np.clip(-ay / g, -k["max_tilt"], k["max_tilt"])   # +roll tilts thrust to -y
        T = quadenv.HOVER_COMMAND * (1 + az / g) / max(obs[8], UPRIGHT_FLOOR)
        return evaluate.pd_inner_loop(obs, roll_ref, pitch_ref, T)

    def get_state(self):
        return {"sum": self.sum.tolist(), "climb": None if self.climb is None else float(self.climb)}

    def set_state(self, state):
        self.sum, self.climb = np.array(state["sum"], float), state["climb"]


def problem(action, obs_extras):
    """Why HoldPD cannot fly an environment of this action and these obs_extras, or None."""
    if action != "hover" or tuple(obs_extras[-3:]) != HOLD_INPUTS or \
            not set(obs_extras) & {"gyro_bias", "unbiased_flow"}:
        return ("needs --action hover and --obs-extras ending with gyro_bias or unbiased_flow, then "
                + ",".join(HOLD_INPUTS))
    return None


def flow_valid_at(env):
    """The index of the flow deck's valid flag (the flow block's 4th entry) in env's observation."""
    before = env.obs_extras[:env.obs_extras.index("flow")]
    return 15 + env.n_ranges + sum(env.extra_sizes[e] for e in before) + 3


BASES = ("pd-hold-walls", "pd-hold-sighted")   # what a residual corrects: stress.py's two PDs


def base_pd(name, env):
    """The HoldPD stress.py's column `name` flies, for env: pd-hold-walls acts on the deck's last
    reading while it is blind, pd-hold-sighted only on what it sees."""
    return HoldPD(env.dt, walls=True, blind_at=flow_valid_at(env) if name == "pd-hold-sighted" else None)


class ResidualEnv:
    """env (a QuadEnv of action="hover" whose observation ends with HOLD_INPUTS) flown by the
    HoldPD of stress.py's column `base`, the agent's action a correction of up to `scale` on each
    rotor's u; the reward adds the term "residual", -weight |a|^2 per decision. Everything but
    the action, its space, reset, step and the saved state is env's."""

    def __init__(self, env, scale, weight=0.0, base="pd-hold-walls"):
        reason = problem(env.action_kind, env.obs_extras)
        if reason:
            raise ValueError(reason)
        if not 0.0 < float(scale) <= 2.0 or not float(weight) >= 0.0 or base not in BASES:
            raise ValueError(f"residual must be in (0, 2], its weight >= 0 and its PD one of "
                             f"{', '.join(BASES)}, got {scale}, {weight}, {base!r}")
        self.env, self.scale, self.weight, self.base = env, float(scale), float(weight), base
        self.pd, self.obs = base_pd(base, env), None
        self.action_space = quadenv.Box(-np.ones(env.act_dim), np.ones(env.act_dim))

    def __getattr__(self, name):    # what is not the residual's is the environment's
        return getattr(self.__dict__["env"], name)

    def command(self, a):
        """u (4,): HoldPD's command around hover plus scale * a, within [-1, 1]. A decision of the
        PD: its sums and last climb move on, so step calls it once per decision."""
        u_pd = (self.pd(self.obs) - quadenv.HOVER_COMMAND) / self.env.authority
        return np.clip(u_pd + self.scale * np.asarray(a, float), -1.0, 1.0)

    def reset(self, seed=None, options=None):
        self.pd.reset()
        self.obs, info = self.env.reset(seed=seed, options=options)
        info["reward_terms"]["residual"] = 0.0
        return self.obs, info

    def step(self, action):
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (self.env.act_dim,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite, of shape ({self.env.act_dim},), got {a}")
        obs, reward, terminated, truncated, info = self.env.step(self.command(a))
        info["reward_terms"]["residual"] = penalty = -self.weight * float(a @ a)   # correct only where it pays
        self.obs = obs
        return obs, reward + penalty, terminated, truncated, info

    def reward_term_names(self):
        return [*self.env.reward_term_names(), "residual"]

    def kwargs(self):
        return dict(self.env.kwargs(), residual=self.scale, residual_weight=self.weight, residual_pd=self.base)

    def get_state(self):
        return dict(self.env.get_state(), residual=self.pd.get_state())

    def set_state(self, state):
        self.obs = self.env.set_state(state)
        self.pd.set_state(state["residual"])
        return self.obs
