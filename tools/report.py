"""The numbers of the docs, from results/ alone: python -m tools.experiments --report

results/ holds one small JSON per experiment (python -m tools.experiments NAME), the stress
table (python -m real_room.stress --json results/stress.json), the C export's measurements
(python -m tools.export --measure results/export.json) and the timings (python -m tools.bench
--json results/bench.json). RESULTS.md, README.md and WALKTHROUGH.md are Markdown of their own
words; under each <!-- report: NAME --> marker stands a block (a table, or a line of numbers)
that this file computes. A test holds every block equal to what it computes here, so no number
in a block is typed by hand. A results file that is damaged or of the wrong shape is named in one
line, and then nothing is written.
"""
import glob
import io
import json
import math
import os
import sys

import numpy as np

import evaluate
import runs
import figures
import train
from real_room import commanded_eval, filter_search, stress

BASELINES = ("random", "pd")       # evaluate.py's controllers that need no training
RESULT_ROWS = ("paper", "improved", "robust")     # the results table, after the baselines
SHIPPED_SEED = {"improved": 0, "robust": 0}   # pretrained/NAME.npz is this seed's kept policy
DEPARTURE_REFERENCE = "earlier-stop"   # the ablations' runs without their change: the same flags
DEPARTURES = {   # experiment: what it puts back as the paper had it (README, "Departures")
    "paper-reward": "the reward of eq. (10), collision -5000",
    "100hz": "a decision every 0.01 s",
    "clipped-output": "rotor commands in [0, 1], clipped output, noise N(0.5, 0.3)",
    "paper-lr": "learning rates 0.001 (actor), 0.002 (critic)",
    "no-memory": "the paper's 29 inputs, no memory",
    "no-curriculum": "Table II starts from the first episode",
    "buffer-50k": "a 50,000 replay buffer",
    "last": "the last policy instead of the best: earlier-stop's runs, no run of its own",
}
CHANGES = {DEPARTURE_REFERENCE: "nothing: the improved preset with the earlier stop rule (the class run)", **DEPARTURES,
           "batch-256": "a minibatch of 256, not 128", "layout-b": "layout B (Fig. 3b): 10 rangefinders, not 14"}
REAL_ROOM = {   # experiment: what it trained with (the real-room table)
    "improved": "the improved preset: the paper's room, no flow deck",
    "robust-no-hold": "the robust preset without the hold: the agent flies alone",
    "robust-cap-0.5": "the robust preset, corrections of up to 0.5 of u, not 0.15",
    "robust": "the robust preset: a correction of up to 0.15 of u on the flow deck's hold",
}
BUGS = ("tau-reversed", "state-not-advanced", "no-done-mask", "actor-first", "no-target-networks")
BUG_LETTERS = dict(zip(BUGS, "ABCDE"))   # the walkthrough's names for the bugs' curves: a fixed shuffle
BUG_REFERENCE = "batch-256"   # the bugs' runs without a bug: the same flags (tools/experiments.py)
OPEN_QUESTIONS = {   # experiment (the paper's question it answers): our DDPG's run it is read beside
    "paper-velocity": "paper", "paper-10m": "paper",   # V.C's velocity penalties; VI's 10^7 decisions
    "ppo-paper": "paper", "ppo-improved": "improved",  # VI: PPO on the same MDP, our DDPG's budget
}
LAST_KEPT = ("paper", "paper-velocity", "paper-10m", "last")   # the paper's way: its last policy
NOTES = {DEPARTURE_REFERENCE: " (the class run)"}   # what a results row's name is, beside it
IN_CLASS_MINUTES = 5    # an exercise whose runs take at most this long on one core is run in class
WALKTHROUGH_EXERCISES = [   # (number, question, its experiments) of WALKTHROUGH.md, in its order, part 3 on
    (1, "Which bug gives these curves?", [f"bug-{b}" for b in BUGS]),
    (2, "Does the paper's agent really fail?", ["paper"]),
    (3, "What happens if yaw is left out of the reward?", ["paper-reward"]),
    (4, "Why 50 Hz decisions?", ["100hz"]),
    (5, "Why a tanh output around hover?", ["clipped-output"]),
    (6, "Are the paper's learning rates too large?", ["paper-lr"]),
    (7, "Does the drone need a memory?", ["no-memory"]),
    (8, "Why a curriculum?", ["no-curriculum"]),
    (9, "Are Table I's buffer and minibatch too small?", ["buffer-50k", "batch-256"]),
    (10, "Keep the last policy or the best?", ["earlier-stop"]),
    (11, "Is layout B worse?", ["layout-b"]),
    (12, "What does the real room cost on a calm day?", ["robust"]),
    (13, "Do velocity penalties alone stop the spin?", ["paper-velocity"]),
    (14, "Does the failure survive ten million decisions?", ["paper-10m"]),
    (15, "Would PPO do better?", ["ppo-paper", "ppo-improved"]),
    (16, "Why does it stop there?", ["commanded"]),
]


# ---- reading: every file checked for the fields the tables read, named in one line if not
SUMMARY = ("episodes", "survived", "mean_time_s", "mean_paper_return", "mean_abs_roll_deg",
           "mean_abs_pitch_deg", "mean_abs_yaw_rate_dps", "mean_speed")
FLIGHTS = {"test": SUMMARY, "wall": SUMMARY}
SEED = {"seed": (), "steps": (), "wall_minutes": (), "validations": (), "best": FLIGHTS, "last": FLIGHTS}
SHAPES = {"baselines": {"controllers": {name: FLIGHTS for name in BASELINES}},
          "stress": ("nominal", "all of the above", *stress.REAL_ROOM_BAR),
          "bench": ("rows", "load_average", "test_suite_s", "loop_us", "loop_floor_us", "learn_us_improved",
                    "floor_us_improved", "env_step_us_improved"),
          "commanded-flights": ("hover", "wall at 1 m/s", "sticks, 4 pillars"),
          "filter-search": ("command", "grid", "seeds", "points", "best"),
          "export": ("policies", "cortex_m4f_assumptions")}


def missing_key(data, shape, where=""):
    """The first key that shape names and data lacks ("seeds[2].best.test.survived"), or None."""
    if not isinstance(data, dict):
        return where or "the file's top level"
    for key, inner in (shape.items() if isinstance(shape, dict) else ((k, ()) for k in shape)):
        if key not in data:
            return f"{where}.{key}".lstrip(".")
        if inner:
            problem = missing_key(data[key], inner, f"{where}.{key}")
            if problem:
                return problem
    return None


