"""Train DDPG on the quadrotor room: python train.py --episodes 2000 (the paper's settings).

Reading order: SETTINGS (the paper's numbers and the improved preset, side by side), then
train(), the loop of III.B. The run folder's machinery (config, log, checkpoints, resume,
signals, progress) lives in runs.py; train() calls it by name.
Ctrl-C keeps what was learned: python train.py --resume DIR continues bit for bit.
"""
import runs  # noqa: I001  (first: it pins numpy's kernels before numpy loads)

import argparse
import os
import sys

import numpy as np

import ddpg_numpy as dd

if __name__ == "__main__":
    runs.import_mujoco_or_exit("train.py")      # a bad MUJOCO_GL: one line, before any work
import env as quadenv
import evaluate
from controllers import pd               # --residual's hand-written hold
from real_room import sensors            # the robust preset's extra inputs
from real_room import world as quadworld  # the robust preset's world that varies

EXTRAS = quadenv.OBS_EXTRAS + sensors.NAMES   # every --obs-extras block: env.py's, then the real room's

# ---- every setting of a run: name: (paper, improved, help). The paper column is the
# paper's MDP and agent (IV.A, IV.B, Table I, the authors' code); the improved column goes
# past it (README, "Departures"). Every flag of train.py is generated from this table.
SETTINGS = {
    "reward": ("paper", "improved", "eq. (10) (IV.A), or the improved reward (V.C's fixes)"),
    "seed": (0, 0, "seeds every random stream: same seed, same run"),
    "layout": ("a", "a", "rangefinders: a (Fig. 3a, 14) or b (Fig. 3b, 10)"),
    # the MDP, IV.A
    "collision_penalty": (quadenv.COLLISION_PENALTY, quadenv.IMPROVED_COLLISION_PENALTY,
                          "eq. (9): the penalty of a crash"),
    "max_steps": (quadenv.MAX_STEPS, quadenv.MAX_STEPS, "episode cap in 0.01 s steps (20 s)"),
    "action_repeat": (1, 2, "0.01 s physics steps per decision"),
    "action": ("rotor", "hover", "rotor: commands in [0, 1] (IV.A); hover: u in [-1, 1] around 0.34"),
    "hover_authority": (quadenv.HOVER_AUTHORITY, quadenv.HOVER_AUTHORITY,
                        "action hover: rotor = 0.34 + authority u"),
    "hold_weight": (0.0, 0.0, "reward improved: the weight of its hold term, min(|p - p_start|^2, 4 m^2) "
                              "over the floor and min((z - z_start)^2, 4 m^2) in height, per decision (0: none)"),
    "obs_extras": ("", "prev_action,range_delta",
                   f"memory after the 29 inputs, from {','.join(EXTRAS)}"),
    "residual": (0.0, 0.0, "the agent's action corrects a hand-written controller by up to this much: "
                           "of u on each rotor, on the flow deck's hold (controllers/pd.py: HoldPD); with reward "
                           "commanded, m/s on the rule-based filter's setpoint (controllers/prevention.py); 0: the "
                           "agent flies alone"),
    "world": ("nominal", "nominal", "the drone, air and room each episode is drawn from "
                                    "(real_room/world.py: WORLDS): nominal (the paper's) or real-room"),
    # the agent, Table I, Fig. 4, 5
    "actor_out": ("clip", "tanh", "actor output: clip (linear, clipped: Fig. 4), tanh or sigmoid"),
    "hidden": (",".join(map(str, dd.HIDDEN)),) * 2 + ("hidden layer sizes (Table I)",),
    "buffer_size": (dd.BUFFER_SIZE, 200_000, "replay buffer capacity |D| (Table I)"),
    "batch_size": (dd.BATCH_SIZE, dd.BATCH_SIZE, "minibatch B (Table I)"),
    "actor_lr": (dd.ACTOR_LR, 1e-4, "actor Adam step size (Table I)"),
    "critic_lr": (dd.CRITIC_LR, 1e-3, "critic Adam step size (Table I)"),
    "gamma": (dd.GAMMA, dd.GAMMA, "discount, eq. (3) (Table I)"),
    "tau": (dd.TAU, dd.TAU, "weight on the OLD target, eq. (5), (6) (Table I)"),
    "dtype": ("float32", "float32", "float32 (fast) or float64 (exact)"),
    # exploration, IV.B
    "noise_mean": (0.5, 0.0, "exploration noise mean before the switch (IV.B: N(0.5, 0.3))"),
    "noise_mean_after": (0.0, 0.0, "noise mean after the switch (IV.B: N(0, 0.3))"),
    "noise_std": (0.3, 0.1, "exploration noise std (IV.B)"),
    "noise_switch": (None, None, "episode of the noise switch (default: half the episodes)"),
    "warmup": (0, 5000, "steps of uniformly random actions before the first update"),
    "curriculum": (0, 300, "episodes over which starts move from Table III to Table II"),
    "world_ramp": (0, 0, "episodes over which the world's ranges widen from nominal to full"),
    "update_every": (1, 2, "one learn() every K decisions (1: every decision, as the paper)"),
    "eval_every": (0, 25, "validate every N episodes and keep the best in best.npz (0: never)"),
    "eval_starts": (10, 10, "Table III starts of each validation (seeds 50000 on)"),
    "confirm_starts": (0, 30, "a policy that passes its validation and would be kept flies this many "
                              "more Table III starts and wall starts (seeds 60000 on), and is kept as "
                              "passing only if it passes them too (0: no confirmation)"),
    "confirm_wall_share": (evaluate.WALL_SHARE, 1.0, "share of the confirmation's wall starts that must "
                                                     "end contact-free (the bar's is 0.9; 1.0 leaves a "
                                                     "policy no room to pass by luck)"),
    # run control: how long and how loudly; these may change on --resume
    "episodes": (2000, 2000, "episodes to train (the paper: 20,000)"),
    "max_minutes": (0.0, 0.0, "stop (and save) after this wall time in minutes (0: no limit)"),
    "checkpoint_every": (100, 100, "episodes between checkpoints"),
    "report_every": (10, 10, "episodes between progress lines"),
    "decisions": (0, 0, "stop (and save) after this many decisions in all (0: no limit)"),
    "stop_after": (0, 1, "end the run once the best validation passes the nominal bar and has "
                         "stood for N checks, its own the first: 1 ends the run at the first policy "
                         "that passes (0: never)"),
}
RUN_CONTROL = ("episodes", "max_minutes", "decisions", "checkpoint_every", "report_every", "stop_after")
CHOICES = {"reward": (*quadenv.REWARDS, "commanded"), "layout": tuple(quadenv.LAYOUTS), "action": quadenv.ACTIONS,
           "world": tuple(quadworld.WORLDS), "actor_out": ("clip", "tanh", "sigmoid"),
           "dtype": ("float32", "float64")}
