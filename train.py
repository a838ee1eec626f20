"""Train DDPG on the quadrotor room: python train.py --episodes 2000 (the paper's settings).

Reading order: SETTINGS (the paper's numbers and the improved preset, side by side), then
train(), the loop of III.B, which owns its counters; validation, the pass to the bar; then the
command line. The run folder (its log, checkpoints at episode ends, Ctrl-C) is runs.py's.
Ctrl-C lets the episode in flight end and keeps what was learned: python train.py --resume DIR
continues bit for bit. What goes past the paper plugs in through main()'s `plug` (CORE below):
real_room/train.py hands in its settings, presets, environments and validation.
"""
import argparse
import math
import os
import signal
import sys
import time

import numpy as np

import runs

if __name__ == "__main__":
    runs.start("train.py")      # before env.py imports mujoco: a bad MUJOCO_GL is one line
import ddpg_numpy as dd  # noqa: E402
import env as quadenv  # noqa: E402
import evaluate  # noqa: E402
import figures  # noqa: E402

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
    "obs_extras": ("", "prev_action,range_delta", "memory after the 29 inputs, a comma list of "
                                                  + ", ".join(quadenv.OBS_EXTRAS)),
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
                         "that passes (0: never; needs --eval-every)"),
}
RUN_CONTROL = ("episodes", "max_minutes", "decisions", "checkpoint_every", "report_every", "stop_after")
PRESETS = {"paper": {k: v[0] for k, v in SETTINGS.items()}, "improved": {k: v[1] for k, v in SETTINGS.items()}}
PAPER, IMPROVED = PRESETS["paper"], PRESETS["improved"]
# the flags a constructor does not check itself (QuadEnv and DDPG check theirs): their type here
CHECKS = {**dict.fromkeys(("episodes", "max_steps", "buffer_size", "batch_size", "eval_starts", "update_every",
                           "checkpoint_every", "report_every"), runs.POSITIVE_INT),
          **dict.fromkeys(("seed", "noise_switch", "warmup", "curriculum", "eval_every", "decisions",
                           "confirm_starts", "stop_after"), runs.COUNT),
          **dict.fromkeys(("collision_penalty", "noise_std", "max_minutes"), runs.NOT_NEGATIVE),
          "actor_lr": runs.POSITIVE, "critic_lr": runs.POSITIVE,
          "hidden": runs.checked(str, lambda v: all(h.isdigit() and int(h) > 0 for h in v.split(",")),
                                 "expected positive sizes like 64,64"),
          "confirm_wall_share": runs.checked(float, lambda v: 0 < v <= 1, "must be in (0, 1]")}
CHOICES = {"dtype": ("float32", "float64")}
VALIDATION_SEED = 50_000   # validation start i uses seed 50000 + i: never evaluate.py's test seeds
CONFIRM_SEED = 60_000      # confirmation start i uses seed 60000 + i: nor validation's


# ---- the training loop (III.B; Algorithm 1 of DDPG)
def train(cfg, agent, env, run, state, stop, plug):
    """Act with exploration noise, step, store, learn, until cfg["episodes"], a limit or a stop;
    returns the exit status. The counters and the episode's sums are the loop's; at each episode's
    end run (runs.Run) logs them, and checkpoints them with the generators when due."""
    episode, steps, validations = state["episode"], state["steps"], state["validations"]
    noise, starts = state["rngs"]["noise"], state["rngs"]["start"]
    t0, wall = time.perf_counter() - state["wall"], state["wall"]

    def snapshot():      # what lasts between episodes: counters, validations, generators
        return {"episode": episode, "steps": steps, "wall": wall, "validations": validations,
                "rngs": {"noise": noise.bit_generator.state, "start": starts.bit_generator.state},
                "env_rng": env.np_random.bit_generator.state}

    while episode < cfg["episodes"] and not stop.signal:
        s, info = start_episode(cfg, env, episode, starts, plug)
        ret, length, updates, done = 0.0, 0, 0, False
        terms, losses = dict.fromkeys(info["reward_terms"], 0.0), [0.0, 0.0, 0.0]
        while not done:
            a = explore(cfg, agent, env, s, steps, episode, noise)
            s2, r, terminated, truncated, info = env.step(a)
            if not math.isfinite(r + float(np.sum(s2))):     # never store a non-finite transition
                raise runs.Diverged(f"non-finite transition at episode {episode + 1}")
            agent.remember(s, a, r, s2, terminated)           # a time limit is not terminal
            if steps >= cfg["warmup"] and steps % cfg["update_every"] == 0:
                stats = agent.learn()                         # eq. (3)-(6)
                if stats is not None:
                    if not math.isfinite(stats["critic_loss"] + stats["actor_loss"]):
                        raise runs.Diverged(f"loss is not finite at episode {episode + 1}")
                    losses = [x + stats[k] for x, k in zip(losses, ("critic_loss", "actor_loss", "q_mean"))]
                    updates += 1
            s = s2                                            # the easy-to-miss line
            steps, ret, length = steps + 1, ret + r, length + 1
            for k, v in info["reward_terms"].items():
                terms[k] += v
            done = terminated or truncated
        episode, wall = episode + 1, time.perf_counter() - t0
        critic, actor, q = (x / max(1, updates) for x in losses)
        run.episode_ended({"episode": episode, "steps": steps, "return": float(ret), "length": length,
                           "crashed": int(terminated), **{f"r_{k}": float(v) for k, v in terms.items()},
                           "noise_mean": noise_mean(cfg, episode - 1), "critic_loss": float(critic),
                           "actor_loss": float(actor), "q_mean": float(q), "wall_seconds": wall}, validations)
        if cfg["eval_every"] and episode % cfg["eval_every"] == 0:     # the best kept, not the last
            v = plug["validate"](agent, cfg, plug["make_env"], runs.best(validations))
            validations.append(dict(v, episode=episode, steps=steps, wall=wall))
            run.keep_if_best(agent, validations)
        if episode % cfg["checkpoint_every"] == 0:
            run.save(agent, snapshot())
        if out_of_time(cfg, run, episode, steps, wall) or stop_when_it_flies(validations, cfg["stop_after"], run):
            break
    run.save(agent, snapshot())
    return run.finish(snapshot(), stop.signal)


