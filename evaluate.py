"""Evaluate a trained policy as the paper does (IV.C, V.B): python evaluate.py

10 test episodes from Table III starts on fixed seeds, for the agent and for a random
controller (rotor commands ~ N(0.5, 0.3), V.B) on the same seeds; figures analogous
to Fig. 7 and Fig. 8, rotor commands over time, and one table in the terminal.
"""
import os

import kernels

kernels.pin()   # before numpy loads: one BLAS thread, the same float kernels on any x86 machine

import argparse
import math
import sys

import numpy as np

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
CONTROLLERS = ("agent", "random", "pd", "pd-flow")
BASELINE_ENV = {"random": {}, "pd": {}, "pd-flow": {"obs_extras": ["flow"]}}   # what each baseline flies in
BAR = {"roll_deg": 5.0, "pitch_deg": 5.0, "yaw_rate_dps": 30.0}   # the nominal bar, with every start survived
WALL_SHARE = 0.9               # and at least 90 % of the wall flights contact-free (45 of 50)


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


def pd_controller(dt, flow=False):
    """Cascade PD from the observation only (the classical baseline of the related work):
    height from the down/up rangefinders, walls from the four plate-edge rangefinders,
    attitude from R, rates from the gyro. Rotors 1..4 sit at +x+y, -x+y, -x-y, +x-y.
    Both layouts begin with the same 6 rays, so it flies either. flow=True ("pd-flow"):
    its velocity from the flow deck (obs_extras "flow") instead of from the ranges."""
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
        vx, vy = flow_velocity(obs, memory) if flow else ((dr[1] - dr[0]) / 2, (dr[3] - dr[2]) / 2)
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


def flow_velocity(obs, memory):
    """Body-frame (vx, vy) m/s from the flow deck, the last 4 inputs (env.flow_velocity, with
    the gyro); the last valid one while it sees nothing."""
    if obs[-1]:
        memory["flow_v"] = tuple(quadenv.flow_velocity(list(obs[-4:]), list(obs[12:15])))
    return memory.get("flow_v", (0.0, 0.0))


def baseline_factory(name):
    """factory(seed) -> controller for the random controller or a PD; each flies the paper's
    environment (with the flow deck for pd-flow: BASELINE_ENV), a decision per 0.01 s step."""
    if name == "random":
        return lambda seed: random_controller(np.random.default_rng(seed))
    return lambda seed: pd_controller(0.01, flow=name == "pd-flow")   # s per decision: quad.xml's timestep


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


def meets_bar(survived, n, roll, pitch, yaw_rate):
    """The nominal bar: every one of n flights survived, mean |roll| and |pitch| (deg) and
    |yaw rate| (deg/s) under BAR."""
    return bool(survived == n and roll < BAR["roll_deg"] and pitch < BAR["pitch_deg"]
                and yaw_rate < BAR["yaw_rate_dps"])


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
CONTROLLER_TEXT = {"random": "rotor commands ~ N(0.5, 0.3) (V.B)", "pd": "hand-tuned cascade PD",
                   "pd-flow": "the PD, its velocity from the flow deck"}
COLORS = {"agent": "tab:blue", "random": "tab:orange", "pd": "tab:green", "pd-flow": "tab:olive"}
CRASH_MARKERS = {"floor": "v", "wall": "s", "ceiling": "^"}   # the surface a crash hit
PER_FLIGHT_BARS = 10           # Fig. 7: one bar per flight up to this many flights, else a summary
BAR_LINES = {"roll": BAR["roll_deg"], "pitch": BAR["pitch_deg"], "yaw rate": BAR["yaw_rate_dps"]}
BAR_UNITS = {"roll": "deg", "pitch": "deg", "yaw rate": "deg/s"}


def crash_surface(pos):
    """The surface a crash at pos (3,) hit: the nearest of floor, ceiling and the walls."""
    x, y, z = pos
    gaps = {"floor": z, "ceiling": quadenv.ROOM_HEIGHT - z,
            "wall": quadenv.ROOM_HALF_WIDTH - max(abs(x), abs(y))}
    return min(gaps, key=gaps.get)


