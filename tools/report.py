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
import os

import numpy as np

import evaluate
import runs
import figures
from real_room import commanded_eval, stress

BASELINES = ("random", "pd")       # evaluate.py's controllers that need no training
RESULT_ROWS = ("paper", "improved", "robust")     # the results table, after the baselines
SHIPPED_SEED = {"improved": 0, "robust": 0}   # pretrained/NAME.npz is this seed's kept policy
CURVES = {"paper": ("survived", "validation flights survived (of 10)"),   # learning_curves.png, a panel each
          "improved": ("survived", "validation flights survived (of 10)"),
          "robust": ("world_survived", "validation flights survived in its world (of 10)"),
}
DEPARTURE_REFERENCE = "earlier-stop"   # the ablations' runs without their change: the same flags
DEPARTURES = {   # experiment: what it puts back as the paper had it (README, "Departures")
    "paper-reward": "the reward of eq. (10), collision -5000",
    "100hz": "a decision every 0.01 s",
    "clipped-output": "rotor commands in [0, 1], clipped output, noise N(0.5, 0.3)",
    "paper-lr": "learning rates 0.001 (actor), 0.002 (critic)",
    "no-memory": "the paper's 29 inputs, no memory",
    "no-curriculum": "Table II starts from the first episode",
    "buffer-50k": "a 50,000 replay buffer",
    "last": "the last policy instead of the best (the earlier-stop runs)",
}
CHANGES = {DEPARTURE_REFERENCE: "nothing: the improved preset, its earlier stop rule", **DEPARTURES,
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
IN_CLASS_MINUTES = 5    # an exercise whose runs take at most this long on one core is run in class
WALKTHROUGH_EXERCISES = [   # (number, question, its experiments) of WALKTHROUGH.md, part 3 on
    (1, "Does the paper's agent really fail?", ["paper"]),
    (2, "What if yaw is left out of the reward?", ["paper-reward"]),
    (3, "Why 50 Hz decisions?", ["100hz"]),
    (4, "Why a tanh output around hover?", ["clipped-output"]),
    (5, "Are the paper's learning rates too large?", ["paper-lr"]),
    (6, "Does the drone need a memory?", ["no-memory"]),
    (7, "Why a curriculum?", ["no-curriculum"]),
    (8, "Are Table I's buffer and minibatch too small?", ["buffer-50k", "batch-256"]),
    (10, "Is layout B worse?", ["layout-b"]),
    (11, "What does the real room cost on a calm day?", ["robust"]),
    (12, "Which bug gives these curves?", [f"bug-{b}" for b in BUGS]),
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
            f"`{name}`{' (last policy, as the paper)' if name in LAST_KEPT else ''}"
        rows.append([label, c["seeds"], c["survived"], c["tilt"], c["yaw"], c["return"], c["speed"],
                     c["wall"], c["minutes"]])
    return markdown(["controller", "seeds", "Table III survived", "tilt (deg)", "yaw rate (deg/s)",
                     "eq. (10) return", "speed (m/s)", "wall contact-free", "run (min)"], rows)


def departures_table(results, names=(DEPARTURE_REFERENCE, *DEPARTURES, "batch-256", "layout-b")):
    """The improved preset with its earlier stop rule, then each setting put back as the paper had it."""
    rows = []
    for name in names:
        c = row_cells(results, name)
        rows.append([CHANGES[name], f"`{name}`", c["seeds"], c["survived"], c["tilt"], c["yaw"], c["wall"],
                     c["minutes"], c["decisions"], c["bar"]])
    return markdown(["change from the improved preset", "experiment", "seeds", "Table III survived",
                     "tilt (deg)", "yaw rate (deg/s)", "wall contact-free", "run (min)",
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
    return markdown(["seed", "kept policy found (min)", "run ended (min)", "Table III survived",
                     "roll / pitch (deg)", "yaw rate (deg/s)", "wall contact-free", "passes the bar"], rows)


def passes_real_room_bar(best):
    """The nominal bar on Table III and every row of stress.REAL_ROOM_BAR."""
    return evaluate.passes_bar(best["test"]) and all(best["stress"][c]["survived"] >= need for c, need in stress.REAL_ROOM_BAR.items())


def real_room_bar_table(result):
    """The real-room bar row by row for each seed's kept policy of one experiment."""
    seeds = result["seeds"]
    cell = lambda s, c: f"{s['best']['stress'][c]['survived']}/{s['best']['stress'][c]['flights']}"
    nominal = lambda t: (f"{t['survived']}/{t['episodes']}, {t['mean_abs_roll_deg']:.1f} / "
                         f"{t['mean_abs_pitch_deg']:.1f} deg, {t['mean_abs_yaw_rate_dps']:.0f} deg/s")
    rows = [["nominal: Table III", f"all, under {evaluate.BAR['roll_deg']:g} / {evaluate.BAR['pitch_deg']:g} deg, "
             f"{evaluate.BAR['yaw_rate_dps']:g} deg/s", *[nominal(s["best"]["test"]) for s in seeds]]]
    rows += [[c, f"{n}/{stress.STRESS_FLIGHTS}", *[cell(s, c) for s in seeds]] for c, n in stress.REAL_ROOM_BAR.items()]
    rows += [["drift on the test starts: mean speed, time within 1 m of the start", "-",
              *[f"{s['best']['test']['mean_speed']:.2f} m/s, {s['best']['test']['near_start_share']:.0%}"
                for s in seeds]],
             ["trained (min)", "-", *[f"{s['wall_minutes']:.1f}" for s in seeds]],
             ["**passes the bar**", "", *["**yes**" if passes_real_room_bar(s["best"]) else "no" for s in seeds]]]
    return markdown(["row", "needed", *[f"seed {s['seed']}" for s in seeds]], rows)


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
                     spread([t["mean_abs_roll_deg"] + t["mean_abs_pitch_deg"] for t in tests]),
                     spread([100 * t["near_start_share"] for t in tests], "{:.0f}")])
    return markdown(["trained with", "experiment", "passes the real-room bar", "worst single variation",
                     *REAL_ROOM_COLUMNS, "calm tilt (deg)", "calm time within 1 m (%)"], rows)


def stress_table(cells):
    """The stress test within the robust preset's training ranges (the figure has the rows beyond):
    a row per condition, a column per controller, n/N contact-free."""
    names = list(cells["nominal"])
    return markdown(["condition", *names], [[condition, *[f"{row[n]['survived']}/{row[n]['flights']}" for n in names]]
                                            for condition, row in cells.items() if not condition.startswith("beyond")])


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
                     "C float, C int8, numpy act() (us per decision)", "Table III survived: numpy, C float, C int8",
                     "Cortex-M4F, estimated (ms of the 20 ms period)"], rows)


