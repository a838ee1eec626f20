"""Where the time goes: python bench.py [--json FILE] [--steps N] [--decisions N]

Medians over repeated timings after a warm-up, on the machine it runs on:
1. raw MuJoCo steps of quad.xml, with and without rangefinders;
2. QuadEnv.step() with random actions (resets included), and its ratio to (1);
3. DDPG.learn() at batch 128 with the paper's sizes, float64 and float32, beside the
   floor of the same matrix products and tanh calls timed alone; DDPG.act();
4. end-to-end training steps per second (the loop of train.py, timed per part);
5. the share of env, act, learn and the rest in (4);
6. the floor of an improved-preset run: per decision one QuadEnv.step() and one act() of
   that preset, and learn() (its sizes and batch) once every --update-every decisions;
   times the decisions a run needs (--decisions).
"""
import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import json
import sys
import time
import timeit

import mujoco
import numpy as np

import ddpg_numpy as dd
import env as quadenv
import train

B, S, A, H = dd.BATCH_SIZE, 29, 4, dd.HIDDEN[0]


def median_us(f, number, repeat=7):
    """Median microseconds per call of f, after one warm-up call."""
    f()
    return float(np.median(timeit.repeat(f, number=number, repeat=repeat))) / number * 1e6


def physics_us(with_ranges):
    """Microseconds per 0.01 s control step of bare mj_step on quad.xml (layout A)."""
    spec = mujoco.MjSpec.from_file(quadenv.XML_PATH)
    for sensor in list(spec.sensors):
        rangefinder = sensor.type == mujoco.mjtSensor.mjSENS_RANGEFINDER
        if rangefinder and (not with_ranges or sensor.name not in quadenv.LAYOUTS["a"]):
            spec.delete(sensor)
    m = spec.compile()
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    d.qpos[0:3] = [3.0, 2.0, 1.5]          # near a wall and the floor: most rays hit
    return median_us(lambda: mujoco.mj_step(m, d), 2000)


def env_step_us(e=None):
    """Microseconds per QuadEnv.step() (the paper's by default) with uniform random actions
    in its box, resets included."""
    e, rng = e or quadenv.QuadEnv(), np.random.default_rng(0)
    e.reset(seed=0)
    low, high = e.action_space.low, e.action_space.high

    def step():
        _, _, term, trunc, _ = e.step(rng.uniform(low, high))
        if term or trunc:
            e.reset()
    return median_us(step, 2000)


def floor_calls(dt):
    """The matrix products and tanh calls of one learn(), batch-major as ddpg_numpy lays them
    out (h.T and W.T are transposed views there too), each timed alone."""
    rng = np.random.default_rng(0)
    N = lambda r, c: rng.standard_normal((r, c)).astype(dt)
    T = lambda r, c: N(c, r).T                                  # a transposed view (r, c)
    fwd = lambda n_in, n_out: [(N(B, n_in), N(n_in, H)), (N(B, H), N(H, H)), (N(B, H), N(H, n_out))]
    bwd = lambda n_in, n_out: [(T(H, B), N(B, n_out)), (N(B, n_out), T(n_out, H)),   # layer 3: dW, dh
                               (T(H, B), N(B, H)), (N(B, H), T(H, H)),               # layer 2
                               (T(n_in, B), N(B, H)), (N(B, H), T(H, n_in))]         # layer 1
    products = (fwd(S, A) + fwd(S + A, 1)                    # target y: mu_targ, Q_targ
                + fwd(S + A, 1) + bwd(S + A, 1)              # critic step, eq. (3)
                + fwd(S, A) + fwd(S + A, 1) + bwd(S + A, 1)  # actor step, eq. (4): dQ/da ...
                + bwd(S, A))                                 # ... into the actor
    calls = [lambda a=a, b=b: a @ b for a, b in products]
    x = N(B, H)
    calls += [lambda: np.tanh(x)] * 10                      # 2 per forward pass of 5 passes
    return calls


def agent_us(dtype, obs_dim=S, batch_size=B, floor=True):
    """(learn us, floor us or None, act us) at the paper's sizes (or obs_dim, batch_size)."""
    agent = dd.DDPG(obs_dim, A, seed=0, dtype=dtype, batch_size=batch_size)
    rng = np.random.default_rng(1)
    for _ in range(2 * batch_size):
        agent.remember(rng.standard_normal(obs_dim), rng.uniform(0, 1, A), rng.standard_normal(),
                       rng.standard_normal(obs_dim), rng.random() < 0.05)
    obs = rng.standard_normal(obs_dim)
    learn = median_us(agent.learn, 200)
    products = sum(median_us(c, 300, 5) for c in floor_calls(dtype)) if floor else None
    act = median_us(lambda: agent.act(obs, 0.5, 0.3, rng), 3000)
    return learn, products, act


