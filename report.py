"""The results page, from results/ alone: python experiments.py --report

results/ holds one small JSON per experiment (python experiments.py NAME), the stress
table (python stress.py --json results/stress.json) and the timings (python bench.py
--json results/bench.json). This file turns them into RESULTS.md and its figures; a test
holds RESULTS.md, the README's measured lines and the walkthrough's answers equal to what
it writes, so no number in the docs is typed by hand.
"""
import glob
import json
import os

import numpy as np

import evaluate
import figures
import runs
import stress

HERE = os.path.dirname(os.path.abspath(__file__))
BASELINES = ("random", "pd")       # evaluate.py's controllers that need no training
RESULT_ROWS = ("paper", "improved", "robust", "layout-b")     # the results table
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
ROBUST = ("the robust preset: the real room (a world that varies, pillars, other rooms; in half its "
          "episodes mild or severe together), the flow deck, its velocity, way and climb, a reward for "
          "holding the start, the rotors' whole range")
CHANGES = {**DEPARTURES, "batch-256": "a minibatch of 256, not 128",
           "layout-b": "layout B (Fig. 3b): 10 rangefinders, not 14", "robust": ROBUST}
SHIPPED_ROBUST = "robust-residual-sighted-0.15"   # the experiment a seed of which is pretrained/robust.npz
REAL_ROOM = {   # experiment: what it trained with (the real-room tables)
    "improved": "the improved preset: the paper's room",
    "robust": ROBUST,
    "robust-gyro-bias": "the robust preset, its flow velocity without the gyro's bias (an estimate of it "
                        "among its inputs)",
    "robust-unbiased-flow": "robust-gyro-bias, the estimate kept from the policy: only its flow velocity "
                            "leaves the bias out",
    "robust-oracle": "the robust preset given the true velocity, way and climb in place of the flow deck's "
                     "(no sensor gives them)",
    "robust-climb-sum": "the robust preset with its climb summed over time among its inputs (climb_sum)",
    "robust-hold-sums": "robust-climb-sum with its way summed over time too (way_sum)",
    "robust-residual": "the robust preset correcting pd-hold-walls (its action a residual on the PD's, "
                       "up to 0.5 of u; unbiased flow)",
    "robust-residual-burn-in": "robust-residual, its critic learning alone for the first 100,000 decisions",
    "robust-residual-weight": "robust-residual, -0.2 \\|a\\|^2 on the correction in its reward",
    "robust-residual-0.15": "robust-residual, corrections of up to 0.15 of u",
    "robust-residual-sighted": "robust-residual correcting pd-hold-sighted (its deck's readings only while it sees)",
    "robust-residual-sighted-0.15": "robust-residual-sighted, corrections of up to 0.15 of u (the shipped robust.npz: seed 0)",
    "robust-residual-sighted-0.15-empty-rooms": "robust-residual-sighted-0.15 without pillars in training",
    "robust-mostly-together": "the robust preset, 8 in 10 of its episodes mild or severe together, not half",
    "robust-empty-rooms-full-range": "the robust preset without pillars in training",
    "robust-authority-0.25": "the robust preset with a quarter of the rotors' range around hover (authority 0.25, "
                             "not 0.34), as the next two rows ran",
    "robust-blind": "robust-authority-0.25 without the flow deck (its reward still holds the start)",
    "robust-empty-rooms": "robust-authority-0.25 without pillars in training",
    "robust-before-hold": "the robust preset before its hold term: the flow deck and its velocity (as the rows "
                          "below ran)",
    "robust-no-flow-velocity": "robust-before-hold without the flow deck's velocity (as the rows below ran)",
    "robust-no-flow": "robust-before-hold without the flow deck",
    "robust-fast-ramp": "robust-before-hold, its world widening over 500 episodes, not 1000",
    "robust-action-weight-0": "robust-before-hold without its penalty on the command's size |u|^2",
    "robust-hold": "robust-before-hold with the flow deck's way from the start and a reward for holding it, "
                   "1500 episodes",
    "robust-hold-0.3": "robust-hold, its hold term three times as heavy (0.3)",
    "robust-hold-height": "robust-hold, its start's height held too (0.1 per m^2)",
    "robust-hold-climb": "robust-hold-height, with the flow deck's climb since the start as an input",
    "robust-world-starts-30": "robust-before-hold, its policy kept on 30 starts in its world, not 10",
    "robust-no-pillars": "robust-before-hold without pillars in training",
    "robust-batch-128": "robust-before-hold with a minibatch of 128",
    "robust-batch-128-more-pillars": "robust-before-hold with a minibatch of 128 and 4 to 12 pillars",
    "robust-uncapped": "robust-before-hold for its whole 15 minutes (no episode cap)",
    "robust-slow-ramp": "robust-before-hold for its whole 15 minutes, its world widening over 2000 episodes, not 1000",
    "robust-velocity-0.3": "robust-before-hold, its penalty on the speed squared 0.3 instead of 0.1",
}
WALL_BAR = round(evaluate.WALL_SHARE * evaluate.EPISODES["wall"])   # wall flights contact-free of 50
BUG_REFERENCE = "batch-256"   # the bugs' runs without a bug: the same flags (experiments.py)
DEPARTURE_REFERENCE = "earlier-stop"   # the ablations' runs without their change: the same flags
BUG_LETTERS = {"tau-reversed": "A", "state-not-advanced": "B", "no-done-mask": "C", "actor-first": "D",
               "no-target-networks": "E"}    # the walkthrough's names for the bugs' curves: a fixed shuffle
