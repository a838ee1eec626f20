"""Experiments anyone can rerun: python -m tools.experiments NAME [--seeds 0,1] [--jobs N]

Reading order: EXPERIMENTS (each one a set of train.py flags and its seeds), then
run_missing() (the runs not yet finished, one train.py per core), then evaluate_run() and
the results file NAME.json. Ctrl-C stops every run with its checkpoint; the same command
continues them. Results go to runs/results/ (a scratch folder): the committed results/
change only with --results-dir results. python -m tools.experiments --report fills RESULTS.md's
tables from results/ (tools/report.py). Experiments that were tried and left are in
results/DEAD_ENDS.md, with the commit that reruns each.
"""
import argparse
import json
import os
import subprocess
import sys
import time

import runs

if __name__ == "__main__":
    runs.start("tools.experiments")   # before env.py imports mujoco: a bad MUJOCO_GL is one line
import ddpg_numpy as dd  # noqa: E402
import env as quadenv  # noqa: E402
import evaluate  # noqa: E402
from class_kit import silent_bugs  # noqa: E402
from real_room import commanded_eval, stress  # noqa: E402
from real_room.train import env_of  # noqa: E402
from tools import report  # noqa: E402

IMPROVED = ["--preset", "improved"]
# the improved preset with its earlier stop rule, which the ablations were measured on (the
# walkthrough's class run): the best policy of the run, kept until 4 more checks have not beaten
# it, its confirmation at the bar's share of the wall starts (27 of 30)
EARLIER_STOP = IMPROVED + ["--stop-after", "5", "--confirm-wall-share", "0.9"]
ROBUST = ["--preset", "robust"]

# name: (train.py flags, seeds, what it asks). The baselines train nothing. Each ablation is
# the improved preset (with its earlier stop rule) with one thing put back as the paper had it;
# "last instead of best" needs no run of its own: every run's last checkpoint is evaluated
# beside its best.
EXPERIMENTS = {
    "baselines": (None, (), "the random controller and the PD on the same starts: no training"),
    "paper": (["--preset", "paper", "--episodes", "2000", "--eval-every", "25"], (0,),
              "the paper's settings (validated for the curves; the paper keeps the last policy)"),
    "improved": (IMPROVED, (0, 1, 2, 3, 4), "V.C's fixes: the improved preset"),
    "earlier-stop": (EARLIER_STOP, (0, 1, 2, 3, 4),
                     "the improved preset's earlier stop rule: the best policy, kept until 4 more checks "
                     "have not beaten it, confirmed at the bar's 27 of 30 wall starts"),
    "robust": (ROBUST, (0, 1, 2), "the real room: the flow deck's hold, a learned correction of up to "
                                   "0.15 of u on it (pretrained/robust.npz is seed 0)"),
    "robust-no-hold": (ROBUST + ["--residual", "0"], (0, 1, 2),
                       "the robust preset without the hold: does the agent learn the real room alone?"),
    "robust-cap-0.5": (ROBUST + ["--residual", "0.5"], (0, 1, 2),
                       "the robust preset with corrections of up to 0.5 of u, not 0.15: does a larger "
                       "correction fly the hardest rows better?"),
    "commanded": (["--preset", "commanded"], (0, 1, 2),
                  "commanded flight: a learned correction on the rule-based filter's setpoint "
                  "(pretrained/commanded.npz is seed 0)"),
    "paper-reward": (EARLIER_STOP + ["--reward", "paper", "--collision-penalty", "5000"], (0, 1),
                     "what if the reward is eq. (10), yaw left out?"),
    "100hz": (EARLIER_STOP + ["--action-repeat", "1"], (0, 1), "why 50 Hz decisions?"),
    "clipped-output": (EARLIER_STOP + ["--action", "rotor", "--actor-out", "clip", "--noise-mean", "0.5",
                                   "--noise-std", "0.3"], (0, 1),
                       "the clipped [0, 1] output with the paper's noise"),
    "paper-lr": (EARLIER_STOP + ["--actor-lr", "0.001", "--critic-lr", "0.002"], (0, 1),
                 "the paper's learning rates"),
    "no-memory": (EARLIER_STOP + ["--obs-extras", ""], (0, 1), "the paper's 29 inputs, no memory"),
    "no-curriculum": (EARLIER_STOP + ["--curriculum", "0"], (0, 1), "Table II starts from the first episode"),
    "buffer-50k": (EARLIER_STOP + ["--buffer-size", "50000"], (0, 1), "the paper's 50,000 buffer"),
    "batch-256": (EARLIER_STOP + ["--batch-size", "256"], (0, 1, 2, 3, 4),
                  "a minibatch of 256: does twice the rows per update buy a surer policy?"),
    "layout-b": (EARLIER_STOP + ["--layout", "b"], (0, 1, 2), "is layout B (Fig. 3b) worse?"),
    # the paper's open questions (V.C, VI)
    "paper-velocity": (["--preset", "paper", "--reward", "paper-velocity", "--episodes", "2000",
                        "--eval-every", "25"], (0, 1, 2),
                       "V.C: do velocity penalties alone, on the paper's exact setup, stop the spin?"),
    "paper-10m": (["--preset", "paper", "--episodes", "1000000", "--decisions", "10000000",
                   "--noise-switch", "10000", "--eval-every", "250", "--checkpoint-every", "500"], (0,),
                  "VI: does the paper's failure survive ten million decisions?"),
}
# silent bugs (silent_bugs.py): the improved preset, one bug each, at most 1000 episodes, with
# a minibatch of 256 (what a bug does to the curves is the lesson, not B)
for _bug in silent_bugs.BUGS:
    EXPERIMENTS[f"bug-{_bug}"] = (EARLIER_STOP + ["--batch-size", "256", "--episodes", "1000"], (0, 1, 2),
                                  f"which curves does {_bug} give?")
