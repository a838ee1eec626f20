"""The stress test (past the paper): python -m real_room.stress [--run DIR | --checkpoint FILE]

Every controller flies the same 20 Table III starts in each world of STRESS: a drone and
air and rooms it did not train on (world.py), at fixed test strengths; the rows marked
"beyond:" lie outside the robust preset's training ranges. A cell: flights contact-free for
20 s, mean |roll| + |pitch|, mean speed. The columns: the shipped policies, yours if given,
the range PD, the flow deck's hold alone (controllers/pd.py: HoldPD, the PD the robust
policy corrects), random.
"""
import argparse
import os
import sys
import textwrap

import numpy as np

import runs

if __name__ == "__main__":
    runs.start("real_room.stress")   # before env.py imports mujoco: a bad MUJOCO_GL is one line
import env as quadenv  # noqa: E402
import evaluate  # noqa: E402
import figures  # noqa: E402
from controllers import pd  # noqa: E402
from real_room import world as quadworld  # noqa: E402
from real_room.train import env_of  # noqa: E402

STRESS_SEEDS = 3000    # stress flight i starts from Table III with seed 3000 + i: not the
STRESS_FLIGHTS = 20    # test's (1000 on), the wall's (2000 on) nor validation's (50000 on)
STRESS = {   # condition: its world (entries of world.NOMINAL_WORLD) at the test strength
    "nominal": {},
    "mass +20 %": {"mass": 1.2},
    "mass -20 %": {"mass": 0.8},
    "thrust +-10 % per rotor": {"thrust": (0.9, 1.1)},
    "wind 4 m/s": {"wind": 4.0},
    "gusts 4 m/s RMS": {"gust": 4.0},
    "sensor noise x3": {"noise": 3.0},
    "motor lag 50 ms": {"motor_lag": 0.05},
    "latency 1 decision": {"latency": 1},
    "all of the above": {"mass": 1.2, "thrust": (0.9, 1.1), "wind": 4.0, "gust": 4.0, "noise": 3.0,
                         "motor_lag": 0.05, "latency": 1},
    "pillars 4": {"pillars": 4},
    "pillars 8": {"pillars": 8},
    "room 6 x 6 m": {"room": 3.0},
    "room 14 x 14 m": {"room": 7.0},
    "beyond: mass +35 %": {"mass": 1.35},
    "beyond: wind 6 m/s": {"wind": 6.0},
    "beyond: latency 2": {"latency": 2},
    "beyond: pillars 12": {"pillars": 12},
    "beyond: room 4 x 4 m": {"room": 2.0},
    "beyond: room 18 x 18 m": {"room": 9.0},   # at the centre every wall is beyond 3 m
}
SINGLE = ("mass +20 %", "mass -20 %", "thrust +-10 % per rotor", "wind 4 m/s", "gusts 4 m/s RMS",
          "sensor noise x3", "motor lag 50 ms", "latency 1 decision")   # one variation at a time
REAL_ROOM_BAR = {**{c: 19 for c in SINGLE}, "pillars 8": 19, "room 6 x 6 m": 19, "room 14 x 14 m": 19,
                 "all of the above": 18}   # the real-room policy's bar: contact-free flights of 20
PRETRAINED = os.path.dirname(evaluate.PRETRAINED)
SHIPPED = {"improved": evaluate.PRETRAINED, "robust": os.path.join(PRETRAINED, "robust.npz")}
HOLD_ENV = {"obs_extras": list(pd.HOLD_INPUTS)}   # what the hold reads; its rotor commands, 100 Hz
CONTROLLERS = ("agent", "pd", "hold", "random")
TEXT = {**figures.CONTROLLER_TEXT, "hold": "the flow deck's hold alone (HoldPD)"}


def stress_env(kwargs, condition, max_steps):
    """The environment of kwargs in the world of one condition (none for "nominal")."""
    world = STRESS[condition]
    return env_of(dict(kwargs, max_steps=max_steps), quadworld.World(world) if world else None)