PAPER = {k: v[0] for k, v in SETTINGS.items()}
IMPROVED = {k: v[1] for k, v in SETTINGS.items()}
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
                 obs_extras="command,range_rate,flow,flow_velocity,flow_position,flow_climb",
                 residual=0.25,    # m/s: a correction on the rule-based filter's setpoint (0.5 flew worse)
                 hold_weight=0.0, confirm_starts=0,
                 episodes=1800)    # 22.6 to 24.3 min on one core (results/commanded.json)
PRESETS = {"paper": PAPER, "improved": IMPROVED, "robust": ROBUST, "commanded": COMMANDED}
VALIDATION_SEED = 50_000   # validation start i uses seed 50000 + i: never evaluate.py's test seeds
CONFIRM_SEED = 60_000      # confirmation start i uses seed 60000 + i: nor validation's


# ---- the training loop (III.B; Algorithm 1 of DDPG)
def train(cfg, agent, env, run):
    """Act with exploration noise, step, store, learn, until cfg["episodes"] or a stop."""
    s = run.obs_in_flight if run.in_episode else start_episode(cfg, env, run)
    while run.episode < cfg["episodes"] and not run.stop_requested:
        a = explore(cfg, agent, env, s, run)
        s2, r, terminated, truncated, info = env.step(a)
        run.check_transition(s2, r)                       # never store a non-finite transition
        agent.remember(s, a, r, s2, terminated)           # a time limit is not terminal
        learning = run.total_steps >= cfg["warmup"] and run.total_steps % cfg["update_every"] == 0
        stats = agent.learn() if learning else None           # eq. (3)-(6)
        s = s2                                            # the easy-to-miss line
        run.after_step(r, info, stats)
        if terminated or truncated:
            run.end_episode(terminated, noise_mean(cfg, run.episode))     # log.csv, progress
            if cfg["eval_every"] and run.episode % cfg["eval_every"] == 0:
                run.keep_if_best(agent, validate(agent, cfg, run.best_validation()))   # not the last
            run.checkpoint_if_due(agent, env)
            if run.out_of_time() or run.episode >= cfg["episodes"] or run.out_of_decisions():
                break
            if stop_when_it_flies(run.validations, cfg["stop_after"]):
                run.say(f"the best validation passes and has stood for {cfg['stop_after']} "
                        f"check{'s' if cfg['stop_after'] > 1 else ''}: stop")
                break
            s = start_episode(cfg, env, run)
    return run.finish(agent, env)