OPEN_QUESTIONS = {   # experiment (the paper's question it answers): our DDPG's run it is read beside
    "paper-velocity": "paper",   # the paper's setup, velocity penalties added (V.C)
    "paper-10m": "paper",        # the paper's setup, ten million decisions (VI)
    "ppo-paper": "paper",        # PPO on the paper's MDP, our DDPG's budget (VI)
    "ppo-improved": "improved",  # PPO on the improved preset's MDP, our DDPG's budget (VI)
}


def read_results(results_dir):
    """{name: its results file} for every JSON file in results_dir."""
    return {os.path.basename(p)[:-5]: json.load(open(p))
            for p in sorted(glob.glob(os.path.join(results_dir, "*.json")))}


# ---- the cells of the tables
LAST_KEPT = ("paper", "paper-velocity", "paper-10m", "last")   # the paper's way: its last policy


def checkpoint_kept(name):
    """Which checkpoint a row reports: the paper's settings keep their last policy, every
    other experiment the best of its validations."""
    return "last" if name in LAST_KEPT else "best"


def results_file_of(name):
    """The results file a row of the tables reads."""
    return "baselines" if name in BASELINES else DEPARTURE_REFERENCE if name == "last" else name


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
    """The nominal bar (evaluate.BAR) on the test starts, and WALL_BAR wall flights contact-free."""
    return evaluate.meets_bar(test["survived"], test["episodes"], test["mean_abs_roll_deg"],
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
            "decisions": spread([s["steps"] / 1000 for s in result["seeds"]], "{:.0f}") if trained else "-",
            "bar": f"{sum(passes_bar(t, w) for t, w in zip(test, wall))} of {len(test)}"}


def markdown(header, rows):
    return "\n".join(["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |"]
                     + ["| " + " | ".join(r) + " |" for r in rows])


# ---- the tables
def results_table(results, names=(*BASELINES, *RESULT_ROWS)):
    """Controllers on the 10 Table III and 50 wall starts: the baselines, then each trained
    experiment's kept policies, a mean over seeds with their range."""
    header = ["controller", "seeds", "Table III survived", "tilt (deg)", "yaw rate (deg/s)",
              "eq. (10) return", "speed (m/s)", "wall contact-free", "run (min)"]
    rows = []
    for name in [n for n in names if results_file_of(n) in results]:
        c = row_cells(results, name)
        label = f"{name}: {figures.CONTROLLER_TEXT[name]}" if name in BASELINES else \
            f"`{name}`{' (last policy, as the paper)' if checkpoint_kept(name) == 'last' else ''}"
        rows.append([label, c["seeds"], c["survived"], c["tilt"], c["yaw"], c["return"], c["speed"],
                     c["wall"], c["minutes"]])
    return markdown(header, rows)


DEPARTURE_HEADER = ["change from the improved preset", "experiment", "seeds", "Table III survived",
                    "tilt (deg)", "yaw rate (deg/s)", "wall contact-free", "run (min)", "run (thousand decisions)",
                    "passes the bar"]


def departures_table(results, names=(DEPARTURE_REFERENCE, *DEPARTURES, "batch-256")):
    """The improved preset (its earlier stop rule, which the ablations share), then each
    ablation (what putting one setting back costs or buys), then a minibatch twice Table I's."""
    rows = []
    for name in [n for n in names if results_file_of(n) in results]:
        c = row_cells(results, name)
        what = ("nothing: the improved preset, its earlier stop rule" if name == DEPARTURE_REFERENCE
                else CHANGES[name])
        rows.append([what, f"`{name}`", c["seeds"], c["survived"], c["tilt"], c["yaw"], c["wall"],
                     c["minutes"], c["decisions"], c["bar"]])
    return markdown(DEPARTURE_HEADER, rows)


def kept_found_minutes(seed):
    """When a seed's kept policy was found: the first validation of the best score, minutes."""
    v = seed["validations"]
    return max(v, key=runs.rank)["wall"] / 60 if v else float("nan")


def time_to_policy_table(result):
    """Per seed: when the kept policy was found, when the run ended, and its flights."""
    header = ["seed", "kept policy found (min)", "run ended (min)", "Table III survived",
              "roll / pitch (deg)", "yaw rate (deg/s)", "wall contact-free", "passes the bar"]
    rows = []
    for s in result["seeds"]:
        t, w = s["best"]["test"], s["best"]["wall"]
        rows.append([str(s["seed"]), f"{kept_found_minutes(s):.2f}", f"{s['wall_minutes']:.2f}",
                     f"{t['survived']} of {t['episodes']}",
                     f"{t['mean_abs_roll_deg']:.1f} / {t['mean_abs_pitch_deg']:.1f}",
                     f"{t['mean_abs_yaw_rate_dps']:.0f}", f"{w['survived']} of {w['episodes']}",
                     "yes" if passes_bar(t, w) else "no"])
    found = [kept_found_minutes(s) for s in result["seeds"]]
    ended = [s["wall_minutes"] for s in result["seeds"]]
    passing = sum(passes_bar(s["best"]["test"], s["best"]["wall"]) for s in result["seeds"])
    rows.append(["**median (range)**", f"{np.median(found):.2f} ({min(found):.2f} to {max(found):.2f})",
                 f"{np.median(ended):.2f} ({min(ended):.2f} to {max(ended):.2f})", "", "", "", "",
                 f"**{passing} of {len(found)}**"])
    return markdown(header, rows)