def explore(cfg, agent, env, s, steps, episode, rng):
    """The action taken in training: uniform in the box during the warm-up, then
    mu(s) + N(mean, std) (IV.B), clipped to the box."""
    if steps < cfg["warmup"]:
        return rng.uniform(env.action_space.low, env.action_space.high)
    return agent.act(s, noise_mean(cfg, episode), cfg["noise_std"], rng)


def noise_mean(cfg, episode):
    """IV.B: N(0.5, 0.3) before the switch, N(0.0, 0.3) after."""
    return cfg["noise_mean"] if episode < cfg["noise_switch"] else cfg["noise_mean_after"]


def start_episode(cfg, env, episode, rng, plug):
    """reset(): Table II starts, or Table III ones early in a curriculum; (s, info). The
    environment's generator is seeded once, at the first episode."""
    early = cfg["curriculum"] and rng.uniform() > episode / cfg["curriculum"]
    if plug["before_episode"]:          # a plug's change to the world of this episode
        plug["before_episode"](cfg, env, episode)
    return env.reset(seed=cfg["seed"] if episode == 0 else None, options={"init": "test" if early else "train"})


def out_of_time(cfg, run, episode, steps, wall):
    """True at the end of the episodes, past --max-minutes or past --decisions (said in a line)."""
    if cfg["max_minutes"] and wall > 60 * cfg["max_minutes"]:
        run.say(f"--max-minutes {cfg['max_minutes']} reached at episode {episode}")
    elif cfg["decisions"] and steps >= cfg["decisions"]:
        run.say(f"--decisions {cfg['decisions']:,} reached at episode {episode}")
    else:
        return episode >= cfg["episodes"]
    return True


def stop_when_it_flies(validations, patience, run=None):
    """True once the best validation so far (runs.best) passes the bar and has stood for
    `patience` checks, its own the first (1: at once): the policy flies, and no later check
    has beaten it."""
    kept = runs.best(validations)
    if not patience or kept is None or not kept["passes"] or len(validations) - validations.index(kept) < patience:
        return False
    if run is not None:
        run.say(f"the best validation passes and has stood for {patience} check{'s' if patience > 1 else ''}: stop")
    return True


# ---- validation: the bar (evaluate.passes_bar) on starts no test flies
def validate(agent, cfg, make_env, best=None, score=None):
    """The deterministic policy on cfg["eval_starts"] Table III starts of its own seeds:
    evaluate.summarise's numbers, whether they pass the bar, and a score (survival first, then a
    level attitude and a small yaw rate; a plug may score its own way: score(v, agent, cfg) -> the
    entries to add). A policy that passes and would rank above `best`, the kept one, is confirmed
    on more starts before it counts as passing."""
    v = evaluate.summarise(fly(agent, make_env(cfg, nominal=True), VALIDATION_SEED, cfg["eval_starts"]))
    v["passes"] = evaluate.passes_bar(v)
    v.update((score or paper_score)(v, agent, cfg))
    if v["passes"] and cfg["confirm_starts"] and (best is None or runs.rank(v) > runs.rank(best)):
        v.update(confirmation(agent, cfg, make_env))
    return v


