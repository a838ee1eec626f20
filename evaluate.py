"""Evaluate a trained policy as the paper does (IV.C, V.B): python evaluate.py

10 test episodes from Table III starts on fixed seeds, for the agent and for a random
controller (rotor commands ~ N(0.5, 0.3), V.B) on the same seeds; figures analogous
to Fig. 7 and Fig. 8, rotor commands over time, and one table in the terminal.
"""
import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import math
import sys

import numpy as np

import ddpg_numpy as dd
import runs

if __name__ == "__main__":
    runs.import_mujoco_or_exit("evaluate.py")   # a bad MUJOCO_GL: one line, before any work
import env as quadenv

TEST_SEEDS = 1000              # test episode i uses seed 1000 + i (Table III starts)
WALL_SEEDS = 2000              # wall scenario episode i uses seed 2000 + i
EPISODES = {"test": 10, "wall": 50}    # IV.C: 10 test runs; the wall scenario: 50
RANDOM_MEAN, RANDOM_STD = 0.5, 0.3     # V.B: the random controller's N(0.5, 0.3)
WALL_DISTANCE, WALL_SPEED = 1.5, 1.0   # wall scenario: start 1.5 m away, flying at it at 1 m/s
PRETRAINED = os.path.join(os.path.dirname(os.path.abspath(__file__)), "pretrained", "improved.npz")
CONTROLLERS = ("agent", "random", "pd")


# ---- controllers: obs (S,) -> action (4,); each comes with the environment it flies in
def agent_controller(agent):
    """The trained deterministic policy mu(s), no noise."""
    return lambda obs: agent.act(obs)


def random_controller(rng):
    """V.B: each rotor command ~ N(0.5, 0.3), clipped to [0, 1] by the environment."""
    return lambda obs: rng.normal(RANDOM_MEAN, RANDOM_STD, 4)


# PD gains, hand-tuned on Table III starts (not on the test seeds' outcome)
PD = {"att_p": 0.6, "att_d": 0.08, "yaw_d": 0.05, "z_p": 0.12, "z_d": 0.15,
      "wall_p": 0.25, "vel_d": 0.8, "max_tilt": 0.3, "z_ref": 3.0}


def pd_controller(dt):
    """Cascade PD from the observation only (the classical baseline of the related work):
    height from the down/up rangefinders, walls from the four plate-edge rangefinders,
    attitude from R, rates from the gyro. Rotors 1..4 sit at +x+y, -x+y, -x-y, +x-y.
    Both layouts begin with the same 6 rays, so it flies either."""
    g, k, memory = 9.81, PD, {}

    def act(obs):
        R, omega, r = obs[:9], obs[12:15], obs[15:21]        # r: +x -x +y -y up down
        roll, pitch, _ = quadenv.euler_zyx(R)
        tilt = R[8]                                           # R22: cos of the tilt
        z = r[5] * tilt if r[5] < 2.9 else (6.0 - r[4] * tilt if r[4] < 2.9 else k["z_ref"])
        prev = memory.get("prev", (z, r))
        vz = (z - prev[0]) / dt                               # height rate from the ranges
        # velocity toward each wall from the change of its range; 0 where nothing is seen
        seen = (r[:4] < 2.9) & (prev[1][:4] < 2.9)
        dr = np.where(seen, (r[:4] - prev[1][:4]) / dt, 0.0)
        vx, vy = (dr[1] - dr[0]) / 2, (dr[3] - dr[2]) / 2
        memory["prev"] = (z, r.copy())
        # outer loop: push away from near walls, damp the seen velocity
        ax = k["wall_p"] * (r[0] - r[1]) - k["vel_d"] * vx
        ay = k["wall_p"] * (r[2] - r[3]) - k["vel_d"] * vy
        pitch_ref = np.clip(ax / g, -k["max_tilt"], k["max_tilt"])   # +pitch tilts thrust to +x
        roll_ref = np.clip(-ay / g, -k["max_tilt"], k["max_tilt"])   # +roll tilts thrust to -y
        # inner loop: attitude PD, yaw-rate damping, height PD on the collective
        tau_r = k["att_p"] * (roll_ref - roll) - k["att_d"] * omega[0]
        tau_p = k["att_p"] * (pitch_ref - pitch) - k["att_d"] * omega[1]
        tau_y = -k["yaw_d"] * omega[2]
        T = (quadenv.HOVER_COMMAND + k["z_p"] * (k["z_ref"] - z) - k["z_d"] * vz) / max(tilt, 0.7)
        # mixer: roll torque ~ sum y_i f_i, pitch torque ~ -sum x_i f_i, yaw: rotors 1, 3 +
        return np.array([T + tau_r - tau_p + tau_y, T + tau_r + tau_p - tau_y,
                         T - tau_r + tau_p + tau_y, T - tau_r - tau_p - tau_y])
    return act


