"""Experiments anyone can rerun: python experiments.py NAME [--seeds 0,1] [--jobs N]

Reading order: EXPERIMENTS (each one a set of train.py flags and its seeds), then
run_missing() (the runs not yet finished, one train.py per core), then evaluate_run() and
the results file results/NAME.json. Ctrl-C stops every run with its checkpoint; the same
command continues them. python experiments.py --report [--out DIR] prints the README's
tables from results/ alone and draws learning_curves.png and ablations.png.
"""
import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import json
import subprocess
import sys
import time

import numpy as np

import runs

if __name__ == "__main__":
    runs.import_mujoco_or_exit("experiments.py")   # a bad MUJOCO_GL: one line, before any work
import ddpg_numpy as dd
import env as quadenv
import evaluate
import train

HERE = os.path.dirname(os.path.abspath(__file__))
IMPROVED = ["--preset", "improved"]
# name: (train.py flags, seeds, what it asks). The baselines train nothing. Each ablation is
# the improved preset with one thing put back as the paper had it (README, "Departures");
# "last instead of best" needs no run of its own: every run's last checkpoint is evaluated
# beside its best.
EXPERIMENTS = {
    "baselines": (None, (), "the random controller and the PD on the same starts: no training"),
    "smoke": (IMPROVED + ["--episodes", "3", "--max-steps", "60", "--buffer-size", "300",
                          "--batch-size", "16", "--hidden", "16,16", "--warmup", "50",
                          "--eval-every", "1", "--eval-starts", "1"], (0, 1),
              "a tiny experiment for the tests"),
    "paper": (["--preset", "paper", "--episodes", "2000", "--eval-every", "25"], (0,),
              "the paper's settings (validated for the curves; the paper keeps the last policy)"),
    "improved": (IMPROVED, (0, 1, 2), "V.C's fixes: the improved preset"),
    "robust": (["--preset", "robust"], (0, 1, 2), "the improved preset in a randomised world"),
    "paper-reward": (IMPROVED + ["--reward", "paper", "--collision-penalty", "5000"], (0, 1),
                     "what if the reward is eq. (10), yaw left out?"),
    "100hz": (IMPROVED + ["--action-repeat", "1"], (0, 1), "why 50 Hz decisions?"),
    "clipped-output": (IMPROVED + ["--action", "rotor", "--actor-out", "clip", "--noise-mean", "0.5",
                                   "--noise-std", "0.3"], (0, 1),
                       "the clipped [0, 1] output with the paper's noise"),
    "paper-lr": (IMPROVED + ["--actor-lr", "0.001", "--critic-lr", "0.002"], (0, 1),
                 "the paper's learning rates"),
    "no-memory": (IMPROVED + ["--obs-extras", ""], (0, 1), "the paper's 29 inputs, no memory"),
    "no-curriculum": (IMPROVED + ["--curriculum", "0"], (0, 1), "Table II starts from the first episode"),
    "buffer-50k": (IMPROVED + ["--buffer-size", "50000"], (0, 1), "the paper's 50,000 buffer"),
    "layout-b": (IMPROVED + ["--layout", "b"], (0, 1, 2), "is layout B (Fig. 3b) worse?"),
}
RUNS_DIR = os.path.join("runs", "experiments")   # one folder a run: runs/experiments/NAME/seedN
RESULTS_DIR = "results"                          # one small JSON an experiment
REPORT_DIR = os.path.join("runs", "report")      # --report's figures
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


def new_run(name, seed, out):
    """The train.py command of one run of an experiment."""
    return ["train.py", *EXPERIMENTS[name][0], "--seed", str(seed), "--out", out]


def train_command(name, seed, out):
    """What to start for one run: the new run, or --resume of an interrupted one."""
    if os.path.isfile(os.path.join(out, "checkpoint.npz")):
        return ["train.py", "--resume", out]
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
                                                cwd=HERE, stdout=subprocess.DEVNULL)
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