def shape_problem(name, data):
    """What is wrong with the shape of results/NAME.json, or None."""
    if name in SHAPES:
        key = missing_key(data, SHAPES[name])
        return key and f"no {key}"
    if not isinstance(data, dict) or not isinstance(data.get("seeds"), list) or not data["seeds"]:
        return "no list of seeds"
    for i, seed in enumerate(data["seeds"]):
        key = missing_key(seed, SEED)
        if key:
            return f"no {key} in seeds[{i}]"
    return None


def read_results(results_dir):
    """{name: its results file} for every JSON file in results_dir; runs.BadInput naming a file
    that is not JSON or lacks what the tables read."""
    results = {}
    for path in sorted(glob.glob(os.path.join(results_dir, "*.json"))):
        name = os.path.basename(path)[:-5]
        try:
            with open(path) as f:
                results[name] = json.load(f)
        except (OSError, ValueError) as e:
            runs.fail(f"{path}: not a results file ({type(e).__name__}: {e})")
        problem = shape_problem(name, results[name])
        if problem:
            runs.fail(f"{path}: {problem}; make it again with {command_of(results, name)}")
    return results


def need(results, *names):
    """The results files of names; runs.BadInput naming the first that is missing."""
    for name in names:
        if name not in results:
            runs.fail(f"results/{name}.json: missing; make it with {command_of(results, name)}")
    return [results[n] for n in names]


def command_of(results, name):
    """The command that makes results/NAME.json: the one the file names, else its experiment's."""
    return results.get(name, {}).get("command", f"python -m tools.experiments {name} --results-dir results")


# ---- the cells of the tables
# the starts every row flies (evaluate.py): "10 of 10" counts the first 10 of them, "50 of 50" the first 50
TEST_HEADER = f"Table III survived (seeds {evaluate.TEST_SEEDS} on)"
WALL_HEADER = f"wall contact-free (seeds {evaluate.WALL_SEEDS} on)"


def results_file_of(name):
    """The results file a row reads: the baselines' one file, and the earlier-stop runs' last policies."""
    return "baselines" if name in BASELINES else DEPARTURE_REFERENCE if name == "last" else name


def flight_summaries(results, name, scenario):
    """[summary of evaluate.py's flights] of each seed's kept policy (or of the one baseline)."""
    result = need(results, results_file_of(name))[0]
    if "controllers" in result:
        return [result["controllers"][name][scenario]]
    return [s["last" if name in LAST_KEPT else "best"][scenario] for s in result["seeds"]]


def spread(values, fmt="{:.1f}"):
    """A mean with the seeds' range, '2.6 (1.7 to 3.8)'; one value when they all agree."""
    low, high = fmt.format(min(values)), fmt.format(max(values))
    return low if low == high else f"{fmt.format(np.mean(values))} ({low} to {high})"


def seeds_span(n, first=evaluate.TEST_SEEDS):
    """The seeds of n starts of evaluate.py: 'seeds 1000-1009'."""
    return f"seeds {first}-{first + n - 1}"


def counts(summaries):
    """Survivors of each seed: '10, 10, 9 of 10'."""
    return f"{', '.join(str(s['survived']) for s in summaries)} of {summaries[0]['episodes']}"


def passes_bar(test, wall):
    """The bar (evaluate.passes_bar) on the test starts and the wall flights."""
    return evaluate.passes_bar(test, wall)


def row_cells(results, name):
    """The cells of one row: Table III (survived, tilt, yaw rate, eq. (10) return, speed), the
    wall scenario, the runs' minutes and decisions, and how many seeds pass the bar."""
    result = need(results, results_file_of(name))[0]
    test, wall = flight_summaries(results, name, "test"), flight_summaries(results, name, "wall")
    trained = "seeds" in result
    per_seed = lambda f, fmt: spread([f(s) for s in result["seeds"]], fmt) if trained else "-"
    return {"seeds": str(len(result["seeds"])) if trained else "-", "survived": counts(test),
            "tilt": spread([t["mean_abs_roll_deg"] + t["mean_abs_pitch_deg"] for t in test]),
            "yaw": spread([t["mean_abs_yaw_rate_dps"] for t in test], "{:.0f}"),
            "return": spread([t["mean_paper_return"] for t in test], "{:,.0f}"),
            "speed": spread([t["mean_speed"] for t in test], "{:.2f}"), "wall": counts(wall),
            "minutes": per_seed(lambda s: s["wall_minutes"], "{:.1f}"),
            "decisions": per_seed(lambda s: s["steps"] / 1000, "{:.0f}"),
            "bar": f"{sum(passes_bar(t, w) for t, w in zip(test, wall))} of {len(test)}"}


def markdown(header, rows):
    return "\n".join(["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |"]
                     + ["| " + " | ".join(r) + " |" for r in rows])


# ---- the tables
def results_table(results, names=(*BASELINES, *RESULT_ROWS)):
    """Controllers on the 10 Table III and 50 wall starts, each trained row a mean over seeds."""
    rows = []
    for name in names:
        c = row_cells(results, name)
        label = f"{name}: {figures.CONTROLLER_TEXT[name]}" if name in BASELINES else \
            f"`{name}`{NOTES.get(name, ' (last policy, as the paper)' if name in LAST_KEPT else '')}"
        rows.append([label, c["seeds"], c["survived"], c["tilt"], c["yaw"], c["return"], c["speed"],
                     c["wall"], c["minutes"]])
    return markdown(["controller", "seeds", TEST_HEADER, "tilt (deg)", "yaw rate (deg/s)",
                     "eq. (10) return", "speed (m/s)", WALL_HEADER, "run (min)"], rows)


def departures_table(results, names=(DEPARTURE_REFERENCE, *DEPARTURES, "batch-256", "layout-b")):
    """The improved preset with its earlier stop rule, then each setting put back as the paper had it."""
    rows = []
    for name in names:
        c = row_cells(results, name)
        experiment = f"`{DEPARTURE_REFERENCE}`, last" if name == "last" else f"`{name}`"
        rows.append([CHANGES[name], experiment, c["seeds"], c["survived"], c["tilt"], c["yaw"], c["wall"],
                     c["minutes"], c["decisions"], c["bar"]])
    return markdown(["change from the improved preset", "experiment", "seeds", TEST_HEADER,
                     "tilt (deg)", "yaw rate (deg/s)", WALL_HEADER, "run (min)",
                     "run (thousand decisions)", "passes the bar"], rows)