# ---- starts
def baseline_factory(name):
    """factory(seed) -> controller for the random controller or the PD; both fly the
    paper's environment, one decision per 0.01 s physics step."""
    if name == "random":
        return lambda seed: random_controller(np.random.default_rng(seed))
    return lambda seed: pd_controller(0.01)            # s per decision: quad.xml's timestep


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
        steps["wall"].append(quadenv.ROOM_HALF_WIDTH - max(abs(info["pos"][0]), abs(info["pos"][1])))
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
    if trace:
        result["trace"] = {k: np.array(v) for k, v in steps.items()}
    return result


def summarise(results):
    """The table's row for one controller."""
    mean = lambda k: float(np.mean([r[k] for r in results]))
    return {"episodes": len(results), "survived": sum(r["survived"] for r in results),
            "mean_time_s": mean("time"), "mean_return": mean("return"),
            "mean_paper_return": mean("paper_return"),
            "mean_abs_roll_deg": mean("mean_abs_roll"), "mean_abs_pitch_deg": mean("mean_abs_pitch"),
            "mean_abs_yaw_rate_dps": mean("mean_abs_yaw_rate"),
            "closest_wall_m": float(min(r["closest_wall"] for r in results)),
            "crashes": sum(r["crashed"] for r in results), "mean_speed": mean("mean_speed"),
            "near_start_share": mean("near_start_share")}


def evaluate(controllers, scenario, episodes):
    """controllers: {name: (controller factory(seed), env)} -> ({name: summary}, {name: results})."""
    base = TEST_SEEDS if scenario == "test" else WALL_SEEDS
    summaries, all_results = {}, {}
    for name, (make, env) in controllers.items():
        results = [run_episode(env, make(base + i), base + i, start_options(scenario, base + i),
                               trace=(i == 0)) for i in range(episodes)]
        summaries[name], all_results[name] = summarise(results), results
    return summaries, all_results


# ---- the stress test: a drone and air the policy did not train on (robust flight)
STRESS_SEEDS = 3000    # stress flight i starts from Table III with seed 3000 + i: not the
STRESS_FLIGHTS = 20    # test's (1000 on), the wall's (2000 on) nor validation's (50000 on)
STRESS = {   # condition: its world (entries of env.NOMINAL_WORLD) at the test strength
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
    "beyond: mass +35 %": {"mass": 1.35},
    "beyond: wind 6 m/s": {"wind": 6.0},
    "beyond: latency 2": {"latency": 2},
}
SHIPPED = {"improved": PRETRAINED, "robust": os.path.join(os.path.dirname(PRETRAINED), "robust.npz")}


def stress_test(controllers, flights, max_steps):
    """{condition: {controller: cell}}; every controller flies the same starts in each world.
    controllers: {name: (factory(seed) -> controller, env kwargs)}."""
    seeds = range(STRESS_SEEDS, STRESS_SEEDS + flights)
    cells = {}
    for condition, world in STRESS.items():
        cells[condition] = {}
        for name, (make, kwargs) in controllers.items():
            env = quadenv.QuadEnv(**dict(kwargs, max_steps=max_steps), world=world)
            s = summarise([run_episode(env, make(seed), seed, {"init": "test"}) for seed in seeds])
            cells[condition][name] = {"survived": s["survived"], "flights": flights, "speed": s["mean_speed"],
                                      "tilt_deg": s["mean_abs_roll_deg"] + s["mean_abs_pitch_deg"]}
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


