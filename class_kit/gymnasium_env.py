"""Gymnasium's view of QuadEnv, for other libraries' agents (PPO, SAC, ...): optional.

    import gymnasium, class_kit.gymnasium_env      # importing this file registers the ids below
    e = gymnasium.make("QuadRoomImproved-v0", render_mode="rgb_array")

Each id is the environment a preset trains in (real_room/train.py's make_env). Only
class_kit/ppo.py of the repository imports this file, and it needs gymnasium installed.
"""
import time
import warnings

try:
    import gymnasium
except ImportError:
    raise ImportError("class_kit/gymnasium_env.py needs gymnasium: pip install gymnasium") from None
import mujoco
import numpy as np

import evaluate
from real_room import train as room

IDS = {"QuadRoom-v0": "paper", "QuadRoomImproved-v0": "improved", "QuadRoomRobust-v0": "robust",
       "QuadRoomCommanded-v0": "commanded"}   # id: preset
RENDER_MODES = ("human", "rgb_array")
RENDER_SIZE = (240, 320)   # rgb_array frames (H, W), from quad.xml's chase camera


def render_modes_here():
    """The render modes that can work on this machine: "human" needs a display."""
    return list(RENDER_MODES) if evaluate.has_display() else ["rgb_array"]


class QuadRoomEnv(gymnasium.Env):
    """A gymnasium.Env around the environment of one of train.py's presets, with any of its
    settings changed (max_steps=200, say). render_mode: None, "rgb_array" (render() -> (H, W, 3) uint8) or "human" (MuJoCo's
    viewer, synced after every reset and step, paced to real time)."""

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 100}   # per instance below

    def __init__(self, preset="paper", render_mode=None, **settings):
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(f"unknown render_mode {render_mode!r}: choose from None, {', '.join(RENDER_MODES)}")
        unknown = set(settings) - set(room.PAPER)
        if unknown:
            raise ValueError(f"unknown setting {sorted(unknown)[0]!r}: choose from real_room.train.PAPER's")
        self.quad = room.make_env(dict(room.PRESETS[preset], **settings))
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

    def set_command(self, command):
        """QuadRoomCommanded-v0: the pilot's (forward, left, up) m/s from the next observation on."""
        self.quad.set_command(command)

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
        if not evaluate.has_display():    # the viewer would end the process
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


for _id, _preset in IDS.items():
    if _id not in gymnasium.registry:   # once per process, even if this file is reloaded
        gymnasium.register(_id, entry_point=f"{__name__}:QuadRoomEnv", kwargs={"preset": _preset})