def explore(cfg, agent, env, s, run):
    """The action taken in training: uniform in the box during the warm-up, then
    mu(s) + N(mean, std) (IV.B), clipped to the box."""
    if run.total_steps < cfg["warmup"]:
        return run.rngs["noise"].uniform(env.action_space.low, env.action_space.high)
    return agent.act(s, noise_mean(cfg, run.episode), cfg["noise_std"], run.rngs["noise"])


def noise_mean(cfg, episode):
    """IV.B: N(0.5, 0.3) before the switch, N(0.0, 0.3) after."""
    return cfg["noise_mean"] if episode < cfg["noise_switch"] else cfg["noise_mean_after"]


def start_episode(cfg, env, run):
    """reset(): Table II starts, or Table III ones early in a curriculum. The environment's
    generator is seeded once, at the first episode."""
    early = cfg["curriculum"] and run.rngs["start"].uniform() > run.episode / cfg["curriculum"]
    if cfg["world_ramp"] and env.world:     # and a world that varies more and more
        strength = min(1.0, run.episode / cfg["world_ramp"])
        env.world.ranges = quadworld.scale_world(quadworld.WORLDS[cfg["world"]], strength)
    seed = cfg["seed"] if run.episode == 0 else None
    s, info = env.reset(seed=seed, options={"init": "test" if early else "train"})
    run.begin_episode(info)
    return s


def validate(agent, cfg, best=None):
    """The deterministic policy on Table III starts of its own seeds, in the nominal world:
    a score (survival first, then a level attitude and a small yaw rate), and whether it
    passes the bar. A policy that passes and would rank above `best`, the kept one, is
    confirmed on more starts before it counts as passing. A run in a world that varies flies
    as many starts in that world too, and their share survived, times 10, adds to the score."""
    commanded = cfg["reward"] == "commanded"
    v = validation_numbers(validation_flights(agent, make_env(cfg, world="nominal"), cfg["eval_starts"]), commanded)
    if cfg["world"] != "nominal":
        n = cfg["eval_starts"]
        flights = validation_flights(agent, make_env(cfg), n)
        v["world_survived"], v["world_n"] = sum(r["survived"] for r in flights), n
        v["score"] += 10 * v["world_survived"] / n
    if v["passes"] and cfg["confirm_starts"] and (best is None or runs.rank(v) > runs.rank(best)):
        v.update(confirmation(agent, cfg))
    return v


def validation_numbers(flights, commanded=False):
    """A validation's numbers from its flights (evaluate.run_episode's): a score (survival
    first, then a level attitude and a small yaw rate; commanded, then the commanded reward's
    return, which pays for flying the command), and whether they pass the bar."""
    v = {"n": len(flights), "survived": sum(r["survived"] for r in flights)}
    for key in ("mean_abs_roll", "mean_abs_pitch", "mean_abs_yaw_rate", "time", "paper_return") + ("return",) * commanded:
        v[key] = float(np.mean([r[key] for r in flights]))       # deg, deg, deg/s, s, eq. (10), its own
    v["tilt"] = v["mean_abs_roll"] + v["mean_abs_pitch"]
    v["score"] = v["survived"] + (v["return"] / 1000.0 if commanded else
                                  v["time"] / 100.0 - v["tilt"] / 10.0 - v["mean_abs_yaw_rate"] / 100.0)
    v["passes"] = evaluate.meets_bar(v["survived"], v["n"], v["mean_abs_roll"], v["mean_abs_pitch"],
                                     v["mean_abs_yaw_rate"])
    return v


def confirmation(agent, cfg):
    """The bar again on confirm_starts Table III starts and as many wall starts of their own:
    a policy picked as the best of a few starts must hold on starts it was not picked on."""
    env, n, control = make_env(cfg, world="nominal"), cfg["confirm_starts"], evaluate.agent_controller(agent)
    seeds = range(CONFIRM_SEED, CONFIRM_SEED + n)
    test = evaluate.summarise([evaluate.run_episode(env, control, s, {"init": "test"}) for s in seeds])
    wall = evaluate.summarise([evaluate.run_episode(env, control, s, evaluate.start_options("wall", s))
                               for s in seeds])
    passes = (evaluate.meets_bar(test["survived"], n, test["mean_abs_roll_deg"], test["mean_abs_pitch_deg"],
                                 test["mean_abs_yaw_rate_dps"])
              and wall["survived"] >= cfg["confirm_wall_share"] * n)
    return {"passes": passes, "confirmed": passes, "confirm_survived": test["survived"],
            "confirm_wall": wall["survived"], "confirm_n": n}