def save_stress_figure(cells, out, seconds):
    """Survival per condition (rows) and controller (bars), as a share of the flights."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    conditions, names = list(cells), list(next(iter(cells.values())))
    fig, ax = plt.subplots(figsize=(8, 0.42 * len(conditions) + 1.6))
    height = 0.8 / len(names)
    y = np.arange(len(conditions))
    for k, name in enumerate(names):
        share = [100 * cells[c][name]["survived"] / cells[c][name]["flights"] for c in conditions]
        ax.barh(y + (k - (len(names) - 1) / 2) * height, share, height, label=name)
    ax.set_yticks(y, conditions)
    ax.invert_yaxis()
    ax.axvline(95, color="k", lw=0.8, ls="--")
    ax.set_xlim(0, 100)
    ax.set_xlabel(f"flights contact-free for {seconds:g} s (%)")
    flights = next(iter(cells["nominal"].values()))["flights"]
    ax.set_title(f"Stress test: {flights} Table III starts per condition (seeds {STRESS_SEEDS}-"
                 f"{STRESS_SEEDS + flights - 1}); dashed: 95 %", fontsize=10)
    ax.legend(loc="lower left", bbox_to_anchor=(1.0, 0.0), frameon=False)
    fig.tight_layout()
    return savefig(fig, out, "stress.png")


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


# ---- figures: each names its scenario, its controllers and the checkpoint the agent flew
SCENARIO_TITLES = {"test": "Table III test starts",
                   "wall": "wall scenario (1.5 m from a wall, flying at it at 1 m/s)"}
FIRST_FLIGHT = {"test": "first test case", "wall": "first flight"}
CONTROLLER_TEXT = {"random": "rotor commands ~ N(0.5, 0.3) (V.B)", "pd": "hand-tuned cascade PD"}
COLORS = {"agent": "tab:blue", "random": "tab:orange", "pd": "tab:green"}
CRASH_MARKERS = {"floor": "v", "wall": "s", "ceiling": "^"}   # the surface a crash hit
PER_FLIGHT_BARS = 10           # Fig. 7: one bar per flight up to this many flights, else a summary


def crash_surface(pos):
    """The surface a crash at pos (3,) hit: the nearest of floor, ceiling and the walls."""
    x, y, z = pos
    gaps = {"floor": z, "ceiling": quadenv.ROOM_HEIGHT - z,
            "wall": quadenv.ROOM_HALF_WIDTH - max(abs(x), abs(y))}
    return min(gaps, key=gaps.get)


def controller_text(name, source):
    """What a controller is, for titles; source: the agent's checkpoint."""
    return (source or "the trained policy") if name == "agent" else CONTROLLER_TEXT[name]


def controllers_line(names, source):
    return "; ".join(f"{name}: {controller_text(name, source)}" for name in names)


def survived_label(name, results):
    return f"{name}: {sum(r['survived'] for r in results)}/{len(results)} survived"


def draw_fig7(plt, all_results, scenario, source):
    """Fig. 7 analogue: time flown and eq. (10) return of every flight of every controller."""
    names = list(all_results)
    n = len(all_results[names[0]])
    flights = [r for res in all_results.values() for r in res]
    cap = max((r["time"] for r in flights if r["survived"]), default=None)   # 20 s
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8), layout="constrained")
    panels = (("time", "time flown (s)"), ("paper_return", "eq. (10) return of the flight"))
    if n <= PER_FLIGHT_BARS:
        width = 0.8 / len(names)
        for j, name in enumerate(names):
            res = all_results[name]
            x = np.arange(n) + (j - (len(names) - 1) / 2) * width
            for ax, (key, _) in zip(axes, panels):
                ax.bar(x, [r[key] for r in res], width, color=COLORS[name],
                       label=survived_label(name, res) if ax is axes[0] else None)
        first = all_results[names[0]][0]["seed"]
        for ax, (_, label) in zip(axes, panels):
            ax.set(xticks=np.arange(n), xlabel=f"flight i (seed {first} + i)", ylabel=label)
    else:
        jitter = np.random.default_rng(0).uniform(-0.18, 0.18, n)   # the same figure every time
        for ax, (key, label) in zip(axes, panels):
            values = [[r[key] for r in all_results[name]] for name in names]
            ax.boxplot(values, positions=range(len(names)), widths=0.5, showfliers=False,
                       medianprops={"color": "k"})
            for j, name in enumerate(names):
                res = all_results[name]
                alive = np.array([r["survived"] for r in res])
                v = np.array(values[j])
                ax.scatter(j + jitter[alive], v[alive], s=14, color=COLORS[name], alpha=0.7,
                           label=survived_label(name, res) if ax is axes[0] else None)
                ax.scatter(j + jitter[~alive], v[~alive], s=22, color=COLORS[name], marker="x")
            ax.set(xticks=range(len(names)), xticklabels=names, ylabel=label,
                   xlim=(-0.6, len(names) - 0.4))
        axes[0].scatter([], [], color="gray", marker="x", label="x: a flight that crashed")
    if cap is not None:
        axes[0].axhline(cap, color="k", ls=":", lw=1, label=f"episode cap, {cap:g} s", zorder=0)
    axes[0].set_ylim(0, 1.05 * (cap or max(r["time"] for r in flights)))
    axes[0].set_title("time flown (a crash ends a flight)")
    axes[1].set_title("eq. (10) return (-5000 for a crash)")
    handles, labels = axes[0].get_legend_handles_labels()
    order = sorted(range(len(labels)), key=lambda i: not labels[i].endswith("survived"))
    fig.legend([handles[i] for i in order], [labels[i] for i in order],
               loc="outside lower center", ncol=len(labels), frameon=False)
    fig.suptitle(f"Fig. 7 analogue, {SCENARIO_TITLES[scenario]}: {n} flights per controller\n"
                 f"{controllers_line(names, source)}", fontsize=11)
    return fig


