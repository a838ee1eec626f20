"""Evaluate a trained policy as the paper does (IV.C, V.B): python evaluate.py

10 test episodes from Table III starts on fixed seeds, for the agent and for a random
controller (rotor commands ~ N(0.5, 0.3), V.B) or the range PD on the same seeds; one table in
the terminal, and four figures (figures.py): fig8_*.png, roll, pitch, yaw and eq. (10) over the
first flight (Fig. 8); fig7_*.png, each flight's time and return (Fig. 7); rotors_*.png, the rotor
commands of the first flight; trajectories_*.png, every flight's path in the room. The bar every
table of the repository judges by is here: summarise() and passes_bar().
"""
import argparse
import math
import os
import sys

import numpy as np

import runs

if __name__ == "__main__":
    runs.start("evaluate.py")   # before env.py imports mujoco: a bad MUJOCO_GL is one line
import ddpg_numpy as dd  # noqa: E402
import env as quadenv  # noqa: E402
import figures  # noqa: E402

TEST_SEEDS = 1000              # test episode i uses seed 1000 + i (Table III starts)
WALL_SEEDS = 2000              # wall scenario episode i uses seed 2000 + i
EPISODES = {"test": 10, "wall": 50}    # IV.C: 10 test runs; the wall scenario: 50
RANDOM_MEAN, RANDOM_STD = 0.5, 0.3     # V.B: the random controller's N(0.5, 0.3)
WALL_DISTANCE, WALL_SPEED = 1.5, 1.0   # wall scenario: start 1.5 m away, flying at it at 1 m/s
PRETRAINED = os.path.join(runs.ROOT, "pretrained", "improved.npz")
CONTROLLERS = ("agent", "random", "pd")
BAR = {"roll_deg": 5.0, "pitch_deg": 5.0, "yaw_rate_dps": 30.0}   # the nominal bar, with every start survived
WALL_SHARE = 0.9               # and at least 90 % of the wall flights contact-free (45 of 50)
GRAVITY = 9.81       # m/s^2: an acceleration asked for over GRAVITY is the tilt that gives it
SEEN = 2.9           # m: a ray reading less than this sees something (the cut-off is 3 m)
# the range PD's gains, hand-tuned on Table III starts (not on the test seeds' outcome)
PD = {"att_p": 0.6, "att_d": 0.08, "yaw_d": 0.05, "z_p": 0.12, "z_d": 0.15,
      "wall_p": 0.25, "vel_d": 0.8, "max_tilt": 0.3, "z_ref": 3.0}


# ---- a checkpoint's agent, and the environment it flies in
def env_of(kwargs):
    """The environment that env_kwargs describe (a checkpoint's agent.env_kwargs): the paper's room;
    a plug's environments are built by its own (real_room/train.py: env_of)."""
    return quadenv.QuadEnv(**kwargs)


def load_agent(path, make_env=env_of):
    """The agent of a checkpoint, checked against the environment make_env builds of its
    env_kwargs; one line if not."""
    try:
        agent = dd.DDPG.load(path)
    except dd.CheckpointError as e:
        runs.fail(str(e))
    try:
        env = make_env(agent.env_kwargs)
    except (TypeError, ValueError) as e:
        runs.fail(f"{path}: its environment settings do not build an environment here ({e}); a policy "
                  "of the real room flies in python -m real_room.stress --checkpoint FILE")
    if env.obs_dim != agent.obs_dim or env.act_dim != agent.act_dim:
        runs.fail(f"{path}: the agent expects {agent.obs_dim} inputs, its environment gives {env.obs_dim}")
    return agent


