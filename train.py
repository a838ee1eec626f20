"""Train DDPG on the quadrotor room: python train.py --episodes 2000 (the paper's settings).

Writes runs/<reward>-seed<seed>/: config.json, log.csv (a row per episode),
checkpoint.npz (resumable), train.log and training.png (the analogue of Fig. 6).
Ctrl-C keeps what was learned: python train.py --resume DIR continues bit for bit.
"""
import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # one BLAS thread: faster on these tiny matrices

import argparse
import csv
import json
import math
import signal
import sys
import time

import numpy as np

import ddpg_numpy as dd
import env as quadenv
import evaluate

# ---- the two presets: every default of every flag comes from here (or from the
# constants of env.py and ddpg_numpy.py that these name)
PAPER = {                              # IV.A, IV.B, Table I, the authors' code
    "collision_penalty": quadenv.COLLISION_PENALTY,  # eq. (9)
    "buffer_size": dd.BUFFER_SIZE,     # Table I
    "max_steps": quadenv.MAX_STEPS,    # 2000 x 0.01 s = 20 s
    "action_repeat": 1,                # one action per 0.01 s (100 Hz)
    "action": "rotor",                 # a = rotor commands in [0, 1], actor output clipped (IV.A)
    "actor_out": "clip",
    "obs_extras": "",                  # s = {R, alpha, omega, d_r}: dim 29 (IV.A)
    "noise_mean": 0.5,                 # IV.B: N(0.5, 0.3) ...
    "noise_mean_after": 0.0,           # ... then N(0.0, 0.3) after --noise-switch
    "noise_std": 0.3,                  # IV.B
    "actor_lr": dd.ACTOR_LR, "critic_lr": dd.CRITIC_LR,      # Table I
    "gamma": dd.GAMMA, "tau": dd.TAU,                          # Table I
    "warmup": 0,                       # random steps before the first update (paper: none)
    "curriculum": 0,                   # episodes from Table III starts to Table II (paper: none)
    "eval_every": 0,                   # episodes between validation runs (paper: none)
}
IMPROVED = dict(PAPER, **{             # past the paper: see README "Departures"
    "collision_penalty": quadenv.IMPROVED_COLLISION_PENALTY,
    "action_repeat": 2,                # decide at 50 Hz: one action moves the state enough to learn
    "action": "hover", "actor_out": "tanh",  # u in [-1, 1] around hover, smooth output
    "obs_extras": "prev_action,range_delta",  # memory: the paper's state has no velocity
    "noise_mean": 0.0, "noise_mean_after": 0.0, "noise_std": 0.1,
    "actor_lr": 1e-4, "critic_lr": 1e-3,
    "buffer_size": 200_000,            # 4x Table I: 50k forgot crashes and oscillated
    "warmup": 5000, "curriculum": 300, "eval_every": 25,
})
PRESETS = {"paper": PAPER, "improved": IMPROVED}
EPISODES = 2000
CHECKPOINT_EVERY = 100                 # episodes
RUN_CONTROL = {"episodes": EPISODES, "max_minutes": 0.0, "checkpoint_every": CHECKPOINT_EVERY,
               "report_every": 10}     # flags that a resumed run may change
REPORT_SECONDS = 10.0                  # at least one progress line this often
VALIDATION_SEEDS = range(50_000, 50_010)  # never the test seeds of evaluate.py
LOG_FIELDS = ["episode", "steps", "return", "length", "crashed"]
EXIT_BAD_INPUT, EXIT_DIVERGED, EXIT_SIGINT, EXIT_SIGTERM = 2, 3, 130, 143


class Stop(Exception):
    """Training must end now: a signal arrived, or the run diverged."""


def fail(msg):
    """A clear one-line error and exit status 2: never a traceback for bad input."""
    print(f"train.py: error: {msg}", file=sys.stderr)
    sys.exit(EXIT_BAD_INPUT)