def draw_fig8(plt, all_results, scenario, source, step_s):
    """Fig. 8 analogue: roll, pitch, yaw, yaw rate and eq. (10) over the first flight;
    eq. (10) per physics step of step_s seconds, so controllers of any decision rate compare."""
    names = list(all_results)
    fig, axes = plt.subplots(5, 1, figsize=(10, 11), sharex=True, layout="constrained")
    for name in names:
        first = all_results[name][0]
        tr = first["trace"]
        dt = first["time"] / len(tr["roll"])                    # s per decision
        t = np.arange(1, len(tr["roll"]) + 1) * dt               # the states after each decision
        label = f"{name}: " + (f"crashed at {first['time']:.2f} s" if first["crashed"] else "survived")
        angles = (tr["roll"], tr["pitch"], np.unwrap(tr["yaw"]), tr["yaw_rate"])
        for ax, angle in zip(axes, angles):
            ax.plot(t, np.degrees(angle), color=COLORS[name], label=label if ax is axes[0] else "")
        per_step = tr["reward"] / round(dt / step_s)            # eq. (10) per 0.01 s step
        if first["crashed"]:                                     # the -5000 of eq. (9): a marker
            per_step[-1] += quadenv.COLLISION_PENALTY / round(dt / step_s)
            axes[4].plot(t[-1], per_step[-1], "X", color=COLORS[name], ms=10, mec="k")
        axes[4].plot(t, per_step, color=COLORS[name])
    handles, labels = axes[0].get_legend_handles_labels()
    handles += axes[4].plot([], [], "X", color="gray", mec="k", ms=10)
    labels.append("crash: eq. (9) adds -5000 there (off the scale)")
    for ax, label in zip(axes, ("roll (deg)", "pitch (deg)", "yaw, unwrapped (deg)",
                                "yaw rate (deg/s, body z)", f"eq. (10) per {step_s:g} s step")):
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[4].set_xlabel("time (s)")
    axes[4].set_title("eq. (10) = (7) level + (8) ranges: up to +14 in the open, -14 per ray "
                      "within 1 m of a surface", fontsize=9)
    first = all_results[names[0]][0]
    fig.legend(handles, labels, loc="outside lower center", ncol=len(labels), frameon=False)
    fig.suptitle(f"Fig. 8 analogue, {SCENARIO_TITLES[scenario]}: {FIRST_FLIGHT[scenario]} "
                 f"(seed {first['seed']})\n{controllers_line(names, source)}", fontsize=11)
    return fig


def draw_rotors(plt, all_results, scenario, source):
    """The four rotor commands of each controller over the first flight, with hover marked."""
    names = list(all_results)
    fig, axes = plt.subplots(len(names), 1, figsize=(11, 1.2 + 2.3 * len(names)), squeeze=False,
                             sharex=True, layout="constrained")
    for ax, name in zip(axes[:, 0], names):
        first = all_results[name][0]
        rotors = first["trace"]["rotors"]
        t = np.arange(len(rotors)) * first["time"] / len(rotors)
        for i in range(4):
            ax.plot(t, rotors[:, i], lw=0.8, label=f"rotor {i + 1}")
        ax.axhline(quadenv.HOVER_COMMAND, color="k", ls="--", lw=1,
                   label=f"hover, {quadenv.HOVER_COMMAND} on all four")
        ax.set(ylabel="command (0 to 1)", ylim=(-0.05, 1.05))
        ax.set_title(f"{name}: {controller_text(name, source)}", fontsize=10)
    axes[0, 0].legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    axes[-1, 0].set_xlabel("time (s)")
    first = all_results[names[0]][0]
    fig.suptitle(f"Rotor commands, {SCENARIO_TITLES[scenario]}: {FIRST_FLIGHT[scenario]} "
                 f"(seed {first['seed']})", fontsize=11)
    return fig


