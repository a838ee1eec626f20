"""Experiments anyone can rerun: python experiments.py NAME [--seeds 0,1] [--jobs N]

Reading order: EXPERIMENTS (each one a set of train.py flags and its seeds), then
run_missing() (the runs not yet finished, one train.py per core), then evaluate_run() and
the results file NAME.json. Ctrl-C stops every run with its checkpoint; the same command
continues them. Results go to runs/results/ (a scratch folder): the committed results/
change only with --results-dir results. python experiments.py --report writes RESULTS.md
from results/ (report.py).
"""
import os

import kernels

kernels.pin()   # before numpy loads: one BLAS thread, the same float kernels on any x86 machine

import argparse
import json
import subprocess
import sys
import time

import runs

if __name__ == "__main__":
    runs.import_mujoco_or_exit("experiments.py")   # a bad MUJOCO_GL: one line, before any work
import ddpg_numpy as dd
import env as quadenv
import evaluate
import report
import sensors
import silent_bugs
import stress

HERE = os.path.dirname(os.path.abspath(__file__))
IMPROVED = ["--preset", "improved"]
# the improved preset with its earlier stop rule, which the ablations were measured on: the best
# policy of the run, kept until 4 more checks have not beaten it, its confirmation at the bar's
# share of the wall starts (27 of 30)
EARLIER_STOP = IMPROVED + ["--stop-after", "5", "--confirm-wall-share", "0.9"]
# the robust preset as it was before its hold term, which every real-room experiment below but
# "robust" ran on: the flow deck and its velocity, the real room drawn a variation at a time,
# no hold term, 2000 episodes, a quarter of the rotors' range around hover
EARLIER_ROBUST = {"world": "real-room", "obs_extras": "prev_action,range_delta,range_rate,flow,flow_velocity",
                  "hold_weight": "0", "hold_height_weight": "0", "episodes": "2000", "hover_authority": "0.25"}


def earlier_robust(**changes):
    """train.py flags: the robust preset with EARLIER_ROBUST's settings, and these changes to them."""
    flags = ["--preset", "robust"]
    for name, value in dict(EARLIER_ROBUST, **changes).items():
        flags += ["--" + name.replace("_", "-"), value]
    return flags


FLOW = "prev_action,range_delta,range_rate,flow"   # the inputs before the flow deck's velocity, which
                                                    # the real-room ablations were measured on
POSITION = FLOW + ",flow_velocity,flow_position"    # ... and after it the way from the start
# the robust preset at a quarter of the rotors' range around hover, as it was before the whole
# range (robust-authority-0.25), which robust-blind and robust-empty-rooms ran on
AUTHORITY_QUARTER = ["--preset", "robust", "--hover-authority", "0.25"]
# the robust preset's inputs with the gyro's bias among them, which its flow velocity leaves out
GYRO_BIAS = "prev_action,range_delta,range_rate,flow,gyro_bias,flow_velocity,flow_position,flow_climb"
UNBIASED_FLOW = GYRO_BIAS.replace("gyro_bias", "unbiased_flow")    # the same, the estimate not an input
ORACLE = "prev_action,range_delta,range_rate,flow,oracle_hold"    # the true velocity, way and climb instead
CLIMB_SUM = "prev_action,range_delta,range_rate,flow,flow_velocity,flow_position,flow_climb,climb_sum"


def residual_flags(scale, **changes):
    """train.py flags: the robust preset with the unbiased flow velocity, its action a correction of
    up to `scale` on a hand-written PD (train.py --residual), and these settings after them."""
    flags = ["--preset", "robust", "--obs-extras", UNBIASED_FLOW, "--residual", str(scale)]
    for name, value in changes.items():
        flags += ["--" + name.replace("_", "-"), value]
    return flags