def evaluate_run(out):
    """The numbers of one finished run: its command, clock and steps, validation curve, and
    its best and last checkpoints on the test and wall starts of evaluate.py."""
    log = runs.read_log_rows(out)
    cfg = json.load(open(os.path.join(out, "config.json")))
    result = {"seed": cfg["seed"], "episodes": int(log[-1]["episode"]), "steps": int(log[-1]["steps"]),
              "wall_minutes": float(log[-1]["wall_seconds"]) / 60,
              "validations": [{k: v.get(k) for k in ("episode", "steps", "wall", "score", "survived", "n",
                                                     "paper_return", "world_survived")}
                              for v in runs.read_validations(out)]}
    for which, file in (("best", "best.npz"), ("last", "checkpoint.npz")):
        path = os.path.join(out, file)
        if not os.path.isfile(path):
            continue
        agent = dd.DDPG.load(path)
        env = quadenv.QuadEnv(**agent.env_kwargs)            # the environment it trained in
        controllers = {"agent": (lambda seed: evaluate.agent_controller(agent), env)}
        result[which] = {sc: evaluate.evaluate(controllers, sc, evaluate.EPISODES[sc])[0]["agent"]
                         for sc in ("test", "wall")}
    return result


def evaluate_baselines():
    """The random controller and the PD on the same starts: no training."""
    controllers = {name: (evaluate.baseline_factory(name), quadenv.QuadEnv()) for name in BASELINES}
    by_scenario = {sc: evaluate.evaluate(controllers, sc, evaluate.EPISODES[sc])[0]
                   for sc in ("test", "wall")}
    return {name: {sc: by_scenario[sc][name] for sc in by_scenario} for name in controllers}


# ---- the report: the README's tables and figures, from results/ alone
BASELINES = ("random", "pd")       # evaluate.py's controllers that need no training
RESULT_ROWS = ("paper", "improved", "robust", "layout-b")     # the README's results table
DEPARTURES = {   # experiment: what it puts back as the paper had it (README, "Departures")
    "paper-reward": "the reward of eq. (10), collision -5000",
    "100hz": "a decision every 0.01 s",
    "clipped-output": "rotor commands in [0, 1], clipped output, noise N(0.5, 0.3)",
    "paper-lr": "learning rates 0.001 (actor), 0.002 (critic)",
    "no-memory": "the paper's 29 inputs, no memory",
    "no-curriculum": "Table II starts from the first episode",
    "buffer-50k": "a 50,000 replay buffer",
    "last": "the last policy instead of the best (the improved runs)",
}
CHANGES = {**DEPARTURES, "layout-b": "layout B (Fig. 3b): 10 rangefinders, not 14",
           "robust": "the robust preset: a randomised world, 128-wide layers"}
WALL_BAR = 45    # of the 50 wall flights contact-free, with train.BAR on Table III: "passes the bar"


def read_results(results_dir):
    """{name: its results file} for every experiment that has one."""
    return {n: json.load(open(os.path.join(results_dir, f"{n}.json"))) for n in EXPERIMENTS
            if os.path.isfile(os.path.join(results_dir, f"{n}.json"))}


def checkpoint_kept(name):
    """Which checkpoint a row of the tables reports: the paper keeps its last policy, every
    other experiment the best of its validations."""
    return "last" if name in ("paper", "last") else "best"


def results_file_of(name):
    """The results file a row of the tables reads."""
    return "baselines" if name in BASELINES else "improved" if name == "last" else name


def flight_summaries(results, name, scenario):
    """[summary of evaluate.py's flights] of each seed (or of the one baseline controller)."""
    result = results[results_file_of(name)]
    if "controllers" in result:
        return [result["controllers"][name][scenario]]
    return [s[checkpoint_kept(name)][scenario] for s in result["seeds"]]


def spread(values, fmt="{:.1f}"):
    """A mean with the seeds' range, '2.6 (1.7 to 3.8)'; one value when they all agree."""
    low, high = fmt.format(min(values)), fmt.format(max(values))
    return low if low == high else f"{fmt.format(np.mean(values))} ({low} to {high})"