def draw_paths(plt, all_results, scenario, source):
    """3D paths of every flight in the room: starts, and crashes by the surface they hit."""
    names = list(all_results)
    fig = plt.figure(figsize=(5.2 * len(names), 5.6))
    for j, name in enumerate(names):
        res = all_results[name]
        ax = fig.add_subplot(1, len(names), j + 1, projection="3d")
        for r in res:
            p = r["path"]
            ax.plot(p[:, 0], p[:, 1], p[:, 2], lw=0.8, alpha=0.8)
        starts = np.array([r["path"][0] for r in res])
        ax.scatter(*starts.T, color="k", marker="o", s=12, label="start")
        for surface, marker in CRASH_MARKERS.items():
            hits = [r["crash_pos"] for r in res if r["crash_pos"] is not None
                    and crash_surface(r["crash_pos"]) == surface]
            if hits:
                ax.scatter(*np.array(hits).T, color="red", marker=marker, s=40,
                           label=f"crash into the {surface} ({len(hits)})")
                for x, y, z in hits:          # a drop line to the floor shows where it was
                    ax.plot([x, x], [y, y], [0, z], color="red", ls=":", lw=0.8)
        ax.set(xlim=(-4.5, 4.5), ylim=(-4.5, 4.5), zlim=(0, 6),
               xlabel="x (m)", ylabel="y (m)", zlabel="z (m)")
        ax.set_box_aspect((9, 9, 6), zoom=0.85)
        ax.set_title(survived_label(name, res), fontsize=10)
        ax.legend(loc="upper left", fontsize=8)
    fig.suptitle(f"Paths in the 9 m x 9 m x 6 m room, {SCENARIO_TITLES[scenario]}\n"
                 f"{controllers_line(names, source)}", fontsize=11)
    fig.subplots_adjust(left=0.02, right=0.98, top=0.86, bottom=0.02, wspace=0.05)
    return fig


def save_figures(all_results, out, scenario, show=False, source=None):
    """fig7_*, fig8_*, rotors_* and trajectories_*.png of the flights in all_results;
    source names the agent's checkpoint in the titles."""
    import matplotlib
    if not show:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    step_s = quadenv.compile_model("a").opt.timestep          # one physics step, 0.01 s
    figures = {"fig7": draw_fig7(plt, all_results, scenario, source),
               "fig8": draw_fig8(plt, all_results, scenario, source, step_s),
               "rotors": draw_rotors(plt, all_results, scenario, source),
               "trajectories": draw_paths(plt, all_results, scenario, source)}
    paths = [savefig(fig, out, f"{name}_{scenario}.png") for name, fig in figures.items()]
    if show:
        plt.show()
    plt.close("all")
    return paths