def stress_test(controllers, flights, max_steps, conditions=tuple(STRESS), each=None):
    """{condition: {controller: cell}}; every controller flies the same starts in each world.
    controllers: {name: (factory(seed) -> controller, env kwargs)}; each: a dict that gets
    {(condition, controller): [each flight's evaluate.run_episode result]}."""
    seeds = range(STRESS_SEEDS, STRESS_SEEDS + flights)
    cells = {}
    for condition in conditions:
        cells[condition] = {}
        for name, (make, kwargs) in controllers.items():
            env = stress_env(kwargs, condition, max_steps)
            zero_stick = {"command": (0.0, 0.0, 0.0)} if kwargs.get("reward") == "commanded" else {}   # a hold
            results = [evaluate.run_episode(env, make(seed), seed, {"init": "test", **zero_stick}) for seed in seeds]
            if each is not None:
                each[condition, name] = results
            s = evaluate.summarise(results)
            cells[condition][name] = {"survived": s["survived"], "flights": flights, "speed": s["mean_speed"],
                                      "tilt_deg": s["mean_abs_roll_deg"] + s["mean_abs_pitch_deg"],
                                      "near_start": s["near_start_share"]}
    return cells


def stress_table(cells):
    """Rows: conditions; columns: controllers; cell: survived/N, mean tilt, mean speed."""
    names = list(next(iter(cells.values())))
    head = f"{'condition':<24}" + "".join(f"{n:>22}" for n in names)
    lines = [head, f"{'':<24}" + f"{'survived  tilt  speed':>22}" * len(names), "-" * len(head)]
    for condition, row in cells.items():
        text = [f"{c['survived']:>2}/{c['flights']:<2} {c['tilt_deg']:5.1f}° {c['speed']:4.2f}m/s"
                for c in row.values()]
        lines.append(f"{condition:<24}" + "".join(f"{t:>22}" for t in text))
    return "\n".join(lines)


def flight_lines(name, results):
    """One line per flight of one controller: how it ended (what it touched, when, where) and
    how far it went from its start."""
    lines = []
    for r in results:
        far = np.linalg.norm(r["path"][:, :2] - r["path"][0, :2], axis=1).max()   # m, across the room
        end = (f"{r['time']:5.2f} s, no contact" if r["survived"] else
               f"{r['time']:5.2f} s, touched {r['touched'] or 'nothing (left the room)'} at "
               + "({:.2f}, {:.2f}, {:.2f}) m".format(*r["crash_pos"]))
        lines.append(f"{name:<14} seed {r['seed']}: {end}; {far:.2f} m from its start at most, "
                     f"mean speed {r['mean_speed']:.2f} m/s")
    return "\n".join(lines)


