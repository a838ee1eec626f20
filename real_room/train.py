"""Train in the real room: python -m real_room.train --preset robust --seed 0 (pretrained/robust.npz)

train.py's loop and command line, with what the real room plugs in (PLUG, train.main's plug): its
settings (the world each episode is drawn from and its ramp, the hold term, the learned
correction's cap), its presets (robust: a correction on the flow deck's hold, real_room/residual.py;
commanded: a correction on the rule-based filter's setpoint, flying a pilot's command,
real_room/commanded.py), the environment of a config or of a checkpoint (env_of), a validation
that also flies its world, and the ramp of its world. python -m real_room.train --preset commanded
--seed 0 makes pretrained/commanded.npz. Every flag of train.py works here too.
"""
import sys

import runs

if __name__ == "__main__":
    runs.start("real_room.train")   # before env.py imports mujoco: a bad MUJOCO_GL is one line
import env as quadenv  # noqa: E402
import evaluate  # noqa: E402
import train  # noqa: E402
from real_room import sensors  # noqa: E402
from real_room import world as quadworld  # noqa: E402
from real_room.commanded import CommandedEnv  # noqa: E402
from real_room.residual import ResidualEnv  # noqa: E402

EXTRAS = quadenv.OBS_EXTRAS + sensors.NAMES   # every --obs-extras block: env.py's, then the sensors'
SETTINGS = {   # name: (its value in the paper's and the improved preset, help)
    "world": ("nominal", "the drone, air and room each episode is drawn from (real_room/world.py: WORLDS): "
                         "nominal (the paper's) or real-room"),
    "world_ramp": (0, "episodes over which the world's ranges widen from nominal to full"),
    "hold_weight": (0.0, "reward improved: the weight of its hold term, min(|p - p_start|^2, 4 m^2) over the "
                         "floor and min((z - z_start)^2, 4 m^2) in height, per decision (0: none)"),
    "residual": (0.0, "the agent's action corrects a hand-written controller by up to this much: of u on each "
                      "rotor, on the flow deck's hold (controllers/pd.py: HoldPD); with reward commanded, m/s "
                      "on the rule-based filter's setpoint (controllers/prevention.py); 0: the agent flies alone"),
    "memory_time": (sensors.MEMORY_TIME, "obs_extras hits: seconds a take of the rays' hits is remembered"),
    "sectors": (sensors.SECTORS, "obs_extras hits: the directions around the heading it gives the nearest hit in"),
}
PAPER, IMPROVED = ({**train.PRESETS[p], **{k: v[0] for k, v in SETTINGS.items()}} for p in ("paper", "improved"))
# robust flight in a real room: the flow deck's hand-written hold (controllers/pd.py: HoldPD) flies,
# and the agent learns a correction on its command of up to 0.15 of u (real_room/residual.py), in
# the improved preset's MDP in a world that varies (real_room/world.py)
ROBUST = dict(IMPROVED, world="real-room",  # wind, gusts, mass, thrust, lag, noise, latency, pillars,
                                           # rooms; in half the episodes all mild or all severe together
              world_ramp=1000,             # nominal at first, the full ranges from episode 1000
              hover_authority=0.34,        # the rotors' whole range, 0 to 0.68: a 25 % heavier drone with
                                           # weak rotors hovers at 0.47
              obs_extras="prev_action,range_delta,range_rate,flow,flow_velocity,flow_position,flow_climb",
                                           # a smoothed range rate; the flow deck, the velocity it gives,
                                           # the way and the climb since the start (what the hold reads)
              residual=0.15,               # the correction's cap: 0.5 costs the hardest rows (RESULTS.md)
              hold_weight=0.1,             # stay where you were put (real_room/world.py: hold_penalty)
              episodes=1500,               # the whole ramp and more (13 min on one core); the best kept
              actor_lr=5e-5, critic_lr=5e-4,                      # half: a steadier policy
              batch_size=256,              # twice the rows per update
              confirm_wall_share=evaluate.WALL_SHARE,   # the bar's 27 of 30
              stop_after=0)
