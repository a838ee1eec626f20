"""The figures of evaluate.py's flights (IV.C, V.B): Fig. 7 and Fig. 8 analogues, the rotor
commands over a flight, and the paths in the room; python evaluate.py draws them, each naming
its scenario, its controllers and the checkpoint the agent flew. And a run's training.png, the
analogue of Fig. 6, which train.py draws as a run ends.
"""
import json
import os

import numpy as np

import env as quadenv
import runs

SCENARIO_TITLES = {"test": "Table III test starts",
                   "wall": "wall scenario (1.5 m from a wall, flying at it at 1 m/s)"}
FIRST_FLIGHT = {"test": "first test case", "wall": "first flight"}
CONTROLLER_TEXT = {"random": "rotor commands ~ N(0.5, 0.3) (V.B)", "pd": "hand-tuned cascade PD"}
COLORS = {"agent": "tab:blue", "random": "tab:orange", "pd": "tab:green"}
FIGURES = {   # what each figure of save_figures shows, for the lines evaluate.py prints
    "fig8": "roll, pitch, yaw and eq. (10) over the first flight (the paper's Fig. 8)",
    "fig7": "time flown and eq. (10) return of every flight (Fig. 7)",
    "rotors": "the four rotor commands over the first flight",
    "trajectories": "every flight's path seen from above, the walls drawn, crashes marked"}
CRASH_MARKERS = {"floor": "v", "wall": "s", "ceiling": "^"}   # the surface a crash hit
PER_FLIGHT_BARS = 10           # Fig. 7: one bar per flight up to this many flights, else a summary
BAR_KEYS = {"roll": "roll_deg", "pitch": "pitch_deg", "yaw rate": "yaw_rate_dps"}   # evaluate.BAR's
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


def draw_fig8(plt, all_results, scenario, source, step_s, bar):
    """Fig. 8 analogue over the first flight: roll, pitch, yaw (from its start), yaw rate and
    eq. (10) per physics step of step_s s; beside roll, pitch and yaw rate the running mean of
    their magnitude (dashed) against the nominal bar's limit on it (evaluate.BAR).
    The angle panels are scaled to the agent (the first controller): a curve that leaves the
    scale is marked where it leaves."""
    names, bar_lines = list(all_results), {k: bar[key] for k, key in BAR_KEYS.items()}
    fig, axes = plt.subplots(5, 1, figsize=(10, 11), sharex=True, layout="constrained")
    traces = {}
    for name in names:
        first = all_results[name][0]
        tr, dt = first["trace"], first["time"] / len(first["trace"]["roll"])   # s per decision
        yaw = np.unwrap(tr["yaw"])
        traces[name] = (np.arange(1, len(tr["roll"]) + 1) * dt, [np.degrees(a) for a in (
            tr["roll"], tr["pitch"], yaw - yaw[0], tr["yaw_rate"])], first, dt)
    scale = [1.2 * max(np.abs(y).max(), bar_lines.get(k, 5.0)) for y, k in
             zip(traces[names[0]][1], ("roll", "pitch", "yaw", "yaw rate"))]
    for name, (t, angles, first, dt) in traces.items():
        label = f"{name}: " + (f"crashed at {first['time']:.2f} s" if first["crashed"] else "survived")
        for ax, y, lim, key in zip(axes, angles, scale, ("roll", "pitch", None, "yaw rate")):
            ax.plot(t, y, color=COLORS[name], label=label if ax is axes[0] else None)
            if key:   # the bar limits a mean over the flight: the running mean of |y| is what it holds
                ax.plot(t, np.cumsum(np.abs(y)) / np.arange(1, len(y) + 1), color=COLORS[name], ls="--", lw=1)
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
        if key:   # the bar's limit on the flight's mean, named where it is drawn
            ax.axhline(bar_lines[key], color="k", ls=":", lw=1)
            ax.annotate(f"the bar: mean under {bar_lines[key]:g} {BAR_UNITS[key]}", (1.0, bar_lines[key]),
                        xycoords=("axes fraction", "data"), ha="right", va="bottom", fontsize=8)
    for k, (name, (t, angles, _, _)) in enumerate(traces.items()):   # how far each turned, how fast
        axes[2].text(0.01, 0.93 - 0.1 * k, f"{name}: {angles[2][-1]:+.0f} deg in {t[-1]:.1f} s, a mean |yaw "
                     f"rate| of {np.mean(np.abs(angles[3])):.0f} deg/s", transform=axes[2].transAxes,
                     va="top", fontsize=8, color=COLORS[name])
    handles, labels = axes[0].get_legend_handles_labels()
    handles, labels = handles[:len(names)], labels[:len(names)]
    handles += axes[0].plot([], [], color="gray", ls="--", lw=1)
    labels.append("dashed: the running mean of its size over the flight")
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
    fig.legend(handles, labels, loc="outside lower center", ncol=2, frameon=False)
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
    """Every flight's path seen from above inside the room's walls, a 1 m grid to read distances
    by: starts, and crashes marked by the surface they hit."""
    names, h = list(all_results), quadenv.ROOM_HALF_WIDTH
    fig, axes = plt.subplots(1, len(names), figsize=(4.8 * len(names), 5.4), squeeze=False, layout="constrained")
    for ax, name in zip(axes[0], names):
        res = all_results[name]
        ax.plot([-h, h, h, -h, -h], [-h, -h, h, h, -h], color="k", lw=2.5, label="the walls")
        for r in res:
            ax.plot(*r["path"][:, :2].T, lw=0.8, alpha=0.8)
        ax.scatter(*np.array([r["path"][0, :2] for r in res]).T, color="k", marker="o", s=12, label="start", zorder=3)
        for surface, marker in CRASH_MARKERS.items():
            hits = [r["crash_pos"] for r in res if r["crash_pos"] is not None and crash_surface(r["crash_pos"]) == surface]
            if hits:
                ax.scatter(*np.array(hits)[:, :2].T, color="red", marker=marker, s=45, zorder=4,
                           label=f"crash into the {surface} ({len(hits)})")
        ax.set(xlim=(-h - 0.4, h + 0.4), ylim=(-h - 0.4, h + 0.4), xticks=range(-4, 5), yticks=range(-4, 5),
               xlabel="x (m)", ylabel="y (m)", aspect="equal")
        ax.grid(alpha=0.3)
        ax.set_title(survived_label(name, res), fontsize=10)
        ax.legend(loc="upper left", fontsize=7)
    fig.suptitle(f"Paths seen from above in the 9 m x 9 m room, {SCENARIO_TITLES[scenario]}\n"
                 f"{controllers_line(names, source)}", fontsize=11)
    return fig