def machine_time(results):
    """The minutes of training in results/, each run on its own wall clock, in one line."""
    trained = [r for r in results.values() if "seeds" in r]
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
    return markdown(["bug", "seeds", "Table III survived", "tilt (deg)", "yaw rate (deg/s)", "wall contact-free",
                     "run (min)", "passes the bar", "curves"], rows)


def exercise_plan(results):
    """How long each exercise of the walkthrough takes: its experiments' runs on one core."""
    rows = []
    for number, title, names in WALKTHROUGH_EXERCISES:
        minutes = sum(rerun_minutes(results, n) for n in names)
        commands = ", ".join(f"`{command_of(results, n).removesuffix(' --results-dir results')}`" for n in names)
        rows.append([str(number), title, commands, str(sum(len(r["seeds"]) for r in need(results, *names))),
                     f"{minutes:.0f}", "in class" if minutes <= IN_CLASS_MINUTES else "homework"])
    return markdown(["exercise", "question", "command", "runs", "minutes on one core", "when"], rows)


def open_questions_table(results):
    """Each open question's experiment after the run of our DDPG it is read beside."""
    names = []
    for name, beside in OPEN_QUESTIONS.items():
        names += [beside] * (beside not in names) + [name]
    return results_table(results, names)


# ---- the lines of numbers in the docs' prose
def headline(results):
    paper, improved = flight_summaries(results, "paper", "test"), flight_summaries(results, "improved", "test")
    return (f"With the paper's settings the agent survives {counts(paper)} Table III test flights and "
            f"spins at {paper[0]['mean_abs_yaw_rate_dps']:.0f} deg/s; the improved preset's kept policies "
            f"survive {counts(improved)} ({len(improved)} seeds), with a mean tilt of "
            f"{spread([t['mean_abs_roll_deg'] + t['mean_abs_pitch_deg'] for t in improved])} deg.")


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
                    f"variation at least {worst}/{cells['nominal'][name]['flights']}; on the calm starts a tilt of "
                    f"{cells['nominal'][name]['tilt_deg']:.1f} deg, {cells['nominal'][name]['near_start']:.0%} of the "
                    f"time within 1 m of the start.")
    minutes = [s["wall_minutes"] for s in robust["seeds"]]
    return " ".join(said) + (f" Each of its {len(minutes)} seeds trained {min(minutes):.1f} to {max(minutes):.1f} "
                             "min on one core, another run on the other.")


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
    """The commanded test (python -m real_room.commanded_eval): a row per flight, a column per controller."""
    cells = need(results, "commanded-flights")[0]
    names = list(cells["hover"])
    return markdown(["row", *names], [[row, *[commanded_eval.cell_text(cells[row][n], row) for n in names]] for row in cells])