def improved_run_floor(decisions):
    """Section 6: (env us, act us, learn us, K, seconds) for `decisions` decisions of the
    improved preset, with nothing else (no validation, no Python of the loop)."""
    cfg = dict(train.IMPROVED, reward="improved")
    env = train.make_env(cfg)
    env_us = env_step_us(env)
    learn, _, act = agent_us(cfg["dtype"], env.obs_dim, cfg["batch_size"], floor=False)
    k = cfg["update_every"]
    return env_us, act, learn, k, decisions * (env_us + act + learn / k) / 1e6


def training_loop(steps, dtype="float32"):
    """train.py's inner loop on the paper preset, timed per part: (steps/s, shares)."""
    cfg = dict(train.PAPER, reward="paper", dtype=dtype, noise_switch=0)
    env = train.make_env(cfg)
    agent, rng = train.make_agent(cfg, env), np.random.default_rng(0)
    s, _ = env.reset(seed=0)
    parts, clock = {"env": 0.0, "act": 0.0, "learn": 0.0, "remember": 0.0}, time.perf_counter
    t_start = clock()
    for _ in range(steps):
        t0 = clock()
        a = agent.act(s, cfg["noise_mean_after"], cfg["noise_std"], rng)
        t1 = clock()
        s2, r, terminated, truncated, _ = env.step(a)
        t2 = clock()
        agent.remember(s, a, r, s2, terminated)
        t3 = clock()
        agent.learn()
        t4 = clock()
        s = s2
        if terminated or truncated:
            s, _ = env.reset()
        parts["act"] += t1 - t0
        parts["env"] += t2 - t1
        parts["remember"] += t3 - t2
        parts["learn"] += t4 - t3
    total = clock() - t_start
    shares = {k: v / total for k, v in parts.items()}
    shares["rest"] = 1.0 - sum(shares.values())
    return steps / total, shares


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", help="also write the numbers to this file")
    p.add_argument("--steps", type=int, default=20_000, help="training steps timed in (4)")
    p.add_argument("--decisions", type=int, default=300_000,
                   help="decisions of an improved run, for its floor in (6)")
    args = p.parse_args(argv)
    raw, bare = physics_us(True), physics_us(False)
    env_us = env_step_us()
    r = {"mj_step_us": raw, "mj_step_per_s": 1e6 / raw, "mj_step_no_ranges_us": bare,
         "env_step_us": env_us, "env_step_per_s": 1e6 / env_us, "env_over_raw": env_us / raw}
    for dtype in ("float64", "float32"):
        learn, floor, act = agent_us(dtype)
        r.update({f"learn_us_{dtype}": learn, f"floor_us_{dtype}": floor,
                  f"learn_over_floor_{dtype}": learn / floor, f"act_us_{dtype}": act})
    r["train_steps_per_s"], r["train_shares"] = training_loop(args.steps)
    env6, act6, learn6, k, floor_s = improved_run_floor(args.decisions)
    r.update(improved_env_step_us=env6, improved_act_us=act6, improved_learn_us=learn6,
             improved_update_every=k, improved_floor_s=floor_s, decisions=args.decisions)
    rows = [("1. mj_step, 14 rangefinders", f"{raw:.1f} us", f"{1e6 / raw:,.0f} /s"),
            ("1. mj_step, no rangefinders", f"{bare:.1f} us", f"{1e6 / bare:,.0f} /s"),
            ("2. QuadEnv.step(), random", f"{env_us:.1f} us", f"{env_us / raw:.2f} x raw"),
            ("3. learn() float64", f"{r['learn_us_float64']:.0f} us",
             f"{r['learn_over_floor_float64']:.2f} x floor {r['floor_us_float64']:.0f} us"),
            ("3. learn() float32", f"{r['learn_us_float32']:.0f} us",
             f"{r['learn_over_floor_float32']:.2f} x floor {r['floor_us_float32']:.0f} us"),
            ("3. act() float32", f"{r['act_us_float32']:.1f} us", ""),
            (f"4. training, float32, {args.steps} steps", f"{r['train_steps_per_s']:,.0f} steps/s", ""),
            ("5. shares", ", ".join(f"{k} {v:.0%}" for k, v in r["train_shares"].items()), ""),
            ("6. improved: env, act, learn", f"{env6:.0f}, {act6:.0f}, {learn6:.0f} us",
             f"learn every {k} decisions"),
            (f"6. floor of {args.decisions:,} decisions", f"{floor_s / 60:.1f} min",
             f"{args.decisions / floor_s:,.0f} decisions/s")]
    for name, a, b in rows:
        print(f"{name:<36}{a:>18}  {b}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(r, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