# name: (train.py flags, seeds, what it asks). The baselines train nothing. Each ablation is
# the improved preset (with its earlier stop rule) with one thing put back as the paper had it;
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
    "improved": (IMPROVED, (0, 1, 2, 3, 4), "V.C's fixes: the improved preset"),
    "earlier-stop": (EARLIER_STOP, (0, 1, 2, 3, 4),
                     "the improved preset's earlier stop rule: the best policy, kept until 4 more checks "
                     "have not beaten it, confirmed at the bar's 27 of 30 wall starts"),
    "robust": (["--preset", "robust"], (0, 1, 2),
               "the improved preset in the real room, drone and air varying together in half its episodes, "
               "the flow deck, its velocity, way and climb among its inputs, a reward for holding the start, "
               "the rotors' whole range around hover"),
    "robust-gyro-bias": (["--preset", "robust", "--obs-extras", GYRO_BIAS], (0, 1, 2),
                         "does the robust preset hold its start on all at once when its flow velocity "
                         "leaves out the gyro's bias? (obs_extras gyro_bias: sensors.py: body_rate)"),
    "robust-unbiased-flow": (["--preset", "robust", "--obs-extras", UNBIASED_FLOW],
                             (0, 1, 2), "robust-gyro-bias with the bias estimate kept from the policy: only its "
                             "flow velocity leaves the bias out (obs_extras unbiased_flow)"),
    "robust-mostly-together": (["--preset", "robust", "--world", "real-room-mostly-together"], (0, 1, 2),
                               "does the robust preset fly all at once better when 8 in 10 of its episodes, "
                               "not half, put the drone and the air at one point of their ranges?"),
    "robust-oracle": (["--preset", "robust", "--obs-extras", ORACLE], (0, 1, 2),
                      "does the robust preset fly all at once when it is given the true velocity, way and "
                      "climb in place of the flow deck's (obs_extras oracle_hold, no sensor gives it)?"),
    "robust-climb-sum": (["--preset", "robust", "--obs-extras", CLIMB_SUM], (0, 1, 2, 3, 4),
                         "does the robust preset fly all at once, where it sinks, with its climb summed "
                         "over time among its inputs (obs_extras climb_sum, a PID's integral)?"),
    "robust-hold-sums": (["--preset", "robust", "--obs-extras", CLIMB_SUM + ",way_sum"], (0, 1, 2),
                         "robust-climb-sum with the way summed over time too (obs_extras way_sum)"),
    "robust-residual": (residual_flags(0.5), (0, 1, 2),
                        "does the robust preset fly all at once when its action corrects the hand-written "
                        "pd-hold-walls (residual.py: HoldPD) by up to half the rotors' range around hover?"),
    "robust-residual-burn-in": (residual_flags(0.5, actor_delay="100000"), (0,),   # one seed: it kept its start
                                "robust-residual with its critic learning alone for the first 100,000 decisions, "
                                "the actor's correction held at its start near 0 (Silver et al. 2018's burn-in)"),
    "robust-residual-weight": (residual_flags(0.5, residual_weight="0.2"), (0,),   # a probe
                               "robust-residual with -0.2 |a|^2 in its reward: does a correction that costs "
                               "keep the PD's flight where the PD is right?"),
    "robust-residual-0.15": (residual_flags(0.15), (0,),   # a probe
                             "robust-residual with corrections of up to 0.15 of u, not 0.5"),
    "robust-residual-sighted": (residual_flags(0.5, residual_pd="pd-hold-sighted"), (0, 1, 2),
                                "robust-residual correcting pd-hold-sighted, the PD that acts on its flow deck "
                                "only while the deck sees"),
    "robust-residual-sighted-0.15": (residual_flags(0.15, residual_pd="pd-hold-sighted"), (0, 1, 2),
                                     "robust-residual-sighted with corrections of up to 0.15 of u, not 0.5: does a "
                                     "smaller correction keep the PD's all at once?"),
    "robust-residual-sighted-0.15-empty-rooms": (residual_flags(0.15, residual_pd="pd-hold-sighted",
                                                                world="real-room-together-no-pillars"), (0, 1),
                                                 "robust-residual-sighted-0.15 without pillars in training: what "
                                                 "do the pillars in training buy the shipped policy's setup?"),
    "robust-blind": (AUTHORITY_QUARTER + ["--obs-extras", "prev_action,range_delta,range_rate"], (0, 1),
                     "does the robust preset need its flow deck? (no flow, velocity, way or climb; its reward "
                     "still holds the start)"),
    "robust-empty-rooms": (AUTHORITY_QUARTER + ["--world", "real-room-together-no-pillars"], (0, 1, 2, 3),
                           "does the robust preset need pillars in training?"),
    "robust-empty-rooms-full-range": (["--preset", "robust", "--world", "real-room-together-no-pillars"], (0, 1),
                                      "the robust preset without pillars in training: do its two gains on all at "
                                      "once, the rotors' whole range and rooms without pillars, add up?"),
    "robust-authority-0.25": (AUTHORITY_QUARTER, (0, 1, 2),
                              "the robust preset with a quarter of the rotors' range around hover (rotor = 0.34 + "
                              "0.25 u), as it trained before: all at once, the heavy drone hovers a third of the "
                              "way up that range and often holds a rotor at the top"),
    "robust-before-hold": (earlier_robust(), (0, 1, 2),
                           "the robust preset before its hold term: the flow deck and its velocity among its "
                           "inputs, the real room a variation at a time, 2000 episodes"),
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
    # the real room: what the flow deck, its velocity, pillars in training (the robust preset has
    # them all) and Table I's minibatch buy in its 15 minutes
    "robust-no-flow": (earlier_robust(obs_extras="prev_action,range_delta,range_rate"), (0, 1),
                       "does the robust preset need its flow deck?"),
    "robust-no-flow-velocity": (earlier_robust(obs_extras=FLOW), (0, 1, 2),
                                "does the robust preset need the velocity its flow deck gives? (the "
                                "robust preset as the ablations below ran)"),
    "robust-no-pillars": (earlier_robust(obs_extras=FLOW, world="real-room-no-pillars"), (0, 1),
                          "does the robust preset need pillars in training?"),
    "robust-batch-128": (earlier_robust(obs_extras=FLOW, batch_size="128", episodes="10000"), (0, 1),
                         "does Table I's minibatch of 128 buy the real room more in its 15 minutes?"),
    "robust-batch-128-more-pillars": (earlier_robust(obs_extras=FLOW, batch_size="128", episodes="10000",
                                                     world="real-room-more-pillars"), (0, 1),
                                      "with the minibatch of 128, do 4 to 12 pillars in training buy pillar flying?"),
    "robust-uncapped": (earlier_robust(obs_extras=FLOW, episodes="10000"), (0, 1),
                        "does the robust preset stop at its 2000 episodes still learning? its 15 minutes bind"),
    "robust-velocity-0.3": (earlier_robust(obs_extras=FLOW, velocity_weight="0.3"), (0, 1),
                            "does a penalty on the speed squared three times the improved reward's teach the robust preset to hold still?"),
    "robust-world-starts-30": (earlier_robust(eval_world_starts="30"), (0, 1, 2),
                               "does a policy kept on 30 starts in the varied world, not 10, pass more "
                               "of the real room?"),
    "robust-action-weight-0": (earlier_robust(action_weight="0"), (0, 1, 2),
                               "does the penalty on |u|^2, which pulls every drone to the nominal hover "
                               "command, keep a light drone from trimming its thrust down?"),
    "robust-fast-ramp": (earlier_robust(world_ramp="500"), (0, 1, 2),
                         "does a world that widens over 500 episodes, not 1000, buy the policy more of "
                         "its 15 minutes at the full ranges?"),
    "robust-hold": (earlier_robust(obs_extras=POSITION, hold_weight="0.1", episodes="1500"), (0, 1, 2, 3, 4),
                    "does the way the flow deck says the drone has come (flow_position), with a reward "
                    "for holding its start, keep it off walls and pillars in wind? (1500 episodes: what "
                    "the robust runs reached in their 15 minutes)"),
    "robust-hold-0.3": (earlier_robust(obs_extras=POSITION, hold_weight="0.3", episodes="1500"), (0, 1, 2),
                        "robust-hold with its hold term three times as heavy: does the drone then stay "
                        "where it was put?"),
    "robust-hold-height": (earlier_robust(obs_extras=POSITION, hold_weight="0.1", hold_height_weight="0.1",
                                          episodes="1500"), (0, 1, 2),
                           "robust-hold with its height held too: does a drone that may not dive from its "
                           "start stay off the floor when it is heavy and late?"),
    "robust-hold-climb": (earlier_robust(obs_extras=POSITION + ",flow_climb", hold_weight="0.1",
                                         hold_height_weight="0.1", episodes="1500"), (0, 1, 2),
                          "robust-hold-height with the height it holds in sight: the flow deck's climb since "
                          "the start (flow_climb). Does a drone that sees how far it sank find its trim?"),
    "robust-slow-ramp": (earlier_robust(obs_extras=FLOW, episodes="10000", world_ramp="2000"), (0, 1),
                         "does a world that widens over 2000 episodes, not 1000, keep the precise policy?"),
}
# silent bugs (silent_bugs.py): the improved preset, one bug each, at most 1000 episodes, with
# a minibatch of 256 (what a bug does to the curves is the lesson, not B)
for _bug in silent_bugs.BUGS:
    EXPERIMENTS[f"bug-{_bug}"] = (EARLIER_STOP + ["--batch-size", "256", "--episodes", "1000"], (0, 1, 2),
                                  f"which curves does {_bug} give?")