def commanded_seeds(results):
    """Each seed's policy on the commanded test: its contact-free flights, row by row."""
    seeds = need(results, "commanded")[0]["seeds"]
    rows = list(seeds[0]["best"]["commanded"])
    return ("Each seed of `python -m tools.experiments commanded`, contact-free of 20 in the rows above, "
            "top to bottom: " + "; ".join(f"seed {s['seed']}: " + " / ".join(
                str(s["best"]["commanded"][r]["contact_free"]) for r in rows) + f" (trained {s['wall_minutes']:.1f} min)"
                for s in seeds) + ".")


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
           "paper failure": paper_failure(results), "stress": stress_table(need(results, "stress")[0]),
           "real-room bar": real_room_bar_table(need(results, "robust")[0]), "real room": real_room_table(results),
           "open questions": open_questions_table(results), "export": export_table(need(results, "export")[0]),
           "bench": bench_in_short(results), "commanded": commanded_table(results),
           "commanded seeds": commanded_seeds(results),
           "machine time": machine_time(results), "headline": headline(results),
           "command times": command_times(results), "exercise plan": exercise_plan(results),
           "exercise: paper": results_table(results, ("random", "paper", "improved")),
           "exercise: silent bugs": bugs_table(results),
           "exercise: open questions": open_questions_table(results), "ppo budget": ppo_budget(results),
           "real room in short": real_room_in_short(results)}
    for name in CHANGES:
        out[f"exercise: {name}"] = departures_table(results, [DEPARTURE_REFERENCE, name])
    out["exercise: robust"] = results_table(results, ("improved", "robust"))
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


# ---- the figures, drawn into memory
def seed_curves(ax, result, key, color, label, shipped=None):
    """One thin line per seed of a validation quantity against decisions, a dot at each seed's
    kept policy; the shipped seed's line drawn thicker and named."""
    for k, s in enumerate(result["seeds"]):
        v = s["validations"]
        if not v:
            continue
        x, y = np.array([u["steps"] for u in v], float), np.array([u[key] for u in v], float)
        kept = len(v) - 1 if result.get("experiment") in LAST_KEPT else v.index(runs.best(v))
        ships = s["seed"] == shipped
        ax.plot(x, y, color=color, lw=2.0 if ships else 0.7, alpha=0.9,
                label=(f"seed {s['seed']}: pretrained/{result['experiment']}.npz" if ships else label if k == 0 else None))
        ax.plot(x[kept], y[kept], "o", color=color, mec="k", ms=6)


def figure_bytes(fig):
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=100)
    return buffer.getvalue()


def report_figures(results):
    """{file name: PNG bytes}: learning_curves.png (a panel per preset), ablations.png (each departure
    against the improved preset), bugs.png (the silent bugs' curves, the walkthrough's part 3) and
    stress.png (results/stress.json as a heatmap)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    drawn = {}
    fig, axes = plt.subplots(1, len(CURVES), figsize=(5 * len(CURVES), 4.2), squeeze=False, layout="constrained")
    for ax, (name, (key, ylabel)) in zip(axes[0], CURVES.items()):
        seed_curves(ax, results[name], key, "tab:blue", "a seed", SHIPPED_SEED.get(name))
        ax.set(title=f"{name} preset", xlabel="decisions", ylabel=ylabel, ylim=(-0.3, 10.3))
        ax.legend(fontsize=8, loc="lower right")
    fig.suptitle("Learning curves: each seed's validations (10 Table III starts of seeds 50000-50009), a dot at "
                 "its kept policy (the paper's: its last)")
    drawn["learning_curves.png"] = figure_bytes(fig)
    fig, axes = plt.subplots(2, 4, figsize=(16, 7.5), squeeze=False, layout="constrained")
    for ax, name in zip(axes.flat, [n for n in DEPARTURES if n != "last"] + ["layout-b"]):
        seed_curves(ax, results[DEPARTURE_REFERENCE], "survived", "0.5", DEPARTURE_REFERENCE)
        seed_curves(ax, results[name], "survived", "tab:red", name)
        ax.set(title=CHANGES[name], xlabel="decisions", ylabel="validation survived (of 10)", ylim=(-0.3, 10.3))
        ax.title.set_fontsize(9)
        ax.legend(fontsize=8, loc="lower right")
    fig.suptitle("Each departure put back as the paper had it (red) against the improved preset with its earlier "
                 "stop rule (grey): a line per seed, a dot at its kept policy")
    drawn["ablations.png"] = figure_bytes(fig)
    fig, axes = plt.subplots(1, 2, figsize=(13, 5.4), squeeze=False, layout="constrained")
    for ax, (key, ylabel) in zip(axes[0], (("survived", "validation flights survived (of 10)"),
                                            ("mean_paper_return", "eq. (10) return per validation flight"))):
        seed_curves(ax, results[BUG_REFERENCE], key, "0.6", "no bug (batch-256)")
        for k, bug in enumerate(sorted(BUGS, key=BUG_LETTERS.get)):
            seed_curves(ax, results[f"bug-{bug}"], key, plt.cm.tab10(k), f"bug {BUG_LETTERS[bug]}")
        ax.set(xlabel="decisions", ylabel=ylabel)
    fig.legend(*axes[0, 0].get_legend_handles_labels(), loc="outside lower center", ncol=6, frameon=False)
    fig.suptitle("Which bug gives which curves? Each bug's seeds, a line each, a dot at the kept policy")
    drawn["bugs.png"] = figure_bytes(fig)
    shipped = {name: evaluate.shown_path(path) for name, path in stress.SHIPPED.items()}
    drawn["stress.png"] = figure_bytes(stress.stress_figure(need(results, "stress")[0], stress.quadenv.MAX_STEPS * 0.01, shipped))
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