def stress_figure(cells, seconds, sources):
    """A heatmap laid out as the stress table: a row per condition, a column per controller, n/N
    contact-free in each cell, and its colour key; sources: {controller: its checkpoint}, named
    under its column. The figure, to save."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    conditions, names = list(cells), list(next(iter(cells.values())))
    share = np.array([[cells[c][n]["survived"] / cells[c][n]["flights"] for n in names] for c in conditions])
    fig, ax = plt.subplots(figsize=(3.0 + 1.7 * len(names), 1.6 + 0.45 * len(conditions)), layout="constrained")
    image = ax.imshow(share, cmap="RdYlGn", vmin=0.0, vmax=1.0, aspect="auto")
    for (i, j), s in np.ndenumerate(share):
        dark = np.dot(image.cmap(s)[:3], (0.299, 0.587, 0.114)) < 0.5     # luminance: light text on dark cells
        cell = cells[conditions[i]][names[j]]
        ax.text(j, i, f"{cell['survived']}/{cell['flights']}", ha="center", va="center", fontsize=11,
                color="white" if dark else "black")
    ax.xaxis.tick_top()
    said = lambda n: textwrap.fill(sources.get(n, TEXT.get(n, "")), 20, break_long_words=False)
    ax.set_xticks(range(len(names)), [f"{n}\n{said(n)}" for n in names], fontsize=9)
    ax.set_yticks(range(len(conditions)), conditions, fontsize=10)
    fig.colorbar(image, ax=ax, shrink=0.6, label="share of the flights contact-free")
    flights = next(iter(cells["nominal"].values()))["flights"]
    fig.suptitle(f"Stress test: flights contact-free for {seconds:g} s of {flights} Table III starts "
                 f"(seeds {STRESS_SEEDS}-{STRESS_SEEDS + flights - 1})", fontsize=11)
    return fig


def stress_controllers(names, chosen, checkpoint, run):
    """({name: (factory(seed), env kwargs)}, {name: checkpoint}): the shipped policies, yours
    (run or checkpoint), then the PD, the hold and random in their environments; with chosen
    names, only those (agent: yours, else the shipped ones)."""
    paths = {}
    if "agent" in names and (not chosen or not (run or checkpoint)):
        paths = {name: path for name, path in SHIPPED.items() if os.path.isfile(path)}
    if "agent" in names and (run or checkpoint):
        paths["yours"] = evaluate.find_checkpoint(checkpoint, run, evaluate.PRETRAINED)[0]
    controllers = {}
    for name, path in paths.items():
        agent = evaluate.load_agent(path, env_of)
        controllers[name] = ((lambda a: lambda seed: evaluate.agent_controller(a))(agent), agent.env_kwargs)
        print(f"{name}: {path}")
    if "pd" in names:
        controllers["pd"] = (evaluate.baseline_factory("pd"), {})
    if "hold" in names:
        hold_env = env_of(HOLD_ENV)
        controllers["hold"] = (lambda seed: pd.hold_pd(hold_env), HOLD_ENV)
    if "random" in names:
        controllers["random"] = (evaluate.baseline_factory("random"), {})
    return controllers, {n: evaluate.shown_path(p) for n, p in paths.items()}


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    p.error = runs.fail
    p.add_argument("--run", help="your run folder: its kept policy joins the table")
    p.add_argument("--checkpoint", help="a checkpoint file instead of a run")
    p.add_argument("--controller", help=f"comma list of {', '.join(CONTROLLERS)} "
                   "(default: the shipped policies, yours, the PDs and random)")
    p.add_argument("--episodes", type=runs.POSITIVE_INT, default=STRESS_FLIGHTS, help="flights per cell")
    p.add_argument("--max-steps", type=runs.POSITIVE_INT, default=quadenv.MAX_STEPS,
                   help="episode cap in 0.01 s steps (20 s)")
    p.add_argument("--out", default=os.path.join("runs", "stress"), help="folder for stress.png")
    p.add_argument("--json", help="write the cells to this file")
    p.add_argument("--no-figures", action="store_true", help="only the table")
    p.add_argument("--flights", metavar="CONDITION", help="fly only this row, and list how each "
                   "flight ended, where, and how far it went from its start (no figure)")
    args = p.parse_args(argv)
    args.chosen = args.controller is not None
    default = ",".join(CONTROLLERS)
    args.names = [c for c in (args.controller or default).split(",") if c]
    bad = [c for c in args.names if c not in CONTROLLERS]
    if bad or not args.names:
        runs.fail(f"argument --controller: unknown {bad[0] if bad else ''!r} "
                  f"(choose from {', '.join(CONTROLLERS)})")
    if args.flights is not None and args.flights not in STRESS:
        runs.fail(f"argument --flights: unknown condition {args.flights!r} (choose from {', '.join(STRESS)})")
    return args


def main(argv=None):
    try:
        args = parse_args(argv)
        controllers, sources = stress_controllers(args.names, args.chosen, args.checkpoint, args.run)
        each = {}
        cells = stress_test(controllers, args.episodes, args.max_steps,
                            (args.flights,) if args.flights else tuple(STRESS), each)
        print(f"stress test: {args.episodes} flights of up to {args.max_steps * 0.01:g} s per cell "
              f"(contact-free flights of N, mean |roll| + |pitch|, mean speed)")
        print(stress_table(cells))
        if args.flights:
            print("\n".join(flight_lines(name, results) for (_, name), results in each.items()))
        if args.json:
            runs.write_json(args.json, cells)
        if not (args.no_figures or args.flights):
            os.makedirs(args.out, exist_ok=True)
            fig = stress_figure(cells, args.max_steps * 0.01, sources)
            print(f"wrote {figures.savefig(fig, args.out, 'stress.png')}")
        return 0
    except runs.BadInput as e:
        return runs.report_bad_input("real_room.stress", e)


if __name__ == "__main__":
    sys.exit(main())