def nominal_cell(test):
    """Table III on the nominal bar's terms: '10/10, 2.1 / 2.3 deg, 15 deg/s'."""
    return (f"{test['survived']}/{test['episodes']}, {test['mean_abs_roll_deg']:.1f} / "
            f"{test['mean_abs_pitch_deg']:.1f} deg, {test['mean_abs_yaw_rate_dps']:.0f} deg/s")


def passes_real_room_bar(best):
    """The nominal bar on Table III and every row of stress.REAL_ROOM_BAR."""
    t = best["test"]
    return evaluate.meets_bar(t["survived"], t["episodes"], t["mean_abs_roll_deg"], t["mean_abs_pitch_deg"],
                              t["mean_abs_yaw_rate_dps"]) \
        and all(best["stress"][c]["survived"] >= need for c, need in stress.REAL_ROOM_BAR.items())


def drift_cell(test):
    """How far a policy wanders on the calm test starts: mean speed, share of time near its start."""
    return f"{test['mean_speed']:.2f} m/s, {test['near_start_share']:.0%}"


def flag_value(result, flag):
    """The value an experiment's results give a train.py flag."""
    return result["flags"][result["flags"].index(flag) + 1]


def real_room_bar_table(result):
    """The real-room bar row by row for each seed's kept policy of one experiment."""
    seeds = [s for s in result["seeds"] if "stress" in s["best"]]
    cell = lambda s, c: f"{s['best']['stress'][c]['survived']}/{s['best']['stress'][c]['flights']}"
    rows = [["nominal: Table III", f"all, under {evaluate.BAR['roll_deg']:g} / {evaluate.BAR['pitch_deg']:g} deg, "
             f"{evaluate.BAR['yaw_rate_dps']:g} deg/s", *[nominal_cell(s["best"]["test"]) for s in seeds]]]
    rows += [[c, f"{need}/{stress.STRESS_FLIGHTS}", *[cell(s, c) for s in seeds]]
             for c, need in stress.REAL_ROOM_BAR.items()]
    rows += [[c, "-", *[cell(s, c) for s in seeds]] for c in stress.STRESS if c.startswith("beyond")]
    rows += [["drift on the test starts: mean speed, time within 1 m of the start", "-",
              *[drift_cell(s["best"]["test"]) for s in seeds]],
             ["trained (min)", "-", *[f"{s['wall_minutes']:.1f}" for s in seeds]],
             ["**passes the bar**", "", *["**yes**" if passes_real_room_bar(s["best"]) else "no" for s in seeds]]]
    return markdown(["row", "needed", *[f"seed {s['seed']}" for s in seeds]], rows)


REAL_ROOM_COLUMNS = ("gusts 4 m/s RMS", "all of the above", "pillars 8", "room 6 x 6 m", "room 14 x 14 m",
                     "beyond: room 18 x 18 m")


def real_room_table(results):
    """Each experiment of REAL_ROOM in the stress worlds, a count per seed, and its calm drift."""
    rows = []
    for name, what in REAL_ROOM.items():
        seeds = [s for s in results.get(name, {}).get("seeds", []) if "stress" in s["best"]]
        if not seeds:
            continue
        per_seed = lambda f: ", ".join(f(s["best"]) for s in seeds)
        worst = per_seed(lambda b: str(min(b["stress"][c]["survived"] for c in stress.SINGLE)))
        tests = [s["best"]["test"] for s in seeds]
        rows.append([what, f"`{name}`", str(len(seeds)),
                     f"{sum(passes_real_room_bar(s['best']) for s in seeds)} of {len(seeds)}", worst,
                     *[per_seed(lambda b, c=c: str(b["stress"][c]["survived"])) for c in REAL_ROOM_COLUMNS],
                     spread([t["mean_abs_roll_deg"] + t["mean_abs_pitch_deg"] for t in tests]),
                     spread([t["mean_speed"] for t in tests], "{:.2f}"),
                     spread([100 * t["near_start_share"] for t in tests], "{:.0f}"),
                     spread([s["wall_minutes"] for s in seeds])])
    return markdown(["trained with", "experiment", "seeds", "passes the real-room bar",
                     "worst single variation", *REAL_ROOM_COLUMNS, "calm tilt (deg)", "calm speed (m/s)",
                     "calm time within 1 m (%)", "run (min)"], rows)


def stress_markdown(cells):
    """The stress table of stress.py's JSON: a row per condition, a column per controller."""
    names = list(next(iter(cells.values())))
    rows = [[condition] + [f"{c['survived']}/{c['flights']}, {c['tilt_deg']:.1f} deg, {c['speed']:.2f} m/s"
                           for c in row.values()] for condition, row in cells.items()]
    return markdown(["condition", *names], rows)