def save_coverage_figure(out):
    """Fig. 3c/3d analogue: the rays of layouts A and B from a pose near a wall, seen from above."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(10, 5))
    for ax, layout in zip(axes, ("a", "b")):
        e = quadenv.QuadEnv(layout=layout)
        _, info = e.reset(seed=0, options={"pos": [3.3, 3.6, 3.0], "vel": [0, 0, 0],
                                           "angvel": [0, 0, 0], "quat": quadenv.yaw_quat(0.35)})
        m, d = e.model, e.data
        for name, reading in zip(quadenv.LAYOUTS[layout], info["ranges"]):
            site = m.site(name).id
            p, u = d.site_xpos[site], d.site_xmat[site].reshape(3, 3)[:, 2]   # ray along site z
            if abs(u[2]) > 0.5:
                continue                                    # up and down: not in a top view
            q = p + reading * u
            ax.plot([p[0], q[0]], [p[1], q[1]], color="tab:red" if reading < 1 else "tab:blue")
            ax.plot(*q[:2], "k.", ms=3)
        ax.axvline(4.5, color="k", lw=3), ax.axhline(4.5, color="k", lw=3)
        ax.set(xlim=(0.5, 4.7), ylim=(0.8, 4.7), aspect="equal",
               title=f"layout {layout.upper()}: {e.n_ranges} rangefinders (red: under 1 m)")
    fig.suptitle("Coverage near a corner (cf. Fig. 3c, 3d); walls at x, y = 4.5 m")
    fig.tight_layout()
    path = savefig(fig, out, "coverage.png")
    plt.close(fig)
    return path


def open_renderer(model, height, width):
    """mujoco.Renderer for an offscreen image; one line and status 2 if no OpenGL context can
    be made here (glfw without a display makes a window context but no MuJoCo one)."""
    import warnings
    import mujoco
    try:
        with warnings.catch_warnings():   # glfw warns about the missing display before failing
            warnings.simplefilter("ignore")
            return mujoco.Renderer(model, height, width)
    except Exception as e:   # no OpenGL here: say so in one line
        runs.fail(f"--gif needs an OpenGL context (try MUJOCO_GL=egl or osmesa): {type(e).__name__}")


def check_opengl():
    """Fails in one line, before any flight, if --gif could not render here."""
    import mujoco
    open_renderer(mujoco.MjModel.from_xml_string("<mujoco/>"), 8, 8).close()


def save_gif(make, env, seed, options, path, fps=25):
    """A GIF of one flight from the chase camera; needs an OpenGL context (MUJOCO_GL=egl)."""
    from PIL import Image
    renderer = open_renderer(env.model, 240, 320)
    controller, (obs, _) = make(seed), env.reset(seed=seed, options=options)
    frames, every = [], max(1, round(1 / (fps * env.dt)))
    for k in range(10**9):
        obs, _, terminated, truncated, _ = env.step(controller(obs))
        if k % every == 0:
            renderer.update_scene(env.data, camera="chase")
            frames.append(Image.fromarray(renderer.render()))
        if terminated or truncated:
            break
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=1000 // fps, loop=0)
    return path


def shown_path(path):
    """path relative to the working folder when it lies inside it, for titles."""
    rel = os.path.relpath(os.path.abspath(path))
    return path if rel.startswith("..") else rel


def savefig(fig, out, name):
    path = os.path.join(out, name)
    fig.savefig(path, dpi=100)
    return path


# the viewer's camera tracks the drone from 5 m away and 30 deg above: the floor and walls behind it
VIEWER_CAMERA = {"distance": 5.0, "elevation": -30.0, "azimuth": 135.0}   # m, deg, deg


def play_in_viewer(make, env, scenario, name):
    """Fly episode after episode in MuJoCo's interactive viewer, in real time: the camera
    follows the drone (the mouse still turns and zooms it), the rangefinder rays are drawn,
    and MuJoCo's side panels start hidden (Tab and Shift+Tab show them)."""
    import time
    import mujoco
    import mujoco.viewer
    print(f"viewer: {name} controller, {scenario} starts; close the window to stop")
    with mujoco.viewer.launch_passive(env.model, env.data, show_left_ui=False,
                                      show_right_ui=False) as view:
        view.opt.flags[mujoco.mjtVisFlag.mjVIS_RANGEFINDER] = 1
        view.cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
        view.cam.trackbodyid = env.model.body("quad").id
        for key, value in VIEWER_CAMERA.items():
            setattr(view.cam, key, value)
        episode = 0
        while view.is_running():
            seed = (TEST_SEEDS if scenario == "test" else WALL_SEEDS) + episode
            controller, (obs, _) = make(seed), env.reset(seed=seed, options=start_options(scenario, seed))
            start, done, terminated = time.perf_counter(), False, False
            while view.is_running() and not done:
                # step until the flight catches up with the clock, then show it: real time
                # however slowly the window draws
                while not done and env.t * env.dt <= time.perf_counter() - start:
                    obs, _, terminated, truncated, _ = env.step(controller(obs))
                    done = terminated or truncated
                caption = f"{name}, {SCENARIO_TITLES[scenario]}\nseed {seed}, t = {env.t * env.dt:.1f} s"
                view.set_texts((None, None, caption + (", crashed" if terminated else ""), None))
                view.sync()
                time.sleep(max(0.0, start + env.t * env.dt - time.perf_counter()))
            time.sleep(1.0 if terminated else 0.0)      # a moment to see the crash
            episode += 1
    return 0


# ---- finding what to evaluate
def find_checkpoint(args):
    """--checkpoint, else --run's (or runs/latest's) best.npz or checkpoint.npz, else the shipped model."""
    if args.checkpoint:
        return args.checkpoint, os.path.dirname(os.path.abspath(args.checkpoint))
    run = args.run
    if run is None:
        latest = os.path.join("runs", "latest")
        if os.path.isfile(latest) and not os.path.islink(latest):
            run = open(latest).read().strip()
        elif os.path.exists(latest):
            run = os.path.realpath(latest)
    if run is not None:
        return checkpoint_of(run), run
    if os.path.isfile(PRETRAINED):
        print(f"no run of your own yet: evaluating the shipped model {PRETRAINED}")
        return PRETRAINED, os.path.join("runs", "pretrained-eval")
    runs.fail("nothing to evaluate: train first with  python train.py --episodes 2000")


