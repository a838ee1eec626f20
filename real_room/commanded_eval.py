"""The commanded-flight test: python -m real_room.commanded_eval [--checkpoint FILE] [--json FILE]

Every controller flies the same 20 flights of each row of ROWS in the commanded environment
(real_room/commanded.py): the PD flying the command as it is (no prevention), the PD behind the
rule-based filter (controllers/prevention.py), and the policy of a checkpoint (default
pretrained/commanded.npz). A flight's numbers: contact-free; its closest approach to what the row
flies at (the centre's distance to its surface); drift from the start and mean speed (hover); the
mean speed along the wall (slide); the velocity's RMSE against the command once the stick has held
for 1 s and nothing is within 2 m (sticks); the mean |yaw rate|.
"""
import argparse
import math
import os
import sys

import numpy as np

import runs

if __name__ == "__main__":
    runs.start("real_room.commanded_eval")   # before env.py imports mujoco: a bad MUJOCO_GL is one line
import env as quadenv  # noqa: E402
import evaluate  # noqa: E402
from controllers import pd  # noqa: E402
from real_room import commanded  # noqa: E402
from real_room import world as quadworld  # noqa: E402
from real_room.train import env_of  # noqa: E402

SEEDS = 4000           # flight i of row r starts with seed 4000 + 100 r + i: no other test's
FLIGHTS = 20
SHIPPED = os.path.join(runs.ROOT, "pretrained", "commanded.npz")
OPEN = 2.0             # m: "nothing near" for the RMSE, the centre's distance to every surface
ROUGH = {"gust": 4.0, "mass": 1.15}   # rough air: the stress test's gusts, 15 % more mass
# row: (seconds, world, what it flies at); its start and command: row_start
ROWS = {
    "hover": (20.0, {}, None),
    "wall at 1 m/s": (12.0, {}, "wall"),
    "wall at 2 m/s": (12.0, {}, "wall"),
    "30 deg onto a wall": (8.0, {}, "wall"),
    "pillar at 1 m/s": (12.0, {"pillars": 1, "pillar_radius": 0.2}, "pillar"),
    "sticks, 4 pillars": (40.0, {"pillars": 4}, None),
    "sticks, rough air": (40.0, {"pillars": 4, **ROUGH}, None),
    "hover, 8 pillars": (20.0, {"pillars": 8}, None),
    "sticks, 8 pillars": (40.0, {"pillars": 8}, None),
    "sticks, room 6 x 6 m": (40.0, {"room": 3.0}, None),
    "sticks, room 14 x 14 m": (40.0, {"room": 7.0}, None),
    "sticks, wind 4 m/s": (40.0, {"wind": 4.0}, None),
}
CONTROLLERS = ("pd", "filter", "policy")
# what learning must show against the tuned rule, judged on the median of the policy's seeds: more
# in rough air, where the rule cannot get through; nowhere more than one flight fewer; as close a flight
GOAL = {"row": "sticks, rough air", "contact_free": 18, "fewer_at_most": 1, "rmse_within_mps": 0.05}


def level(yaw):
    return {"vel": [0, 0, 0], "angvel": [0, 0, 0], "quat": quadenv.yaw_quat(yaw)}


def row_start(row, rng):
    """(reset options with the command, the wall's inward normal or the pillar's centre) of one
    flight: level and still at 2 to 3 m, facing a random way, the command in its heading frame."""
    yaw, z, half_width = rng.uniform(-math.pi, math.pi), rng.uniform(2.0, 3.0), quadenv.ROOM_HALF_WIDTH
    normal = np.array([(1, 0), (-1, 0), (0, 1), (0, -1)][rng.integers(4)], float)   # towards the wall
    along = np.array([-normal[1], normal[0]])
    if row.startswith("wall"):        # 3.5 m from a wall, straight at it
        xy = normal * (half_width - 3.5) + along * rng.uniform(-2.0, 2.0)
        return dict(level(yaw), pos=[*xy, z], command=[*pd.turn(normal * float(row[8]), -yaw), 0.0]), normal
    if row.startswith("30 deg"):      # 1 m from a wall near a corner, at 30 deg onto it along it
        xy = normal * (half_width - 1.0) - along * (half_width - 1.0)
        heading = along * math.cos(math.radians(30)) + normal * math.sin(math.radians(30))
        return dict(level(yaw), pos=[*xy, z], command=[*pd.turn(heading, -yaw), 0.0]), normal
    if row.startswith("pillar"):      # a pillar 2.5 m ahead of the centre
        xy = rng.uniform(-1.0, 1.0, 2)
        return dict(level(yaw), pos=[*xy, z], command=[1.0, 0.0, 0.0]), xy + pd.turn([2.5, 0.0], yaw)
    return {"init": "test", "command": [0.0, 0.0, 0.0]}, None