def kept_found_minutes(seed):
    """When a seed's kept policy was found: the first validation of the best score, minutes."""
    return runs.best(seed["validations"])["wall"] / 60


def time_to_policy_table(result):
    """Per seed: when the kept policy was found, when the run ended, and its flights."""
    rows = []
    for s in result["seeds"]:
        t, w = s["best"]["test"], s["best"]["wall"]
        rows.append([str(s["seed"]), f"{kept_found_minutes(s):.2f}", f"{s['wall_minutes']:.2f}",
                     f"{t['survived']} of {t['episodes']}", f"{t['mean_abs_roll_deg']:.1f} / "
                     f"{t['mean_abs_pitch_deg']:.1f}", f"{t['mean_abs_yaw_rate_dps']:.0f}",
                     f"{w['survived']} of {w['episodes']}", "yes" if passes_bar(t, w) else "no"])
    found, ended = [kept_found_minutes(s) for s in result["seeds"]], [s["wall_minutes"] for s in result["seeds"]]
    median = lambda x: f"{np.median(x):.2f} ({min(x):.2f} to {max(x):.2f})"
    passing = sum(passes_bar(s["best"]["test"], s["best"]["wall"]) for s in result["seeds"])
    rows.append(["**median (range)**", median(found), median(ended), "", "", "", "", f"**{passing} of {len(found)}**"])
    return markdown(["seed", "kept policy found (min)", "run ended (min)", TEST_HEADER,
                     "roll / pitch (deg)", "yaw rate (deg/s)", WALL_HEADER, "passes the bar"], rows)


def passes_real_room_bar(best):
    """The nominal bar on Table III and every row of stress.REAL_ROOM_BAR."""
    return evaluate.passes_bar(best["test"]) and all(best["stress"][c]["survived"] >= need for c, need in stress.REAL_ROOM_BAR.items())


def real_room_bar_table(result):
    """The real-room bar row by row for each seed's kept policy of one experiment."""
    seeds = result["seeds"]
    cell = lambda s, c: f"{s['best']['stress'][c]['survived']}/{s['best']['stress'][c]['flights']}"
    nominal = lambda t: (f"{t['survived']}/{t['episodes']}, {t['mean_abs_roll_deg']:.1f} / "
                         f"{t['mean_abs_pitch_deg']:.1f} deg, {t['mean_abs_yaw_rate_dps']:.0f} deg/s")
    nominal_row = f"nominal: {seeds[0]['best']['test']['episodes']} Table III starts (seeds {evaluate.TEST_SEEDS} on)"
    rows = [[nominal_row, f"all, under {evaluate.BAR['roll_deg']:g} / {evaluate.BAR['pitch_deg']:g} deg, "
             f"{evaluate.BAR['yaw_rate_dps']:g} deg/s", *[nominal(s["best"]["test"]) for s in seeds]]]
    full = lambda c: all(s["best"]["stress"][c]["survived"] == s["best"]["stress"][c]["flights"] for s in seeds)
    rows += [[c, f"{n}/{stress.STRESS_FLIGHTS}", *[cell(s, c) for s in seeds]]
             for c, n in stress.REAL_ROOM_BAR.items() if not full(c)]
    every = [c for c in stress.REAL_ROOM_BAR if full(c)]          # one row for those every seed flew clean
    if every:
        needs = sorted({stress.REAL_ROOM_BAR[c] for c in every})
        rows.append([", ".join(every), " or ".join(f"{n}/{stress.STRESS_FLIGHTS}" for n in needs),
                     *[f"{stress.STRESS_FLIGHTS}/{stress.STRESS_FLIGHTS} each"] * len(seeds)])
    rows += [["drift on the nominal row's starts: mean speed, time within 1 m of the start", "-",
              *[f"{s['best']['test']['mean_speed']:.2f} m/s, {s['best']['test']['near_start_share']:.0%}"
                for s in seeds]],
             ["trained (min)", "-", *[f"{s['wall_minutes']:.1f}" for s in seeds]],
             ["**passes the bar**", "", *["**yes**" if passes_real_room_bar(s["best"]) else "no" for s in seeds]]]
    world_starts = seeds_span(stress.STRESS_FLIGHTS, stress.STRESS_SEEDS)
    needed = f"needed (a world's row: of {stress.STRESS_FLIGHTS} starts, {world_starts})"
    return markdown(["row", needed, *[f"seed {s['seed']}" for s in seeds]], rows)


REAL_ROOM_COLUMNS = ("gusts 4 m/s RMS", "all of the above", "pillars 8", "room 6 x 6 m")


def real_room_table(results, names=tuple(REAL_ROOM)):
    """Each experiment of REAL_ROOM in the stress worlds, a count per seed, and its calm drift."""
    rows = []
    for name, what in ((n, REAL_ROOM[n]) for n in names):
        seeds = need(results, name)[0]["seeds"]
        per_seed = lambda f: ", ".join(str(f(s["best"])) for s in seeds)
        tests = [s["best"]["test"] for s in seeds]
        rows.append([what, f"`{name}`", f"{sum(passes_real_room_bar(s['best']) for s in seeds)} of {len(seeds)}",
                     per_seed(lambda b: min(b["stress"][c]["survived"] for c in stress.SINGLE)),
                     *[per_seed(lambda b, c=c: b["stress"][c]["survived"]) for c in REAL_ROOM_COLUMNS],
                     spread([t["mean_abs_roll_deg"] + t["mean_abs_pitch_deg"] for t in tests])
                     + f" on {tests[0]['episodes']}", spread([100 * t["near_start_share"] for t in tests], "{:.0f}")])
    return markdown(["trained with", "experiment", "passes the real-room bar", "worst single variation",
                     *REAL_ROOM_COLUMNS, f"calm tilt (deg), on Table III starts of seeds {evaluate.TEST_SEEDS} on",
                     "calm time within 1 m (%)"], rows)


def stress_rows(cells):
    """The stress test's cells within the robust preset's training ranges: the heatmap's rows."""
    return {condition: row for condition, row in cells.items() if not condition.startswith("beyond")}