def preset_help(key):
    """' (paper X; improved Y)': the defaults a flag takes, read from the presets."""
    return f" (paper {PAPER[key]!r}; improved {IMPROVED[key]!r})"


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.error = fail  # argparse's own complaints become one line, status 2
    add = p.add_argument
    add("--episodes", type=int, help=f"episodes to train (default {EPISODES}; paper: 20,000)")
    add("--seed", type=int, default=0, help="seeds every random stream: same seed, same run")
    add("--reward", default="paper", help="paper: eq. (10); improved: V.C's fixes (a preset)")
    add("--layout", default="a", help="rangefinders: a (Fig. 3a, 14) or b (Fig. 3b, 10)")
    add("--collision-penalty", type=float, help="eq. (9) penalty" + preset_help("collision_penalty"))
    add("--max-steps", type=int, help="episode cap in 0.01 s steps (20 s, authors' code)" + preset_help("max_steps"))
    add("--action-repeat", type=int, help="0.01 s steps per decision" + preset_help("action_repeat"))
    add("--action", help="rotor: commands in [0, 1] (IV.A); hover: u in [-1, 1] around 0.34"
        + preset_help("action"))
    add("--actor-out", help="actor output: clip (Fig. 4), tanh or sigmoid" + preset_help("actor_out"))
    add("--obs-extras", help=f"memory after the 29 inputs, from {','.join(quadenv.OBS_EXTRAS)}"
        + preset_help("obs_extras"))
    add("--noise-mean", type=float, help="exploration noise mean before the switch (IV.B)" + preset_help("noise_mean"))
    add("--noise-mean-after", type=float, help="noise mean after the switch (IV.B)" + preset_help("noise_mean_after"))
    add("--noise-std", type=float, help="exploration noise std (IV.B)" + preset_help("noise_std"))
    add("--noise-switch", type=int, help="episode of the noise switch (default: half the episodes)")
    add("--buffer-size", type=int, help="replay buffer (Table I)" + preset_help("buffer_size"))
    add("--batch-size", type=int, default=dd.BATCH_SIZE,
        help=f"minibatch (Table I: {dd.BATCH_SIZE})")
    add("--actor-lr", type=float, help="actor Adam step (Table I)" + preset_help("actor_lr"))
    add("--critic-lr", type=float, help="critic Adam step (Table I)" + preset_help("critic_lr"))
    add("--gamma", type=float, help="discount, eq. (3) (Table I)" + preset_help("gamma"))
    add("--tau", type=float, help="weight on the old target, eq. (5), (6) (Table I)"
        + preset_help("tau"))
    add("--hidden", default=",".join(map(str, dd.HIDDEN)), help="hidden sizes (Table I, Fig. 4, 5)")
    add("--dtype", default="float32", help="float32 (fast, default) or float64 (exact)")
    add("--warmup", type=int, help="uniformly random actions for this many steps before learning"
        + preset_help("warmup"))
    add("--curriculum", type=int, help="episodes over which starts move from Table III to II"
        + preset_help("curriculum"))
    add("--eval-every", type=int, help="validate every N episodes and keep best.npz (0: never)"
        + preset_help("eval_every"))
    add("--max-minutes", type=float, help="stop (and save) after this wall time (0: no limit)")
    add("--out", help="output folder (default runs/<reward>-seed<seed>)")
    add("--checkpoint-every", type=int, help=f"episodes between checkpoints ({CHECKPOINT_EVERY})")
    add("--report-every", type=int, help=f"episodes between progress lines ({RUN_CONTROL['report_every']})")
    add("--resume", nargs="?", const="", metavar="DIR", help="continue the run in DIR (or --out)")
    add("--force", action="store_true", help="overwrite an existing run in --out")
    args = p.parse_args(argv)
    # how long and how loudly to run: given on the command line, these also apply to a resumed run
    args.run_control = {k: getattr(args, k) for k in RUN_CONTROL if getattr(args, k) is not None}
    for key, value in RUN_CONTROL.items():
        if getattr(args, key) is None:
            setattr(args, key, value)
    if args.reward not in PRESETS:
        fail(f"argument --reward: unknown reward {args.reward!r} (choose paper or improved)")
    for key, value in PRESETS[args.reward].items():   # the preset fills what was not given
        if getattr(args, key) is None:
            setattr(args, key, value)
    if args.noise_switch is None:
        args.noise_switch = args.episodes // 2        # the paper: 10,000 of 20,000
    if args.out is None:
        args.out = args.resume or os.path.join("runs", f"{args.reward}-seed{args.seed}")
    check_args(args)
    return args