def clearance(env, pos):
    """m from the centre to the nearest surface of the room: walls, floor, ceiling, pillars."""
    gaps = [env.half_width - abs(pos[0]), env.half_width - abs(pos[1]), pos[2], quadenv.ROOM_HEIGHT - pos[2]]
    if env.world is not None:
        gaps += [math.hypot(pos[0] - x, pos[1] - y) - r for (x, y), r in
                 zip(env.world.episode["pillars"], env.world.episode["pillar_radii"])]
    return min(gaps)


def fly(env, make, row, seed):
    """One flight of a row: its numbers (flight_numbers)."""
    seconds, _, target = ROWS[row]
    rng = np.random.default_rng(seed)
    options, aim = row_start(row, rng)
    if target == "pillar":
        env.world.pinned = [aim]
    obs, info = env.reset(seed=seed, options=options)
    controller, start, held, trace = make(seed), info["pos"], 0.0, []
    sticks = row.startswith("sticks")
    for _ in range(round(seconds / env.dt)):
        if sticks and held <= 0.0:                           # the pilot moves the stick
            env.set_command(commanded.random_stick(rng))
            held, since = rng.uniform(*commanded.HOLD_S), -env.dt   # reaches the observation next
        obs, _, crashed, _, info = env.step(controller(obs))
        held -= env.dt
        since = since + env.dt if sticks else seconds
        trace.append((info["pos"], commanded.heading_velocity(info["vel"], info["yaw"]), info["command"],
                      since, info["angvel"][2]))
        if crashed:
            break
    return flight_numbers(env, row, aim, start, trace, crashed)


def flight_numbers(env, row, aim, start, trace, crashed):
    """A flight's numbers from its trace [(pos, heading-frame velocity, command, s since the stick
    moved, yaw rate)]: contact-free, yaw rate, drift, speed; per row closest and along; sticks' errors."""
    pos, vel, command = (np.array([t[k] for t in trace]) for k in range(3))
    numbers = {"contact_free": not crashed, "yaw_rate_dps": math.degrees(np.mean(np.abs([t[4] for t in trace]))),
               "drift_m": float(np.linalg.norm(pos[-1] - start)), "mean_speed": float(np.mean(np.linalg.norm(vel, axis=1)))}
    if ROWS[row][2] == "wall":        # the wall at the centre's distance: half width less the offset
        numbers["closest_m"] = float(min(env.half_width - p[:2] @ aim for p in pos))
        numbers["along_mps"] = abs(along_speed(pos, env.dt, np.array([-aim[1], aim[0]])))
    if ROWS[row][2] == "pillar":
        numbers["closest_m"] = float(min(math.hypot(*(p[:2] - aim)) for p in pos) - env.world.episode["pillar_radii"][0])
    settled = [k for k, t in enumerate(trace) if row.startswith("sticks") and t[3] >= 1.0
               and clearance(env, t[0]) >= OPEN]
    if settled:
        numbers["squared_errors"] = [float(np.sum((vel[k] - command[k]) ** 2)) for k in settled]
    return numbers


def along_speed(pos, dt, along):
    """Mean speed (m/s) along a wall, from the flight's positions, after its first second."""
    skip = min(len(pos) - 1, round(1.0 / dt))
    return float((pos[-1][:2] - pos[skip][:2]) @ along / max(dt, (len(pos) - 1 - skip) * dt))


def summarise(flights):
    """A row's cell for one controller: contact-free of N, medians of closest approach and drift, the
    worst drift, means of speed along the wall and yaw rate, the RMSE over every settled decision."""
    cell = {"contact_free": sum(f["contact_free"] for f in flights), "flights": len(flights),
            "drift_m": float(np.median([f["drift_m"] for f in flights])),
            "worst_drift_m": float(max(f["drift_m"] for f in flights)),
            "mean_speed": float(np.mean([f["mean_speed"] for f in flights])),
            "yaw_rate_dps": float(np.mean([f["yaw_rate_dps"] for f in flights]))}
    for key in ("closest_m", "along_mps"):
        if key in flights[0]:
            cell[key] = float(np.median([f[key] for f in flights]) if key == "closest_m"
                              else np.mean([f[key] for f in flights]))
    errors = [e for f in flights for e in f.get("squared_errors", [])]
    if errors:
        cell["rmse_mps"] = float(math.sqrt(np.mean(errors)))
    return cell


def commanded_test(controllers, flights=FLIGHTS, rows=tuple(ROWS)):
    """{row: {controller: cell}}; controllers: {name: (factory(seed) -> controller, env kwargs)},
    every one flying the same starts in each row's world."""
    cells = {}
    for row in rows:
        world, first = ROWS[row][1], SEEDS + 100 * list(ROWS).index(row)
        cells[row] = {}
        for name, (make, kwargs) in controllers.items():
            env = env_of(kwargs, quadworld.World(world) if world else None)
            seeds = range(first, first + flights)
            cells[row][name] = summarise([fly(env, make, row, seed) for seed in seeds])
    return cells