def export_table(export):
    """The C export of each shipped policy (tools/export.py --measure): sizes, cost, flights."""
    rows = []
    for name, p in export["policies"].items():
        us, flown, mcu = p["us_per_decision"], p["table_iii_flights"], p["cortex_m4f"]
        rows.append([f"`{name}`", "-".join(map(str, p["actor"])), f"{p['parameters']:,}",
                     f"{p['float_bytes']:,} / {p['int8_bytes']:,}", f"{p['multiply_adds']:,}",
                     f"{us['c_float']:.1f}, {us['c_int8']:.1f}, {us['numpy_act']:.1f}",
                     ", ".join(str(flown[k]["survived"]) for k in ("numpy_act", "c_float", "c_int8"))
                     + f" of {flown['c_float']['of']}", f"{mcu['ms_per_decision']:.2f} ({mcu['share_of_period']:.1%})"])
    return markdown(["policy", "actor", "parameters", "weights float / int8 (bytes)", "multiply-adds per decision",
                     "C float, C int8, numpy act() (us per decision)", f"{TEST_HEADER}: numpy, C float, C int8",
                     "Cortex-M4F, estimated (ms of the 20 ms period)"], rows)


def machine_time(results):
    """The minutes of training in results/, each run on its own wall clock, in one line."""
    trained = [r for r in results.values() if "experiment" in r and "seeds" in r]   # the experiments
    minutes = sum(s["wall_minutes"] for r in trained for s in r["seeds"])
    return (f"The training in `results/`: {sum(len(r['seeds']) for r in trained)} runs of {len(trained)} "
            f"experiments, {minutes / 60:.1f} hours of one core in all, each run on its own wall clock.")


def bugs_table(results):
    """The silent bugs' rows, the walkthrough's answer key (its letter of each bug's curves) beside them."""
    rows = []
    for bug in BUGS:
        c = row_cells(results, f"bug-{bug}")
        rows.append([f"`{bug}`", c["seeds"], c["survived"], c["tilt"], c["yaw"], c["wall"], c["minutes"], c["bar"],
                     BUG_LETTERS[bug]])
    return markdown(["bug", "seeds", TEST_HEADER, "tilt (deg)", "yaw rate (deg/s)", WALL_HEADER,
                     "run (min)", "passes the bar", "curves"], rows)


def exercise_plan(results):
    """How long each exercise of the walkthrough takes: its experiments' runs on one core."""
    rows = []
    for number, title, names in WALKTHROUGH_EXERCISES:
        minutes = sum(rerun_minutes(results, n) for n in names)
        commands = ", ".join(f"`{command_of(results, n).removesuffix(' --results-dir results')}`" for n in names)
        rows.append([str(number), title, commands, str(sum(len(r["seeds"]) for r in need(results, *names))),
                     f"{minutes:.0f}", "yes" if minutes <= IN_CLASS_MINUTES else "no"])
    return markdown(["exercise", "question", "command", "runs", "minutes on one core",
                     f"runs in class (at most {IN_CLASS_MINUTES} min)"], rows)


def open_questions_table(results):
    """Each open question's experiment after the run of our DDPG it is read beside."""
    names = []
    for name, beside in OPEN_QUESTIONS.items():
        names += [beside] * (beside not in names) + [name]
    return results_table(results, names)


# ---- the lines of numbers in the docs' prose
def headline(results):
    paper, improved = flight_summaries(results, "paper", "test"), flight_summaries(results, "improved", "test")
    return (f"With the paper's settings the agent survives {counts(paper)} Table III test flights "
            f"({seeds_span(paper[0]['episodes'])}) and spins at {paper[0]['mean_abs_yaw_rate_dps']:.0f} deg/s; "
            f"the improved preset's kept policies survive {counts(improved)} ({seeds_span(improved[0]['episodes'])}, "
            f"{len(improved)} seeds), with a mean tilt of "
            f"{spread([t['mean_abs_roll_deg'] + t['mean_abs_pitch_deg'] for t in improved])} deg.")


def the_bar(results):
    """The bar and the starts, in words from evaluate.py's numbers: README's and the walkthrough's one definition."""
    bar, walls, tests = evaluate.BAR, evaluate.EPISODES["wall"], evaluate.EPISODES["test"]
    improved = flight_summaries(results, "improved", "test")[0]["episodes"]
    return (f"**The bar** (`evaluate.py: passes_bar`), the one every table judges by (a run's validation asks its "
            "Table III part, its confirmation all of it, each on starts of its own): a policy passes when it "
            f"survives every Table III start it flies (20 s, no contact), the mean |roll| and the mean |pitch| "
            f"of those flights are each under {bar['roll_deg']:g} deg and their mean |yaw rate| under "
            f"{bar['yaw_rate_dps']:g} deg/s, and at least {evaluate.WALL_SHARE:.0%} of its {walls} wall flights "
            f"({math.ceil(evaluate.WALL_SHARE * walls)} of {walls}) end without a contact. **The starts**: Table III "
            f"start i has seed {evaluate.TEST_SEEDS} + i; a row flies the first {tests} ({seeds_span(tests)}), but the "
            f"rows of the `improved` experiment fly the first {improved} ({seeds_span(improved)}). Wall start i has "
            "seed "
            f"{evaluate.WALL_SEEDS} + i, {evaluate.WALL_DISTANCE:g} m from a wall and flying at it at "
            f"{evaluate.WALL_SPEED:g} m/s; every row flies {walls} ({seeds_span(walls, evaluate.WALL_SEEDS)}).")


def class_run(results):
    """The run the class trains, and the answers' reference: the earlier-stop experiment's flags, its time."""
    result = need(results, DEPARTURE_REFERENCE)[0]
    minutes = [s["wall_minutes"] for s in result["seeds"]]
    first = min(result["seeds"], key=lambda s: s["seed"])
    return (f"`python train.py {' '.join(result['flags'])}`: the {len(minutes)} seeds of `{DEPARTURE_REFERENCE}` took "
            f"{min(minutes):.1f} to {max(minutes):.1f} min (seed {first['seed']}: {first['wall_minutes']:.1f}) on one "
            "core, a run on the other.")


