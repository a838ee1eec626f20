"""A learned correction on the flow deck's hand-written hold (residual reinforcement learning, as
Johannink et al. 2019 and Silver et al. 2018 pose it). ResidualEnv flies a QuadEnv with
controllers/pd.py's HoldPD: the agent's action a in [-1, 1]^4 adds `scale * a` to HoldPD's
command, both around hover (action="hover"'s u),

    u = clip(u_pd(s) + scale * a, -1, 1),        rotor = 0.34 + authority * u,

so an agent whose actions are near 0 (ddpg_numpy's actor at its start) flies as the PD does, and
learns only what the PD gets wrong. The reward, the observation and the world are the QuadEnv's;
prev_action holds u, the command sent. The robust preset is one (train.py --residual 0.15);
real_room/train.py builds it; env.py and ddpg_numpy.py never import this file.
"""
import numpy as np

import env as quadenv
from controllers import pd


def residual_cap(value):
    """A learned correction's cap as a float, or ValueError in one line: within [0, 2]."""
    if not 0.0 <= float(value) <= 2.0:
        raise ValueError(f"residual: must be in [0, 2], got {value}")
    return float(value)


class Wrapper:
    """A QuadEnv flown through something of ours: what the wrapper does not define is its .env's,
    and the random generator is the env's (a caller may set it)."""

    def __getattr__(self, name):
        return getattr(self.__dict__["env"], name)

    @property
    def np_random(self):
        return self.env.np_random

    @np_random.setter
    def np_random(self, rng):
        self.env.np_random = rng


class ResidualEnv(Wrapper):
    """env (a QuadEnv that pd.hold_problem accepts) flown by HoldPD, the agent's action a
    correction of up to `scale` on each rotor's u. Everything but the action, its space, reset
    and step is env's."""

    def __init__(self, env, scale):
        reason = pd.hold_problem(env.action_kind, env.obs_extras)
        if reason:
            raise ValueError(f"residual: {reason}")
        self.env, self.scale = env, residual_cap(scale)
        self.pd, self.obs = pd.hold_pd(env), None
        self.action_space = quadenv.Box(-np.ones(env.act_dim), np.ones(env.act_dim))

    def command(self, a):
        """u (4,): HoldPD's command around hover plus scale * a, within [-1, 1]. A decision of the
        PD: its sums and last climb move on, so step calls it once per decision."""
        u_pd = (self.pd(self.obs) - quadenv.HOVER_COMMAND) / self.env.authority
        return np.clip(u_pd + self.scale * np.asarray(a, float), -1.0, 1.0)

    def reset(self, seed=None, options=None):
        self.pd.reset()
        self.obs, info = self.env.reset(seed=seed, options=options)
        return self.obs, info

    def step(self, action):
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (self.env.act_dim,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite, of shape ({self.env.act_dim},), got {a}")
        self.obs, reward, terminated, truncated, info = self.env.step(self.command(a))
        return self.obs, reward, terminated, truncated, info

    def kwargs(self):
        return dict(self.env.kwargs(), residual=self.scale)