def controllers_line(names, source):
    """What each controller is, for titles; source: the agent's checkpoint."""
    text = lambda n: (source or "the trained policy") if n == "agent" else CONTROLLER_TEXT[n]
    return "; ".join(f"{name}: {text(name)}" for name in names)


def survived_label(name, results):
    return f"{name}: {sum(r['survived'] for r in results)}/{len(results)} survived"


def draw_fig7(plt, all_results, scenario, source):
    """Fig. 7 analogue: time flown and eq. (10) return of every flight of every controller,
    a bar per flight up to PER_FLIGHT_BARS flights, a box and its points beyond."""
    names = list(all_results)
    n = len(all_results[names[0]])
    flights = [r for res in all_results.values() for r in res]
    cap = max((r["time"] for r in flights if r["survived"]), default=None)   # 20 s
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8), layout="constrained")
    for ax, (key, label) in zip(axes, (("time", "time flown (s)"), ("paper_return", "eq. (10) return"))):
        for j, name in enumerate(names):
            res = all_results[name]
            v = np.array([r[key] for r in res])
            legend = survived_label(name, res) if ax is axes[0] else None
            if n <= PER_FLIGHT_BARS:
                width = 0.8 / len(names)
                ax.bar(np.arange(n) + (j - (len(names) - 1) / 2) * width, v, width,
                       color=COLORS[name], label=legend)
            else:
                alive = np.array([r["survived"] for r in res])
                x = j + np.random.default_rng(0).uniform(-0.18, 0.18, n)   # the same every time
                ax.boxplot([v], positions=[j], widths=0.5, showfliers=False, medianprops={"color": "k"})
                ax.scatter(x[alive], v[alive], s=14, color=COLORS[name], alpha=0.7, label=legend)
                ax.scatter(x[~alive], v[~alive], s=22, color=COLORS[name], marker="x")
        if n <= PER_FLIGHT_BARS:
            ax.set(xticks=np.arange(n), xlabel=f"flight i (seed {all_results[names[0]][0]['seed']} + i)")
        else:
            ax.set(xticks=range(len(names)), xticklabels=names, xlim=(-0.6, len(names) - 0.4))
        ax.set_ylabel(label)
    if n > PER_FLIGHT_BARS:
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
    """Fig. 8 analogue over the first flight: roll, pitch, yaw (from its start), yaw rate and
    eq. (10) per physics step of step_s s. The angle panels are scaled to the agent (the first
    controller): a curve that leaves the scale is marked where it leaves."""
    names = list(all_results)
    fig, axes = plt.subplots(5, 1, figsize=(10, 11), sharex=True, layout="constrained")
    traces = {}
    for name in names:
        first = all_results[name][0]
        tr, dt = first["trace"], first["time"] / len(first["trace"]["roll"])   # s per decision
        yaw = np.unwrap(tr["yaw"])
        traces[name] = (np.arange(1, len(tr["roll"]) + 1) * dt, [np.degrees(a) for a in (
            tr["roll"], tr["pitch"], yaw - yaw[0], tr["yaw_rate"])], first, dt)
    scale = [1.2 * max(np.abs(y).max(), BAR_LINES.get(k, 5.0)) for y, k in
             zip(traces[names[0]][1], ("roll", "pitch", "yaw", "yaw rate"))]
    for name, (t, angles, first, dt) in traces.items():
        label = f"{name}: " + (f"crashed at {first['time']:.2f} s" if first["crashed"] else "survived")
        for ax, y, lim in zip(axes, angles, scale):
            ax.plot(t, y, color=COLORS[name], label=label if ax is axes[0] else None)
            out = np.flatnonzero(np.abs(y) > lim)
            if out.size:                                     # where it leaves the scale
                i = out[0]
                ax.plot(t[i], np.sign(y[i]) * lim, "^" if y[i] > 0 else "v", color=COLORS[name],
                        ms=9, mec="k", clip_on=False)
            ax.set_ylim(-lim, lim)
        per_step = first["trace"]["reward"] / round(dt / step_s)   # eq. (10) per 0.01 s step
        if first["crashed"]:                                 # the -5000 of eq. (9): a marker
            per_step[-1] += quadenv.COLLISION_PENALTY / round(dt / step_s)
            axes[4].plot(t[-1], per_step[-1], "X", color=COLORS[name], ms=10, mec="k")
        axes[4].plot(t, per_step, color=COLORS[name])
    for ax, key in zip(axes, ("roll", "pitch", None, "yaw rate")):
        if key:
            for sign in (-1, 1):
                ax.axhline(sign * BAR_LINES[key], color="k", ls="--", lw=0.8,
                           label=f"the bar: mean |{key}| under {BAR_LINES[key]:g} {BAR_UNITS[key]}"
                           if sign > 0 else None)
            ax.legend(*[h[-1:] for h in ax.get_legend_handles_labels()], loc="upper right", fontsize=8)
    handles, labels = axes[0].get_legend_handles_labels()
    handles, labels = handles[:len(names)], labels[:len(names)]
    handles += axes[0].plot([], [], "^", color="gray", mec="k", ms=9)
    labels.append("leaves the scale here")
    handles += axes[4].plot([], [], "X", color="gray", mec="k", ms=10)
    labels.append("crash: eq. (9) adds -5000 there (off the scale)")
    for ax, label in zip(axes, ("roll (deg)", "pitch (deg)", "yaw from its start (deg)",
                                "yaw rate (deg/s, body z)", f"eq. (10) per {step_s:g} s step")):
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[4].set_xlabel("time (s)")
    axes[4].set_title("eq. (10) = (7) level + (8) ranges: up to +14 in the open, -14 per ray "
                      "within 1 m of a surface", fontsize=9)
    fig.legend(handles, labels, loc="outside lower center", ncol=3, frameon=False)
    fig.suptitle(f"Fig. 8 analogue, {SCENARIO_TITLES[scenario]}: {FIRST_FLIGHT[scenario]} "
                 f"(seed {all_results[names[0]][0]['seed']}), scaled to {names[0]}\n"
                 f"{controllers_line(names, source)}", fontsize=11)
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
        ax.set_title(controllers_line([name], source), fontsize=10)
    axes[0, 0].legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle(f"Rotor commands, {SCENARIO_TITLES[scenario]}: {FIRST_FLIGHT[scenario]} "
                 f"(seed {all_results[names[0]][0]['seed']})", fontsize=11)
    return fig