def validation_flights(agent, env, n):
    return [evaluate.run_episode(env, evaluate.agent_controller(agent), seed, {"init": "test"})
            for seed in range(VALIDATION_SEED, VALIDATION_SEED + n)]


def stop_when_it_flies(validations, patience):
    """True once the best validation so far (runs.rank) passes the bar and has stood for
    `patience` checks, its own the first (1: at once): the policy flies, and no later check
    has beaten it."""
    if not patience or not validations:
        return False
    best = max(range(len(validations)), key=lambda i: runs.rank(validations[i]))   # the first of equals
    return validations[best]["passes"] and len(validations) - best >= patience


# ---- what a config builds
def make_env(cfg, world=None, yardstick=True):
    """The training environment a config describes (in the named world if given, for flights
    that no one trains on: without the hold term); yardstick=False for the loop's own (env.py)."""
    ranges = quadworld.WORLDS[cfg["world"] if world is None else world]
    hold = cfg["hold_weight"] if world is None else 0.0
    return evaluate.make_env(reward=cfg["reward"], layout=cfg["layout"], max_steps=cfg["max_steps"],
                             collision_penalty=cfg["collision_penalty"],
                             action_repeat=cfg["action_repeat"], action=cfg["action"],
                             obs_extras=[e for e in cfg["obs_extras"].split(",") if e],
                             hover_authority=cfg["hover_authority"], residual=cfg["residual"],
                             world=quadworld.World(ranges, hold) if ranges or hold else None,
                             yardstick=yardstick)


def make_agent(cfg, env):
    agent = dd.DDPG(env.obs_dim, env.act_dim, seed=cfg["seed"],
                    hidden=[int(h) for h in cfg["hidden"].split(",")],
                    buffer_size=cfg["buffer_size"], batch_size=cfg["batch_size"],
                    actor_lr=cfg["actor_lr"], critic_lr=cfg["critic_lr"], gamma=cfg["gamma"],
                    tau=cfg["tau"], obs_scale=env.obs_scale(), dtype=cfg["dtype"],
                    actor_out=cfg["actor_out"], act_low=env.action_space.low,
                    act_high=env.action_space.high)
    agent.env_kwargs = env.kwargs()
    return agent


# ---- the command line, generated from SETTINGS
def parse_args(argv=None):
    """-> (args, given): given holds the settings named on the command line."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    p.error = runs.fail   # argparse's own complaints become one line, status 2
    p.add_argument("--preset", choices=PRESETS, help="the settings to start from: paper (the "
                   "default), improved (V.C's fixes, README \"Departures\") or robust (improved, "
                   "in a randomised world); without it, --reward improved picks the improved preset")
    groups = {False: p.add_argument_group("settings (fixed once a run starts)"),
              True: p.add_argument_group("run control (may change with --resume)")}
    for name, (paper, improved, text) in SETTINGS.items():
        default = (f"default {paper!r}" if paper == improved == ROBUST[name] else
                   f"paper {paper!r}; improved {improved!r}" + ("" if ROBUST[name] == improved
                                                               else f"; robust {ROBUST[name]!r}"))
        groups[name in RUN_CONTROL].add_argument(
            "--" + name.replace("_", "-"), type=int if paper is None else type(paper),
            choices=CHOICES.get(name), help=f"{text} ({default})")
    p.add_argument("--out", help="output folder (default runs/<preset>-seed<seed>)")
    p.add_argument("--resume", nargs="?", const="", metavar="DIR",
                   help="continue the run in DIR (or in --out)")
    p.add_argument("--force", action="store_true", help="overwrite an existing run in --out")
    args = p.parse_args(argv)
    given = {k: getattr(args, k) for k in ["preset", *SETTINGS] if getattr(args, k) is not None}
    runs.check(given)
    return args, given


def new_config(given):
    """The preset's settings, overridden by the flags given."""
    cfg = {**PRESETS[preset_of(given)], **given, "preset": preset_of(given)}
    if cfg["noise_switch"] is None:
        cfg["noise_switch"] = cfg["episodes"] // 2    # the paper: 10,000 of 20,000
    runs.check(cfg)
    extras = [e for e in cfg["obs_extras"].split(",") if e]
    bad = [e for e in extras if e not in EXTRAS]
    if bad:
        runs.fail(f"argument --obs-extras: unknown {bad[0]!r} "
                  f"(choose from {', '.join(EXTRAS)})")
    try:
        sensors.Sensors(extras)          # the order its blocks need (flow before flow_velocity)
    except ValueError as e:
        runs.fail(f"argument --obs-extras: {e}")
    problem = cfg["residual"] and pd.hold_problem(cfg["action"], extras)
    if problem:
        runs.fail(f"argument --residual: {problem}")
    return cfg