PROGRAMS = {**{f"bug-{b}": ["-m", "class_kit.silent_bugs", b] for b in silent_bugs.BUGS},   # else train.py
            **{name: ["-m", "real_room.train"] for name in ("robust", "robust-no-hold", "robust-cap-0.5", "commanded")}}
# flights of an evaluation, where not evaluate.EPISODES: the improved preset's on the full bar
EVALUATION = {"improved": {"test": 50, "wall": 50}}
STRESSED = tuple(report.REAL_ROOM)   # their kept policies fly stress.py's worlds too (the real-room tables)
RUNS_DIR = os.path.join("runs", "experiments")   # one folder a run: runs/experiments/NAME/seedN
RESULTS_DIR = os.path.join("runs", "results")    # one small JSON an experiment, of your runs
COMMITTED = "results"                            # the results the docs are made of
DOCS = ("RESULTS.md", "README.md", "WALKTHROUGH.md")   # what --report fills from the committed results
PROGRESS_EVERY = 30                              # s between the lines of every active run


def say(line):
    """print(), and when the reader of the output has left (| head), go on without it."""
    try:
        print(line, flush=True)
    except BrokenPipeError:
        sys.stdout = open(os.devnull, "w")


def run_folder(runs_dir, name, seed):
    return os.path.join(runs_dir, name, f"seed{seed}")


def finished(out):
    return os.path.isfile(os.path.join(out, "finished.json"))


def program(name):
    """What an experiment runs: train.py, real_room.train, or silent_bugs.py BUG (which runs train.py)."""
    return PROGRAMS.get(name, ["train.py"])


def new_run(name, seed, out):
    """The command of one run of an experiment."""
    return [*program(name), *EXPERIMENTS[name][0], "--seed", str(seed), "--out", out]