def checkpoint_of(run):
    """A run folder's best.npz, else its checkpoint.npz."""
    for name in ("best.npz", "checkpoint.npz"):
        if os.path.isfile(os.path.join(run, name)):
            return os.path.join(run, name)
    runs.fail(f"{run}: no best.npz or checkpoint.npz in it")


def load_agent(path):
    try:
        agent = dd.DDPG.load(path)
    except dd.CheckpointError as e:
        runs.fail(str(e))
    try:
        env = quadenv.QuadEnv(**agent.env_kwargs)
    except (TypeError, ValueError) as e:
        runs.fail(f"{path}: its environment settings do not build an environment ({e})")
    if env.obs_dim != agent.obs_dim or env.act_dim != agent.act_dim:
        runs.fail(f"{path}: the agent expects {agent.obs_dim} inputs, its environment gives {env.obs_dim}")
    return agent


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.error = runs.fail
    add = p.add_argument
    add("--run", action="append", help="run folder (default: runs/latest, else the shipped "
        "model); give it twice or more to compare runs: one table, their curves overlaid")
    add("--checkpoint", help="a checkpoint file to evaluate instead of a run")
    add("--controller", help=f"comma list of {', '.join(CONTROLLERS)} (default agent,random; "
        "with --stress: the shipped policies, yours, pd and random)")
    add("--scenario", default="test", choices=EPISODES, help="test: Table III starts; wall: 1.5 m from a wall at 1 m/s")
    add("--episodes", type=int, help="episodes per controller (test 10, wall 50)")
    add("--max-steps", type=int, default=quadenv.MAX_STEPS, help="episode cap in 0.01 s steps (20 s)")
    add("--out", help="folder for the figures (default: the run's folder)")
    add("--json", help="write the table's numbers to this file")
    add("--no-figures", action="store_true", help="only the table")
    add("--show", action="store_true", help="also open the figures in a window")
    add("--viewer", action="store_true", help="fly the controller live in MuJoCo's viewer")
    add("--gif", help="also write a GIF of the first episode here (needs MUJOCO_GL=egl or osmesa)")
    add("--coverage", action="store_true", help="also draw the sensor coverage of both layouts")
    add("--stress", action="store_true", help="the stress table: the shipped policies, PD, random "
        "(and --run's or --checkpoint's policy) in every world of STRESS, 20 flights each")
    args = p.parse_args(argv)
    args.runs, args.run = args.run or [], (args.run or [None])[-1]
    args.chosen = args.controller is not None
    names = [c for c in (args.controller or "agent,random").split(",") if c]
    bad = [c for c in names if c not in CONTROLLERS]
    if bad or not names:
        runs.fail(f"argument --controller: unknown {bad[0] if bad else ''!r} (choose from {', '.join(CONTROLLERS)})")
    runs.check({"episodes": args.episodes, "max_steps": args.max_steps})
    for flag in ("viewer", "show"):     # found before any work, not after it
        if getattr(args, flag) and not quadenv.has_display():
            runs.fail(f"--{flag} needs a display, and none was found (DISPLAY is not set)")
    if args.gif:
        check_opengl()
    args.names = names
    args.episodes = args.episodes or (STRESS_FLIGHTS if args.stress else EPISODES[args.scenario])
    return args


def build_controllers(args):
    """{name: (factory(seed) -> controller, env)}; the random and PD fly the paper's env."""
    controllers, out = {}, args.out
    layout = "a"
    if "agent" in args.names:
        path, run = find_checkpoint(args)
        agent = load_agent(path)
        kwargs = dict(agent.env_kwargs, max_steps=args.max_steps)
        layout = kwargs.get("layout", "a")
        controllers["agent"] = (lambda seed: agent_controller(agent), quadenv.QuadEnv(**kwargs))
        out = out or run
        print(f"agent: {path} ({kwargs['reward']} reward)")
        args.agent_label = f"{shown_path(path)} ({kwargs['reward']} reward)"   # figure titles
    for name in ("random", "pd"):
        if name in args.names:
            env = quadenv.QuadEnv(layout=layout, max_steps=args.max_steps)
            controllers[name] = (baseline_factory(name), env)
    return controllers, out or os.path.join("runs", "eval")