PROGRAMS = {f"bug-{b}": ["silent_bugs.py", b] for b in silent_bugs.BUGS}
# flights of an evaluation, where not evaluate.EPISODES: the improved preset's on the full bar
EVALUATION = {"smoke": {"test": 2, "wall": 2}, "improved": {"test": 50, "wall": 50}}
STRESSED = tuple(report.REAL_ROOM)   # their kept policies fly stress.py's worlds too (the real-room tables)
RUNS_DIR = os.path.join("runs", "experiments")   # one folder a run: runs/experiments/NAME/seedN
RESULTS_DIR = os.path.join("runs", "results")    # one small JSON an experiment, of your runs
COMMITTED = "results"                            # the results the docs are made of
RESULTS_PAGE = os.path.join(HERE, "RESULTS.md")  # --report's page of the committed results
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
    """What an experiment runs: train.py, or silent_bugs.py BUG (which runs train.py)."""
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


def evaluate_run(out, episodes=evaluate.EPISODES, stressed=False):
    """The numbers of one finished run: its command, clock and steps, validation curve, and
    its best and last checkpoints on the test and wall starts of evaluate.py ({scenario: n});
    stressed: the best also flies every world of stress.py."""
    log = runs.read_log_rows(out)
    cfg = json.load(open(os.path.join(out, "config.json")))
    result = {"seed": cfg["seed"], "episodes": int(log[-1]["episode"]), "steps": int(log[-1]["steps"]),
              "wall_minutes": float(log[-1]["wall_seconds"]) / 60,
              "validations": [{k: v.get(k) for k in ("episode", "steps", "wall", "score", "survived", "n",
                                                     "paper_return", "world_survived", "passes", "confirmed")}
                              for v in runs.read_validations(out)]}
    for which, file in (("best", "best.npz"), ("last", "checkpoint.npz")):
        path = os.path.join(out, file)
        if not os.path.isfile(path):
            continue
        agent = dd.DDPG.load(path)
        env = sensors.make_env(**agent.env_kwargs)           # its MDP, in the paper's room
        controllers = {"agent": (lambda seed: evaluate.agent_controller(agent), env)}
        result[which] = {sc: evaluate.evaluate(controllers, sc, episodes[sc])[0]["agent"]
                         for sc in ("test", "wall")}
        if stressed and which == "best":
            cells = stress.stress_test({"agent": (controllers["agent"][0], agent.env_kwargs)},
                                       stress.STRESS_FLIGHTS, quadenv.MAX_STEPS)
            result[which]["stress"] = {condition: row["agent"] for condition, row in cells.items()}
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
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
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
    if args.jobs < 1:
        runs.fail(f"argument --jobs: must be >= 1, got {args.jobs}")
    try:
        args.seed_list = ([int(s) for s in args.seeds.split(",")] if args.seeds
                          else list(EXPERIMENTS[args.name][1]) if args.name else [])
    except ValueError:
        runs.fail(f"argument --seeds: a comma list of integers, got {args.seeds!r}")
    return args


def print_report(args):
    """The results page and its figures from the results files alone (report.py): RESULTS.md
    for the committed results/, else RESULTS.md inside --results-dir."""
    if not report.read_results(args.results_dir):
        runs.fail(f"--report: no results in {args.results_dir}; run an experiment first")
    committed = os.path.abspath(args.results_dir) == os.path.abspath(os.path.join(HERE, COMMITTED))
    page = RESULTS_PAGE if committed else os.path.join(args.results_dir, "RESULTS.md")
    docs = [os.path.join(HERE, "README.md"), os.path.join(HERE, "WALKTHROUGH.md")] if committed else []
    for path in report.write_report(args.results_dir, page, docs):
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
        return runs.report_bad_input("experiments.py", e)


if __name__ == "__main__":
    sys.exit(main())