def train_command(name, seed, out):
    """What to start for one run: the new run, or --resume of an interrupted one."""
    if os.path.isfile(os.path.join(out, "checkpoint.npz")):
        return [*program(name), "--resume", out]
    return new_run(name, seed, out)


def run_missing(name, seeds, jobs, runs_dir):
    """Train every seed whose run has not finished, `jobs` at a time (each train.py its own
    process with one BLAS thread). Returns 0, or train.py's status when one failed or stopped."""
    pending, active, status = [s for s in seeds if not finished(run_folder(runs_dir, name, s))], {}, 0
    shown = time.monotonic()
    try:
        while pending or active:
            if time.monotonic() - shown > PROGRESS_EVERY:   # every run's state, a line each
                shown = time.monotonic()
                for seed in active:
                    say(f"  {name} seed {seed}: {last_line(run_folder(runs_dir, name, seed))}")
            while pending and len(active) < jobs:
                seed = pending.pop(0)
                out = run_folder(runs_dir, name, seed)
                os.makedirs(os.path.dirname(out), exist_ok=True)
                active[seed] = subprocess.Popen([sys.executable] + train_command(name, seed, out),
                                                cwd=runs.ROOT, stdout=subprocess.DEVNULL)
            time.sleep(0.2)
            for seed, proc in list(active.items()):
                if proc.poll() is None:
                    continue
                del active[seed]
                out = run_folder(runs_dir, name, seed)
                if proc.returncode == 0:
                    runs.write_json(os.path.join(out, "finished.json"), {"command": EXPERIMENTS[name][0]})
                status = status or proc.returncode
                state = "finished" if proc.returncode == 0 else f"status {proc.returncode}"
                say(f"{name} seed {seed}: {state} ({last_line(out)})")
    except KeyboardInterrupt:    # Ctrl-C reached every train.py too: each saves and stops
        for proc in active.values():
            proc.wait()
        print("stopped; run the same command again to continue", file=sys.stderr)
        return runs.EXIT_SIGINT
    return status


def last_line(out):
    try:
        with open(os.path.join(out, "train.log")) as f:
            lines = f.read().splitlines()
        return lines[-1] if lines else ""
    except OSError:
        return "no train.log"


def evaluate_run(out, episodes=evaluate.EPISODES, stressed=False):
    """The numbers of one finished run: its command, clock and steps, validation curve, and
    its best and last checkpoints on the test and wall starts of evaluate.py ({scenario: n});
    stressed: the best also flies every world of stress.py."""
    log = runs.read_log_rows(out)
    cfg = json.load(open(os.path.join(out, "config.json")))
    result = {"seed": cfg["seed"], "episodes": int(log[-1]["episode"]), "steps": int(log[-1]["steps"]),
              "wall_minutes": float(log[-1]["wall_seconds"]) / 60,
              "validations": [{k: v.get(k) for k in ("episode", "steps", "wall", "score", "survived", "episodes",
                                                     "mean_paper_return", "mean_abs_roll_deg", "mean_abs_pitch_deg",
                                                     "mean_abs_yaw_rate_dps", "world_survived", "passes", "confirmed")}
                              for v in runs.read_validations(out)]}
    for which, file in (("best", "best.npz"), ("last", "checkpoint.npz")):
        path = os.path.join(out, file)
        if not os.path.isfile(path):
            continue
        agent = dd.DDPG.load(path)
        env = env_of(agent.env_kwargs)                       # its MDP, in the paper's room
        controllers = {"agent": (lambda seed: evaluate.agent_controller(agent), env)}
        result[which] = {sc: evaluate.evaluate(controllers, sc, episodes[sc])[0]["agent"]
                         for sc in ("test", "wall")}
        if stressed and which == "best":
            cells = stress.stress_test({"agent": (controllers["agent"][0], agent.env_kwargs)},
                                       stress.STRESS_FLIGHTS, quadenv.MAX_STEPS)
            result[which]["stress"] = {condition: row["agent"] for condition, row in cells.items()}
        if agent.env_kwargs.get("reward") == "commanded" and which == "best":   # and the commanded test
            cells = commanded_eval.commanded_test(commanded_eval.controllers_of(["policy"], agent))
            result[which]["commanded"] = {row: cell["policy"] for row, cell in cells.items()}
    return result


