"""The run folder: what keeps a training run safe, beside the loop of train.py.

A run folder runs/<preset>-seed<seed>/ holds
  config.json     every setting and the package versions (a readable copy of the checkpoint's)
  log.csv         one row per episode
  checkpoint.npz  written at episode ends: networks, Adam, replay buffer, every generator, the log
  best.npz        the policy that validated best (when validation is on)
  train.log       every line the run printed
  training.png    the analogue of Fig. 6 (figures.py)
Bad input ends in one line and status 2 (BadInput). Ctrl-C or SIGTERM lets the episode in flight
end, saves and stops (StopSignals); a second one stops at once, the last checkpoint standing.
"""
import argparse
import csv
import glob
import json
import math
import os
import platform
import signal
import sys
import time

import numpy as np

import ddpg_numpy as dd

ROOT = os.path.dirname(os.path.abspath(__file__))   # the repository: results/, pretrained/, the docs
EXIT_BAD_INPUT, EXIT_DIVERGED, EXIT_SIGINT, EXIT_SIGTERM = 2, 3, 130, 143
REPORT_SECONDS = 10.0          # at least one progress line this often
# What numpy and its BLAS read as they load: one BLAS thread (faster than two on these small
# matrices) and, on x86, the same float kernels whatever more the CPU offers (AVX-512), so that a
# seed gives the same run on more machines. A variable already set in the environment wins.
PINNED = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
          **({"OPENBLAS_CORETYPE": "Haswell", "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR"}
             if platform.machine() in ("x86_64", "AMD64") else {})}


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


def start(prog):
    """What a program does first, in its __main__ block. It pins the float kernels (PINNED): numpy
    reads them only as it loads, so a process started without them starts again with them, once.
    Then it imports mujoco, before env.py does: a MUJOCO_GL that MuJoCo cannot load here ends the
    program in one line (status 2) before any work, not in a traceback."""
    missing = {k: v for k, v in PINNED.items() if k not in os.environ}
    if missing and os.name == "posix":
        os.environ.update(missing)
        os.execv(sys.executable, [sys.executable, *sys.orig_argv[1:]])
    try:
        import mujoco  # noqa: F401  (it loads the OpenGL backend that MUJOCO_GL names)
    except ModuleNotFoundError:
        sys.exit(report_bad_input(prog, "MuJoCo is not installed here: pip install -r requirements.txt"))
    except Exception as e:
        if "MUJOCO_GL" not in os.environ:
            raise
        sys.exit(report_bad_input(prog, (
            f"MUJOCO_GL={os.environ['MUJOCO_GL']}: MuJoCo cannot load that OpenGL backend here "
            f"({type(e).__name__}); try MUJOCO_GL=egl, or unset it when not rendering")))


# ---- argparse types: each flag's value checked as it is read, "argument --NAME: ..." if not
def checked(kind, test, what):
    """text -> kind(text), refused in one line (what it must be, and what it got) unless test(value)."""
    def value(text):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what}, got {text!r}") from None
        if not test(v):
            raise argparse.ArgumentTypeError(f"{what}, got {v!r}")
        return v
    return value


POSITIVE_INT = checked(int, lambda v: v > 0, "must be an integer > 0")
POSITIVE = checked(float, lambda v: 0 < v < math.inf, "must be a number > 0")
COUNT = checked(int, lambda v: v >= 0, "must be an integer >= 0")
NOT_NEGATIVE = checked(float, lambda v: 0 <= v < math.inf, "must be a number >= 0")


def flag_error(error, names):
    """A constructor's ValueError "name: what it must be" as the line of the flag --name, when name
    is one of names (settings given as flags); else as it is."""
    name, _, what = str(error).partition(": ")
    return f"argument --{name.replace('_', '-')}: {what}" if name in names else str(error)