# commanded flight in the real room: a pilot's velocity command joins the observation, the flow
# deck's PD tracks a setpoint and the agent moves the setpoint off the command to keep off what
# the rays see (real_room/commanded.py), trained on the pilots of commanded.PILOTS
COMMANDED = dict(ROBUST, reward="commanded",  # its own reward: tracking, clearance, the crash
                 obs_extras="command,range_rate,flow,flow_velocity,flow_position,flow_climb,hits",
                 memory_time=6.0,  # s: the rays' hits remembered, as the filter's search chose
                 residual=0.25,    # m/s: a correction on the rule-based filter's setpoint (0.5 flew worse)
                 hold_weight=0.0, confirm_starts=0,
                 episodes=1800)    # 31.3 to 31.8 min on one core, two at a time (results/commanded.json)
PRESETS = {"paper": PAPER, "improved": IMPROVED, "robust": ROBUST, "commanded": COMMANDED}


def env_of(kwargs, world=None):
    """The environment that env_kwargs describe (a checkpoint's agent.env_kwargs, or a config's), in
    a world.World (None: the paper's room): QuadEnv with the Sensors its obs_extras need; with a
    residual, the agent's action a correction on the flow deck's hold (ResidualEnv); with reward
    "commanded", commanded flight (CommandedEnv; its residual corrects the filter's setpoint)."""
    kwargs = dict(kwargs)
    residual, commanded = kwargs.pop("residual", 0.0), kwargs.get("reward") == "commanded"
    memory = {k: kwargs.pop(k) for k in ("memory_time", "sectors") if k in kwargs}
    if commanded:
        kwargs["reward"] = "improved"       # its own reward replaces this one
    extras = kwargs.get("obs_extras", ())
    more = sensors.Sensors(extras, **memory) if set(extras) - set(quadenv.OBS_EXTRAS) else None
    env = quadenv.QuadEnv(**kwargs, world=world, sensors=more)
    return CommandedEnv(env, residual) if commanded else ResidualEnv(env, residual) if residual else env


def make_env(cfg, nominal=False):
    """The environment a config trains in: in its world, with its hold term; nominal: the paper's
    room and no hold term (validation's flights)."""
    ranges = quadworld.WORLDS["nominal" if nominal else cfg["world"]]
    hold = 0.0 if nominal else cfg["hold_weight"]
    world = quadworld.World(ranges, hold) if ranges or hold else None
    return env_of(dict(train.env_kwargs(cfg), residual=cfg["residual"], memory_time=cfg["memory_time"],
                       sectors=cfg["sectors"]), world)


def score(v, agent, cfg):
    """The validation's score: commanded, flights survived + the mean of its own return / 1000
    (which pays for flying the command); else train.paper_score's. A run in a world that varies
    flies as many starts in that world too, and their share survived, times 10, adds to it."""
    out = {"score": v["survived"] + v["mean_return"] / 1000.0} if cfg["reward"] == "commanded" else train.paper_score(v)
    if cfg["world"] != "nominal":
        flights = evaluate.summarise(train.fly(agent, make_env(cfg), train.VALIDATION_SEED, cfg["eval_starts"]))
        out.update(world_survived=flights["survived"], world_n=flights["episodes"],
                   score=out["score"] + 10 * flights["survived"] / flights["episodes"])
    return out


def validate(agent, cfg, make_env, best=None):
    return train.validate(agent, cfg, make_env, best, score)


def widen_world(cfg, env, episode):
    """Before each episode: the world's ranges, nominal at first, widen to full over world_ramp episodes."""
    if cfg["world_ramp"] and env.world:
        env.world.ranges = quadworld.scale_world(quadworld.WORLDS[cfg["world"]], min(1.0, episode / cfg["world_ramp"]))


PLUG = dict(train.CORE, presets=PRESETS, help={**train.CORE["help"], **{k: v[1] for k, v in SETTINGS.items()},
                                               "obs_extras": "memory after the 29 inputs, a comma list of "
                                                             + ", ".join(EXTRAS)},
            checks={**train.CHECKS, "world_ramp": runs.COUNT}, choices={**train.CHOICES, "world": tuple(quadworld.WORLDS)},
            make_env=make_env, validate=validate, before_episode=widen_world)


def main(argv=None):
    return train.main(argv, program="real_room.train", plug=PLUG)


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:
        print("real_room.train: interrupted; the last checkpoint written, if any, stands", file=sys.stderr)
        sys.exit(runs.EXIT_SIGINT)