def command_times(results):
    paper, improved, bench = results["paper"]["seeds"][0], need(results, "improved", "bench")[0], results["bench"]
    minutes = [s["wall_minutes"] for s in improved["seeds"]]
    return (f"Measured on one core of a 2-core machine with a run training on the other: the paper's "
            f"2000 episodes took {paper['wall_minutes']:.1f} min ({paper['steps']:,} decisions), and "
            f"`python train.py --reward improved` stopped by itself after {min(minutes):.1f} to "
            f"{max(minutes):.1f} min ({len(minutes)} seeds); the tests took {bench['test_suite_s']:.0f} s (the "
            f"machine's load average {bench['load_average']:.1f} as the benchmark began). A slower or busier machine takes up to about half again.")


def paper_failure(results):
    seed, rand = need(results, "paper")[0]["seeds"][0], need(results, "baselines")[0]["controllers"]["random"]["test"]
    agent = seed["last"]["test"]
    return (f"{seed['episodes']} episodes, {seed['steps']:,} decisions, {seed['wall_minutes']:.1f} min; the last "
            f"policy survives {agent['survived']} of {agent['episodes']} Table III starts, flying "
            f"{agent['mean_time_s']:.2f} s on average (random commands: {rand['survived']} of {rand['episodes']}, "
            f"{rand['mean_time_s']:.2f} s), and yaws at {agent['mean_abs_yaw_rate_dps']:.0f} deg/s on average.")


def real_room_in_short(results):
    """The hold alone against the shipped robust policy, on the stress test's same starts."""
    cells, robust = need(results, "stress", "robust")
    said = []
    for name, who in (("hold", "The hold alone"), ("robust", "With the learned correction (`pretrained/robust.npz`)")):
        c = lambda condition: f"{cells[condition][name]['survived']}/{cells[condition][name]['flights']}"
        worst = min(cells[condition][name]["survived"] for condition in stress.SINGLE)
        said.append(f"{who}: all of the above {c('all of the above')}, pillars 8 {c('pillars 8')}, each single "
                    f"variation at least {worst}/{cells['nominal'][name]['flights']}; in the calm world a tilt of "
                    f"{cells['nominal'][name]['tilt_deg']:.1f} deg, {cells['nominal'][name]['near_start']:.0%} of the "
                    f"time within 1 m of the start.")
    minutes, n = [s["wall_minutes"] for s in robust["seeds"]], cells["nominal"]["hold"]["flights"]
    return (f"The stress test flies {n} Table III starts in each world ({seeds_span(n, stress.STRESS_SEEDS)}). "
            + " ".join(said) + f" Each of its {len(minutes)} seeds trained {min(minutes):.1f} to "
            f"{max(minutes):.1f} min on one core, another run on the other.")


def ddpg_median_minutes(results, preset):
    """The median wall time of our DDPG's runs of a preset: the budget class_kit/ppo.py gives PPO."""
    return float(np.median([s["wall_minutes"] for s in need(results, preset)[0]["seeds"]]))


def rerun_minutes(results, name):
    """Minutes on one core that rerunning an experiment takes: its runs' own, or for PPO its seeds
    at today's budget."""
    result = need(results, name)[0]
    if name.startswith("ppo-"):
        return len(result["seeds"]) * ddpg_median_minutes(results, name[len("ppo-"):])
    return sum(s["wall_minutes"] for s in result["seeds"])


def commanded_table(results):
    """The commanded test (python -m real_room.commanded_eval): a row per flight, a column per controller
    (the policy's: the shipped seed's), then the contact-free flights of every seed's policy, their median first."""
    cells, seeds = need(results, "commanded-flights")[0], need(results, "commanded")[0]["seeds"]
    names = list(cells["hover"])
    each = lambda row: [s["best"]["commanded"][row]["contact_free"] for s in seeds]
    return markdown(["row", *names, f"policy, {len(seeds)} seeds: median (each)"],
                    [[row, *[commanded_eval.cell_text(cells[row][n], row) for n in names],
                      f"{np.median(each(row)):g}/{cells[row]['filter']['flights']} ({', '.join(map(str, each(row)))})"]
                     for row in cells])


def learning_verdict(results):
    """Where the commanded policy (the median of its seeds) flies more flights than the tuned rule,
    where as many, where fewer; its RMSE in the open against the rule's; and commanded_eval.GOAL."""
    cells, seeds = need(results, "commanded-flights")[0], need(results, "commanded")[0]["seeds"]
    median = lambda row, key: float(np.median([s["best"]["commanded"][row][key] for s in seeds]))
    gap = {row: median(row, "contact_free") - cells[row]["filter"]["contact_free"] for row in cells}
    name = lambda rows: ", ".join(f"{r} ({median(r, 'contact_free'):g} against {cells[r]['filter']['contact_free']})"
                                  for r in rows) or "none"
    opened = [r for r in cells if "rmse_mps" in cells[r]["filter"]]
    rmse_gap = {r: median(r, "rmse_mps") - cells[r]["filter"]["rmse_mps"] for r in opened}
    goal, worst, slower = commanded_eval.GOAL, min(cells, key=gap.get), max(opened, key=rmse_gap.get)
    met = lambda ok: "met" if ok else "**not met**"
    rough = median(goal["row"], "contact_free")
    trained = ", ".join(f"{s['wall_minutes']:.1f}" for s in seeds)
    return (f"Its {len(seeds)} seeds (`python -m tools.experiments commanded`) trained {trained} min, on one core, "
            f"two at a time. The policy's median over them, of 20, against the tuned rule's: more on "
            f"{name([r for r in cells if gap[r] > 0])}; as many on {sum(gap[r] == 0 for r in cells)} rows; "
            f"fewer on {name([r for r in cells if gap[r] < 0])}. Its RMSE (m/s, against the rule's): "
            + "; ".join(f"{r} {median(r, 'rmse_mps'):.2f} against {cells[r]['filter']['rmse_mps']:.2f}" for r in opened)
            + f". The goals (`real_room/commanded_eval.py: GOAL`): {goal['row']} at least {goal['contact_free']} of 20, "
            f"{rough:g} ({met(rough >= goal['contact_free'])}); no row more than {goal['fewer_at_most']} below the rule, "
            f"at worst {-gap[worst]:g} below on {worst} ({met(-gap[worst] <= goal['fewer_at_most'])}); the RMSE within "
            f"{goal['rmse_within_mps']:g} m/s of the rule's, at worst {rmse_gap[slower]:+.2f} on {slower} "
            f"({met(rmse_gap[slower] <= goal['rmse_within_mps'])}).")