def draw_paths(plt, all_results, scenario, source):
    """3D paths of every flight in the room: starts, and crashes by the surface they hit."""
    names = list(all_results)
    fig = plt.figure(figsize=(5.2 * len(names), 5.6))
    for j, name in enumerate(names):
        res = all_results[name]
        ax = fig.add_subplot(1, len(names), j + 1, projection="3d")
        for r in res:
            ax.plot(*r["path"].T, lw=0.8, alpha=0.8)
        ax.scatter(*np.array([r["path"][0] for r in res]).T, color="k", marker="o", s=12, label="start")
        for surface, marker in CRASH_MARKERS.items():
            hits = [r["crash_pos"] for r in res if r["crash_pos"] is not None
                    and crash_surface(r["crash_pos"]) == surface]
            if hits:
                ax.scatter(*np.array(hits).T, color="red", marker=marker, s=40,
                           label=f"crash into the {surface} ({len(hits)})")
                for x, y, z in hits:          # a drop line to the floor shows where it was
                    ax.plot([x, x], [y, y], [0, z], color="red", ls=":", lw=0.8)
        ax.set(xlim=(-4.5, 4.5), ylim=(-4.5, 4.5), zlim=(0, 6), xlabel="x (m)", ylabel="y (m)", zlabel="z (m)")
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


def shown_path(path):
    """path relative to the working folder when it lies inside it, for titles."""
    rel = os.path.relpath(os.path.abspath(path))
    return path if rel.startswith("..") else rel


def savefig(fig, out, name):
    path = os.path.join(out, name)
    fig.savefig(path, dpi=100)
    return path