def evaluate_baselines():
    """The random controller and the PD on the same starts: no training."""
    controllers = {name: (evaluate.baseline_factory(name), quadenv.QuadEnv()) for name in report.BASELINES}
    by_scenario = {sc: evaluate.evaluate(controllers, sc, evaluate.EPISODES[sc])[0]
                   for sc in ("test", "wall")}
    return {name: {sc: by_scenario[sc][name] for sc in by_scenario} for name in controllers}


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    p.error = runs.fail
    p.add_argument("name", nargs="?", choices=EXPERIMENTS, help="the experiment to run")
    p.add_argument("--seeds", help="comma list of seeds (default: the experiment's own)")
    p.add_argument("--jobs", type=runs.POSITIVE_INT, default=os.cpu_count() or 1,
                   help="runs at a time (default: one per core)")
    p.add_argument("--report", action="store_true",
                   help="write the results page of --results-dir (default: RESULTS.md of results/)")
    p.add_argument("--runs-dir", default=RUNS_DIR, help=f"where the runs go (default {RUNS_DIR})")
    p.add_argument("--results-dir", help=f"where the results go (default {RESULTS_DIR}; "
                   f"--report reads {COMMITTED} by default)")
    args = p.parse_args(argv)
    args.results_dir = args.results_dir or (COMMITTED if args.report else RESULTS_DIR)
    if not args.report and args.name is None:
        runs.fail(f"name an experiment ({', '.join(EXPERIMENTS)}) or give --report")
    try:
        args.seed_list = ([int(s) for s in args.seeds.split(",")] if args.seeds
                          else list(EXPERIMENTS[args.name][1]) if args.name else [])
    except ValueError:
        runs.fail(f"argument --seeds: a comma list of integers, got {args.seeds!r}")
    return args


def print_report(args):
    """The docs' blocks and figures from the committed results/ alone (tools/report.py), or a page
    of your own results inside a scratch --results-dir."""
    committed = os.path.abspath(args.results_dir) == os.path.abspath(os.path.join(runs.ROOT, COMMITTED))
    docs = [os.path.join(runs.ROOT, doc) for doc in DOCS]
    for path in report.write_report(args.results_dir, docs) if committed else report.scratch_page(args.results_dir):
        say(f"wrote {path}")
    return 0


def run_experiment(args):
    """Train the missing runs, evaluate every run, write results/NAME.json."""
    flags, _, question = EXPERIMENTS[args.name]
    path = os.path.join(args.results_dir, f"{args.name}.json")
    if flags is None:
        runs.write_json(path, {"experiment": args.name, "question": question,
                               "command": f"python -m tools.experiments {args.name}",
                               "controllers": evaluate_baselines()})
        say(f"wrote {path}")
        return 0
    status = run_missing(args.name, args.seed_list, args.jobs, args.runs_dir)
    if status:
        return status
    seeds = []
    for seed in args.seed_list:
        out = run_folder(args.runs_dir, args.name, seed)
        seeds.append(dict(evaluate_run(out, EVALUATION.get(args.name, evaluate.EPISODES), args.name in STRESSED),
                          command=" ".join(["python", *new_run(args.name, seed, out)])))
    runs.write_json(path, {"experiment": args.name, "question": question, "flags": flags, "seeds": seeds})
    say(f"wrote {path}")
    return 0


def main(argv=None):
    try:
        args = parse_args(argv)
        return print_report(args) if args.report else run_experiment(args)
    except runs.BadInput as e:
        return runs.report_bad_input("tools.experiments", e)


if __name__ == "__main__":
    sys.exit(main())
