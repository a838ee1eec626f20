"""The rule's numbers, searched: python -m real_room.filter_search [--flights N] [--jobs N] [--json FILE]

The rule-based filter (controllers/prevention.py) behind the flow deck's TrackPD is the baseline
a commanded policy is read beside, so its numbers are searched as carefully as the policy is
trained: every point of GRID (the margin it stops short by, the braking acceleration, the delay
before braking, and how long the memory of where the rays hit keeps a take, real_room/sensors.py's
"hits") flies the same flights of the training pilots (real_room/commanded.py: PILOTS) in the
commanded preset's training world, from starts of seeds SEARCH_SEEDS on, which no evaluation flies;
so does the filter as it was first written (OLD: a 0.5 m margin, no memory). A point's numbers:
flights contact-free for 20 s, and the velocity's RMSE against the command where the stick has held
for 1 s and nothing is within 2 m. The best point has the most contact-free flights, then the
smallest RMSE; prevention.PREVENTION and the commanded preset hold it.
"""
import argparse
import itertools
import math
import multiprocessing
import sys

import numpy as np

import runs

if __name__ == "__main__":
    runs.start("real_room.filter_search")   # before env.py imports mujoco: a bad MUJOCO_GL is one line
from controllers import prevention  # noqa: E402
from real_room import commanded, commanded_eval  # noqa: E402
from real_room import train as room  # noqa: E402

GRID = {"margin": (0.5, 0.8, 1.1), "accel": (1.0, 2.0, 3.0), "delay": (0.4, 0.7, 1.0),   # m, m/s^2, s
        "memory_time": (2.0, 4.0, 6.0)}                                                  # s
OLD = {"margin": 0.5, "accel": 2.0, "delay": 0.7, "memory_time": None}   # as first written: no memory
SEARCH_SEEDS = 70_000   # flight i starts from seed 70000 + i: no evaluation's nor training's first seed
FLIGHTS = 60


def search_env(memory_time):
    """The commanded preset's training environment, the filter's setpoint flown as it is; with a
    memory of memory_time s, or without one (None)."""
    cfg = dict(room.COMMANDED, residual=0.0)
    if memory_time is None:
        return room.make_env(dict(cfg, obs_extras=cfg["obs_extras"].replace(",hits", "")))
    return room.make_env(dict(cfg, memory_time=memory_time))


def fly(env, k, seed):
    """One training pilot's flight behind the filter of numbers k: (contact-free, [squared errors
    of the settled decisions])."""
    obs, _ = env.reset(seed=seed)
    act, command, held, errors = commanded.filtered(env, k), None, 0.0, []
    for _ in range(round(20.0 / env.dt)):
        obs, _, crashed, truncated, info = env.step(act(obs))
        held = held + env.dt if command is not None and np.array_equal(info["command"], command) else 0.0
        command = info["command"]
        if held >= 1.0 and commanded_eval.clearance(env, info["pos"]) >= commanded_eval.OPEN:
            error = commanded.heading_velocity(info["vel"], info["yaw"]) - command
            errors.append(float(error @ error))
        if crashed or truncated:
            return not crashed, errors
    return True, errors


def point_numbers(point, flights):
    """The numbers of one point (GRID's names) over its flights."""
    env, k = search_env(point["memory_time"]), dict(prevention.PREVENTION, **point)
    flown = [fly(env, k, SEARCH_SEEDS + i) for i in range(flights)]
    errors = [e for _, es in flown for e in es]
    return {**point, "contact_free": sum(ok for ok, _ in flown), "flights": flights,
            "rmse_mps": math.sqrt(np.mean(errors)) if errors else None}


def rank(point):
    """A point's place, best first: the most contact-free flights, then the smallest RMSE."""
    return -point["contact_free"], math.inf if point["rmse_mps"] is None else point["rmse_mps"]


def best_point(points):
    return min(points, key=rank)


def search(flights=FLIGHTS, jobs=1):
    """OLD, then every point of GRID (prevention.PREVENTION's ceiling kept), in GRID's order; jobs
    points at a time, each in a process of its own (a point's flights are the same in any)."""
    points = [OLD] + [dict(zip(GRID, values)) for values in itertools.product(*GRID.values())]
    if jobs == 1:
        return [point_numbers(p, flights) for p in points]
    with multiprocessing.get_context("fork").Pool(jobs) as pool:
        return pool.starmap(point_numbers, [(p, flights) for p in points])


def table(points):
    rows = [f"{'margin m':>9}{'accel m/s^2':>13}{'delay s':>9}{'memory s':>10}{'contact-free':>14}{'RMSE m/s':>10}"]
    for p in points:
        rmse = "-" if p["rmse_mps"] is None else f"{p['rmse_mps']:.2f}"
        memory = "none" if p["memory_time"] is None else f"{p['memory_time']:g}"
        rows.append(f"{p['margin']:>9g}{p['accel']:>13g}{p['delay']:>9g}{memory:>10}{p['contact_free']:>9}/{p['flights']:<4}{rmse:>10}")
    return "\n".join(rows)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    p.error = runs.fail
    p.add_argument("--flights", type=runs.POSITIVE_INT, default=FLIGHTS, help=f"flights per point (default {FLIGHTS})")
    p.add_argument("--jobs", type=runs.POSITIVE_INT, default=1, help="points flown at a time, a process each")
    p.add_argument("--json", help="write the table here (results/filter-search.json is the committed one)")
    try:
        args = p.parse_args(argv)
        points = search(args.flights, args.jobs)
        print(table(points))
        best = best_point(points)
        print(f"best: margin {best['margin']:g} m, accel {best['accel']:g} m/s^2, delay {best['delay']:g} s, "
              f"memory {best['memory_time']} s (prevention.PREVENTION: {prevention.PREVENTION}; the commanded "
              f"preset's memory_time: {room.COMMANDED['memory_time']:g} s)")
        if args.json:
            command = "python -m real_room.filter_search" + (f" --flights {args.flights}" if args.flights != FLIGHTS else "")
            runs.write_json(args.json, {"command": f"{command} --json {args.json}", "grid": GRID,
                                        "seeds": [SEARCH_SEEDS, SEARCH_SEEDS + args.flights - 1],
                                        "points": points, "best": best})
        return 0
    except runs.BadInput as e:
        return runs.report_bad_input("real_room.filter_search", e)


if __name__ == "__main__":
    sys.exit(main())