def save_figures(all_results, out, scenario, bar, show=False, source=None):
    """fig8_*, fig7_*, rotors_* and trajectories_*.png of the flights in all_results; bar: the
    nominal bar (evaluate.BAR) that Fig. 8 draws; source names the agent's checkpoint in the titles.
    Returns [(path, what it shows)]."""
    import matplotlib
    if not show:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    step_s = quadenv.compile_model("a").opt.timestep          # one physics step, 0.01 s
    drawn = {"fig8": draw_fig8(plt, all_results, scenario, source, step_s, bar),
             "fig7": draw_fig7(plt, all_results, scenario, source),
             "rotors": draw_rotors(plt, all_results, scenario, source),
             "trajectories": draw_paths(plt, all_results, scenario, source)}
    paths = [(savefig(fig, out, f"{name}_{scenario}.png"), FIGURES[name]) for name, fig in drawn.items()]
    if show:
        plt.show()
    plt.close("all")
    return paths


def savefig(fig, out, name):
    """Write fig as out/name at 100 dpi; returns the path."""
    path = os.path.join(out, name)
    fig.savefig(path, dpi=100)
    return path


# ---- a run's training.png (Fig. 6)
def moving_average(x, k):
    """Mean of each window of k values, aligned with the window's last entry."""
    return np.convolve(x, np.ones(k) / k, mode="valid")


def training_events(cfg, ep, steps, validations):
    """(episode, label, style) of what changes during a run: the end of the warm-up, the
    noise switch (IV.B), the end of the curriculum and of the world's ramp, and the episode
    of the kept policy."""
    events = []
    if cfg.get("warmup") and steps[-1] >= cfg["warmup"]:
        events.append((ep[np.argmax(steps >= cfg["warmup"])], f"warm-up ends ({cfg['warmup']:,} "
                       "random steps)", dict(color="gray", ls="--")))
    if cfg.get("noise_mean") != cfg.get("noise_mean_after") and cfg.get("noise_switch", 0) <= ep[-1]:
        events.append((cfg["noise_switch"], f"noise N({cfg['noise_mean']:g}, {cfg['noise_std']:g}) -> "
                       f"N({cfg['noise_mean_after']:g}, {cfg['noise_std']:g})",
                       dict(color="tab:purple", ls="--")))
    if cfg.get("curriculum") and cfg["curriculum"] <= ep[-1]:
        events.append((cfg["curriculum"], "curriculum ends: Table II starts only",
                       dict(color="tab:brown", ls="-.")))
    if cfg.get("world_ramp") and cfg.get("world", "nominal") != "nominal" and cfg["world_ramp"] <= ep[-1]:
        events.append((cfg["world_ramp"], f"the {cfg['world']} world at its full ranges",
                       dict(color="tab:cyan", ls="-.")))
    if validations:
        best = runs.best(validations)
        events.append((best["episode"], f"kept policy, best.npz (episode {best['episode']})",
                       dict(color="tab:red", ls=":")))
    return events


