"""PPO instead of DDPG (VI: "Future work may include using PPO over DDPG"): python -m class_kit.ppo

Stable-Baselines3's PPO, with its defaults, on the CPU, on the paper's and the improved
preset's Gymnasium ids (gymnasium_env.py), each seed for the same wall-clock budget as
our DDPG's runs of that preset took (the median run of results/paper.json and
results/improved.json). Like train.py it validates on 10 Table III starts of seeds 50000 on
(every VALIDATE_EVERY s of training, on the budget's clock) and keeps the best (runs.best);
then evaluate.py flies the best and the last from the test and wall starts, as every other
controller. It writes ppo-paper.json and ppo-improved.json into runs/results/
(--results-dir results for the committed ones). Optional: it needs PyTorch's CPU wheel and SB3,

    pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu
    pip install stable-baselines3
"""
import argparse
import io
import json
import os
import sys
import time
import types

import numpy as np

import runs

if __name__ == "__main__":
    runs.start("class_kit.ppo")   # before env.py imports mujoco: a bad MUJOCO_GL is one line
import evaluate  # noqa: E402
import train  # noqa: E402

INSTALL = ("pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu, "   # the CPU wheel
           "then pip install stable-baselines3")
IDS = {"paper": "QuadRoom-v0", "improved": "QuadRoomImproved-v0"}   # preset: its Gymnasium id
SEEDS = (0, 1, 2)
VALIDATE_EVERY = 20.0     # s of training between validations


def import_sb3():
    """(torch, stable_baselines3, gymnasium), or one line and status 2 saying how to install them."""
    try:
        import gymnasium
        import stable_baselines3
        import torch
    except ImportError as e:
        runs.fail(f"PPO needs torch and Stable-Baselines3, which are optional ({e.name} is missing): {INSTALL}")
    torch.set_num_threads(1)
    return torch, stable_baselines3, gymnasium


def budget_minutes(results_dir, preset):
    """The median wall time of our DDPG's runs of a preset, from its results file."""
    path = os.path.join(results_dir, f"{preset}.json")
    if not os.path.isfile(path):
        runs.fail(f"{path}: no results of the {preset} preset to take the budget from "
                  f"(python -m tools.experiments {preset} --results-dir {results_dir})")
    return float(np.median([s["wall_minutes"] for s in json.load(open(path))["seeds"]]))


def controller(model, scale):
    """obs (S,) -> the deterministic action of the PPO policy, on observations scaled as our DDPG's."""
    return lambda obs: model.predict(obs / scale, deterministic=True)[0].astype(np.float64)


def validate(model, scale, cfg):
    """train.validate's numbers for the PPO policy, unconfirmed: 10 Table III starts of its own seeds."""
    policy = types.SimpleNamespace(act=controller(model, scale))     # what train.validate asks of an agent
    return train.validate(policy, dict(cfg, confirm_starts=0), train.make_env)


def train_seed(preset, seed, minutes, sb3, gymnasium):
    """One PPO run for `minutes` of training: its numbers, and the best and last policies' flights."""
    from class_kit import gymnasium_env  # noqa: F401  (optional: it registers the ids)
    cfg = train.new_config({"preset": preset})
    scale = train.make_env(cfg).obs_scale()
    env = gymnasium.wrappers.TransformObservation(gymnasium.make(IDS[preset]), lambda o: o / scale, None)
    model = sb3.PPO("MlpPolicy", env, seed=seed, device="cpu", verbose=0)
    validations, best = [], {}
    clock = {"train": 0.0, "start": time.perf_counter(), "last_check": 0.0}

    class Budget(sb3.common.callbacks.BaseCallback):
        """Stop at the budget; validate every VALIDATE_EVERY s and keep the best in memory."""
        def _on_step(self):
            elapsed = time.perf_counter() - clock["start"]
            if elapsed - clock["last_check"] >= VALIDATE_EVERY:
                clock["last_check"] = elapsed
                v = dict(validate(self.model, scale, cfg), steps=int(self.num_timesteps), wall=elapsed)
                if not validations or runs.rank(v) > runs.rank(runs.best(validations)):
                    best["params"] = io.BytesIO()
                    self.model.save(best["params"])
                validations.append(v)
            return elapsed < 60 * minutes
    model.learn(total_timesteps=10 ** 9, callback=Budget())
    wall = time.perf_counter() - clock["start"]
    result = {"seed": seed, "steps": int(model.num_timesteps), "wall_minutes": wall / 60,
              "episodes": None, "validations": [{k: v[k] for k in ("steps", "wall", "score", "survived", "episodes",
                                                                   "mean_paper_return", "passes")} for v in validations]}
    kept = {"last": model}
    if "params" in best:
        best["params"].seek(0)
        kept["best"] = sb3.PPO.load(best["params"], device="cpu")
    quad = train.make_env(cfg)
    for which, m in kept.items():
        flights = {"agent": (lambda s, m=m: controller(m, scale), quad)}
        result[which] = {sc: evaluate.evaluate(flights, sc, evaluate.EPISODES[sc])[0]["agent"]
                         for sc in ("test", "wall")}
    return result


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    p.error = runs.fail
    p.add_argument("--presets", default="paper,improved", help="comma list of paper, improved")
    p.add_argument("--seeds", default=",".join(map(str, SEEDS)), help="comma list of seeds")
    p.add_argument("--minutes", type=runs.POSITIVE, help="the budget of every run (default: our DDPG's median run)")
    p.add_argument("--results-dir", default=os.path.join("runs", "results"),
                   help="where ppo-PRESET.json goes; the budget is read from results/")
    args = p.parse_args(argv)
    args.preset_list = [x for x in args.presets.split(",") if x]
    if not args.preset_list or any(x not in IDS for x in args.preset_list):
        runs.fail(f"argument --presets: a comma list of {', '.join(IDS)}, got {args.presets!r}")
    try:
        args.seed_list = [int(s) for s in args.seeds.split(",")]
    except ValueError:
        runs.fail(f"argument --seeds: a comma list of integers, got {args.seeds!r}")
    return args


def main(argv=None):
    try:
        args = parse_args(argv)
        _, sb3, gymnasium = import_sb3()
        for preset in args.preset_list:
            minutes = args.minutes or budget_minutes(os.path.join(runs.ROOT, "results"), preset)
            seeds = []
            for seed in args.seed_list:
                print(f"PPO on {IDS[preset]}, seed {seed}, {minutes:.2f} min", flush=True)
                seeds.append(train_seed(preset, seed, minutes, sb3, gymnasium))
                best = seeds[-1].get("best", seeds[-1]["last"])["test"]
                print(f"  {seeds[-1]['steps']:,} steps; kept policy: {best['survived']}/{best['episodes']} "
                      f"Table III starts survived", flush=True)
            path = os.path.join(args.results_dir, f"ppo-{preset}.json")
            runs.write_json(path, {"experiment": f"ppo-{preset}", "budget_minutes": minutes,
                                   "command": f"python -m class_kit.ppo --presets {preset} --seeds {args.seeds}",
                                   "question": f"PPO (Stable-Baselines3 defaults) on {IDS[preset]}, our DDPG's budget",
                                   "seeds": seeds})
            print(f"wrote {path}")
        return 0
    except runs.BadInput as e:
        return runs.report_bad_input("class_kit.ppo", e)


if __name__ == "__main__":
    sys.exit(main())