def controllers_of(names, agent):
    """{name: (factory, env kwargs)}: the baselines fly the policy's environment with no learned
    residual, the setpoint the command as it is or as the filter caps it."""
    own = dict(agent.env_kwargs, residual=0.0)
    env = env_of(own)
    makers = {"pd": (lambda seed: commanded.as_is(env), own), "filter": (lambda seed: commanded.filtered(env), own),
              "policy": (lambda seed: evaluate.agent_controller(agent), agent.env_kwargs)}
    return {name: makers[name] for name in names}


def explain(agent, seed=SEEDS + 100):
    """The first flight of "wall at 1 m/s", a line each 0.2 s near the wall: the nearest ray, the
    command, the filter's setpoint and the policy's, the velocity, and the reward's tracking and
    clearance terms: what the drone weighs as it refuses the wall."""
    env = env_of(agent.env_kwargs)
    options, normal = row_start("wall at 1 m/s", np.random.default_rng(seed))
    obs, info = env.reset(seed=seed, options=options)
    lines = ["  t s  nearest ray m   command                 its base setpoint       policy's setpoint"
             "       velocity                tracking  clearance"]
    for k in range(round(8.0 / env.dt)):
        a = agent.act(obs)
        base, mine = env.setpoint(np.zeros(3)), env.setpoint(a)
        obs, _, crashed, _, info = env.step(a)
        v, near = commanded.heading_velocity(info["vel"], info["yaw"]), min(info["ranges"])
        if k % round(0.2 / env.dt) == 0 and near < 2.0:
            vec = lambda x: "(" + ", ".join(f"{c:+.2f}" for c in x) + ")"
            t = info["reward_terms"]
            lines.append(f"{(k + 1) * env.dt:5.1f}  {near:13.2f}   {vec(info['command'])}  {vec(base)}  {vec(mine)}  "
                         f"{vec(v)}  {t['tracking']:8.3f}  {t['clearance']:9.3f}")
        if crashed:
            lines.append(f"touched the {evaluate.touched(env)}")
            break
    return "\n".join(lines)


def cell_text(cell, row):
    """'20/20, closest 0.45 m': the numbers the row asks for (hover: drift and speed; 30 deg: the
    speed along the wall; sticks: RMSE and yaw rate), here and in RESULTS.md."""
    parts = [f"{cell['contact_free']}/{cell['flights']}"]
    if row.startswith("hover"):
        parts.append(f"drift {cell['drift_m']:.2f} m (worst {cell['worst_drift_m']:.2f}), {cell['mean_speed']:.2f} m/s")
    if "closest_m" in cell:
        parts.append(f"closest {cell['closest_m']:.2f} m")
    if row.startswith("30 deg"):
        parts.append(f"along {cell['along_mps']:.2f} m/s")
    if "rmse_mps" in cell:
        parts.append(f"RMSE {cell['rmse_mps']:.2f} m/s, yaw {cell['yaw_rate_dps']:.1f} deg/s")
    return ", ".join(parts)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    p.error = runs.fail
    p.add_argument("--checkpoint", default=SHIPPED, help="the policy (default pretrained/commanded.npz)")
    p.add_argument("--controller", default=",".join(CONTROLLERS), help=f"comma list of {', '.join(CONTROLLERS)}")
    p.add_argument("--flights", type=runs.POSITIVE_INT, default=FLIGHTS, help="flights per row")
    p.add_argument("--row", choices=ROWS, help="fly only this row")
    p.add_argument("--json", help="write the cells to this file")
    p.add_argument("--explain", action="store_true", help="trace the policy's first flight at a wall: the rays, "
                   "the setpoints and the reward's terms as it refuses it")
    args = p.parse_args(argv)
    args.names = [c for c in args.controller.split(",") if c]
    if not args.names or any(c not in CONTROLLERS for c in args.names):
        runs.fail(f"argument --controller: a comma list of {', '.join(CONTROLLERS)}, got {args.controller!r}")
    return args


def main(argv=None):
    try:
        args = parse_args(argv)
        agent = evaluate.load_agent(args.checkpoint, env_of)
        if agent.env_kwargs.get("reward") != "commanded":
            runs.fail(f"{args.checkpoint}: not a commanded-flight policy (python -m real_room.train --preset commanded)")
        if args.explain:
            print(explain(agent))
            return 0
        cells = commanded_test(controllers_of(args.names, agent), args.flights, (args.row,) if args.row else tuple(ROWS))
        width = max(map(len, ROWS)) + 2
        print(f"{'row':<{width}}" + "".join(f"{n:>44}" for n in args.names))
        for row, cell in cells.items():
            print(f"{row:<{width}}" + "".join(f"{cell_text(cell[n], row):>44}" for n in args.names))
        if args.json:
            runs.write_json(args.json, cells)
        return 0
    except runs.BadInput as e:
        return runs.report_bad_input("real_room.commanded_eval", e)


if __name__ == "__main__":
    sys.exit(main())