def plot_training(out):
    """training.png, the analogue of Fig. 6, from log.csv, config.json and the checkpoint's
    validations: return, length and crash rate per episode, validation, critic loss and Q."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    rows = runs.read_log_rows(out)
    if not rows:
        return
    try:
        with open(os.path.join(out, "config.json")) as f:
            cfg = json.load(f)
    except (OSError, ValueError):
        cfg = {}
    validations = runs.read_validations(out)
    col = lambda k, kind=float: np.array([kind(r[k]) for r in rows])
    ep, steps, crashed = col("episode", int), col("steps", int), col("crashed")
    decision = quadenv.compile_model(cfg.get("layout", "a")).opt.timestep * cfg.get("action_repeat", 1)
    k = min(100, len(rows))
    fig, axes = plt.subplots(3, 2, figsize=(13, 9.5), sharex=True)
    fig.subplots_adjust(left=0.07, right=0.98, top=0.91, bottom=0.09, hspace=0.12, wspace=0.22)
    series = ((axes[0, 0], col("return"), f"return ({cfg.get('reward', '?')} reward)"),
              (axes[1, 0], col("length") * decision, "episode length (s)"))
    for ax, y, label in series:
        ax.plot(ep, y, lw=0.5, alpha=0.5, color="tab:blue", label="per episode")
        ax.plot(ep[k - 1:], moving_average(y, k), lw=2, color="tab:orange",
                label=f"mean of the last {k}")
        ax.set_ylabel(label)
    axes[0, 0].legend(loc="upper left", fontsize=8)
    if cfg.get("max_steps"):
        cap = cfg["max_steps"] * decision / cfg.get("action_repeat", 1)
        axes[1, 0].axhline(cap, color="k", ls=":", lw=1, label=f"episode cap, {cap:g} s")
        axes[1, 0].legend(loc="center left", fontsize=8)
    axes[2, 0].plot(ep[k - 1:], 100 * moving_average(crashed, k), color="tab:orange")
    axes[2, 0].set(ylabel=f"crashed, last {k} episodes (%)", ylim=(-3, 103), xlabel="episode")
    ax = axes[0, 1]
    if validations:
        v_ep = [v["episode"] for v in validations]
        ax.plot(v_ep, [v["score"] for v in validations], "-", color="tab:green", lw=1)
        passes = [v for v in validations if v["passes"]]
        ax.plot(v_ep, [v["score"] for v in validations], "o", mfc="none", color="tab:green",
                ms=4, label="validation score")
        ax.plot([v["episode"] for v in passes], [v["score"] for v in passes], "o",
                color="tab:green", ms=4, label="passes the bar")
        world = "\n+ 10 x the share of its world's flights survived" if "world_survived" in validations[0] else ""
        ax.set_title(f"validation every {cfg.get('eval_every', '?')} episodes on {validations[0]['episodes']} "
                     "Table III starts\nscore = flights survived + mean time (s) / 100 "
                     f"- tilt (deg) / 10 - yaw rate (deg/s) / 100{world}", fontsize=8)
        ax.set_ylabel("validation score")
        ax.legend(loc="upper left", fontsize=8)
    else:
        ax.text(0.5, 0.5, "no validation in this run (--eval-every 0)", ha="center",
                va="center", transform=ax.transAxes, color="gray")
        ax.set(yticks=[])
    learned = col("critic_loss") != 0                       # no update yet: nothing to show
    for ax, key, label in ((axes[1, 1], "critic_loss", "critic loss, eq. (3)\n(mean per episode)"),
                           (axes[2, 1], "q_mean", "Q(s, a) of the minibatches\n(mean per episode)")):
        ax.plot(ep[learned], col(key)[learned], lw=0.7, color="tab:blue")
        ax.set_ylabel(label)
    if learned.any():
        axes[1, 1].set_yscale("log")
    axes[2, 1].set_xlabel("episode")
    events = training_events(cfg, ep, steps, validations)
    for x, label, style in events:
        for ax in axes.flat if validations else np.delete(axes.flat, 1):
            ax.axvline(x, lw=1.2, **style, label=label if ax is axes[2, 0] else None)
    if events:
        fig.legend(*axes[2, 0].get_legend_handles_labels(), loc="lower center",
                   ncol=len(events), frameon=False)
    name = os.path.basename(os.path.abspath(out))
    fig.suptitle(f"Training run {name}: {cfg.get('reward', '?')} reward, seed {cfg.get('seed', '?')}, "
                 f"{ep[-1]} episodes, {steps[-1]:,} steps in {runs.clock(float(rows[-1]['wall_seconds']))} "
                 "(cf. Fig. 6 of the paper)", fontsize=11)
    fig.savefig(os.path.join(out, "training.png"), dpi=100)
    plt.close(fig)