def find_checkpoint(checkpoint, run, shipped):
    """(path, folder): the checkpoint file if given, else the run's (or runs/latest's) kept
    checkpoint (checkpoint_of), else the shipped model."""
    if checkpoint:
        return checkpoint, os.path.dirname(os.path.abspath(checkpoint))
    if run is None:
        latest = os.path.join("runs", "latest")
        if os.path.isfile(latest) and not os.path.islink(latest):
            run = open(latest).read().strip()
        elif os.path.exists(latest):
            run = os.path.realpath(latest)
    if run is not None:
        return checkpoint_of(run), run
    if os.path.isfile(shipped):
        print(f"no run of your own yet: evaluating the shipped model {shipped}")
        return shipped, os.path.join("runs", "pretrained-eval")
    runs.fail("nothing to evaluate: train first with  python train.py --episodes 2000")


def checkpoint_of(run):
    """A run folder's best.npz (the kept policy), else its checkpoint.npz (the last)."""
    if not os.path.isdir(run):
        runs.fail(f"{run}: no such run folder")
    for name in ("best.npz", "checkpoint.npz"):
        if os.path.isfile(os.path.join(run, name)):
            return os.path.join(run, name)
    runs.fail(f"{run}: no best.npz or checkpoint.npz in it")


# ---- controllers: obs (S,) -> action (4,); each comes with the environment it flies in
def agent_controller(agent):
    """The trained deterministic policy mu(s), no noise."""
    return lambda obs: agent.act(obs)


def random_controller(rng):
    """V.B: each rotor command ~ N(0.5, 0.3), clipped to [0, 1] by the environment."""
    return lambda obs: rng.normal(RANDOM_MEAN, RANDOM_STD, 4)


def pd_controller(dt):
    """The range PD, a yardstick past the paper: obs (S,) -> rotor commands (4,), a decision every
    dt s, a cascade PD from the observation alone: its height from the down and up rays, the walls
    from the four plate-edge rays. Both layouts begin with the same 6 rays, so it flies either."""
    k, memory = PD, {}

    def act(obs):
        R, r = obs[:9], obs[15:21]                            # r: +x -x +y -y up down
        tilt = R[8]                                           # R22: cos of the tilt
        z = r[5] * tilt if r[5] < SEEN else (6.0 - r[4] * tilt if r[4] < SEEN else k["z_ref"])
        prev = memory.get("prev", (z, r))
        vz = (z - prev[0]) / dt                               # height rate from the ranges
        # velocity toward each wall from the change of its range; 0 where nothing is seen
        seen = (r[:4] < SEEN) & (prev[1][:4] < SEEN)
        dr = np.where(seen, (r[:4] - prev[1][:4]) / dt, 0.0)
        vx, vy = (dr[1] - dr[0]) / 2, (dr[3] - dr[2]) / 2
        memory["prev"] = (z, r.copy())
        # outer loop: push away from near walls, damp the seen velocity
        ax = k["wall_p"] * (r[0] - r[1]) - k["vel_d"] * vx
        ay = k["wall_p"] * (r[2] - r[3]) - k["vel_d"] * vy
        pitch_ref = np.clip(ax / GRAVITY, -k["max_tilt"], k["max_tilt"])   # +pitch tilts thrust to +x
        roll_ref = np.clip(-ay / GRAVITY, -k["max_tilt"], k["max_tilt"])   # +roll tilts thrust to -y
        T = (quadenv.HOVER_COMMAND + k["z_p"] * (k["z_ref"] - z) - k["z_d"] * vz) / max(tilt, 0.7)
        return pd_inner_loop(obs, roll_ref, pitch_ref, T)    # height PD on the collective T
    return act


def pd_inner_loop(obs, roll_ref, pitch_ref, T):
    """Attitude PD and yaw-rate damping from R and the gyro, mixed about the collective T into
    rotor commands (4,); rotors 1..4 sit at +x+y, -x+y, -x-y, +x-y (quad.xml)."""
    k, omega = PD, obs[12:15]
    roll, pitch, _ = quadenv.euler_zyx(obs[:9])
    tau_r = k["att_p"] * (roll_ref - roll) - k["att_d"] * omega[0]
    tau_p = k["att_p"] * (pitch_ref - pitch) - k["att_d"] * omega[1]
    tau_y = -k["yaw_d"] * omega[2]
    # mixer: roll torque ~ sum y_i f_i, pitch torque ~ -sum x_i f_i, yaw: rotors 1, 3 +
    return np.array([T + tau_r - tau_p + tau_y, T + tau_r + tau_p - tau_y,
                     T - tau_r + tau_p + tau_y, T - tau_r - tau_p - tau_y])


