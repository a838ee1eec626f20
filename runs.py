"""The run folder: everything that keeps a training run safe, out of the training loop's way.

train.py calls these by name. A run folder runs/<preset>-seed<seed>/ holds
  config.json     every setting and the package versions (a readable copy of the checkpoint's)
  log.csv         one row per episode
  checkpoint.npz  networks, Adam, replay buffer, every generator, the log, the episode in flight
  best.npz        the policy that validated best (when validation is on)
  train.log       every line the run printed
  training.png    return, length, crashes, validations, critic loss and Q (the analogue of Fig. 6)
Bad input ends in one line and status 2 (BadInput); Ctrl-C and SIGTERM save, then stop.
Every program imports this file first: before numpy loads, it asks for one BLAS thread (faster
than two on these small matrices) and, on x86, the same float kernels whatever more the CPU
offers (AVX-512), so that a seed gives the same run on more machines. A variable already set in
the environment wins.
"""
import os
import platform

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
if platform.machine() in ("x86_64", "AMD64"):
    os.environ.setdefault("OPENBLAS_CORETYPE", "Haswell")
    os.environ.setdefault("NPY_DISABLE_CPU_FEATURES", "X86_V4 AVX512_ICL AVX512_SPR")

import csv  # noqa: E402  (after the variables above, as numpy must be)
import glob
import json
import math
import signal
import sys
import time

import numpy as np

import ddpg_numpy as dd

ROOT = os.path.dirname(os.path.abspath(__file__))   # the repository: results/, pretrained/, the docs

EXIT_BAD_INPUT, EXIT_DIVERGED, EXIT_SIGINT, EXIT_SIGTERM = 2, 3, 130, 143
REPORT_SECONDS = 10.0          # at least one progress line this often
LOG_FIELDS = ["episode", "steps", "return", "length", "crashed"]   # then r_<term>, losses, time


class BadInput(Exception):
    """Bad flags or a bad run folder: main() prints one line and returns status 2."""


class Diverged(Exception):
    """Losses, parameters or a transition stopped being finite."""


def fail(msg):
    raise BadInput(msg)


def command_of(prog):
    """How a person runs a program of the repository from its top: train.py, or a module in a folder."""
    return f"python {prog}" if prog.endswith(".py") else f"python -m {prog}"


def report_bad_input(prog, error):
    """The one line for bad input, on stderr; returns the exit status."""
    print(f"{prog}: error: {error}", file=sys.stderr)
    return EXIT_BAD_INPUT


def import_mujoco_or_exit(prog):
    """Import mujoco before anything needs it: with a MUJOCO_GL that MuJoCo cannot load here,
    a program ends in one line (status 2) before any work, not in a traceback."""
    try:
        import mujoco  # noqa: F401  (it loads the OpenGL backend that MUJOCO_GL names)
    except Exception as e:
        if "MUJOCO_GL" not in os.environ:
            raise
        sys.exit(report_bad_input(prog, (
            f"MUJOCO_GL={os.environ['MUJOCO_GL']}: MuJoCo cannot load that OpenGL backend here "
            f"({type(e).__name__}); try MUJOCO_GL=egl, or unset it when not rendering")))


# ---- one table of value rules for the flags of train.py and evaluate.py
def _sizes(text):
    try:
        return all(int(h) > 0 for h in text.split(","))
    except ValueError:
        return False


POSITIVE = ("episodes", "max_steps", "action_repeat", "actor_lr", "critic_lr", "buffer_size", "eval_starts",
            "update_every", "checkpoint_every", "report_every")
NOT_NEGATIVE = ("seed", "collision_penalty", "noise_std", "noise_switch", "warmup", "curriculum", "world_ramp",
                "hold_weight", "eval_every", "max_minutes", "decisions")
RULES = {   # setting: (test of value v given every setting a, what it must be)
    **{name: (lambda v, a: v > 0, "must be > 0") for name in POSITIVE},
    **{name: (lambda v, a: 0 <= v < math.inf, "must be >= 0") for name in NOT_NEGATIVE},   # and finite
    "gamma": (lambda v, a: 0 < v <= 1, "must be in (0, 1]"),
    "tau": (lambda v, a: 0 <= v < 1, "must be in [0, 1)"),
    "batch_size": (lambda v, a: 0 < v <= a.get("buffer_size", v), "must be in [1, --buffer-size]"),
    "hidden": (lambda v, a: _sizes(v), "expected positive sizes like 64,64"),
    "hover_authority": (lambda v, a: 0 < v <= 0.34, "must be in (0, 0.34]"),
    "residual": (lambda v, a: 0 <= v <= 2, "must be in [0, 2]"),
    "confirm_wall_share": (lambda v, a: 0 < v <= 1, "must be in (0, 1]"),
    "stop_after": (lambda v, a: v >= 0 and (v == 0 or a.get("eval_every", 1) > 0),
                   "must be >= 0, and needs --eval-every"),
}