def check_args(a):
    """Every value out of range is named in one line (exit 2)."""
    rules = [("--episodes", a.episodes > 0, "must be > 0"),
             ("--actor-lr", a.actor_lr > 0, "must be > 0"),
             ("--critic-lr", a.critic_lr > 0, "must be > 0"),
             ("--gamma", 0 < a.gamma <= 1, "must be in (0, 1]"),
             ("--tau", 0 <= a.tau < 1, "must be in [0, 1)"),
             ("--noise-std", a.noise_std >= 0, "must be >= 0"),
             ("--buffer-size", a.buffer_size > 0, "must be > 0"),
             ("--batch-size", 0 < a.batch_size <= a.buffer_size, "must be in [1, --buffer-size]"),
             ("--layout", a.layout in quadenv.LAYOUTS, "must be a or b"),
             ("--action", a.action in quadenv.ACTIONS, "must be rotor or hover"),
             ("--actor-out", a.actor_out in ("clip", "tanh", "sigmoid"), "must be clip, tanh or sigmoid"),
             ("--max-steps", a.max_steps > 0, "must be > 0"),
             ("--action-repeat", a.action_repeat > 0, "must be > 0"),
             ("--dtype", a.dtype in ("float32", "float64"), "must be float32 or float64"),
             ("--checkpoint-every", a.checkpoint_every > 0, "must be > 0"),
             ("--report-every", a.report_every > 0, "must be > 0"),
             ("--warmup", a.warmup >= 0, "must be >= 0")]
    for flag, ok, rule in rules:
        if not ok:
            fail(f"argument {flag}: {rule}, got {getattr(a, flag[2:].replace('-', '_'))!r}")
    extras = [e for e in a.obs_extras.split(",") if e]
    bad = [e for e in extras if e not in quadenv.OBS_EXTRAS]
    if bad:
        fail(f"argument --obs-extras: unknown {bad[0]!r} (choose from {', '.join(quadenv.OBS_EXTRAS)})")
    try:
        hidden = [int(h) for h in a.hidden.split(",")]
        assert all(h > 0 for h in hidden)
    except (ValueError, AssertionError):
        fail(f"argument --hidden: expected positive sizes like 64,64, got {a.hidden!r}")


def make_env(cfg):
    """The training environment a config describes."""
    return quadenv.QuadEnv(reward=cfg["reward"], layout=cfg["layout"], max_steps=cfg["max_steps"],
                           collision_penalty=cfg["collision_penalty"],
                           action_repeat=cfg["action_repeat"], action=cfg["action"],
                           obs_extras=[e for e in cfg["obs_extras"].split(",") if e])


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


def noise_mean(cfg, episode):
    """IV.B: N(0.5, 0.3) before the switch, N(0.0, 0.3) after."""
    return cfg["noise_mean"] if episode < cfg["noise_switch"] else cfg["noise_mean_after"]


def start_options(cfg, episode, rng):
    """Initial-state table for this episode: Table II, or a curriculum from Table III to II."""
    if cfg["curriculum"] and rng.uniform() > episode / cfg["curriculum"]:
        return {"init": "test"}
    return {"init": "train"}


def package_versions():
    import matplotlib
    import mujoco
    return {"python": sys.version.split()[0], "numpy": np.__version__,
            "mujoco": mujoco.__version__, "matplotlib": matplotlib.__version__}


def log_fields(env):
    return LOG_FIELDS + [f"r_{k}" for k in env.reward_term_names()] + [
        "noise_mean", "critic_loss", "actor_loss", "q_mean", "wall_seconds"]


# ---- the run's state: everything a checkpoint must hold to continue bit for bit
def new_episode(env, cfg, st, rngs):
    options = start_options(cfg, st["episode"], rngs["start"])
    seed = cfg["seed"] if st["episode"] == 0 else None   # the env's stream is seeded once
    s, info = env.reset(seed=seed, options=options)
    st["ep"] = {"return": 0.0, "length": 0, "terms": {k: 0.0 for k in info["reward_terms"]},
                "losses": [0.0, 0.0, 0.0], "updates": 0}
    return s


def save_checkpoint(agent, env, st, rngs, path, in_episode):
    """All four networks, Adam, buffer, every rng, the episode in flight: one atomic file."""
    for net in (agent.actor, agent.critic):
        if not np.all(np.isfinite(net.theta)):
            raise Stop("parameters are not finite")
    meta = {"episode": st["episode"], "total_steps": st["total_steps"], "wall": st["wall"],
            "best": st["best"], "rngs": {k: g.bit_generator.state for k, g in rngs.items()},
            "in_episode": in_episode, "env_rng": env.np_random.bit_generator.state}
    if in_episode:
        meta.update(env_state=env.get_state(), ep=st["ep"])   # env_state holds s as well
    agent.save(path, buffer=True, meta=meta)