def baseline_factory(name):
    """factory(seed) -> controller for the random controller or the range PD; each flies the
    paper's environment, a decision per 0.01 s step."""
    if name == "random":
        return lambda seed: random_controller(np.random.default_rng(seed))
    return lambda seed: pd_controller(0.01)   # s per decision: quad.xml's timestep


# ---- starts
def wall_start(rng):
    """Level, 1.5 m from a random wall, random height in [2, 4] m, 1 m/s straight at it."""
    normal = [np.array(v, float) for v in ((1, 0), (-1, 0), (0, 1), (0, -1))][rng.integers(4)]
    along = np.array([-normal[1], normal[0]]) * rng.uniform(-2.0, 2.0)
    xy = normal * (quadenv.ROOM_HALF_WIDTH - WALL_DISTANCE) + along
    return {"pos": [xy[0], xy[1], rng.uniform(2.0, 4.0)],
            "vel": [WALL_SPEED * normal[0], WALL_SPEED * normal[1], 0.0], "angvel": [0, 0, 0],
            "quat": quadenv.yaw_quat(rng.uniform(-math.pi, math.pi))}


def start_options(scenario, seed):
    if scenario == "test":
        return {"init": "test"}
    return wall_start(np.random.default_rng(seed))


# ---- one episode
def run_episode(env, controller, seed, options, trace=False):
    """Fly one episode; per-episode numbers (and per-step traces if asked)."""
    obs, info = env.reset(seed=seed, options=options)
    start = info["pos"]
    steps = {"roll": [], "pitch": [], "yaw": [], "yaw_rate": [], "reward": [], "rotors": [],
             "pos": [start], "speed": [], "wall": [], "near_start": []}
    total, paper_total, terminated = 0.0, 0.0, False
    while True:
        a = controller(obs)
        obs, r, terminated, truncated, info = env.step(a)
        total += r
        paper_total += info["paper_reward"]           # eq. (10), whatever the agent trained on
        for k in ("roll", "pitch", "yaw"):
            steps[k].append(info[k])
        steps["yaw_rate"].append(info["angvel"][2])
        steps["reward"].append(info["paper_reward"])  # eq. (10) of this decision
        steps["rotors"].append(env.data.ctrl.copy())
        steps["pos"].append(info["pos"])
        steps["speed"].append(float(np.linalg.norm(info["vel"])))
        steps["wall"].append(env.half_width - max(abs(info["pos"][0]), abs(info["pos"][1])))
        steps["near_start"].append(float(np.linalg.norm(info["pos"] - start)) < 1.0)
        if terminated or truncated:
            break
    n = len(steps["roll"])
    result = {"seed": seed, "survived": bool(truncated and not terminated), "crashed": bool(terminated),
              "time": n * env.dt, "return": total, "paper_return": paper_total,
              "mean_abs_roll": math.degrees(np.mean(np.abs(steps["roll"]))),
              "mean_abs_pitch": math.degrees(np.mean(np.abs(steps["pitch"]))),
              "mean_abs_yaw_rate": math.degrees(np.mean(np.abs(steps["yaw_rate"]))),
              "closest_wall": float(min(steps["wall"])), "mean_speed": float(np.mean(steps["speed"])),
              "near_start_share": float(np.mean(steps["near_start"])), "crash_pos": None}
    result["path"] = np.array(steps["pos"])             # (n + 1, 3), for the 3D figure
    if terminated:
        result["crash_pos"] = [float(x) for x in info["pos"]]
        result["touched"] = touched(env)
    if trace:
        result["trace"] = {k: np.array(v) for k, v in steps.items()}
    return result