def counts(summaries):
    """Survivors of each seed: '10, 10, 9 of 10'."""
    return f"{', '.join(str(s['survived']) for s in summaries)} of {summaries[0]['episodes']}"


def passes_bar(test, wall):
    """train.py's nominal bar on the test starts, and WALL_BAR wall flights contact-free."""
    return train.meets_bar(test["survived"], test["episodes"], test["mean_abs_roll_deg"],
                           test["mean_abs_pitch_deg"], test["mean_abs_yaw_rate_dps"]) \
        and wall["survived"] >= WALL_BAR


def row_cells(results, name):
    """The measured cells of one row: Table III (survived, tilt, yaw rate, eq. (10) return,
    speed), the wall scenario, the run's minutes and how many seeds pass the bar."""
    result = results[results_file_of(name)]
    test, wall = flight_summaries(results, name, "test"), flight_summaries(results, name, "wall")
    trained = "seeds" in result
    return {"seeds": str(len(result["seeds"])) if trained else "-",
            "survived": counts(test),
            "tilt": spread([t["mean_abs_roll_deg"] + t["mean_abs_pitch_deg"] for t in test]),
            "yaw": spread([t["mean_abs_yaw_rate_dps"] for t in test], "{:.0f}"),
            "return": spread([t["mean_paper_return"] for t in test], "{:,.0f}"),
            "speed": spread([t["mean_speed"] for t in test], "{:.2f}"),
            "wall": counts(wall),
            "minutes": spread([s["wall_minutes"] for s in result["seeds"]]) if trained else "-",
            "bar": f"{sum(passes_bar(t, w) for t, w in zip(test, wall))} of {len(test)}"}


def markdown(header, rows):
    return "\n".join(["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |"]
                     + ["| " + " | ".join(r) + " |" for r in rows])


def results_table(results, names=(*BASELINES, *RESULT_ROWS)):
    """Controllers on the 10 Table III and 50 wall starts: the baselines, then each trained
    experiment's kept policies, a mean over seeds with their range."""
    header = ["controller", "seeds", "Table III survived", "tilt (deg)", "yaw rate (deg/s)",
              "eq. (10) return", "speed (m/s)", "wall contact-free", "run (min)"]
    rows = []
    for name in [n for n in names if results_file_of(n) in results]:
        c = row_cells(results, name)
        label = f"{name}: {evaluate.CONTROLLER_TEXT[name]}" if name in BASELINES else \
            f"`{name}`{' (last policy, as the paper)' if checkpoint_kept(name) == 'last' else ''}"
        rows.append([label, c["seeds"], c["survived"], c["tilt"], c["yaw"], c["return"], c["speed"],
                     c["wall"], c["minutes"]])
    return markdown(header, rows)


def departure_rows(results, names):
    rows = []
    for name in names:
        if results_file_of(name) in results:
            c = row_cells(results, name)
            what = "nothing: the improved preset" if name == "improved" else CHANGES[name]
            rows.append([what, f"`{name}`", c["seeds"], c["survived"], c["tilt"], c["yaw"], c["wall"],
                         c["minutes"], c["bar"]])
    return rows


DEPARTURE_HEADER = ["change from the improved preset", "experiment", "seeds", "Table III survived",
                    "tilt (deg)", "yaw rate (deg/s)", "wall contact-free", "run (min)", "passes the bar"]


def departures_table(results):
    """The improved preset, then each ablation: what putting one setting back costs."""
    return markdown(DEPARTURE_HEADER, departure_rows(results, ["improved", *DEPARTURES]))


def exercise_table(results, name):
    """An exercise's answer: the improved preset beside one experiment."""
    return markdown(DEPARTURE_HEADER, departure_rows(results, ["improved", name]))