def paper_score(v, agent=None, cfg=None):
    """Flights survived, then: mean time (s) / 100 - tilt (deg) / 10 - yaw rate (deg/s) / 100."""
    tilt = v["mean_abs_roll_deg"] + v["mean_abs_pitch_deg"]
    return {"score": v["survived"] + (v["mean_time_s"] / 100.0 - tilt / 10.0 - v["mean_abs_yaw_rate_dps"] / 100.0)}


def confirmation(agent, cfg, make_env):
    """The bar again on confirm_starts Table III starts and as many wall starts of their own:
    a policy picked as the best of a few starts must hold on starts it was not picked on."""
    env, n = make_env(cfg, nominal=True), cfg["confirm_starts"]
    test = evaluate.summarise(fly(agent, env, CONFIRM_SEED, n))
    wall = evaluate.summarise(fly(agent, env, CONFIRM_SEED, n, "wall"))
    passes = evaluate.passes_bar(test, wall, cfg["confirm_wall_share"])
    return {"passes": passes, "confirmed": passes, "confirm_survived": test["survived"],
            "confirm_wall": wall["survived"], "confirm_n": n}


def fly(agent, env, first, n, scenario="test"):
    """The policy's flights from the starts of seeds first, ..., first + n - 1."""
    return [evaluate.run_episode(env, evaluate.agent_controller(agent), seed, evaluate.start_options(scenario, seed))
            for seed in range(first, first + n)]


# ---- what a config builds
def env_kwargs(cfg):
    """The QuadEnv arguments of a config."""
    return {"reward": cfg["reward"], "layout": cfg["layout"], "max_steps": cfg["max_steps"],
            "collision_penalty": cfg["collision_penalty"], "action_repeat": cfg["action_repeat"],
            "action": cfg["action"], "obs_extras": [e for e in cfg["obs_extras"].split(",") if e],
            "hover_authority": cfg["hover_authority"]}


def make_env(cfg, nominal=False):
    """The environment a config describes: the paper's room, whatever nominal says (a plug's
    environment leaves out for nominal=True what varies, for validation's flights)."""
    return quadenv.QuadEnv(**env_kwargs(cfg))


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


# What main() plugs in: the presets (each every setting), the flags' help, checks and choices,
# the environment a config builds, the validation, and a change to each episode's world (none).
CORE = {"presets": PRESETS, "help": {k: v[2] for k, v in SETTINGS.items()}, "checks": CHECKS,
        "choices": CHOICES, "make_env": make_env, "validate": validate, "before_episode": None}


# ---- the command line, generated from the plug's presets
def parse_args(argv=None, plug=CORE):
    """-> (args, given): given holds the settings named on the command line."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    p.error = runs.fail   # argparse's own complaints become one line, status 2
    presets = plug["presets"]
    p.add_argument("--preset", choices=presets, help=f"the settings to start from: {', '.join(presets)} "
                   "(default paper; --reward improved picks the improved preset)")
    groups = {False: p.add_argument_group("settings (fixed once a run starts)"),
              True: p.add_argument_group("run control (may change with --resume)")}
    for name, text in plug["help"].items():
        values = {preset: cfg[name] for preset, cfg in presets.items()}
        default = (f"default {values['paper']!r}" if len(set(map(repr, values.values()))) == 1 else
                   "; ".join(f"{preset} {v!r}" for preset, v in values.items()))
        kind = plug["checks"].get(name, int if values["paper"] is None else type(values["paper"]))
        groups[name in RUN_CONTROL].add_argument("--" + name.replace("_", "-"), type=kind,
                                                 choices=plug["choices"].get(name), help=f"{text} ({default})")
    p.add_argument("--out", help="output folder (default runs/<preset>-seed<seed>)")
    p.add_argument("--resume", nargs="?", const="", metavar="DIR",
                   help="continue the run in DIR (or in --out)")
    p.add_argument("--force", action="store_true", help="overwrite an existing run in --out")
    args = p.parse_args(argv)
    return args, {k: getattr(args, k) for k in ["preset", *plug["help"]] if getattr(args, k) is not None}


def new_config(given, plug=CORE):
    """The preset's settings, overridden by the flags given."""
    preset = preset_of(given, plug)
    cfg = {**plug["presets"][preset], **given, "preset": preset}
    if cfg["noise_switch"] is None:
        cfg["noise_switch"] = cfg["episodes"] // 2    # the paper: 10,000 of 20,000
    if cfg["stop_after"] and not cfg["eval_every"]:
        runs.fail("argument --stop-after: needs --eval-every")
    if cfg["batch_size"] > cfg["buffer_size"]:       # learn() would wait for it for ever
        runs.fail(f"argument --batch-size: must be at most --buffer-size {cfg['buffer_size']}, got {cfg['batch_size']}")
    return cfg