def touched(env):
    """What the drone touches now, by kind: "wall", "floor", "ceiling", "pillar" (the room's geoms
    in contact with it, joined by commas), or "" with no contact (it left the room, or its
    physics failed)."""
    quad = env.model.body("quad").id
    kinds = {env.model.geom(g).name.rstrip("0123456789").split("_")[0]       # wall_px -> wall
             for pair in env.data.contact.geom[:env.data.ncon] for g in pair
             if env.model.geom_bodyid[g] != quad}
    return ", ".join(sorted(kinds))


def summarise(results):
    """The numbers of a set of flights (run_episode's): the table's row for one controller, and the
    validation's and every results file's, under these names."""
    mean = lambda k: float(np.mean([r[k] for r in results]))
    return {"episodes": len(results), "survived": sum(r["survived"] for r in results),
            "mean_time_s": mean("time"), "mean_return": mean("return"),
            "mean_paper_return": mean("paper_return"),
            "mean_abs_roll_deg": mean("mean_abs_roll"), "mean_abs_pitch_deg": mean("mean_abs_pitch"),
            "mean_abs_yaw_rate_dps": mean("mean_abs_yaw_rate"),
            "closest_wall_m": float(min(r["closest_wall"] for r in results)),
            "crashes": sum(r["crashed"] for r in results), "mean_speed": mean("mean_speed"),
            "near_start_share": mean("near_start_share")}


def passes_bar(test, wall=None, wall_share=WALL_SHARE):
    """The bar, on summaries of flights: every test flight survived, its mean |roll| and |pitch|
    (deg) and |yaw rate| (deg/s) under BAR; and, given wall flights, at least wall_share of them
    contact-free."""
    level = (test["survived"] == test["episodes"] and test["mean_abs_roll_deg"] < BAR["roll_deg"]
             and test["mean_abs_pitch_deg"] < BAR["pitch_deg"] and test["mean_abs_yaw_rate_dps"] < BAR["yaw_rate_dps"])
    return bool(level and (wall is None or wall["survived"] >= wall_share * wall["episodes"]))


def evaluate(controllers, scenario, episodes):
    """controllers: {name: (controller factory(seed), env)} -> ({name: summary}, {name: results})."""
    base = TEST_SEEDS if scenario == "test" else WALL_SEEDS
    summaries, all_results = {}, {}
    for name, (make, env) in controllers.items():
        results = [run_episode(env, make(base + i), base + i, start_options(scenario, base + i),
                               trace=(i == 0)) for i in range(episodes)]
        summaries[name], all_results[name] = summarise(results), results
    return summaries, all_results


# ---- output
COLUMNS = [("survived", "survived", "{}/{}"), ("mean_time_s", "time s", "{:.2f}"),
           ("mean_paper_return", "eq.10 ret", "{:.0f}"), ("mean_abs_roll_deg", "|roll|", "{:.1f}"),
           ("mean_abs_pitch_deg", "|pitch|", "{:.1f}"), ("mean_abs_yaw_rate_dps", "|yaw rate|", "{:.0f}"),
           ("closest_wall_m", "wall m", "{:.2f}"), ("crashes", "crashes", "{}"),
           ("mean_speed", "speed m/s", "{:.2f}"), ("near_start_share", "<1 m start", "{:.0%}")]


def table(summaries):
    head = f"{'controller':<10}" + "".join(f"{label:>12}" for _, label, _ in COLUMNS)
    lines = [head, "-" * len(head)]
    for name, s in summaries.items():
        cells = [(fmt.format(s[k], s["episodes"]) if k == "survived" else fmt.format(s[k]))
                 for k, _, fmt in COLUMNS]
        lines.append(f"{name:<10}" + "".join(f"{c:>12}" for c in cells))
    return "\n".join(lines)