def export_table(export):
    """The C export of each shipped policy (export.py --measure): sizes, cost, flights."""
    header = ["policy", "actor", "parameters", "weights float / int8 (bytes)", "multiply-adds per decision",
              "C float, C int8, numpy act() (us per decision)", "Table III survived: numpy, C float, C int8",
              "Cortex-M4F, estimated (ms of the 20 ms period)"]
    rows = []
    for name, p in export["policies"].items():
        us, flown, mcu = p["us_per_decision"], p["table_iii_flights"], p["cortex_m4f"]
        rows.append([f"`{name}`", "-".join(map(str, p["actor"])), f"{p['parameters']:,}",
                     f"{p['float_bytes']:,} / {p['int8_bytes']:,}", f"{p['multiply_adds']:,}",
                     f"{us['c_float']:.1f}, {us['c_int8']:.1f}, {us['numpy_act']:.1f}",
                     ", ".join(f"{flown[k]['survived']}" for k in ("numpy_act", "c_float", "c_int8"))
                     + f" of {flown['c_float']['of']}", f"{mcu['ms_per_decision']:.2f} ({mcu['share_of_period']:.1%})"])
    return markdown(header, rows)


def machine_time_table(results):
    """Minutes of training in each experiment's runs (each run's own wall clock), and in all."""
    trained = {n: r for n, r in results.items() if "seeds" in r and n != "smoke"}
    rows = [[f"`{n}`", str(len(r["seeds"])), f"{sum(s['wall_minutes'] for s in r['seeds']):.1f}"]
            for n, r in trained.items()]
    total = sum(float(r[2]) for r in rows)
    return markdown(["experiment", "runs", "minutes of training"],
                    rows + [["**all**", str(sum(int(r[1]) for r in rows)), f"**{total:.1f}**"]])


def bugs_table(results, names):
    """The silent bugs' rows, each with the letter the walkthrough shows its curves under."""
    rows = []
    for name in names:
        c = row_cells(results, name)
        rows.append([f"`{name[4:]}`", c["seeds"], c["survived"], c["tilt"], c["yaw"], c["wall"], c["minutes"],
                     c["bar"], BUG_LETTERS[name[4:]]])
    return markdown(["bug", "seeds", "Table III survived", "tilt (deg)", "yaw rate (deg/s)", "wall contact-free",
                     "run (min)", "passes the bar", "curves"], rows)


IN_CLASS_MINUTES = 5    # an exercise whose runs take at most this long on one core is run in class


def command_of(results, name):
    """The command that makes results/NAME.json: the one the file names, else its experiment's."""
    return results[name].get("command", f"python experiments.py {name}")


def exercise_plan(results, exercises):
    """How long each exercise of the walkthrough takes: its experiments' runs, one core, and
    whether it fits in class. exercises: [(number, title, [experiment names])]."""
    rows = []
    for number, title, names in exercises:
        have = [n for n in names if n in results and "seeds" in results[n]]
        if not have:
            continue
        minutes = sum(s["wall_minutes"] for n in have for s in results[n]["seeds"])
        runs = sum(len(results[n]["seeds"]) for n in have)
        commands = ", ".join(f"`{command_of(results, n)}`" for n in have)
        rows.append([str(number), title, commands, str(runs), f"{minutes:.0f}",
                     "in class" if minutes <= IN_CLASS_MINUTES else "homework"])
    return markdown(["exercise", "question", "command", "runs", "minutes on one core", "when"], rows)


def open_question_rows(results):
    """The rows of the open questions' table: each question's experiment that has run, after the
    run of our DDPG it is read beside (OPEN_QUESTIONS); [] before any has run."""
    rows = []
    for name, beside in OPEN_QUESTIONS.items():
        if name in results:
            if beside not in rows:
                rows.append(beside)
            rows.append(name)
    return rows


def report_tables(results):
    """(title, markdown) of every table the docs hold, by the title they are marked with."""
    tables = [("results", results_table(results)), ("departures", departures_table(results))]
    if "paper" in results:
        tables.append(("exercise: paper", results_table(results, ("random", "paper", "improved"))))
    questions = open_question_rows(results)
    if questions:
        tables.append(("exercise: open questions", results_table(results, questions)))
    bugs = [f"bug-{b}" for b in BUG_LETTERS if f"bug-{b}" in results]
    if bugs:
        tables.append(("exercise: silent bugs", bugs_table(results, bugs)))
    return tables + [(f"exercise: {n}", departures_table(results, [DEPARTURE_REFERENCE, n]))
                     for n in CHANGES if results_file_of(n) in results]


# ---- the lines the README holds
def headline(results):
    """The result in one line, for the README."""
    paper, improved = flight_summaries(results, "paper", "test"), flight_summaries(results, "improved", "test")
    return (f"With the paper's settings the agent survives {counts(paper)} Table III test flights and "
            f"spins at {paper[0]['mean_abs_yaw_rate_dps']:.0f} deg/s; the improved preset's kept policies "
            f"survive {counts(improved)} ({len(improved)} seeds), with a mean tilt of "
            f"{spread([t['mean_abs_roll_deg'] + t['mean_abs_pitch_deg'] for t in improved])} deg.")


def command_times(results):
    """How long the README's two commands took here."""
    paper = results["paper"]["seeds"][0]
    improved = [s["wall_minutes"] for s in results["improved"]["seeds"]]
    tests = results.get("bench", {}).get("test_suite_s")
    suite = f"; the tests took {tests:.0f} s" if tests else ""
    return (f"On one core of a 2-core machine, another run training on the "
            f"other core, the paper's 2000 episodes "
            f"took {paper['wall_minutes']:.1f} min ({paper['steps']:,} decisions), and "
            f"`python train.py --reward improved` stopped by itself after {min(improved):.1f} to "
            f"{max(improved):.1f} min ({len(improved)} seeds){suite}.")