def resumed_config(cfg, given, plug=CORE):
    """A run's recorded config with the run-control flags given; any other setting that
    differs from the run's is refused, never silently ignored."""
    unknown = sorted(set(plug["help"]) - set(cfg))
    if unknown:
        runs.fail(f"this run has no setting {', '.join(unknown)}: it was made by another train.py; "
                  "start a new run")
    for name, value in given.items():
        if name not in RUN_CONTROL and value != cfg[name]:
            runs.fail(f"--{name.replace('_', '-')} cannot change when resuming (this run has "
                      f"{cfg[name]!r}); run-control flags can: "
                      + ", ".join("--" + k.replace("_", "-") for k in RUN_CONTROL))
    return dict(cfg, **{k: v for k, v in given.items() if k in RUN_CONTROL})


def built(cfg, plug, agent=None):
    """(env, agent) of a config, a constructor's ValueError (a bad setting) as the flag's one line."""
    try:
        env = plug["make_env"](cfg)
        return env, agent or make_agent(cfg, env)
    except ValueError as e:
        runs.fail(runs.flag_error(e, plug["help"]))


def setup(args, given, folder, plug):
    """(cfg, agent, env, out, state, log rows, banner) of a new run in folder, or of the run
    --resume continues, at the end of the episode its checkpoint was written after."""
    if args.resume is not None:
        out = args.resume or args.out or default_out(given, folder, plug)
        agent, meta = runs.read_checkpoint(out)
        cfg = resumed_config(meta["config"], given, plug)
        env, _ = built(cfg, plug, agent)
        if agent.obs_dim != env.obs_dim or agent.env_kwargs != env.kwargs():
            runs.fail(f"{out}: checkpoint is for another environment ({agent.env_kwargs})")
        env.np_random = runs.generator(meta["env_rng"])
        state = dict(meta, rngs={k: runs.generator(g) for k, g in meta["rngs"].items()})
        return cfg, agent, env, out, state, meta["log"], (
            f"resuming {out} at episode {meta['episode']}, step {meta['steps']:,} (to episode {cfg['episodes']})")
    cfg = new_config(given, plug)
    env, agent = built(cfg, plug)
    out = args.out or default_out(given, folder, plug)
    runs.new_folder(out, args.force)
    cfg.update(env_kwargs=env.kwargs(), obs_dim=env.obs_dim, act_dim=env.act_dim, versions=runs.package_versions())
    state = {"episode": 0, "steps": 0, "wall": 0.0, "validations": [],
             "rngs": {"noise": np.random.default_rng([cfg["seed"], 1]), "start": np.random.default_rng([cfg["seed"], 2])}}
    return cfg, agent, env, out, state, [], (f"training the {cfg['preset']} preset ({cfg['reward']} reward), "
                                             f"seed {cfg['seed']}, {cfg['episodes']} episodes -> {out}")


def preset_of(given, plug=CORE):
    """--preset, else the preset --reward names (paper or improved), else paper."""
    return given.get("preset") or (given.get("reward") if given.get("reward") in plug["presets"] else "paper")


def default_out(given, folder="runs", plug=CORE):
    return os.path.join(folder, f"{preset_of(given, plug)}-seed{given.get('seed', 0)}")


def main(argv=None, program="train.py", folder="runs", plug=CORE):
    """Train, or resume; program: the command the lines it prints name, folder: where a run goes
    without --out (its latest link beside it), plug: what goes past the paper (CORE: nothing)."""
    try:
        args, given = parse_args(argv, plug)
        cfg, agent, env, out, state, rows, banner = setup(args, given, folder, plug)
        runs.write_json(os.path.join(out, "config.json"), cfg)   # with the run control now asked
        runs.mark_latest(out)
        run = runs.Run(out, cfg, program, rows)
        run.say(banner)
        if state["steps"] < cfg["warmup"]:
            run.say(f"steps 0 to {cfg['warmup']:,} act uniformly at random and learn nothing (--warmup)")
        stop = runs.StopSignals(run.say)
        try:
            with stop, np.errstate(over="ignore", invalid="ignore"):      # divergence is caught
                return train(cfg, agent, env, run, state, stop, plug)
        except runs.Diverged as e:
            return run.diverged(e)
        except KeyboardInterrupt:                  # a second signal: the last checkpoint stands
            run.say(f"stopped at once: the last checkpoint stands; continue with: "
                    f"{runs.command_of(program)} --resume {out}")
            return runs.EXIT_SIGTERM if stop.signal == signal.SIGTERM else runs.EXIT_SIGINT
        finally:
            run.close()
            figures.plot_training(out)
    except runs.BadInput as e:
        return runs.report_bad_input(program, e)


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:    # Ctrl-C outside the loop's handlers: what was saved stands
        print("train.py: interrupted; the last checkpoint written, if any, stands", file=sys.stderr)
        sys.exit(runs.EXIT_SIGINT)