def shown_path(path):
    """path relative to the working folder when it lies inside it, for titles."""
    rel = os.path.relpath(os.path.abspath(path))
    return path if rel.startswith("..") else rel


def has_display():
    """False on Linux without an X or Wayland display (elsewhere the window system decides)."""
    return not sys.platform.startswith("linux") or bool(os.environ.get("DISPLAY")
                                                        or os.environ.get("WAYLAND_DISPLAY"))


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    p.error = runs.fail
    add = p.add_argument
    add("--run", help="run folder (default: runs/latest, else the shipped model)")
    add("--checkpoint", help="a checkpoint file to evaluate instead of a run")
    add("--controller", default="agent,random",
        help=f"comma list of {', '.join(CONTROLLERS)} (default agent,random)")
    add("--scenario", default="test", choices=EPISODES, help="test: Table III starts; wall: 1.5 m from a wall at 1 m/s")
    add("--episodes", type=runs.POSITIVE_INT, help="episodes per controller (test 10, wall 50)")
    add("--max-steps", type=runs.POSITIVE_INT, default=quadenv.MAX_STEPS, help="episode cap in 0.01 s steps (20 s)")
    add("--out", help="folder for the figures (default: the run's folder)")
    add("--json", help="write the table's numbers to this file")
    add("--no-figures", action="store_true", help="only the table")
    add("--show", action="store_true", help="also open the figures in a window")
    args = p.parse_args(argv)
    args.names = [c for c in args.controller.split(",") if c]
    bad = [c for c in args.names if c not in CONTROLLERS]
    if bad or not args.names:
        runs.fail(f"argument --controller: unknown {bad[0] if bad else ''!r} (choose from {', '.join(CONTROLLERS)})")
    if args.show and not has_display():    # found before any work, not after it
        runs.fail("--show needs a display, and none was found (DISPLAY is not set)")
    args.episodes = args.episodes or EPISODES[args.scenario]
    return args


def build_controllers(args, make_env=env_of):
    """({name: (factory(seed) -> controller, env)}, figure folder, agent label); the random
    and PD controllers fly the paper's environment."""
    controllers, out, label = {}, args.out, None
    layout = "a"
    if "agent" in args.names:
        path, run = find_checkpoint(args.checkpoint, args.run, PRETRAINED)
        agent = load_agent(path, make_env)
        kwargs = dict(agent.env_kwargs, max_steps=args.max_steps)
        layout = kwargs["layout"]
        controllers["agent"] = (lambda seed: agent_controller(agent), make_env(kwargs))
        out = out or run
        label = f"{shown_path(path)} ({kwargs['reward']} reward)"   # figure titles
        print(f"agent: {label}")
    for name in ("random", "pd"):
        if name in args.names:
            controllers[name] = (baseline_factory(name), quadenv.QuadEnv(layout=layout, max_steps=args.max_steps))
    return controllers, out or os.path.join("runs", "eval"), label


def main(argv=None, make_env=env_of, program="evaluate.py"):
    """Evaluate; make_env: the environment of a checkpoint's env_kwargs (a plug's, for its policies)."""
    try:
        args = parse_args(argv)
        controllers, out, label = build_controllers(args, make_env)
        summaries, results = evaluate(controllers, args.scenario, args.episodes)
        print(f"{args.scenario} scenario, {args.episodes} episodes of up to {args.max_steps * 0.01:g} s")
        print(table(summaries))
        if args.json:
            runs.write_json(args.json, summaries)
        if not args.no_figures:
            os.makedirs(out, exist_ok=True)
            for path, what in figures.save_figures(results, out, args.scenario, BAR, args.show, label):
                print(f"wrote {path}: {what}")
        return 0
    except runs.BadInput as e:
        return runs.report_bad_input(program, e)


if __name__ == "__main__":
    try:
        sys.exit(main())
    except BrokenPipeError:          # the reader of the output left (| head): stop quietly
        sys.stdout = open(os.devnull, "w")
        sys.exit(1)