# ---- figures
def seed_curves(ax, result, key, x_key, color, label):
    """One thin line per seed of a validation quantity, and a dot at each seed's kept policy."""
    for k, s in enumerate(result["seeds"]):
        v = s["validations"]
        if not v:
            continue
        x = np.array([u[x_key] for u in v], float) / (60.0 if x_key == "wall" else 1.0)
        y = np.array([u[key] for u in v], float)
        kept = len(v) - 1 if result.get("experiment") in LAST_KEPT else v.index(max(v, key=runs.rank))
        ax.plot(x, y, color=color, lw=0.7, alpha=0.8, label=label if k == 0 else None)
        ax.plot(x[kept], y[kept], "o", color=color, mec="k", ms=6)


def save_report_figures(results, out):
    """learning_curves.png (the presets and layout B) and ablations.png (each departure put
    back, against the improved preset); returns their paths."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    os.makedirs(out, exist_ok=True)
    trained = [n for n, r in results.items() if "seeds" in r and any(s["validations"] for s in r["seeds"])]
    names = [n for n in RESULT_ROWS if n in trained]
    colors = {n: plt.cm.tab10(i) for i, n in enumerate(names)}
    fig, axes = plt.subplots(2, 2, figsize=(13, 8.5), squeeze=False)
    for row, (key, ylabel) in enumerate((("survived", "validation flights survived (of 10)"),
                                         ("paper_return", "eq. (10) return per validation flight"))):
        for col, (x_key, xlabel) in enumerate((("steps", "environment steps (decisions)"),
                                               ("wall", "wall time (min)"))):
            for name in names:
                n = len(results[name]["seeds"])
                seed_curves(axes[row, col], results[name], key, x_key, colors[name],
                            f"{name} ({n} seed{'s' * (n > 1)})")
            axes[row, col].set(xlabel=xlabel, ylabel=ylabel)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    handles.append(axes[0, 0].plot([], [], "o", color="w", mec="k", ms=6)[0])
    labels.append("the kept policy of a seed (the paper: its last)")
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), title="experiment, a line per seed")
    fig.suptitle("Learning curves: each seed's validations (10 Table III starts of seeds 50000-50009, "
                 "every 25 episodes), until its run ended")
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    paths = [figures.savefig(fig, out, "learning_curves.png")]
    ablations = [n for n in DEPARTURES if n in trained]
    if DEPARTURE_REFERENCE in trained and ablations:
        fig, axes = plt.subplots(2, 4, figsize=(16, 7.5), squeeze=False)
        for ax, name in zip(axes.flat, ablations):
            seed_curves(ax, results[DEPARTURE_REFERENCE], "survived", "wall", "0.5", DEPARTURE_REFERENCE)
            seed_curves(ax, results[name], "survived", "wall", "tab:red", name)
            ax.set(title=DEPARTURES[name], xlabel="wall time (min)", ylabel="validation survived (of 10)",
                   ylim=(-0.3, 10.3))
            ax.title.set_fontsize(9)
            ax.legend(fontsize=8, loc="lower right")
        for ax in axes.flat[len(ablations):-1]:
            ax.axis("off")
        draw_wall_dots(axes.flat[-1], results, [DEPARTURE_REFERENCE, *DEPARTURES])
        fig.suptitle("Each departure put back as the paper had it (red) against the improved preset with "
                     "its earlier stop rule (grey): a line per seed, a dot at its kept policy")
        fig.tight_layout()
        paths.append(figures.savefig(fig, out, "ablations.png"))
    bugs = [b for b in BUG_LETTERS if f"bug-{b}" in results]
    if bugs and BUG_REFERENCE in trained:
        fig, axes = plt.subplots(1, 2, figsize=(13, 5), squeeze=False)
        for ax, (key, ylabel) in zip(axes[0], (("survived", "validation flights survived (of 10)"),
                                                ("paper_return", "eq. (10) return per validation flight"))):
            seed_curves(ax, results[BUG_REFERENCE], key, "steps", "0.6",
                        f"no bug: the improved preset with a minibatch of 256 ({BUG_REFERENCE})")
            for k, bug in enumerate(sorted(bugs, key=BUG_LETTERS.get)):
                seed_curves(ax, results[f"bug-{bug}"], key, "steps", plt.cm.tab10(k), f"bug {BUG_LETTERS[bug]}")
            ax.set(xlabel="environment steps (decisions)", ylabel=ylabel)
        axes[0, 0].legend(fontsize=8, loc="upper left")
        fig.suptitle("Which bug gives which curves? Each bug's seeds, a line each, a dot at the kept "
                     "policy (the walkthrough, part 3)")
        fig.tight_layout()
        paths.append(figures.savefig(fig, out, "bugs.png"))
    plt.close("all")
    return paths


def draw_wall_dots(ax, results, names):
    """Each seed's kept policy on the 50 wall flights, a dot per seed, a row per experiment."""
    names = [n for n in names if results_file_of(n) in results]
    for row, name in enumerate(names):
        survived = [w["survived"] for w in flight_summaries(results, name, "wall")]
        ax.plot(survived, [row] * len(survived), "o", color="0.5" if name == DEPARTURE_REFERENCE else "tab:red", alpha=0.7)
    ax.set(yticks=range(len(names)), yticklabels=names, xlim=(-1, 51), ylim=(len(names) - 0.5, -0.5),
           xlabel="wall flights contact-free (of 50)", title="kept policy at the wall, a dot per seed")
    ax.title.set_fontsize(9)