def resumed_config(cfg, given):
    """A run's recorded config with the run-control flags given; any other setting that
    differs from the run's is refused, never silently ignored."""
    unknown = sorted(set(SETTINGS) - set(cfg))
    if unknown:
        runs.fail(f"this run has no setting {', '.join(unknown)}: it was made by another train.py; "
                  "start a new run")
    for name, value in given.items():
        if name not in RUN_CONTROL and value != cfg[name]:
            runs.fail(f"--{name.replace('_', '-')} cannot change when resuming (this run has "
                      f"{cfg[name]!r}); run-control flags can: "
                      + ", ".join("--" + k.replace("_", "-") for k in RUN_CONTROL))
    return dict(cfg, **{k: v for k, v in given.items() if k in RUN_CONTROL})


def setup(args, given, stop, folder):
    """(cfg, agent, env, run, banner) of a new run in folder, or of the run --resume continues."""
    if args.resume is not None:
        out = args.resume or args.out or default_out(given, folder)
        agent, meta = runs.read_resume_checkpoint(out)
        cfg = resumed_config(meta["config"], given)
        env = make_env(cfg, yardstick=False)
        if agent.obs_dim != env.obs_dim or agent.env_kwargs != env.kwargs():
            runs.fail(f"{out}: checkpoint is for another environment ({agent.env_kwargs})")
        run = runs.Run.restore(out, cfg, env, meta, stop)
        runs.write_config(out, cfg)     # the checkpoint's settings, with the new run control
        return cfg, agent, env, run, (f"resuming {out} at episode {run.episode}, step "
                                      f"{run.total_steps:,} (to episode {cfg['episodes']})")
    cfg = new_config(given)
    out = args.out or default_out(given, folder)
    runs.new_folder(out, args.force)
    env = make_env(cfg, yardstick=False)   # the loop reads its reward, never eq. (10)
    agent = make_agent(cfg, env)
    cfg.update(env_kwargs=env.kwargs(), world_ranges=env.world and env.world.ranges, obs_dim=env.obs_dim, act_dim=env.act_dim,
               versions=runs.package_versions())
    runs.write_config(out, cfg)
    rngs = {"noise": np.random.default_rng([cfg["seed"], 1]),
            "start": np.random.default_rng([cfg["seed"], 2])}
    run = runs.Run(out, cfg, rngs, stop, env.reward_term_names())
    return cfg, agent, env, run, (f"training the {cfg['preset']} preset ({cfg['reward']} reward), "
                                  f"seed {cfg['seed']}, {cfg['episodes']} episodes -> {out}")


def preset_of(given):
    """--preset, else the preset --reward names (paper or improved), else paper."""
    reward = given.get("reward")
    return given.get("preset") or (reward if reward in PRESETS else "paper")


def default_out(given, folder="runs"):
    return os.path.join(folder, f"{preset_of(given)}-seed{given.get('seed', 0)}")


def main(argv=None, program="train.py", folder="runs"):
    """Train, or resume; program: the command the lines it prints name, folder: where a run
    goes without --out (its latest link beside it)."""
    try:
        args, given = parse_args(argv)
        with runs.StopSignals() as stop:     # from here on Ctrl-C saves instead of killing
            cfg, agent, env, run, banner = setup(args, given, stop, folder)
            runs.mark_latest(run.out)
            run.program = program
            run.open(banner)
            try:
                with np.errstate(over="ignore", invalid="ignore"):   # divergence is caught
                    return train(cfg, agent, env, run)
            except runs.Diverged as e:
                return run.diverged(e)
            finally:
                run.close()       # log files and training.png, still under our handlers
    except runs.BadInput as e:
        return runs.report_bad_input(program, e)


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:    # Ctrl-C before the handlers were in place: nothing learned yet
        print("train.py: interrupted before training started; nothing to save", file=sys.stderr)
        sys.exit(runs.EXIT_SIGINT)
