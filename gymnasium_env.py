"""Gymnasium's view of QuadEnv, for other libraries' agents (PPO, SAC, ...): optional.

    import gymnasium, gymnasium_env      # importing this file registers the ids below
    e = gymnasium.make("QuadRoomImproved-v0", render_mode="rgb_array")

Only ppo.py of the repository imports this file, and it needs gymnasium installed.
"""
import time
import warnings

try:
    import gymnasium
except ImportError:
    raise ImportError("gymnasium_env.py needs gymnasium: pip install gymnasium") from None
import mujoco
import numpy as np

import runs
import sensors
import world as quadworld

# The ids gymnasium.make builds: the paper's MDP (QuadEnv's defaults), and the environments
# of train.py's improved and robust presets (a test holds each to its preset). "world": the
# ranges of world.World, and "hold" its hold weights (over the floor, in height), for the robust one.
IDS = {
    "QuadRoom-v0": {},
    "QuadRoomImproved-v0": {"reward": "improved", "action": "hover", "action_repeat": 2,
                            "obs_extras": ["prev_action", "range_delta"]},
    "QuadRoomRobust-v0": {"reward": "improved", "action": "hover", "action_repeat": 2,
                          "obs_extras": ["prev_action", "range_delta", "range_rate", "flow", "flow_velocity",
                                         "flow_position", "flow_climb"],
                          "hover_authority": 0.34, "world": quadworld.WORLDS["real-room-together"],
                          "hold": (0.1, 0.1)},
}
RENDER_MODES = ("human", "rgb_array")
RENDER_SIZE = (240, 320)   # rgb_array frames (H, W), from quad.xml's chase camera


def render_modes_here():
    """The render modes that can work on this machine: "human" needs a display."""
    return list(RENDER_MODES) if runs.has_display() else ["rgb_array"]


class QuadRoomEnv(gymnasium.Env):
    """A gymnasium.Env around QuadEnv(**kwargs), world=ranges and hold=(w, w_height) giving a world.World.
    render_mode: None, "rgb_array" (render() -> (H, W, 3) uint8) or "human" (MuJoCo's
    viewer, synced after every reset and step, paced to real time)."""

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 100}   # per instance below

    def __init__(self, render_mode=None, world=None, hold=(0.0, 0.0), **kwargs):
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(f"unknown render_mode {render_mode!r}: choose from None, {', '.join(RENDER_MODES)}")
        self.quad = sensors.make_env(**kwargs, world=quadworld.World(world, *hold) if world else None)
        self.render_mode = render_mode
        # the modes a check may try here; render_fps: one frame per decision
        self.metadata = {"render_modes": render_modes_here(), "render_fps": 1.0 / self.quad.dt}
        obs, act = self.quad.observation_space, self.quad.action_space
        self.observation_space = gymnasium.spaces.Box(obs.low, obs.high, obs.shape, np.float64)
        self.action_space = gymnasium.spaces.Box(act.low.astype(np.float32),
                                                 act.high.astype(np.float32), act.shape, np.float32)
        self._renderer = self._viewer = None
        self._shown = 0.0   # time of the last viewer sync (human)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)              # Gymnasium's seeding rule: np_random from seed
        self.quad.np_random = self.np_random  # one stream, shared with QuadEnv
        out = self.quad.reset(options=options)
        if self.render_mode == "human":
            self.render()
        return out

    def step(self, action):
        out = self.quad.step(np.asarray(action, dtype=np.float64))
        if self.render_mode == "human":
            self.render()
        return out

    def render(self):
        """rgb_array: the chase camera's view (H, W, 3) uint8; human: None (the viewer shows it)."""
        if self.render_mode == "rgb_array":
            return self._frame()
        if self.render_mode == "human":
            self._show()
        return None

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
        if self._viewer is not None:
            self._viewer.close()
        self._renderer = self._viewer = None

    def _frame(self):
        if self._renderer is None:
            try:
                with warnings.catch_warnings():   # glfw warns about the missing display first
                    warnings.simplefilter("ignore")
                    self._renderer = mujoco.Renderer(self.quad.model, *RENDER_SIZE)
            except Exception as e:   # no OpenGL context here: say so in one line
                raise RuntimeError("render_mode='rgb_array' needs an OpenGL context (try MUJOCO_GL=egl "
                                   f"or osmesa): {type(e).__name__}") from None
        self._renderer.update_scene(self.quad.data, camera="chase")
        return self._renderer.render()

    def _show(self):
        """The passive viewer shows the state just reached, at most one decision per dt (real time)."""
        if not runs.has_display():    # the viewer would end the process
            raise RuntimeError("render_mode='human' needs a display (none here): use render_mode='rgb_array'")
        import mujoco.viewer
        if self._viewer is None:
            self._viewer = mujoco.viewer.launch_passive(self.quad.model, self.quad.data)
            self._viewer.opt.flags[mujoco.mjtVisFlag.mjVIS_RANGEFINDER] = 1
            self._shown = time.perf_counter()
        if self._viewer.is_running():   # a closed window stops the pacing, not the episode
            self._viewer.sync()
            time.sleep(max(0.0, self._shown + self.quad.dt - time.perf_counter()))
            self._shown = time.perf_counter()


for _id, _kwargs in IDS.items():
    if _id not in gymnasium.registry:   # once per process, even if this file is reloaded
        gymnasium.register(_id, entry_point=f"{__name__}:QuadRoomEnv", kwargs=_kwargs)