def stress_controllers(args):
    """The stress table's columns {name: (factory(seed), env kwargs)}: the shipped policies,
    your own (--run or --checkpoint), then PD and random in the paper's environment; with
    --controller, only those named (agent: yours, else the shipped ones)."""
    names = args.names if args.chosen else ["agent", "pd", "random"]
    paths = {}
    if "agent" in names and (not args.chosen or not (args.run or args.checkpoint)):
        paths = {name: path for name, path in SHIPPED.items() if os.path.isfile(path)}
    if "agent" in names and (args.run or args.checkpoint):
        paths["yours"] = find_checkpoint(args)[0]
    controllers = {}
    for name, path in paths.items():
        agent = load_agent(path)
        controllers[name] = ((lambda a: lambda seed: agent_controller(a))(agent), agent.env_kwargs)
        print(f"{name}: {path}")
    for name in ("pd", "random"):
        if name in names:
            controllers[name] = (baseline_factory(name), {})
    return controllers


def stress_and_report(args):
    cells = stress_test(stress_controllers(args), args.episodes, args.max_steps)
    print(f"stress test: {args.episodes} flights of up to {args.max_steps * 0.01:g} s per cell "
          f"(contact-free flights of N, mean |roll| + |pitch|, mean speed)")
    print(stress_table(cells))
    if args.json:
        runs.write_json(args.json, cells)
    if not args.no_figures:
        out = args.out or os.path.join("runs", "stress")
        os.makedirs(out, exist_ok=True)
        print(f"wrote {save_stress_figure(cells, out, args.max_steps * 0.01)}")
    return 0


def compare_runs(args):
    """One row per run (its training, then its kept policy on the Table III starts) and
    compare.png, their training curves overlaid (runs.plot_compare)."""
    rows = []
    for folder in args.runs:
        path = checkpoint_of(folder)
        agent = load_agent(path)
        env = quadenv.QuadEnv(**dict(agent.env_kwargs, max_steps=args.max_steps))
        summary, _ = evaluate({"agent": (lambda seed: agent_controller(agent), env)}, "test", args.episodes)
        log = runs.read_log_rows(folder)
        rows.append((folder, os.path.basename(path), log[-1] if log else {}, summary["agent"]))
    print(f"{'run':<28}{'kept':>16}{'episodes':>10}{'steps':>11}{'minutes':>9}"
          f"{'survived':>10}{'|roll|':>8}{'|pitch|':>8}{'|yaw rate|':>11}{'speed':>7}")
    for folder, kept, last, s in rows:
        minutes = float(last.get("wall_seconds", "nan")) / 60
        print(f"{os.path.basename(os.path.normpath(folder)):<28}{kept:>16}{last.get('episode', '-'):>10}"
              f"{int(last.get('steps', 0)):>11,}{minutes:>9.1f}{s['survived']:>6}/{s['episodes']:<3}"
              f"{s['mean_abs_roll_deg']:>8.1f}{s['mean_abs_pitch_deg']:>8.1f}"
              f"{s['mean_abs_yaw_rate_dps']:>11.0f}{s['mean_speed']:>7.2f}")
    if args.json:
        runs.write_json(args.json, {folder: s for folder, _, _, s in rows})
    if not args.no_figures:
        out = args.out or os.path.join("runs", "compare")
        os.makedirs(out, exist_ok=True)
        print(f"wrote {runs.plot_compare(args.runs, out)}")
    return 0


def main(argv=None):
    try:
        args = parse_args(argv)
        if len(args.runs) > 1 and not args.stress:
            return compare_runs(args)
        return stress_and_report(args) if args.stress else evaluate_and_draw(args)
    except runs.BadInput as e:
        return runs.report_bad_input("evaluate.py", e)


def evaluate_and_draw(args):
    controllers, out = build_controllers(args)
    if args.viewer:
        name, (make, env) = next(iter(controllers.items()))
        return play_in_viewer(make, env, args.scenario, name)
    summaries, results = evaluate(controllers, args.scenario, args.episodes)
    print(f"{args.scenario} scenario, {args.episodes} episodes of up to {args.max_steps * 0.01:g} s")
    print(table(summaries))
    if args.json:
        runs.write_json(args.json, summaries)
    if not args.no_figures:
        os.makedirs(out, exist_ok=True)
        for path in save_figures(results, out, args.scenario, args.show,
                                 getattr(args, "agent_label", None)):
            print(f"wrote {path}")
    if args.coverage:
        os.makedirs(out, exist_ok=True)
        print(f"wrote {save_coverage_figure(out)}")
    if args.gif:
        name, (make, env) = next(iter(controllers.items()))
        base = TEST_SEEDS if args.scenario == "test" else WALL_SEEDS
        path = save_gif(make, env, base, start_options(args.scenario, base), args.gif)
        print(f"wrote {path} ({name}, first {args.scenario} episode)")
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except BrokenPipeError:          # the reader of the output left (| head): stop quietly
        sys.stdout = open(os.devnull, "w")
        sys.exit(1)