def report_tables(results):
    """(title, markdown) of every table the README and the walkthrough hold."""
    tables = [("results", results_table(results)), ("departures", departures_table(results))]
    if "paper" in results:
        tables.append(("exercise: paper", results_table(results, ("random", "paper", "improved"))))
    return tables + [(f"exercise: {n}", exercise_table(results, n))
                     for n in CHANGES if results_file_of(n) in results]


def curve(result, key, x_key, grid):
    """Each seed's validation `key` against `x_key`, interpolated on the grid (NaN beyond its
    run): an array (seeds, len(grid))."""
    out = np.full((len(result["seeds"]), len(grid)), np.nan)
    for i, s in enumerate(result["seeds"]):
        if not s["validations"]:
            continue
        x = np.array([u[x_key] for u in s["validations"]], float) / (60.0 if x_key == "wall" else 1.0)
        y = np.array([u[key] for u in s["validations"]], float)           # wall: s -> min
        inside = (grid >= x[0]) & (grid <= x[-1])
        out[i, inside] = np.interp(grid[inside], x, y)
    return out


def draw_curves(ax, results, names, key, x_key, colors):
    """The mean over seeds of one validation quantity, their range shaded."""
    last = max(max((u["steps"] if x_key == "steps" else u["wall"] / 60) for u in s["validations"])
               for n in names for s in results[n]["seeds"] if s["validations"])
    grid = np.linspace(0, last, 300)
    for name in names:
        ys = curve(results[name], key, x_key, grid)
        seen = ~np.all(np.isnan(ys), axis=0)             # steps some seed's run reached
        ys, x = ys[:, seen], grid[seen]
        n = len(results[name]["seeds"])
        ax.plot(x, np.nanmean(ys, 0), color=colors[name], lw=1.2, label=f"{name} ({n} seed{'s' * (n > 1)})")
        ax.fill_between(x, np.nanmin(ys, 0), np.nanmax(ys, 0), color=colors[name], alpha=0.2, lw=0)