# ---- signals: Ctrl-C and SIGTERM ask the loop to stop at the end of the episode in flight
class StopSignals:
    """While active, a first SIGINT or SIGTERM sets .signal (the loop stops once its episode ends)
    and says so; a second stops the program at once (KeyboardInterrupt)."""

    def __init__(self, say=print):
        self.say, self.signal = say, None

    def __enter__(self):
        self.old = {s: signal.signal(s, self.on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        return self

    def on_signal(self, signum, frame):
        if self.signal is not None:
            raise KeyboardInterrupt
        self.signal = signum
        self.say(f"{signal.Signals(signum).name}: stopping once this episode ends (at most its 20 s of "
                 "flight), then saving; again to stop at once, the last checkpoint standing")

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


def write_json(path, numbers):
    """One JSON file, written atomically (its folder made if need be)."""
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    tmp = os.path.join(folder, ".tmp_" + os.path.basename(path))
    with open(tmp, "w") as f:
        json.dump(numbers, f, indent=2)
    os.replace(tmp, path)


def read_checkpoint(out):
    """(agent, the run's state) of out's checkpoint.npz; one clear line if there is none to resume."""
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


def generator(state):
    """A numpy Generator put back at a state its bit_generator.state gave."""
    g = np.random.default_rng()
    g.bit_generator.state = state
    return g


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


def rank(v):
    """How validations compare: one that passes the bar (and its confirmation) above one that
    does not, then by score."""
    return (v.get("passes", False), v["score"])


def best(validations):
    """The first validation of the highest rank: the policy in best.npz (None before any)."""
    return max(validations, key=rank) if validations else None


def clock(seconds):
    m, s = divmod(int(seconds), 60)
    return f"{m // 60}:{m % 60:02d}:{s:02d}"


def kept_text(v):
    """A validation in words: survived, in its world, tilt, yaw rate, its confirmation."""
    world = f", {v['world_survived']}/{v['world_n']} in its world" if "world_survived" in v else ""
    confirmed = (f"; confirmed on {v['confirm_n']} more: {v['confirm_survived']} survived, {v['confirm_wall']} "
                 f"at the wall, {'passes' if v['confirmed'] else 'fails'}" if "confirmed" in v else "")
    return (f"{v['survived']}/{v['episodes']} survived{world}, tilt {v['mean_abs_roll_deg'] + v['mean_abs_pitch_deg']:.1f} "
            f"deg, yaw rate {v['mean_abs_yaw_rate_dps']:.0f} deg/s{confirmed}")


class Run:
    """A run folder being written: log.csv (anew from the rows so far), train.log, the progress
    lines, the checkpoints and best.npz. The loop's counters are the loop's; it hands them here."""

    def __init__(self, out, cfg, program, rows=()):
        self.out, self.cfg, self.program, self.rows = out, cfg, program, []
        self.checkpoint = os.path.join(out, "checkpoint.npz")
        for stale in glob.glob(os.path.join(out, ".tmp_*")):   # left by a kill mid-write
            os.remove(stale)
        self.log_file, self.log = open(os.path.join(out, "log.csv"), "w", newline=""), None
        for row in rows:
            self.write_row(row)
        self.text_log = open(os.path.join(out, "train.log"), "a")
        self.t0 = self.last_report = time.perf_counter()
        self.t0_steps = int(rows[-1]["steps"]) if rows else 0

    def say(self, line):
        try:
            print(line, flush=True)
        except BrokenPipeError:     # the terminal's reader left (| head): train.log goes on
            sys.stdout = open(os.devnull, "w")
        self.text_log.write(line + "\n")
        self.text_log.flush()

    def write_row(self, row):
        """A row of log.csv (floats as repr, so that a resumed run compares bit for bit; the clock
        to 0.01 s); the header is the first row's columns."""
        row = {k: (f"{v:.2f}" if k == "wall_seconds" else repr(v)) if isinstance(v, float) else v for k, v in row.items()}
        if self.log is None:
            self.log = csv.DictWriter(self.log_file, fieldnames=list(row))
            self.log.writeheader()
        self.log.writerow(row)
        self.log_file.flush()
        self.rows.append(row)

    def episode_ended(self, row, validations):
        """The episode's row; a progress line every --report-every episodes, or 10 s."""
        self.write_row(row)
        if row["episode"] % self.cfg["report_every"] == 0 or time.perf_counter() - self.last_report > REPORT_SECONDS:
            self.say(self.progress_line(validations))
            self.last_report = time.perf_counter()

    def keep_if_best(self, agent, validations):
        """best.npz when the last validation ranks above every earlier one, and its line."""
        v, kept = validations[-1], best(validations)
        if kept is v:
            agent.save(os.path.join(self.out, "best.npz"), meta={"validation": v, "config": self.cfg})
        self.say(f"validation at episode {v['episode']}: {kept_text(v)} (best score {kept['score']:.2f}, "
                 f"episode {kept['episode']})")

    def save(self, agent, state):
        """checkpoint.npz, atomically: the agent with its buffer, and the run's state (its config,
        counters, validations, log and generators) to continue bit for bit."""
        if not all(np.all(np.isfinite(net.theta)) for net in (agent.actor, agent.critic)):
            raise Diverged("parameters are not finite")
        agent.save(self.checkpoint, buffer=True, meta=dict(state, config=self.cfg, log=self.rows))

    def finish(self, state, stopped):
        """The last lines: interrupted (130, 143) or done (0)."""
        steps, wall, kept = state["steps"], state["wall"], best(state["validations"])
        if stopped:
            self.say(f"interrupted at episode {state['episode']}, step {steps}: saved {self.checkpoint}; "
                     f"continue with: {command_of(self.program)} --resume {self.out}")
            return EXIT_SIGINT if stopped == signal.SIGINT else EXIT_SIGTERM
        self.say(f"done: {state['episode']} episodes, {steps:,} steps in {clock(wall)} "
                 f"({steps / max(1e-9, wall):.0f} steps/s); saved {self.checkpoint}")
        if steps < self.cfg["warmup"]:
            self.say(f"the run ended inside the warm-up ({steps:,} of {self.cfg['warmup']:,} steps): "
                     "nothing was learned; train for more episodes")
        if kept is not None:
            self.say(f"kept policy: best.npz from episode {kept['episode']}, step {kept['steps']:,}, "
                     f"{clock(kept['wall'])} into the run ({kept_text(kept)}, "
                     f"{'passes the bar' if kept['passes'] else 'does not pass the bar'})")
        return 0

    def diverged(self, error):
        kept = (f"the last good checkpoint {self.checkpoint} is kept" if os.path.exists(self.checkpoint)
                else "no checkpoint had been written yet")
        self.say(f"training diverged: {error}; {kept} (episode {len(self.rows)} was the last logged)")
        print(f"{self.program}: error: training diverged: {error}", file=sys.stderr)
        return EXIT_DIVERGED

    def close(self):
        self.log_file.close()
        self.text_log.close()

    def progress_line(self, validations=()):
        recent, last = self.rows[-100:], self.rows[-1]
        avg = lambda k: sum(float(r[k]) for r in recent) / len(recent)
        steps, wall = int(last["steps"]), float(last["wall_seconds"])
        rate = (steps - self.t0_steps) / max(1e-9, time.perf_counter() - self.t0)
        left, say = time_left(self.rows, self.cfg, int(last["episode"]), wall, validations)
        return (f"episode {last['episode']:>6}/{self.cfg['episodes']} | steps {steps:>9,} | "
                f"return(100) {avg('return'):9.1f} | length(100) {avg('length'):7.1f} | "
                f"crash {100 * avg('crashed'):5.1f}% | {rate:6.0f} steps/s | "
                f"{clock(wall)} elapsed, " + (say if left is None else f"~{clock(left)} {say}"))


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
        kept = best(validations)
        if kept is not None and kept["passes"]:      # the rule's patience, unless beaten
            checks_left = cfg["stop_after"] - (len(validations) - validations.index(kept))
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