def filter_search_table(results):
    """The rule's search (python -m real_room.filter_search): the filter as first written, then the
    three best points, the chosen one first."""
    search = need(results, "filter-search")[0]
    order = sorted(search["points"], key=filter_search.rank)
    old = [p for p in search["points"] if p["memory_time"] is None]
    cell = lambda p: [f"{p['margin']:g}", f"{p['accel']:g}", f"{p['delay']:g}",
                      "none" if p["memory_time"] is None else f"{p['memory_time']:g}",
                      f"{p['contact_free']}/{p['flights']}", "-" if p["rmse_mps"] is None else f"{p['rmse_mps']:.2f}",
                      "chosen" if p == search["best"] else "as first written" if p in old else ""]
    return markdown(["margin (m)", "braking (m/s^2)", "delay (s)", "memory (s)", "contact-free", "RMSE (m/s)", ""],
                    [cell(p) for p in old + order[:3]])


def bench_in_short(results):
    """The benchmark's main figures in one line (tools/bench.py; every row in results/bench.json)."""
    b = need(results, "bench")[0]
    return (f"Training loop of the improved preset: {b['loop_us']:.0f} us per decision, {b['loop_us'] / b['loop_floor_us']:.2f} x "
            f"the sum of its parts alone (learn() {b['learn_us_improved']:.0f} us, {b['learn_us_improved'] / b['floor_us_improved']:.2f} "
            f"x its numpy calls alone; env.step {b['env_step_us_improved']:.0f} us); the tests {b['test_suite_s']:.0f} s; "
            f"the machine's load average {b['load_average']:.1f} as it began.")


def ppo_budget(results):
    ppo = need(results, "ppo-paper", "ppo-improved")
    return ("PPO trained for " + " and ".join(f"{r['budget_minutes']:.1f} min on {n}" for n, r in
                                              zip(("the paper's MDP", "the improved one"), ppo))
            + ", our DDPG's median runs when it ran; a rerun gets today's, "
            + " and ".join(f"{ddpg_median_minutes(results, p):.1f} min" for p in ("paper", "improved")) + ".")


def blocks(results):
    """{marker: the text under it} of every block the docs hold."""
    out = {"results": results_table(results), "departures": departures_table(results),
           "time to a policy": time_to_policy_table(need(results, "improved")[0]),
           "paper failure": paper_failure(results),
           "real-room bar": real_room_bar_table(need(results, "robust")[0]), "real room": real_room_table(results),
           "open questions": open_questions_table(results), "export": export_table(need(results, "export")[0]),
           "bench": bench_in_short(results), "commanded": commanded_table(results),
           "filter search": filter_search_table(results),
           "learning verdict": learning_verdict(results),
           "machine time": machine_time(results), "headline": headline(results),
           "command times": command_times(results), "exercise plan": exercise_plan(results),
           "exercise: paper": results_table(results, ("random", "paper", DEPARTURE_REFERENCE)),
           "the bar": the_bar(results), "class run": class_run(results),
           "exercise: silent bugs": bugs_table(results),
           "exercise: open questions": open_questions_table(results), "ppo budget": ppo_budget(results),
           "real room in short": real_room_in_short(results)}
    for name in CHANGES:
        out[f"exercise: {name}"] = departures_table(results, [DEPARTURE_REFERENCE, name])
    out["exercise: robust"] = results_table(results, (DEPARTURE_REFERENCE, "robust"))
    return out


def fill_blocks(text, blocks, doc):
    """text with the block under each <!-- report: NAME --> marker (up to the next blank line)
    replaced by blocks[NAME]; runs.BadInput for a marker with no block."""
    out, lines, i = [], text.split("\n"), 0
    while i < len(lines):
        out.append(lines[i])
        if lines[i].startswith("<!-- report: "):
            name = lines[i][len("<!-- report: "):-len(" -->")]
            if name not in blocks:
                runs.fail(f"{doc}: no block named {name!r} (tools/report.py: blocks)")
            while i + 1 < len(lines) and lines[i + 1].strip():
                i += 1
            out.extend(blocks[name].split("\n"))
        i += 1
    return "\n".join(out)


# ---- the figures, drawn into memory: each shows what the bar judges (evaluate.passes_bar)
def survived_share(flights):
    """Of a summary of flights (evaluate.summarise): the share survived (contact-free at the wall), %."""
    return 100 * flights["survived"] / flights["episodes"]


def larger_tilt(flights):
    """The larger of mean |roll| and mean |pitch| (deg): the bar holds both under one limit."""
    return max(flights["mean_abs_roll_deg"], flights["mean_abs_pitch_deg"])


BAR_MEASURES = (   # (axis label, the flights it reads, value of their summary, the bar's limit)
    ("flights survived (%)", "test", survived_share, 100),
    ("larger of mean |roll|, |pitch| (deg)", "test", larger_tilt, evaluate.BAR["roll_deg"]),
    ("mean |yaw rate| (deg/s)", "test", lambda f: f["mean_abs_yaw_rate_dps"], evaluate.BAR["yaw_rate_dps"]),
    ("wall flights contact-free (%)", "wall", survived_share, 100 * evaluate.WALL_SHARE))
TEST_MEASURES = BAR_MEASURES[:3]   # those of Table III flights, a validation's too


def in_its_world(v):
    """A robust validation's share survived in its own world, %."""
    return 100 * v["world_survived"] / v["episodes"]


def value_or_nan(value, summary):
    try:
        return value(summary)
    except (KeyError, TypeError):   # results whose validations lack the numbers (tilt, yaw, a world)
        return np.nan