def check(settings):
    """Every value of settings (a dict) that breaks its rule is named in one line."""
    for name, value in settings.items():
        if name in RULES and value is not None and not RULES[name][0](value, settings):
            fail(f"argument --{name.replace('_', '-')}: {RULES[name][1]}, got {value!r}")


# ---- signals: Ctrl-C and SIGTERM ask the loop to stop after the current step
class StopSignals:
    """While active, SIGINT and SIGTERM only set .signal; the loop checks it every step."""

    def __enter__(self):
        self.signal = None
        self.old = {s: signal.signal(s, self.on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        return self

    def on_signal(self, signum, frame):
        self.signal = signum

    def __exit__(self, *exc):
        for s, handler in self.old.items():
            signal.signal(s, handler)


# ---- the run folder
def new_folder(out, force):
    """Make out for a new run; refuse to overwrite a run (or a file) without --force."""
    if os.path.exists(out) and not os.path.isdir(out):
        fail(f"--out {out}: is a file, not a folder")
    if os.path.exists(os.path.join(out, "config.json")) and not force:
        fail(f"{out} already holds a run: use --resume {out} to continue it or --force to overwrite")
    os.makedirs(out, exist_ok=True)
    for name in ("checkpoint.npz", "best.npz", "train.log", "log.csv", "training.png"):
        if os.path.exists(os.path.join(out, name)):
            os.remove(os.path.join(out, name))


def write_config(out, cfg):
    """config.json: a readable record of every setting."""
    write_json(os.path.join(out, "config.json"), cfg)


def write_json(path, numbers):
    """One JSON file, written atomically (its folder made if need be)."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = os.path.join(os.path.dirname(os.path.abspath(path)), ".tmp_" + os.path.basename(path))
    with open(tmp, "w") as f:
        json.dump(numbers, f, indent=2)
    os.replace(tmp, path)


def read_resume_checkpoint(out):
    """(agent, meta) of out's checkpoint.npz; one clear line if there is none to resume."""
    if not os.path.isdir(out):
        fail(f"--resume {out}: no such run folder")
    path = os.path.join(out, "checkpoint.npz")
    if not os.path.isfile(path):
        fail(f"--resume {out}: no checkpoint.npz there, nothing to resume (start anew with --force)")
    try:
        agent = dd.DDPG.load(path)
    except dd.CheckpointError as e:
        fail(str(e))
    if "config" not in agent.meta or "log" not in agent.meta:
        fail(f"{path}: not a training checkpoint of train.py (no run state inside)")
    return agent, agent.meta


def package_versions():
    import matplotlib
    import mujoco
    return {"python": sys.version.split()[0], "numpy": np.__version__,
            "mujoco": mujoco.__version__, "matplotlib": matplotlib.__version__}


def mark_latest(out):
    """runs/latest names the newest run: a symlink, or a one-line text file where none can be
    made. It is made under a name of its own and renamed over the old one, so that runs starting
    together in one folder (experiments.py) cannot trip over each other; it never stops a run."""
    folder = os.path.dirname(os.path.abspath(out))
    latest, mine = os.path.join(folder, "latest"), os.path.join(folder, f".latest-{os.getpid()}")
    try:
        try:
            os.symlink(os.path.basename(os.path.abspath(out)), mine)
        except OSError:
            with open(mine, "w") as f:
                f.write(os.path.abspath(out) + "\n")
        os.replace(mine, latest)      # atomic: latest is the old run's or this one's, never missing
    except OSError:
        pass


def clock(seconds):
    m, s = divmod(int(seconds), 60)
    return f"{m // 60}:{m % 60:02d}:{s:02d}"


class Run:
    """A training run's counters, generators, log and files. The loop reads episode,
    total_steps and rngs, and calls the methods below by name; nothing here learns."""

    def __init__(self, out, cfg, rngs, stop, reward_terms, rows=(), state=None):
        self.out, self.cfg, self.rngs, self.stop = out, cfg, rngs, stop
        state = state or {"episode": 0, "total_steps": 0, "wall": 0.0, "validations": []}
        self.episode, self.total_steps = state["episode"], state["total_steps"]
        self.wall, self.validations = state["wall"], list(state["validations"])
        self.rows = list(rows)                 # log.csv so far; the checkpoint carries it too
        self.fields = (LOG_FIELDS + [f"r_{k}" for k in reward_terms]
                       + ["noise_mean", "critic_loss", "actor_loss", "q_mean", "wall_seconds"])
        self.ep, self.in_episode, self.obs_in_flight = None, False, None
        self.checkpoint = os.path.join(out, "checkpoint.npz")
        self.program = "train.py"              # what the lines it prints tell a person to run

    @classmethod
    def restore(cls, out, cfg, env, meta, stop):
        """The run a checkpoint left off; env is put back where it was, episode in flight too."""
        rngs = {k: np.random.default_rng() for k in meta["rngs"]}
        for k, state in meta["rngs"].items():
            rngs[k].bit_generator.state = state
        run = cls(out, cfg, rngs, stop, env.reward_term_names(), meta["log"], meta)
        env.reset(seed=0)
        env.np_random.bit_generator.state = meta["env_rng"]
        if meta["in_episode"]:
            run.obs_in_flight, run.ep, run.in_episode = env.set_state(meta["env_state"]), meta["ep"], True
        return run

    def open(self, banner):
        """Start writing: log.csv anew from the rows so far, train.log appended, the banner."""
        for stale in glob.glob(os.path.join(self.out, ".tmp_*")):   # left by a kill mid-write
            os.remove(stale)
        self.log_file = open(os.path.join(self.out, "log.csv"), "w", newline="")
        self.log = csv.DictWriter(self.log_file, fieldnames=self.fields)
        self.log.writeheader()
        self.log.writerows(self.rows)
        self.log_file.flush()
        self.text_log = open(os.path.join(self.out, "train.log"), "a")
        self.say(banner)
        if self.total_steps < self.cfg["warmup"]:
            self.say(f"steps 0 to {self.cfg['warmup']:,} act uniformly at random and learn nothing "
                     "(--warmup)")
        self.t0, self.t0_steps = time.perf_counter(), self.total_steps
        self.last_report, self.wall0 = self.t0, self.wall - self.t0

    def say(self, line):
        try:
            print(line, flush=True)
        except BrokenPipeError:     # the terminal's reader left (| head): train.log goes on
            sys.stdout = open(os.devnull, "w")
        self.text_log.write(line + "\n")
        self.text_log.flush()

    @property
    def stop_requested(self):
        return self.stop.signal is not None

    # ---- called by the loop, in the loop's order
    def begin_episode(self, info):
        self.ep = {"return": 0.0, "length": 0, "terms": {k: 0.0 for k in info["reward_terms"]},
                   "losses": [0.0, 0.0, 0.0], "updates": 0}
        self.in_episode = True

    def check_transition(self, s2, r):
        if not math.isfinite(r + float(np.sum(s2))):
            raise Diverged(f"non-finite transition at episode {self.episode + 1}")

    def after_step(self, r, info, stats):
        """Count the step; add its reward terms and losses to the episode's sums."""
        ep = self.ep
        if stats is not None:
            losses = (stats["critic_loss"], stats["actor_loss"], stats["q_mean"])
            if not math.isfinite(losses[0] + losses[1]):
                raise Diverged(f"loss is not finite at episode {self.episode + 1}")
            ep["losses"] = [x + y for x, y in zip(ep["losses"], losses)]
            ep["updates"] += 1
        self.total_steps += 1
        ep["return"] += r
        ep["length"] += 1
        for k, v in info["reward_terms"].items():
            ep["terms"][k] += v
        self.wall = self.wall0 + time.perf_counter()

    def end_episode(self, crashed, noise_mean):
        """A row of log.csv; a progress line every --report-every episodes (or 10 s)."""
        self.episode += 1
        self.in_episode = False
        row = self.episode_row(crashed, noise_mean)
        self.log.writerow(row)
        self.log_file.flush()
        self.rows.append(row)
        now = time.perf_counter()
        if self.episode % self.cfg["report_every"] == 0 or now - self.last_report > REPORT_SECONDS:
            self.say(self.progress_line())
            self.last_report = now

    def keep_if_best(self, agent, v):
        """Save agent to best.npz if its validation v ranks above every earlier one (rank);
        every validation is kept in self.validations."""
        v = dict(v, episode=self.episode, steps=self.total_steps, wall=self.wall)
        if not self.validations or rank(v) > rank(self.best_validation()):
            agent.save(os.path.join(self.out, "best.npz"), meta={"validation": v, "config": self.cfg})
        self.validations.append(v)
        best = self.best_validation()
        world = f", {v['world_survived']}/{v.get('world_n', v['n'])} in its world" if "world_survived" in v else ""
        confirmed = (f"; confirmed on {v['confirm_n']} more: {v['confirm_survived']} survived, "
                     f"{v['confirm_wall']} at the wall, {'passes' if v['confirmed'] else 'fails'}"
                     if "confirmed" in v else "")
        self.say(f"validation at episode {self.episode}: {v['survived']}/{v['n']} survived{world}, tilt "
                 f"{v['tilt']:.1f} deg, yaw rate {v['mean_abs_yaw_rate']:.0f} deg/s{confirmed} "
                 f"(best score {best['score']:.2f}, episode {best['episode']})")

    def best_validation(self):
        """The first validation of the highest rank: the policy in best.npz."""
        return max(self.validations, key=rank) if self.validations else None

    def checkpoint_if_due(self, agent, env):
        if self.episode % self.cfg["checkpoint_every"] == 0:
            self.save_checkpoint(agent, env)

    def out_of_time(self):
        limit = self.cfg["max_minutes"]
        if limit and self.wall > 60 * limit:
            self.say(f"--max-minutes {limit} reached at episode {self.episode}")
            return True
        return False

    def out_of_decisions(self):
        limit = self.cfg["decisions"]
        if limit and self.total_steps >= limit:
            self.say(f"--decisions {limit:,} reached at episode {self.episode}")
            return True
        return False

    def finish(self, agent, env):
        """The last checkpoint and line: interrupted (130, 143) or done (0)."""
        self.save_checkpoint(agent, env)
        if self.stop_requested:
            self.say(f"interrupted at episode {self.episode}, step {self.total_steps}: saved "
                     f"{self.checkpoint}; continue with: {command_of(self.program)} --resume {self.out}")
            return EXIT_SIGINT if self.stop.signal == signal.SIGINT else EXIT_SIGTERM
        self.say(f"done: {self.episode} episodes, {self.total_steps:,} steps in {clock(self.wall)} "
                 f"({self.total_steps / max(1e-9, self.wall):.0f} steps/s); saved {self.checkpoint}")
        if self.total_steps < self.cfg["warmup"]:
            self.say(f"the run ended inside the warm-up ({self.total_steps:,} of "
                     f"{self.cfg['warmup']:,} steps): nothing was learned; train for more episodes")
        best = self.best_validation()
        if best is not None:
            confirmed = (f"; {best['confirm_survived']}/{best['confirm_n']} of the confirmation starts and "
                         f"{best['confirm_wall']}/{best['confirm_n']} at the wall" if "confirmed" in best else "")
            self.say(f"kept policy: best.npz from episode {best['episode']}, step {best['steps']:,}, "
                     f"{clock(best['wall'])} into the run ({best['survived']}/{best['n']} survived, "
                     f"tilt {best['tilt']:.1f} deg{confirmed}"
                     f"{', passes the bar' if best['passes'] else ', does not pass the bar'})")
        return 0

    def diverged(self, error):
        kept = (f"the last good checkpoint {self.checkpoint} is kept" if os.path.exists(self.checkpoint)
                else "no checkpoint had been written yet")
        self.say(f"training diverged: {error}; {kept} (episode {self.episode} was the last logged)")
        print(f"{self.program}: error: training diverged: {error}", file=sys.stderr)
        return EXIT_DIVERGED

    def close(self):
        self.log_file.close()
        self.text_log.close()
        plot_training(self.out)

    # ---- what a checkpoint and a log row hold
    def save_checkpoint(self, agent, env):
        """Everything needed to continue bit for bit, in one atomic file."""
        for net in (agent.actor, agent.critic):
            if not np.all(np.isfinite(net.theta)):
                raise Diverged("parameters are not finite")
        meta = {"config": self.cfg, "episode": self.episode, "total_steps": self.total_steps,
                "wall": self.wall, "validations": self.validations, "log": self.rows,
                "rngs": {k: g.bit_generator.state for k, g in self.rngs.items()},
                "env_rng": env.np_random.bit_generator.state, "in_episode": self.in_episode}
        if self.in_episode:
            meta.update(env_state=env.get_state(), ep=self.ep)   # env_state holds s as well
        agent.save(self.checkpoint, buffer=True, meta=meta)

    def episode_row(self, crashed, noise_mean):
        """One row of log.csv; floats as repr, so a resumed run can be compared bit for bit."""
        ep = self.ep
        n = max(1, ep["updates"])
        critic, actor, q = (repr(float(x / n)) for x in ep["losses"])
        return {"episode": self.episode, "steps": self.total_steps,
                "return": repr(float(ep["return"])), "length": ep["length"], "crashed": int(crashed),
                **{f"r_{k}": repr(float(v)) for k, v in ep["terms"].items()},
                "noise_mean": noise_mean, "critic_loss": critic, "actor_loss": actor, "q_mean": q,
                "wall_seconds": f"{self.wall:.2f}"}

    def progress_line(self):
        recent = self.rows[-100:]
        avg = lambda k: sum(float(r[k]) for r in recent) / max(1, len(recent))
        rate = (self.total_steps - self.t0_steps) / max(1e-9, time.perf_counter() - self.t0)
        left, say = time_left(self.rows, self.cfg, self.episode, self.wall, self.validations)
        return (f"episode {self.episode:>6}/{self.cfg['episodes']} | steps {self.total_steps:>9,} | "
                f"return(100) {avg('return'):9.1f} | length(100) {avg('length'):7.1f} | "
                f"crash {100 * avg('crashed'):5.1f}% | {rate:6.0f} steps/s | "
                f"{clock(self.wall)} elapsed, " + (say if left is None else f"~{clock(left)} {say}"))


def rank(v):
    """How validations compare: one that passes the bar (and its confirmation) above one that
    does not, then by score; max(validations, key=rank) is the first of the best, best.npz."""
    return (v.get("passes", False), v["score"])


def time_left(rows, cfg, episode, wall, validations=()):
    """(seconds, how to say them) to the end of the run, counted in decisions at the seconds per
    decision of the last 100 episodes (their learning and validations included), never past the
    --max-minutes or --decisions bound; (None, ...) inside the warm-up, which learns nothing and so
    says nothing of the time a decision will take. Without a stop rule, the episodes left fly as
    long as the last 100 did. With one, before a policy passes: every episode left flying to its
    cap, an upper bound that a passing policy cuts short; after: the episodes of its patience."""
    steps = int(rows[-1]["steps"])
    if steps < cfg.get("warmup", 0):
        return None, f"learning starts at step {cfg['warmup']:,}"
    recent = rows[-100:]
    before = rows[-101] if len(rows) > 100 else {"steps": 0, "wall_seconds": 0.0}   # their clock
    seconds = float(recent[-1]["wall_seconds"]) - float(before["wall_seconds"])
    seconds_per_step = seconds / max(1, steps - int(before["steps"]))
    per_episode, episodes_left, say = sum(int(r["length"]) for r in recent) / len(recent), cfg["episodes"] - episode, "left"
    if cfg.get("stop_after") and cfg.get("eval_every"):
        best = max(range(len(validations)), key=lambda i: rank(validations[i])) if validations else None
        if best is not None and validations[best]["passes"]:      # the rule's patience, unless beaten
            checks_left = cfg["stop_after"] - (len(validations) - best)
            episodes_left = min(episodes_left, checks_left * cfg["eval_every"]
                                - (episode - validations[-1]["episode"]))
        else:                        # no policy passes yet: each episode to its cap, the longest it can be
            per_episode, say = cfg["max_steps"] // cfg["action_repeat"], "left at most, less once a policy passes"
    left = episodes_left * per_episode * seconds_per_step
    if cfg.get("decisions"):
        left = min(left, max(0, cfg["decisions"] - steps) * seconds_per_step)
    if cfg["max_minutes"]:
        left = min(left, max(0.0, 60 * cfg["max_minutes"] - wall))
    return left, say


# ---- reading a run back: which checkpoint it keeps, and the agent in it
def find_checkpoint(checkpoint, run, shipped):
    """(path, folder): the checkpoint file if given, else the run's (or runs/latest's) kept
    checkpoint (checkpoint_of), else the shipped model."""
    if checkpoint:
        return checkpoint, os.path.dirname(os.path.abspath(checkpoint))
    if run is None:
        latest = os.path.join("runs", "latest")
        if os.path.isfile(latest) and not os.path.islink(latest):
            run = open(latest).read().strip()
        elif os.path.exists(latest):
            run = os.path.realpath(latest)
    if run is not None:
        return checkpoint_of(run), run
    if os.path.isfile(shipped):
        print(f"no run of your own yet: evaluating the shipped model {shipped}")
        return shipped, os.path.join("runs", "pretrained-eval")
    fail("nothing to evaluate: train first with  python train.py --episodes 2000")


def checkpoint_of(run):
    """A run folder's best.npz (the kept policy), else its checkpoint.npz (the last)."""
    if not os.path.isdir(run):
        fail(f"{run}: no such run folder")
    for name in ("best.npz", "checkpoint.npz"):
        if os.path.isfile(os.path.join(run, name)):
            return os.path.join(run, name)
    fail(f"{run}: no best.npz or checkpoint.npz in it")


def has_display():
    """False on Linux without an X or Wayland display (elsewhere the window system decides)."""
    return not sys.platform.startswith("linux") or bool(os.environ.get("DISPLAY")
                                                        or os.environ.get("WAYLAND_DISPLAY"))


def read_validations(out):
    """Every validation of the run, from its checkpoint (only the "meta" entry is read)."""
    try:
        with np.load(os.path.join(out, "checkpoint.npz"), allow_pickle=False) as z:
            return json.loads(str(z["meta"])).get("validations", [])
    except (OSError, KeyError, ValueError):    # no checkpoint (yet), or not one of a run
        return []


def read_log_rows(out):
    """log.csv of a run folder as a list of dicts ([] when there is none)."""
    try:
        with open(os.path.join(out, "log.csv")) as f:
            return list(csv.DictReader(f))
    except OSError:
        return []


def moving_average(x, k):
    """Mean of each window of k values, aligned with the window's last entry."""
    return np.convolve(x, np.ones(k) / k, mode="valid")


def training_events(cfg, ep, steps, validations):
    """(episode, label, style) of what changes during a run: the end of the warm-up, the
    noise switch (IV.B), the end of the curriculum and of the world's ramp, and the episode
    of the kept policy."""
    events = []
    if cfg.get("warmup") and steps[-1] >= cfg["warmup"]:
        events.append((ep[np.argmax(steps >= cfg["warmup"])], f"warm-up ends ({cfg['warmup']:,} "
                       "random steps)", dict(color="gray", ls="--")))
    if cfg.get("noise_mean") != cfg.get("noise_mean_after") and cfg.get("noise_switch", 0) <= ep[-1]:
        events.append((cfg["noise_switch"], f"noise N({cfg['noise_mean']:g}, {cfg['noise_std']:g}) -> "
                       f"N({cfg['noise_mean_after']:g}, {cfg['noise_std']:g})",
                       dict(color="tab:purple", ls="--")))
    if cfg.get("curriculum") and cfg["curriculum"] <= ep[-1]:
        events.append((cfg["curriculum"], "curriculum ends: Table II starts only",
                       dict(color="tab:brown", ls="-.")))
    if cfg.get("world_ramp") and cfg.get("world", "nominal") != "nominal" and cfg["world_ramp"] <= ep[-1]:
        events.append((cfg["world_ramp"], f"the {cfg['world']} world at its full ranges",
                       dict(color="tab:cyan", ls="-.")))
    if validations:
        best = max(validations, key=rank)
        events.append((best["episode"], f"kept policy, best.npz (episode {best['episode']})",
                       dict(color="tab:red", ls=":")))
    return events


def plot_training(out):
    """training.png, the analogue of Fig. 6, from log.csv, config.json and the checkpoint's
    validations: return, length and crash rate per episode, validation, critic loss and Q."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import env as quadenv
    rows = read_log_rows(out)
    if not rows:
        return
    try:
        with open(os.path.join(out, "config.json")) as f:
            cfg = json.load(f)
    except (OSError, ValueError):
        cfg = {}
    validations = read_validations(out)
    col = lambda k, kind=float: np.array([kind(r[k]) for r in rows])
    ep, steps, crashed = col("episode", int), col("steps", int), col("crashed")
    decision = quadenv.compile_model(cfg.get("layout", "a")).opt.timestep * cfg.get("action_repeat", 1)
    k = min(100, len(rows))
    fig, axes = plt.subplots(3, 2, figsize=(13, 9.5), sharex=True)
    fig.subplots_adjust(left=0.07, right=0.98, top=0.91, bottom=0.09, hspace=0.12, wspace=0.22)
    series = ((axes[0, 0], col("return"), f"return ({cfg.get('reward', '?')} reward)"),
              (axes[1, 0], col("length") * decision, "episode length (s)"))
    for ax, y, label in series:
        ax.plot(ep, y, lw=0.5, alpha=0.5, color="tab:blue", label="per episode")
        ax.plot(ep[k - 1:], moving_average(y, k), lw=2, color="tab:orange",
                label=f"mean of the last {k}")
        ax.set_ylabel(label)
    axes[0, 0].legend(loc="upper left", fontsize=8)
    if cfg.get("max_steps"):
        cap = cfg["max_steps"] * decision / cfg.get("action_repeat", 1)
        axes[1, 0].axhline(cap, color="k", ls=":", lw=1, label=f"episode cap, {cap:g} s")
        axes[1, 0].legend(loc="center left", fontsize=8)
    axes[2, 0].plot(ep[k - 1:], 100 * moving_average(crashed, k), color="tab:orange")
    axes[2, 0].set(ylabel=f"crashed, last {k} episodes (%)", ylim=(-3, 103), xlabel="episode")
    ax = axes[0, 1]
    if validations:
        v_ep = [v["episode"] for v in validations]
        ax.plot(v_ep, [v["score"] for v in validations], "-", color="tab:green", lw=1)
        passes = [v for v in validations if v["passes"]]
        ax.plot(v_ep, [v["score"] for v in validations], "o", mfc="none", color="tab:green",
                ms=4, label="validation score")
        ax.plot([v["episode"] for v in passes], [v["score"] for v in passes], "o",
                color="tab:green", ms=4, label="passes the bar")
        world = "\n+ 10 x the share of its world's flights survived" if "world_survived" in validations[0] else ""
        ax.set_title(f"validation every {cfg.get('eval_every', '?')} episodes on {validations[0]['n']} "
                     "Table III starts\nscore = flights survived + mean time (s) / 100 "
                     f"- tilt (deg) / 10 - yaw rate (deg/s) / 100{world}", fontsize=8)
        ax.set_ylabel("validation score")
        ax.legend(loc="upper left", fontsize=8)
    else:
        ax.text(0.5, 0.5, "no validation in this run (--eval-every 0)", ha="center",
                va="center", transform=ax.transAxes, color="gray")
        ax.set(yticks=[])
    learned = col("critic_loss") != 0                       # no update yet: nothing to show
    for ax, key, label in ((axes[1, 1], "critic_loss", "critic loss, eq. (3)\n(mean per episode)"),
                           (axes[2, 1], "q_mean", "Q(s, a) of the minibatches\n(mean per episode)")):
        ax.plot(ep[learned], col(key)[learned], lw=0.7, color="tab:blue")
        ax.set_ylabel(label)
    if learned.any():
        axes[1, 1].set_yscale("log")
    axes[2, 1].set_xlabel("episode")
    events = training_events(cfg, ep, steps, validations)
    for x, label, style in events:
        for ax in axes.flat if validations else np.delete(axes.flat, 1):
            ax.axvline(x, lw=1.2, **style, label=label if ax is axes[2, 0] else None)
    if events:
        fig.legend(*axes[2, 0].get_legend_handles_labels(), loc="lower center",
                   ncol=len(events), frameon=False)
    name = os.path.basename(os.path.abspath(out))
    fig.suptitle(f"Training run {name}: {cfg.get('reward', '?')} reward, seed {cfg.get('seed', '?')}, "
                 f"{ep[-1]} episodes, {steps[-1]:,} steps in {clock(float(rows[-1]['wall_seconds']))} "
                 "(cf. Fig. 6 of the paper)", fontsize=11)
    fig.savefig(os.path.join(out, "training.png"), dpi=100)
    plt.close(fig)