MOVED = {"stress": "python stress.py", "viewer": "python watch.py --viewer",
         "gif": "python watch.py --gif FILE", "coverage": "python watch.py --coverage"}


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    p.error = runs.fail
    add = p.add_argument
    add("--run", action="append", help="run folder (default: runs/latest, else the shipped model)")
    add("--checkpoint", help="a checkpoint file to evaluate instead of a run")
    add("--controller", default="agent,random",
        help=f"comma list of {', '.join(CONTROLLERS)} (default agent,random)")
    add("--scenario", default="test", choices=EPISODES, help="test: Table III starts; wall: 1.5 m from a wall at 1 m/s")
    add("--episodes", type=int, help="episodes per controller (test 10, wall 50)")
    add("--max-steps", type=int, default=quadenv.MAX_STEPS, help="episode cap in 0.01 s steps (20 s)")
    add("--out", help="folder for the figures (default: the run's folder)")
    add("--json", help="write the table's numbers to this file")
    add("--no-figures", action="store_true", help="only the table")
    add("--show", action="store_true", help="also open the figures in a window")
    for flag in MOVED:                  # flags of commands that have files of their own now
        add("--" + flag, nargs="?", const=True, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    for flag, command in MOVED.items():
        if getattr(args, flag):
            runs.fail(f"--{flag} is a command of its own: {command}")
    if args.run and len(args.run) > 1:
        runs.fail(f"to compare runs: python compare.py {' '.join(args.run)}")
    args.run = args.run[0] if args.run else None
    args.names = [c for c in args.controller.split(",") if c]
    bad = [c for c in args.names if c not in CONTROLLERS]
    if bad or not args.names:
        runs.fail(f"argument --controller: unknown {bad[0] if bad else ''!r} (choose from {', '.join(CONTROLLERS)})")
    runs.check({"episodes": args.episodes, "max_steps": args.max_steps})
    if args.show and not runs.has_display():    # found before any work, not after it
        runs.fail("--show needs a display, and none was found (DISPLAY is not set)")
    args.episodes = args.episodes or EPISODES[args.scenario]
    return args


def build_controllers(args):
    """({name: (factory(seed) -> controller, env)}, figure folder, agent label); the random
    and PD controllers fly the paper's environment."""
    controllers, out, label = {}, args.out, None
    layout = "a"
    if "agent" in args.names:
        path, run = runs.find_checkpoint(args.checkpoint, args.run, PRETRAINED)
        agent = runs.load_agent(path)
        kwargs = dict(agent.env_kwargs, max_steps=args.max_steps)
        layout = kwargs["layout"]
        controllers["agent"] = (lambda seed: agent_controller(agent), quadenv.QuadEnv(**kwargs))
        out = out or run
        label = f"{shown_path(path)} ({kwargs['reward']} reward)"   # figure titles
        print(f"agent: {label}")
    for name in ("random", "pd", "pd-flow"):
        if name in args.names:
            env = quadenv.QuadEnv(layout=layout, max_steps=args.max_steps, **BASELINE_ENV[name])
            controllers[name] = (baseline_factory(name), env)
    return controllers, out or os.path.join("runs", "eval"), label


def main(argv=None):
    try:
        args = parse_args(argv)
        controllers, out, label = build_controllers(args)
        summaries, results = evaluate(controllers, args.scenario, args.episodes)
        print(f"{args.scenario} scenario, {args.episodes} episodes of up to {args.max_steps * 0.01:g} s")
        print(table(summaries))
        if args.json:
            runs.write_json(args.json, summaries)
        if not args.no_figures:
            os.makedirs(out, exist_ok=True)
            for path in save_figures(results, out, args.scenario, args.show, label):
                print(f"wrote {path}")
        return 0
    except runs.BadInput as e:
        return runs.report_bad_input("evaluate.py", e)


if __name__ == "__main__":
    try:
        sys.exit(main())
    except BrokenPipeError:          # the reader of the output left (| head): stop quietly
        sys.stdout = open(os.devnull, "w")
        sys.exit(1)