def validation_spread(seeds, value):
    """Per validation k: the seeds' median decisions, and the median, least and most of
    value(validation) over the seeds; four arrays (K,), K the validations at least half the runs had."""
    K = sorted(len(s["validations"]) for s in seeds)[len(seeds) // 2]
    padded = lambda f: np.array([[value_or_nan(f, v) for v in s["validations"][:K]]
                                 + [np.nan] * (K - len(s["validations"])) for s in seeds], float)   # (seeds, K)
    y = padded(value)
    return np.nanmedian(padded(lambda v: v["steps"]), 0), np.nanmedian(y, 0), np.nanmin(y, 0), np.nanmax(y, 0)


def draw_validations(ax, result, value, color, ls="-"):
    """The validations' median (line) and range over seeds (band) against decisions; False if the
    results hold no value for them."""
    if np.isnan(value_or_nan(value, result["seeds"][0]["validations"][0])):
        return False
    x, mid, low, high = validation_spread(result["seeds"], value)
    ax.fill_between(x, low, high, color=color, alpha=0.2, lw=0, zorder=2)
    ax.plot(x, mid, color=color, lw=1.5, ls=ls, zorder=2)
    return True


def draw_kept(ax, result, value, color, shipped=None):
    """Each seed's kept policy on its test starts (the paper's: its last), at the decisions it was
    kept; the shipped seed's as a star."""
    last = result.get("experiment") in LAST_KEPT
    for s in result["seeds"]:
        kept = s["validations"][-1] if last else runs.best(s["validations"])
        ships = s["seed"] == shipped
        ax.plot(kept["steps"], value(s["last" if last else "best"]["test"]), "*" if ships else "o", color=color,
                mec="k", ms=12 if ships else 6, zorder=3)


def draw_median_range(ax, values, at, color, lw=2, upright=False):
    """The median of values (a dot) and their range (a line), across at row `at`, or up at column `at`."""
    ends, middle = [min(values), max(values)], np.median(values)
    ax.plot(*([[at, at], ends] if upright else [ends, [at, at]]), color=color, lw=lw, solid_capstyle="butt")
    ax.plot(*((at, middle) if upright else (middle, at)), "o", color=color, mec="k", ms=7, zorder=3)


def starts_text(summaries, scenario):
    """Which starts summaries of flights flew: '10 Table III test starts (seeds 1000-1009)'; each count."""
    first, what = {"test": (evaluate.TEST_SEEDS, "Table III test starts"), "wall": (evaluate.WALL_SEEDS, "wall starts"),
                   "validation": (train.VALIDATION_SEED, "Table III starts")}[scenario]
    counts = sorted({f["episodes"] for f in summaries})
    return " or ".join(f"{n} {what} (seeds {first}-{first + n - 1})" for n in counts)


def seeds_passing(results, name):
    """'2 of 3': the seeds whose kept policy passes the bar."""
    test, wall = flight_summaries(results, name, "test"), flight_summaries(results, name, "wall")
    return f"{sum(passes_bar(t, w) for t, w in zip(test, wall))} of {len(test)}"


def run_lengths(result, sep=", "):
    """'3 runs of 1000 episodes, 50 to 55 thousand decisions': how long a result's runs were."""
    span = lambda x: f"{min(x):.0f}" if round(min(x)) == round(max(x)) else f"{min(x):.0f} to {max(x):.0f}"
    seeds = result["seeds"]
    return (f"{len(seeds)} runs of {span([s['episodes'] for s in seeds])} episodes{sep}"
            f"{span([s['steps'] / 1000 for s in seeds])} thousand decisions")


def legend_below(fig, plt, entries):
    """One legend for the figure, under its panels: [(label, Line2D keywords)]."""
    fig.legend([plt.Line2D([], [], **kw) for _, kw in entries], [t for t, _ in entries], loc="outside lower center",
               ncol=len(entries), frameon=False, fontsize=9)


def learning_curves_figure(results, plt):
    """A column per preset, a row per measure of the bar on Table III flights: the validations'
    median and range over seeds against decisions, and each seed's kept policy on its test starts."""
    fig, axes = plt.subplots(len(TEST_MEASURES), len(RESULT_ROWS), figsize=(15, 9.5), sharex=True, sharey="row",
                             layout="constrained", squeeze=False)
    for column, name in zip(axes.T, RESULT_ROWS):
        result = need(results, name)[0]
        for ax, (label, _, value, limit) in zip(column, TEST_MEASURES):
            if not draw_validations(ax, result, value, "tab:blue"):
                ax.text(0.98, 0.6, "no validation of these results holds this:\nthe kept policies' test flights only",
                        transform=ax.transAxes, ha="right", fontsize=8, color="0.35")
            draw_kept(ax, result, value, "tab:blue", SHIPPED_SEED.get(name))
            ax.axhline(limit, color="k", ls="--", lw=1, zorder=1)
            ax.set_ylabel(label)
        draw_validations(column[0], result, in_its_world, "tab:green", "--")
        n = len(result["seeds"])
        column[0].set_title(f"{name} preset, {n} seed{'s' if n > 1 else ''}\nkept policies flown on "
                            f"{starts_text(flight_summaries(results, name, 'test'), 'test')}", fontsize=10)
        column[0].set_ylim(-5, 105)
        column[-1].set_xlabel("decisions")
    validation = results[RESULT_ROWS[0]]["seeds"][0]["validations"][0]
    fig.suptitle("While each preset trains, what the bar judges on Table III flights: survival, tilt and yaw rate\n"
                 f"validations: {starts_text([validation], 'validation')} in the paper's room, median and range "
                 "over the seeds while at least half of them train")
    legend_below(fig, plt, [("validations: median over seeds", {"color": "tab:blue"}),
                            ("their range", {"color": "tab:blue", "alpha": 0.2, "lw": 8}),
                            ("robust: validations in its own world", {"color": "tab:green", "ls": "--"}),
                            ("a seed's kept policy (star: shipped)", {"color": "tab:blue", "marker": "o", "ls": "",
                                                                     "mec": "k"}),
                            ("the bar", {"color": "k", "ls": "--"})])
    return fig


def ablations_figure(results, plt):
    """A row per experiment of the departures table, a panel per measure of the bar: its kept
    policies' median and range over seeds against the reference's (a grey band)."""
    names = list(CHANGES)
    fig, axes = plt.subplots(1, len(BAR_MEASURES), figsize=(16, 7), sharey=True, layout="constrained")
    for ax, (label, scenario, value, limit) in zip(axes, BAR_MEASURES):
        reference = [value(f) for f in flight_summaries(results, DEPARTURE_REFERENCE, scenario)]
        ax.axvspan(min(reference), max(reference), color="0.88")
        ax.axvline(np.median(reference), color="0.55")
        for row, name in enumerate(names):
            draw_median_range(ax, [value(f) for f in flight_summaries(results, name, scenario)], row, "tab:red")
        ax.axvline(limit, color="k", ls="--", lw=1)
        ax.set_xlim(-0.04 * ax.get_xlim()[1], 1.04 * ax.get_xlim()[1])   # from 0, as the bar's limits are
        ax.set_title(starts_text(flight_summaries(results, DEPARTURE_REFERENCE, scenario), scenario), fontsize=9)
        ax.set(xlabel=label)
        ax.grid(axis="x", color="0.93")
    axes[0].set_yticks(range(len(names)), [f"{n}: {seeds_passing(results, n)} pass the bar\n{CHANGES[n]}"
                                           for n in names], fontsize=8)
    axes[0].invert_yaxis()
    fig.suptitle("What each departure costs at the bar: each row's kept policies (last: the earlier-stop runs' last)\n"
                 f"median (dot) and range over seeds (red); grey: {DEPARTURE_REFERENCE}'s median and range; "
                 "dashed: the bar")
    return fig


def draw_kept_flights(ax, results, name):
    """The kept policies of name (red) and of no bug (grey): test survival and wall contact, %."""
    for x, scenario in enumerate(("test", "wall")):
        for offset, who, color in ((-0.12, BUG_REFERENCE, "0.5"), (0.12, name, "tab:red")):
            draw_median_range(ax, [survived_share(f) for f in flight_summaries(results, who, scenario)], x + offset,
                              color, 6, upright=True)
    ax.set_xticks([0, 1], ["Table III test\nsurvived", "wall flights\ncontact-free"])
    ax.set(xlim=(-0.5, 1.5), ylim=(-5, 105), ylabel="kept policies' flights (%)")
    ax.set_title(f"pass the bar: {seeds_passing(results, name)} (no bug: {seeds_passing(results, BUG_REFERENCE)})",
                 fontsize=9)


def bugs_figure(results, plt):
    """A column per bug (the walkthrough's letters): survival and eq. (10) return per validation,
    then the kept policies on the test and wall starts, the bug's seeds against no bug's."""
    fig, axes = plt.subplots(3, len(BUGS), figsize=(16, 10), sharey="row", layout="constrained", squeeze=False)
    for ax in axes[:2].flat[1:]:
        ax.sharex(axes[0, 0])
    reference = need(results, BUG_REFERENCE)[0]
    rows = ((survived_share, "validation flights survived (%)"),
            (lambda v: v["mean_paper_return"] / 1000, "validation eq. (10) return (thousands)"))
    for column, bug in zip(axes.T, sorted(BUGS, key=BUG_LETTERS.get)):
        for ax, (value, label) in zip(column, rows):
            for result, color in ((reference, "0.5"), (need(results, f"bug-{bug}")[0], "tab:red")):
                draw_validations(ax, result, value, color)
                draw_kept(ax, result, value, color)
            ax.set(xlabel="decisions", ylabel=label)
        draw_kept_flights(column[2], results, f"bug-{bug}")
        column[0].set_title(f"bug {BUG_LETTERS[bug]}\n" + run_lengths(results[f"bug-{bug}"], ",\n"), fontsize=10)
    flown = lambda scenario: [f for n in (BUG_REFERENCE, *[f"bug-{b}" for b in BUGS])
                              for f in flight_summaries(results, n, scenario)]
    fig.suptitle("Which bug gives which curves? A column per bug: its seeds (red) against the same runs without a bug "
                 f"({BUG_REFERENCE}, grey: {run_lengths(reference)})\nvalidations: "
                 f"{starts_text([reference['seeds'][0]['validations'][0]], 'validation')}; kept policies: "
                 f"{starts_text(flown('test'), 'test')}, {starts_text(flown('wall'), 'wall')}")
    legend_below(fig, plt, [("median over seeds", {"color": "0.3"}),
                            ("range over seeds", {"color": "0.5", "alpha": 0.3, "lw": 8}),
                            ("a seed's kept policy on its test starts", {"color": "0.5", "marker": "o", "ls": "",
                                                                         "mec": "k"}),
                            (f"no bug ({BUG_REFERENCE})", {"color": "0.5", "lw": 4}),
                            ("the bug", {"color": "tab:red", "lw": 4})])
    return fig


def stress_figure(results, plt):
    """The stress table's cells as a heatmap (real_room/stress.py: stress_figure)."""
    shipped = {name: evaluate.shown_path(path) for name, path in stress.SHIPPED.items()}
    return stress.stress_figure(stress_rows(need(results, "stress")[0]), stress.quadenv.MAX_STEPS * 0.01, shipped)


def figure_bytes(fig):
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=100)
    return buffer.getvalue()