def restore(cfg, path):
    """Agent, env and run state from a checkpoint written by save_checkpoint."""
    try:
        agent = dd.DDPG.load(path)
    except dd.CheckpointError as e:
        fail(str(e))
    env = make_env(cfg)
    if agent.obs_dim != env.obs_dim or agent.env_kwargs != env.kwargs():
        fail(f"{path}: checkpoint is for another environment ({agent.env_kwargs}), not {env.kwargs()}")
    m = agent.meta
    if "rngs" not in m:
        fail(f"{path}: not a training checkpoint (no run state inside)")
    rngs = {k: np.random.default_rng() for k in m["rngs"]}
    for k, state in m["rngs"].items():
        rngs[k].bit_generator.state = state
    st = {"episode": m["episode"], "total_steps": m["total_steps"], "wall": m["wall"],
          "best": m["best"]}
    env.reset(seed=0)
    env.np_random.bit_generator.state = m["env_rng"]
    if m["in_episode"]:
        st.update(s=env.set_state(m["env_state"]), ep=m["ep"])   # s: the observation in flight
    return agent, env, st, rngs, m["in_episode"]


# ---- validation during training (improved path): keep the best policy, not the last
def validate(agent, cfg):
    """Deterministic policy on Table III starts of its own seeds -> (score, survived, tilt deg)."""
    env = make_env(cfg)
    results = [evaluate.run_episode(env, evaluate.agent_controller(agent), seed, {"init": "test"})
               for seed in VALIDATION_SEEDS]
    survived = sum(r["survived"] for r in results)
    tilt = float(np.mean([r["mean_abs_roll"] + r["mean_abs_pitch"] for r in results]))
    yaw_rate = float(np.mean([r["mean_abs_yaw_rate"] for r in results]))
    seconds = float(np.mean([r["time"] for r in results]))
    # survival first, then a level attitude (deg) and a small yaw rate (deg/s)
    return survived + seconds / 100.0 - tilt / 10.0 - yaw_rate / 100.0, survived, tilt


def keep_best(agent, cfg, st, path):
    """Validate; save the agent to path if it beats the best so far. Returns a report line."""
    score, survived, tilt = validate(agent, cfg)
    if st["best"] is None or score > st["best"]:
        st["best"] = score
        agent.meta = {"episode": st["episode"], "validation_survived": survived,
                      "validation_tilt_deg": tilt}
        agent.save(path)
    return (f"validation at episode {st['episode']}: {survived}/{len(VALIDATION_SEEDS)} "
            f"survived, tilt {tilt:.1f} deg (best score {st['best']:.2f})")


# ---- output: progress lines, the log, the Fig. 6 analogue
def episode_row(st, ep, crashed, noise):
    """One row of log.csv; floats as repr, so a resumed run can be compared bit for bit."""
    n = max(1, ep["updates"])
    critic, actor, q = (repr(float(x / n)) for x in ep["losses"])
    return {"episode": st["episode"], "steps": st["total_steps"], "return": repr(float(ep["return"])),
            "length": ep["length"], "crashed": int(crashed), "noise_mean": noise,
            "critic_loss": critic, "actor_loss": actor, "q_mean": q,
            "wall_seconds": f"{st['wall']:.2f}",
            **{f"r_{k}": repr(float(v)) for k, v in ep["terms"].items()}}


def progress_line(cfg, st, rows, t0_steps, t0):
    recent = rows[-100:]
    avg = lambda k: sum(float(r[k]) for r in recent) / max(1, len(recent))
    elapsed = st["wall"]
    rate = (st["total_steps"] - t0_steps) / max(1e-9, time.perf_counter() - t0)
    per_episode = elapsed / max(1, st["episode"])
    left = per_episode * (cfg["episodes"] - st["episode"])
    return (f"episode {st['episode']:>6}/{cfg['episodes']} | steps {st['total_steps']:>9,} | "
            f"return(100) {avg('return'):9.1f} | length(100) {avg('length'):7.1f} | "
            f"crash {100 * avg('crashed'):5.1f}% | {rate:6.0f} steps/s | "
            f"{clock(elapsed)} elapsed, ~{clock(left)} left")


def clock(seconds):
    m, s = divmod(int(seconds), 60)
    return f"{m // 60}:{m % 60:02d}:{s:02d}"