# ---- the page
def paper_paragraph(results):
    """What the paper's run did, in numbers."""
    seed = results["paper"]["seeds"][0]
    agent, rand = seed["last"]["test"], results["baselines"]["controllers"]["random"]["test"]
    return (f"`python experiments.py paper` trains the paper's settings for {seed['episodes']} episodes "
            f"({seed['steps']:,} decisions, {seed['wall_minutes']:.1f} min) and keeps the last policy, as the "
            f"paper did. It survives {agent['survived']} of {agent['episodes']} Table III starts, flying "
            f"{agent['mean_time_s']:.2f} s on average (random commands: {rand['survived']} of "
            f"{rand['episodes']}, {rand['mean_time_s']:.2f} s), and yaws at {agent['mean_abs_yaw_rate_dps']:.0f} "
            f"deg/s on average: the paper's \"spun uncontrollably\". Its rotor commands jump between 0 "
            f"and 1, bang-bang, in the figures below (from `python evaluate.py --checkpoint "
            f"runs/experiments/paper/seed0/checkpoint.npz`).")


def results_page(results, folder):
    """RESULTS.md from results/; folder: the folder of the report's figures, relative to the page.
    Each section is there when its results files are."""
    has = lambda *names: all(n in results for n in names)
    sections = [
        "# Results\n\n"
        "Every number on this page is printed by `python experiments.py --report` from the files in "
        "`results/`; a test holds this page to it. Each section names the command that made its file. "
        "A run is bit-identical given its seed on one machine, but another CPU can part from it after "
        "some hundred episodes (numpy's and BLAS's kernels differ), so read the seeds' range, not one "
        "seed's number."]
    if any(results_file_of(n) in results for n in (*BASELINES, *RESULT_ROWS)):
        sections.append(
            "## The controllers on the paper's tests\n\n"
            "`evaluate.py` flies every controller from the same starts: 10 Table III starts (seeds "
            f"{evaluate.TEST_SEEDS}-{evaluate.TEST_SEEDS + 9}), and 50 wall-scenario starts (seeds "
            f"{evaluate.WALL_SEEDS}-{evaluate.WALL_SEEDS + 49}): level, 1.5 m from a random wall, flying "
            "at it at 1 m/s. Each flight lasts up to 20 s. The random controller samples each rotor "
            "command from N(0.5, 0.3) (V.B); the PD is a cascade controller written by hand "
            "(`evaluate.py: pd_controller`) from the observation alone. Each trained row is the kept "
            "policy of each seed: the best of its validations (10 starts of seeds 50000-50009, every "
            "25 episodes), except the paper's, which keeps its last policy. Made by `python "
            "experiments.py baselines`, `paper`, `improved`, `robust` and `layout-b`.\n\n"
            "<!-- report: results -->\n" + results_table(results) + "\n\n"
            "- **Table III survived**, **wall contact-free**: each seed's count of flights that lasted "
            "20 s with no contact.\n"
            "- **tilt**: mean \\|roll\\| + \\|pitch\\|; **yaw rate**: mean \\|yaw rate\\|; **eq. (10) "
            "return**: the paper's return of a test flight, whatever reward the policy trained on; "
            "**speed**: the mean speed. Each a mean over seeds with their range in brackets.\n"
            "- **run (min)**: each run's wall time on one core, until its stop rule or last episode, "
            "two runs at a time on the 2-core machine.\n\n"
            f"![learning curves]({folder}/learning_curves.png)")
    if has("paper", "baselines"):
        sections.append(
            "## The paper's failure, reproduced\n\n" + paper_paragraph(results) + "\n\n"
            "![roll, pitch, yaw and eq. (10) of the paper's policy, first test case](pretrained/paper_fig8.png)\n\n"
            "![its rotor commands: bang-bang](pretrained/paper_rotors.png)\n\n"
            "Both figures: `python evaluate.py --checkpoint runs/experiments/paper/seed0/checkpoint.npz "
            "--out DIR` (`fig8_test.png`, `rotors_test.png`).")
    if has("improved"):
        sections.append(
            "## The improved preset: time to a flying policy\n\n"
            "`python train.py --reward improved --seed N` for each seed of `python experiments.py "
            "improved`. It validates every 25 episodes on 10 Table III starts of its own seeds and keeps "
            "the best policy in `best.npz`; a policy that passes there first flies 30 more Table III "
            "starts and 30 wall starts of other seeds, and counts as passing only if it passes them "
            "too with no crash at the wall (`--confirm-starts`, `--confirm-wall-share`). The first "
            "policy that passes so ends the run (`--stop-after 1`). The bar, here on 50 unseen test "
            "starts: every Table III "
            f"start survives, mean \\|roll\\| and \\|pitch\\| under {evaluate.BAR['roll_deg']:g} deg, mean "
            f"\\|yaw rate\\| under {evaluate.BAR['yaw_rate_dps']:g} deg/s, and at least {WALL_BAR} of the 50 "
            "wall flights contact-free.\n\n"
            "<!-- report: time to a policy -->\n" + time_to_policy_table(results["improved"]) + "\n\n"
            "![roll, pitch, yaw of the shipped policy, first test case](pretrained/fig8.png)\n\n"
            "![paths of 10 Table III test flights each](pretrained/trajectories.png)\n\n"
            "Both figures: `python evaluate.py --checkpoint pretrained/improved.npz --controller "
            "agent,random,pd --out DIR` (`fig8_test.png`, `trajectories_test.png`).")
        sections.append(
            "## What each departure buys\n\n"
            "Each row is the improved preset with one setting put back as the paper had it, "
            "`python experiments.py NAME`, all with the preset's earlier stop rule (`earlier-stop`: "
            "the best policy of the run, kept until 4 more checks have not beaten it, its confirmation "
            "at the bar's 27 of 30 wall starts; `--stop-after 5 --confirm-wall-share 0.9`), on which they "
            "were measured. \"The last policy\" is those runs' `checkpoint.npz` "
            "instead of their `best.npz`; the last row doubles Table I's minibatch instead. A run's minutes "
            "depend on the machine it trained on (the improved preset's five runs were re-timed on a faster "
            "machine than these ran on); its decisions do not.\n\n"
            "<!-- report: departures -->\n" + departures_table(results) + "\n\n"
            f"![each departure against the improved preset]({folder}/ablations.png)")
    if has(DEPARTURE_REFERENCE, "layout-b"):
        sections.append(
            "## Layout B\n\nThe paper chose layout A (14 rays, Fig. 3a) over B (10 rays, Fig. 3b) "
            "for its coverage near corners and never trained on B. `python experiments.py "
            "layout-b`:\n\n<!-- report: layout-b -->\n" + departures_table(results, [DEPARTURE_REFERENCE, "layout-b"])
            + "\n\n![coverage of layouts A and B near a corner](pretrained/coverage.png)\n\n"
            "The figure: `python watch.py --coverage --out pretrained`.")
    if has("stress"):
        sections.append(
            "## Robust flight: the stress test\n\n`python stress.py --json results/stress.json "
            "--out pretrained` flies the shipped policies, the PD, the PD with its velocity from the flow deck "
            "(`pd-flow`: the robust preset's sensors, no learning), the PD holding its start by the flow "
            "deck's way and climb (`pd-hold`; `pd-hold-bias`: its flow velocity without the gyro's bias, "
            "obs_extras `gyro_bias`, `sensors.py: body_rate`; `pd-hold-truth`: the same PD given the true "
            "velocity, way and climb, which no sensor gives, obs_extras `oracle_hold`; `pd-hold-walls`: pd-hold-bias "
            "pushed off whatever its edge, top and bottom rangefinders see nearer than `residual.py: HOLD_PD`'s "
            "wall_reach; `pd-hold-sighted`: pd-hold-walls acting on the deck's velocity and way only while the "
            "deck sees, since above its ranger's 4 m it holds its last, stale reading, `residual.py: HoldPD`) "
            "and random from the same "
            "Table III starts in every world of `stress.py: STRESS`. A cell: flights "
            "contact-free for 20 s, mean \\|roll\\| + \\|pitch\\|, mean speed. Read the PDs beside "
            "`robust`: a row a PD of its sensors passes and the policy fails is one those sensors allow "
            "and it has not learned; a row only `pd-hold-truth` passes asks for sensing they do not give. "
            "`python stress.py --flights CONDITION` lists how each flight of one row ended: "
            "what it touched, when, and how far it went from its start.\n\n"
            "<!-- report: stress -->\n" + stress_markdown(results["stress"]) + "\n\n"
            "![stress test](pretrained/stress.png)")
    if any("stress" in s["best"] for s in results.get(SHIPPED_ROBUST, {}).get("seeds", [])):
        sections.append(
            "## The real room\n\nThe robust preset trains in `world.py`'s real room (wind, gusts, mass, "
            "thrust, motor lag, sensor noise, latency, pillars and rooms of other sizes, drawn anew each "
            "episode, in half the episodes all mild or all severe together) with the flow deck among its "
            "inputs (`sensors.py: flow_reading`, and the velocity, way and climb it gives) and a reward for "
            "holding its start (`world.py: hold_penalty`). The shipped `pretrained/robust.npz` is a seed of "
            f"`python experiments.py {SHIPPED_ROBUST}`: the robust preset whose action corrects, by up to "
            f"{flag_value(results[SHIPPED_ROBUST], '--residual')} of u on each rotor, `pd-hold-sighted`, the "
            "flow deck's hand-written hold "
            "(`residual.py`). Each experiment flies each seed's kept policy from the 10 Table III starts "
            f"and in every world of `stress.py` ({stress.STRESS_FLIGHTS} starts each); the bar, "
            "`stress.py: REAL_ROOM_BAR` and the nominal bar, row by row for the shipped policy's "
            "experiment:\n\n<!-- report: real-room bar -->\n"
            + real_room_bar_table(results[SHIPPED_ROBUST]) + "\n\n"
            "What the real room costs on a calm day against the improved preset, and what the flow deck, "
            "the pillars in training and Table I's minibatch buy, where their experiments have run "
            "(`python experiments.py NAME` for each row). A count per seed of "
            f"{stress.STRESS_FLIGHTS} contact-free flights; \"worst single variation\" is the fewest over "
            "the single rows of the bar; the calm columns are the 10 Table III starts:\n\n"
            "<!-- report: real room -->\n" + real_room_table(results))
    questions = open_question_rows(results)
    if questions:
        sections.append(
            "## The paper's open questions\n\nV.C and VI leave three: would velocity penalties stop the "
            "spin, would the failure survive 10^7 decisions, would PPO do better? One experiment each "
            "(`python experiments.py paper-velocity`, `python experiments.py paper-10m`, `python ppo.py`); "
            "each row flies the policy its run keeps: the last on the paper's settings, as the paper, and the "
            "best validated one otherwise:\n\n<!-- report: open questions -->\n"
            + results_table(results, questions))
    bugs = [f"bug-{b}" for b in BUG_LETTERS if f"bug-{b}" in results]
    if bugs:
        sections.append(
            "## Silent bugs\n\nEach row is the improved preset (at most 1000 episodes) with one bug of "
            "`silent_bugs.py` applied (`python experiments.py bug-NAME`); the walkthrough shows their "
            "curves under the letters of the last column and asks which is which.\n\n"
            "<!-- report: silent bugs -->\n" + bugs_table(results, bugs))
    if has("export"):
        sections.append(
            "## On a microcontroller\n\n`python export.py --measure results/export.json`: each shipped "
            "policy exported to C (`export.py`), its size and cost, and its flights from the 10 Table III "
            "starts as numpy, as C and with 8-bit weights. The last column is an estimate from the "
            "multiply-adds and tanh calls at assumed cycle costs ("
            + ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in results["export"]["cortex_m4f_assumptions"].items()
                        if k != "name") + f", {results['export']['cortex_m4f_assumptions']['name']}), "
            "not a measurement.\n\n<!-- report: export -->\n" + export_table(results["export"]))
    if has("bench"):
        sections.append(
            "## Speed\n\n`python bench.py --json results/bench.json`, on the machine the results "
            f"were measured on, its load average {results['bench']['load_average']:.1f} as it ran "
            "(about 1 for each other busy core):\n\n<!-- report: bench -->\n"
            + markdown(["what", "time", "ratio"], results["bench"]["rows"]))
    sections.append("## Machine time\n\nThe training in `results/`, each run on its own wall clock:\n\n"
                    "<!-- report: machine time -->\n" + machine_time_table(results))
    return "\n\n".join(sections) + "\n"