def save_report_figures(results, out):
    """learning_curves.png (the presets and layout B) and ablations.png (each departure put
    back, against the improved preset); returns their paths."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    os.makedirs(out, exist_ok=True)
    trained = [n for n in EXPERIMENTS if n in results and EXPERIMENTS[n][0] is not None
               and any(s["validations"] for s in results[n]["seeds"])]
    paths = []
    names = [n for n in RESULT_ROWS if n in trained]
    colors = {n: plt.cm.tab10(i) for i, n in enumerate(names)}
    fig, axes = plt.subplots(2, 2, figsize=(13, 8), squeeze=False)
    for row, (key, label) in enumerate((("survived", "validation: Table III starts survived (of 10)"),
                                        ("paper_return", "validation: eq. (10) return per flight"))):
        for col, (x_key, xlabel) in enumerate((("steps", "environment steps (decisions)"),
                                               ("wall", "wall time (min)"))):
            draw_curves(axes[row, col], results, names, key, x_key, colors)
            axes[row, col].set(title=label, xlabel=xlabel)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(names), title="experiment")
    fig.suptitle("Learning curves: mean over seeds, their range shaded (validation every 25 episodes, "
                 "seeds 50000-50009; a seed's run ends at its stop)")
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    paths.append(evaluate.savefig(fig, out, "learning_curves.png"))
    ablations = [n for n in DEPARTURES if n in trained]
    if "improved" in trained and ablations:
        fig, axes = plt.subplots(2, 4, figsize=(16, 7.5), squeeze=False)
        for ax, name in zip(axes.flat, ablations):
            draw_curves(ax, results, ["improved", name], "survived", "wall",
                        {"improved": "0.5", name: "tab:red"})
            ax.set(title=DEPARTURES[name], xlabel="wall time (min)", ylabel="validation survived (of 10)",
                   ylim=(-0.3, 10.3))
            ax.title.set_fontsize(9)
            ax.legend(fontsize=8, loc="lower right")
        for ax in axes.flat[len(ablations):-1]:
            ax.axis("off")
        draw_wall_dots(axes.flat[-1], results, ["improved", *DEPARTURES])
        fig.suptitle("Each departure put back as the paper had it (colour) against the improved preset "
                     "(grey): mean over seeds, range shaded")
        fig.tight_layout()
        paths.append(evaluate.savefig(fig, out, "ablations.png"))
    plt.close("all")
    return paths


def draw_wall_dots(ax, results, names):
    """Each seed's kept policy on the 50 wall flights, a dot per seed, a row per experiment."""
    names = [n for n in names if results_file_of(n) in results]
    for row, name in enumerate(names):
        counts = [w["survived"] for w in flight_summaries(results, name, "wall")]
        ax.plot(counts, [row] * len(counts), "o", color="0.5" if name == "improved" else "tab:red", alpha=0.7)
    ax.set(yticks=range(len(names)), yticklabels=names, xlim=(-1, 51), ylim=(len(names) - 0.5, -0.5),
           xlabel="wall flights contact-free (of 50)", title="kept policy at the wall, a dot per seed")
    ax.title.set_fontsize(9)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.error = runs.fail
    p.add_argument("name", nargs="?", choices=EXPERIMENTS, help="the experiment to run")
    p.add_argument("--seeds", help="comma list of seeds (default: the experiment's own)")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                   help="runs at a time (default: one per core)")
    p.add_argument("--report", action="store_true",
                   help="print the tables of results/, draw learning_curves.png and ablations.png")
    p.add_argument("--out", default=REPORT_DIR, help=f"where --report draws (default {REPORT_DIR})")
    p.add_argument("--runs-dir", default=RUNS_DIR, help=f"where the runs go (default {RUNS_DIR})")
    p.add_argument("--results-dir", default=RESULTS_DIR, help=f"where the results go (default {RESULTS_DIR})")
    args = p.parse_args(argv)
    if not args.report and args.name is None:
        runs.fail(f"name an experiment ({', '.join(EXPERIMENTS)}) or give --report")
    if args.jobs < 1:
        runs.fail(f"argument --jobs: must be >= 1, got {args.jobs}")
    try:
        args.seed_list = ([int(s) for s in args.seeds.split(",")] if args.seeds
                          else list(EXPERIMENTS[args.name][1]) if args.name else [])
    except ValueError:
        runs.fail(f"argument --seeds: a comma list of integers, got {args.seeds!r}")
    return args


def print_report(args):
    results = read_results(args.results_dir)
    if not results:
        runs.fail(f"--report: no results in {args.results_dir}; run an experiment first")
    paths = save_report_figures(results, args.out)
    for title, table in report_tables(results):
        say(f"{title}:\n\n{table}\n")
    for path in paths:
        say(f"wrote {path}")
    return 0


def run_experiment(args):
    """Train the missing runs, evaluate every run, write results/NAME.json."""
    flags, _, question = EXPERIMENTS[args.name]
    path = os.path.join(args.results_dir, f"{args.name}.json")
    if flags is None:
        runs.write_json(path, {"experiment": args.name, "question": question,
                               "command": f"python experiments.py {args.name}",
                               "controllers": evaluate_baselines()})
        say(f"wrote {path}")
        return 0
    status = run_missing(args.name, args.seed_list, args.jobs, args.runs_dir)
    if status:
        return status
    seeds = []
    for seed in args.seed_list:
        out = run_folder(args.runs_dir, args.name, seed)
        seeds.append(dict(evaluate_run(out), command=" ".join(["python", *new_run(args.name, seed, out)])))
    runs.write_json(path, {"experiment": args.name, "question": question, "flags": flags, "seeds": seeds})
    say(f"wrote {path}")
    return 0


def main(argv=None):
    try:
        args = parse_args(argv)
        return print_report(args) if args.report else run_experiment(args)
    except runs.BadInput as e:
        return runs.report_bad_input("experiments.py", e)


if __name__ == "__main__":
    sys.exit(main())