def plot_training(out):
    """training.png, the analogue of Fig. 6: return per episode, moving average, length."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    with open(os.path.join(out, "log.csv")) as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return
    ep = np.array([int(r["episode"]) for r in rows])
    ret = np.array([float(r["return"]) for r in rows])
    length = np.array([int(r["length"]) for r in rows])
    k = min(100, len(ret))
    avg = np.convolve(ret, np.ones(k) / k, mode="valid")
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    ax1.plot(ep, ret, lw=0.5, alpha=0.5, label="return per episode")
    ax1.plot(ep[k - 1:], avg, lw=2, label=f"moving average ({k})")
    ax1.set_ylabel("return")
    ax1.legend()
    ax1.set_title("Training (cf. Fig. 6 of the paper)")
    ax2.plot(ep, length, lw=0.5)
    ax2.set_xlabel("episode")
    ax2.set_ylabel("length (steps)")
    fig.tight_layout()
    fig.savefig(os.path.join(out, "training.png"), dpi=100)
    plt.close(fig)


def open_log(out, fields, keep_rows):
    """log.csv with its header and the first keep_rows episodes (a resumed run rewrites the rest)."""
    path = os.path.join(out, "log.csv")
    rows = []
    if keep_rows:
        with open(path) as f:
            rows = list(csv.DictReader(f))[:keep_rows]
    f = open(path, "w", newline="")
    writer = csv.DictWriter(f, fieldnames=fields)
    writer.writeheader()
    writer.writerows(rows)
    f.flush()
    return f, writer, rows


def mark_latest(out):
    """runs/latest names the newest run: a symlink, or a one-line text file where none can be made."""
    latest = os.path.join(os.path.dirname(os.path.abspath(out)), "latest")
    try:
        if os.path.islink(latest) or os.path.isfile(latest):
            os.remove(latest)
        os.symlink(os.path.basename(os.path.abspath(out)), latest)
    except OSError:
        with open(latest, "w") as f:
            f.write(os.path.abspath(out) + "\n")


# ---- the training loop
def train(cfg, agent, env, st, rngs, in_episode, out, banner):
    """Algorithm of III.B: act with noise, step, store, learn, until cfg["episodes"]."""
    stop = {"signal": None}

    def on_signal(signum, frame):   # finish the current step, then save and leave
        stop["signal"] = signum
    old = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    log_f, writer, rows = open_log(out, log_fields(env), st["episode"])
    tlog = open(os.path.join(out, "train.log"), "a")
    say = lambda line: (print(line, flush=True), tlog.write(line + "\n"), tlog.flush())
    say(banner)
    ckpt = os.path.join(out, "checkpoint.npz")
    t0, t0_steps, last_report = time.perf_counter(), st["total_steps"], time.perf_counter()
    wall0 = st["wall"] - time.perf_counter()
    s = st.pop("s") if in_episode else new_episode(env, cfg, st, rngs)
    try:
        while st["episode"] < cfg["episodes"]:
            ep = st["ep"]
            mean = noise_mean(cfg, st["episode"])
            if st["total_steps"] < cfg["warmup"]:   # uniform random actions fill the buffer first
                a = rngs["noise"].uniform(env.action_space.low, env.action_space.high)
            else:
                a = agent.act(s, mean, cfg["noise_std"], rngs["noise"])
            s2, r, terminated, truncated, info = env.step(a)
            if not math.isfinite(r + s2.sum()):       # never store a non-finite transition
                raise Stop(f"non-finite transition at episode {st['episode'] + 1}")
            agent.remember(s, a, r, s2, terminated)   # a time limit is not terminal
            if st["total_steps"] >= cfg["warmup"]:
                stats = agent.learn()
                if stats is not None:
                    if not math.isfinite(stats["critic_loss"] + stats["actor_loss"]):
                        raise Stop(f"loss is not finite at episode {st['episode'] + 1}")
                    ep["losses"] = [x + stats[k] for x, k in
                                    zip(ep["losses"], ("critic_loss", "actor_loss", "q_mean"))]
                    ep["updates"] += 1
            s = s2                                    # the easy-to-miss line
            st["total_steps"] += 1
            ep["return"] += r
            ep["length"] += 1
            for k, v in info["reward_terms"].items():
                ep["terms"][k] += v
            st["wall"] = wall0 + time.perf_counter()
            if terminated or truncated:
                st["episode"] += 1
                row = episode_row(st, ep, terminated, mean)
                writer.writerow(row)
                log_f.flush()
                rows.append(row)
                if cfg["eval_every"] and st["episode"] % cfg["eval_every"] == 0:
                    say(keep_best(agent, cfg, st, os.path.join(out, "best.npz")))
                now = time.perf_counter()
                if st["episode"] % cfg["report_every"] == 0 or now - last_report > REPORT_SECONDS:
                    say(progress_line(cfg, st, rows, t0_steps, t0))
                    last_report = now
                if st["episode"] % cfg["checkpoint_every"] == 0:
                    save_checkpoint(agent, env, st, rngs, ckpt, in_episode=False)
                if cfg["max_minutes"] and st["wall"] > 60 * cfg["max_minutes"]:
                    say(f"--max-minutes {cfg['max_minutes']} reached at episode {st['episode']}")
                    break
                if st["episode"] < cfg["episodes"]:
                    s = new_episode(env, cfg, st, rngs)
            if stop["signal"] is not None:
                # mid-episode (or just after a reset): the episode in flight is saved too
                save_checkpoint(agent, env, st, rngs, ckpt, in_episode=st["episode"] < cfg["episodes"])
                say(f"interrupted at episode {st['episode']}, step {st['total_steps']}: saved "
                    f"{ckpt}; continue with: python train.py --resume {out}")
                return EXIT_SIGINT if stop["signal"] == signal.SIGINT else EXIT_SIGTERM
        save_checkpoint(agent, env, st, rngs, ckpt, in_episode=False)
        say(f"done: {st['episode']} episodes, {st['total_steps']:,} steps in {clock(st['wall'])} "
            f"({st['total_steps'] / max(1e-9, st['wall']):.0f} steps/s); saved {ckpt}")
        return 0
    except Stop as e:
        kept = (f"the last good checkpoint {ckpt} is kept" if os.path.exists(ckpt)
                else "no checkpoint had been written yet")
        say(f"training diverged: {e}; {kept} (episode {st['episode']} was the last logged)")
        print(f"train.py: error: training diverged: {e}", file=sys.stderr)
        return EXIT_DIVERGED
    finally:
        log_f.close()
        tlog.close()
        plot_training(out)       # still under our handlers: a late Ctrl-C cannot cut it short
        for sig, handler in old.items():
            signal.signal(sig, handler)


def main(argv=None):
    args = parse_args(argv)
    out = args.out
    config_path = os.path.join(out, "config.json")
    if args.resume is not None:
        if not os.path.isfile(config_path):
            fail(f"--resume {out}: no run there (no config.json)")
        with open(config_path) as f:
            cfg = json.load(f)
        cfg.update(args.run_control)       # e.g. --episodes 20000 extends the run
        agent, env, st, rngs, in_episode = restore(cfg, os.path.join(out, "checkpoint.npz"))
        banner = (f"resuming {out} at episode {st['episode']}, step {st['total_steps']:,} "
                  f"(to episode {cfg['episodes']})")
    else:
        if os.path.exists(config_path) and not args.force:
            fail(f"{out} already holds a run: use --resume {out} to continue it or --force to overwrite")
        cfg = {k: v for k, v in vars(args).items()
               if k not in ("resume", "force", "out", "run_control")}
        os.makedirs(out, exist_ok=True)
        env = make_env(cfg)
        agent = make_agent(cfg, env)
        cfg.update(env_kwargs=env.kwargs(), obs_dim=env.obs_dim, act_dim=env.act_dim,
                   versions=package_versions())
        with open(config_path, "w") as f:
            json.dump(cfg, f, indent=2)
        st = {"episode": 0, "total_steps": 0, "wall": 0.0, "best": None}
        rngs = {"noise": np.random.default_rng([cfg["seed"], 1]),
                "start": np.random.default_rng([cfg["seed"], 2])}
        in_episode = False
        for name in ("checkpoint.npz", "best.npz", "train.log"):
            if os.path.exists(os.path.join(out, name)):
                os.remove(os.path.join(out, name))
        banner = f"training {cfg['reward']} reward, seed {cfg['seed']}, {cfg['episodes']} episodes -> {out}"
    mark_latest(out)
    with np.errstate(over="ignore", invalid="ignore"):   # a diverging run is caught and reported
        return train(cfg, agent, env, st, rngs, in_episode, out, banner)


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:    # Ctrl-C before the training loop began: nothing learned yet
        print("train.py: interrupted before training started; nothing to save", file=sys.stderr)
        sys.exit(EXIT_SIGINT)
