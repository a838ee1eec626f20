"""Training runs side by side: python compare.py RUN RUN [...]

One row per run (its training, then its kept policy on the 10 Table III starts of
evaluate.py) and compare.png: their return, crash rate, validation score, critic loss
and Q against environment steps, one colour per run.
"""
import runs  # noqa: I001  (first: it pins numpy's kernels before numpy loads)

import argparse
import os
import sys

import numpy as np


if __name__ == "__main__":
    runs.import_mujoco_or_exit("tools.compare")   # a bad MUJOCO_GL: one line, before any work
import env as quadenv
import evaluate
import figures


def kept_policy_row(folder, episodes, max_steps):
    """(kept checkpoint's name, the run's last log row, its Table III summary) of one run."""
    path = runs.checkpoint_of(folder)
    agent = evaluate.load_agent(path)
    env = evaluate.make_env(**dict(agent.env_kwargs, max_steps=max_steps))
    summary, _ = evaluate.evaluate({"agent": (lambda seed: evaluate.agent_controller(agent), env)},
                                   "test", episodes)
    log = runs.read_log_rows(folder)
    return os.path.basename(path), log[-1] if log else {}, summary["agent"]


def print_rows(rows):
    print(f"{'run':<28}{'kept':>16}{'episodes':>10}{'steps':>11}{'minutes':>9}"
          f"{'survived':>10}{'|roll|':>8}{'|pitch|':>8}{'|yaw rate|':>11}{'speed':>7}")
    for folder, (kept, last, s) in rows.items():
        minutes = float(last.get("wall_seconds", "nan")) / 60
        print(f"{os.path.basename(os.path.normpath(folder)):<28}{kept:>16}{last.get('episode', '-'):>10}"
              f"{int(last.get('steps', 0)):>11,}{minutes:>9.1f}{s['survived']:>6}/{s['episodes']:<3}"
              f"{s['mean_abs_roll_deg']:>8.1f}{s['mean_abs_pitch_deg']:>8.1f}"
              f"{s['mean_abs_yaw_rate_dps']:>11.0f}{s['mean_speed']:>7.2f}")


def plot_compare(folders, out):
    """compare.png: the training curves of several runs overlaid against environment steps:
    return and crash rate (100-episode means), validation score, critic loss and Q."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(2, 3, figsize=(15, 8))
    panels = (("return", "return, mean of 100 episodes"), ("crashed", "crashed, last 100 episodes (%)"),
              (None, "validation score"), ("critic_loss", "critic loss, eq. (3)"), ("q_mean", "Q(s, a)"))
    for folder in folders:
        rows, name = runs.read_log_rows(folder), os.path.basename(os.path.normpath(folder))
        if not rows:
            continue
        col = lambda k: np.array([float(r[k]) for r in rows])
        steps, k = col("steps"), min(100, len(rows))
        for ax, (key, label) in zip(axes.flat, panels):
            if key is None:
                v = runs.read_validations(folder)
                ax.plot([u["steps"] for u in v], [u["score"] for u in v], "o-", ms=3, lw=1, label=name)
            elif key in ("critic_loss", "q_mean"):
                y, learned = col(key), col("critic_loss") != 0
                ax.plot(steps[learned], y[learned], lw=0.7, label=name)
            else:
                y = runs.moving_average(col(key) * (100 if key == "crashed" else 1), k)
                ax.plot(steps[k - 1:], y, lw=1.5, label=name)
            ax.set(title=label, xlabel="environment steps (decisions)")
    axes[1, 0].set_yscale("log")
    axes[1, 2].axis("off")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    axes[1, 2].legend(handles, labels, loc="center", title="run")
    fig.suptitle(f"{len(folders)} training runs compared")
    fig.tight_layout()
    path = figures.savefig(fig, out, "compare.png")
    plt.close(fig)
    return path


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    p.error = runs.fail
    p.add_argument("runs", nargs="+", metavar="RUN", help="run folders")
    p.add_argument("--episodes", type=int, default=evaluate.EPISODES["test"],
                   help="Table III starts per kept policy")
    p.add_argument("--max-steps", type=int, default=quadenv.MAX_STEPS, help="episode cap in 0.01 s steps (20 s)")
    p.add_argument("--out", default=os.path.join("runs", "compare"), help="folder for compare.png")
    p.add_argument("--json", help="write each run's Table III summary to this file")
    p.add_argument("--no-figures", action="store_true", help="only the table")
    args = p.parse_args(argv)
    runs.check({"episodes": args.episodes, "max_steps": args.max_steps})
    return args


def main(argv=None):
    try:
        args = parse_args(argv)
        rows = {folder: kept_policy_row(folder, args.episodes, args.max_steps) for folder in args.runs}
        print_rows(rows)
        if args.json:
            runs.write_json(args.json, {folder: s for folder, (_, _, s) in rows.items()})
        if not args.no_figures:
            os.makedirs(args.out, exist_ok=True)
            print(f"wrote {plot_compare(args.runs, args.out)}")
        return 0
    except runs.BadInput as e:
        return runs.report_bad_input("tools.compare", e)


if __name__ == "__main__":
    sys.exit(main())