WALKTHROUGH_EXERCISES = [   # (number, question, its experiments) of WALKTHROUGH.md, part 4 on
    (1, "Does the paper's agent really fail?", ["paper"]),
    (2, "What if yaw is left out of the reward?", ["paper-reward"]),
    (3, "Why 50 Hz decisions?", ["100hz"]),
    (4, "Why a tanh output around hover?", ["clipped-output"]),
    (5, "Are the paper's learning rates too large?", ["paper-lr"]),
    (6, "Does the drone need a memory?", ["no-memory"]),
    (7, "Why a curriculum?", ["no-curriculum"]),
    (8, "Are Table I's buffer and minibatch too small?", ["buffer-50k", "batch-256"]),
    (9, "Keep the last policy or the best?", []),
    (10, "Is layout B worse?", ["layout-b"]),
    (11, "What does robustness cost on a calm day?", ["robust"]),
    (12, "Which bug gives these curves?", [f"bug-{b}" for b in BUG_LETTERS]),
    (13, "Do velocity penalties alone stop the spin?", ["paper-velocity"]),
    (14, "Does the failure survive ten million decisions?", ["paper-10m"]),
    (15, "Would PPO do better?", ["ppo-paper", "ppo-improved"]),
]


def doc_blocks(results):
    """{marker: the text under it} of every block the README and the walkthrough hold."""
    blocks = {title: table for title, table in report_tables(results)}
    blocks["exercise plan"] = exercise_plan(results, [e for e in WALKTHROUGH_EXERCISES if e[2]])
    if {"paper", "improved"} <= set(results):
        blocks.update({"headline": headline(results), "command times": command_times(results)})
    return blocks


def fill_blocks(text, blocks):
    """text with the block under each <!-- report: NAME --> marker (up to the next blank line)
    replaced by blocks[NAME]."""
    out, lines, i = [], text.split("\n"), 0
    while i < len(lines):
        out.append(lines[i])
        name = lines[i][len("<!-- report: "):-len(" -->")] if lines[i].startswith("<!-- report: ") else None
        if name in blocks:
            while i + 1 < len(lines) and lines[i + 1].strip():
                i += 1
            out.extend(blocks[name].split("\n"))
        i += 1
    return "\n".join(out)


def write_report(results_dir, page, docs=()):
    """Write the results page and its figures (beside the results files), and refresh the
    marked blocks of docs; returns the paths written."""
    results = read_results(results_dir)
    drawn = save_report_figures(results, results_dir)
    rel = os.path.relpath(os.path.abspath(results_dir), os.path.dirname(os.path.abspath(page)))
    with open(page, "w") as f:
        f.write(results_page(results, rel))
    blocks = doc_blocks(results)
    for doc in docs:
        with open(doc) as f:
            text = f.read()
        with open(doc, "w") as f:
            f.write(fill_blocks(text, blocks))
    return [page, *drawn, *docs]