FIGURES = {"learning_curves.png": learning_curves_figure, "ablations.png": ablations_figure,   # results/NAME.png:
           "bugs.png": bugs_figure, "stress.png": stress_figure}    # what draws it from the results files


def report_figures(results):
    """{file name: PNG bytes} of every figure of FIGURES."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    drawn = {name: figure_bytes(draw(results, plt)) for name, draw in FIGURES.items()}
    plt.close("all")
    return drawn


# ---- writing: everything computed first, then each file written whole
def write_atomically(path, data):
    tmp = os.path.join(os.path.dirname(os.path.abspath(path)), ".tmp_" + os.path.basename(path))
    with open(tmp, "wb") as f:
        f.write(data)
    os.replace(tmp, path)


def write_report(results_dir, docs):
    """Fill the report's blocks of docs (README, WALKTHROUGH, RESULTS) and draw its figures beside the
    results; returns the paths written. Nothing is written unless all of it could be computed."""
    results = read_results(results_dir)
    out = {doc: fill_blocks(open(doc).read(), blocks(results), doc).encode() for doc in docs}
    out.update({os.path.join(results_dir, name): png for name, png in report_figures(results).items()})
    for path, data in out.items():
        write_atomically(path, data)
    return list(out)


def scratch_page(results_dir):
    """A page of your own results (a scratch --results-dir): one table of every trained experiment."""
    results = read_results(results_dir)
    names = [n for n, r in results.items() if "seeds" in r]
    if not names:
        runs.fail(f"--report: no results of experiments in {results_dir}; run an experiment first")
    path = os.path.join(results_dir, "RESULTS.md")
    text = f"# Results in {results_dir}\n\nMade by `python -m tools.experiments --report --results-dir {results_dir}`.\n\n"
    write_atomically(path, (text + results_table(results, names) + "\n").encode())
    return [path]


if __name__ == "__main__":   # the experiments' command knows the docs and the results folder
    print("tools/report.py computes the docs' blocks; write them with: python -m tools.experiments --report",
          file=sys.stderr)
    sys.exit(2)
