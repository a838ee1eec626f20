"""Where the time goes: python -m tools.bench [--json FILE] [--steps N] [--tests]

Medians over repeated timings after a warm-up, on the machine it runs on, each beside the
floor it is measured against:
1. QuadEnv.step(), as train.py's loop steps it, against its own
   physics alone (mj_step2, mj_step1, the accelerometer's stage) in the states it visits,
   and against raw MuJoCo: mj_step of quad.xml with its 14 rangefinders, one per 0.01 s
   physics step (the paper's preset takes one per decision, the improved two), in those
   states and hovering; all timed in turn, round by round;
2. DDPG.learn() against its numpy-call floor: the same matrix products and tanh calls
   timed alone, at the paper's sizes and the improved preset's;
3. the training loop of train.py (the improved preset) against the sum of its parts
   (env.step, act, remember and learn every --update-every decisions, each timed alone);
4. time to a policy against that floor: the decisions after which each seed of
   results/improved.json found its kept policy, at the loop's floor, beside the minutes
   the run took to find it;
5. with --tests, the test suite, python -m pytest -q test_all.py, as a whole.
"""
import argparse
import json
import os
import subprocess
import sys
import time
import timeit

import numpy as np

import runs

if __name__ == "__main__":
    runs.start("tools.bench")   # the float kernels pinned, as train.py's
import mujoco  # noqa: E402

import ddpg_numpy as dd  # noqa: E402
import env as quadenv  # noqa: E402
import train  # noqa: E402

HERE = runs.ROOT   # the repository
A, H = 4, dd.HIDDEN[0]
PRESETS = {"paper": dict(train.PAPER, reward="paper"), "improved": dict(train.IMPROVED, reward="improved")}


def median_us(f, number, repeat=7):
    """Median microseconds per call of f, after one warm-up call."""
    f()
    return float(np.median(timeit.repeat(f, number=number, repeat=repeat))) / number * 1e6


def physics_us(number=2000):
    """Microseconds per bare mj_step of quad.xml with layout A's 14 rangefinders, hovering."""
    m = quadenv.compile_model("a")
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    d.qpos[0:3] = [3.0, 2.0, 1.5]          # near a wall and the floor: most rays hit
    return median_us(lambda: mujoco.mj_step(m, d), number)


def env_physics_us(e, raw=False):
    """Microseconds per decision of env.step's physics alone (QuadEnv._advance: mj_step2 and
    mj_step1 action_repeat times, then mj_forwardSkip for the accelerometer), or with raw=True
    of as many bare mj_step, in the states the environment visits under uniform random actions
    from its own starts, resets included."""
    rng = np.random.default_rng(0)
    e.reset(seed=0)
    m, d, total, n = e.model, e.data, 0.0, 3000

    def bare_step():
        mujoco.mj_step(m, d)
        return True                     # _advance's "still finite"; the reset below catches a crash

    def own_step():   # as step() does: contacts and sensors at every physics step
        ok = all(e._advance() for _ in range(e.action_repeat))
        mujoco.mj_forwardSkip(m, d, mujoco.mjtStage.mjSTAGE_VEL, 0)   # once a decision
        return ok
    advance = (lambda: all(bare_step() for _ in range(e.action_repeat))) if raw else own_step
    for a in rng.uniform(e.action_space.low, e.action_space.high, (n, e.act_dim)):
        d.ctrl[:] = e.rotor_commands(a.tolist())
        t0 = time.perf_counter()
        ok = advance()
        total += time.perf_counter() - t0
        if not ok or d.ncon > 0 or not quadenv.inside_room(d.qpos):
            e.reset()
    return total / n * 1e6


def env_step_us(e, repeat=7):
    """Microseconds per QuadEnv.step() with uniform random actions in its box (drawn before the
    clock starts: a draw costs about as much as the step), resets included."""
    e.reset(seed=0)
    actions = iter(np.random.default_rng(0).uniform(e.action_space.low, e.action_space.high,
                                                    (2000 * (repeat + 1) + 1, e.act_dim)))

    def step():
        _, _, term, trunc, _ = e.step(next(actions))
        if term or trunc:
            e.reset()
    return median_us(step, 2000, repeat)


def env_side_by_side_us(cfg, rounds=7):
    """Medians over rounds of [env.step, its own physics, bare mj_step in the states it visits,
    bare mj_step hovering], all per decision and timed in turn in each round, so that a drift of
    the machine's speed moves them alike."""
    e = train.make_env(cfg)   # as train.py's loop steps it
    t = [(env_step_us(e, repeat=1), env_physics_us(e), env_physics_us(e, raw=True),
          e.action_repeat * physics_us()) for _ in range(rounds)]
    return [float(np.median(column)) for column in zip(*t)]


def filled_agent(cfg, env):
    """The preset's agent with a replay buffer of random transitions to learn from."""
    agent, rng = train.make_agent(cfg, env), np.random.default_rng(1)
    for _ in range(2 * agent.batch_size):
        agent.remember(rng.standard_normal(env.obs_dim), rng.uniform(-1, 1, A), rng.standard_normal(),
                       rng.standard_normal(env.obs_dim), rng.random() < 0.05)
    return agent


def floor_us(S, B, dtype):
    """The matrix products and tanh calls of one learn(), each timed alone: batch-major, as
    ddpg_numpy lays them out (h.T and W.T are transposed views there too)."""
    rng = np.random.default_rng(0)
    N = lambda r, c: rng.standard_normal((r, c)).astype(dtype)
    T = lambda r, c: N(c, r).T                                        # a transposed view (r, c)
    fwd = lambda n_in, n_out: [(N(B, n_in), N(n_in, H)), (N(B, H), N(H, H)), (N(B, H), N(H, n_out))]
    dW = lambda n_in, n_out: [(T(H, B), N(B, n_out)), (T(H, B), N(B, H)), (T(n_in, B), N(B, H))]
    dh = lambda n_out: [(N(B, n_out), T(n_out, H)), (N(B, H), T(H, H))]
    products = (fwd(S, A) + fwd(S + A, 1)                             # target y: mu_targ, Q_targ
                + fwd(S + A, 1) + dW(S + A, 1) + dh(1)                # critic step, eq. (3)
                + fwd(S, A) + fwd(S + A, 1) + dh(1) + [(N(B, H), T(H, A))]   # dQ/da, eq. (4) ...
                + dW(S, A) + dh(A))                                   # ... into the actor
    x = N(B, H)
    calls = [lambda a=a, b=b: np.dot(a, b) for a, b in products] + [lambda: np.tanh(x)] * 10
    return sum(median_us(c, 300, 5) for c in calls)


def loop_us(cfg, steps):
    """train.py's inner loop for `steps` decisions, timed per part: (us per decision, {part: us})."""
    env = train.make_env(cfg)
    agent, rng = filled_agent(cfg, env), np.random.default_rng(0)
    s, _ = env.reset(seed=0)
    parts, clock = {"env": 0.0, "act": 0.0, "remember": 0.0, "learn": 0.0}, time.perf_counter
    t_start = clock()
    for t in range(steps):
        t0 = clock()
        a = agent.act(s, cfg["noise_mean_after"], cfg["noise_std"], rng)
        t1 = clock()
        s2, r, terminated, truncated, _ = env.step(a)
        t2 = clock()
        agent.remember(s, a, r, s2, terminated)
        t3 = clock()
        if t % cfg["update_every"] == 0:
            agent.learn()
        t4 = clock()
        s = s2
        if terminated or truncated:
            s, _ = env.reset()
        for part, dt in zip(parts, (t2 - t1, t1 - t0, t3 - t2, t4 - t3)):
            parts[part] += dt
    total = clock() - t_start
    return total / steps * 1e6, {k: v / steps * 1e6 for k, v in parts.items()}


def parts_alone_us(cfg):
    """env.step, act, remember and learn of a preset each timed alone: {part: us per decision}."""
    env = train.make_env(cfg)
    agent, rng = filled_agent(cfg, env), np.random.default_rng(2)
    obs = env.reset(seed=0)[0]
    a = agent.act(obs)
    return {"env": env_step_us(env), "act": median_us(lambda: agent.act(obs, 0.0, 0.1, rng), 3000),
            "remember": median_us(lambda: agent.remember(obs, a, 1.0, obs, False), 3000),
            "learn": median_us(agent.learn, 200) / cfg["update_every"]}


def policy_decisions(results="results/improved.json"):
    """(decisions, minutes) at which each seed of the results file found its kept policy."""
    path = os.path.join(HERE, results)
    if not os.path.isfile(path):
        return []
    found = []
    for s in json.load(open(path))["seeds"]:
        v = runs.best(s["validations"])                 # the kept policy: the first of the best
        found.append((v["steps"], v["wall"] / 60))
    return found


def test_suite_s():
    """Seconds of python -m pytest -q test_all.py, as a whole."""
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "pytest", "-q", "test_all.py"], cwd=HERE,
                          stdout=subprocess.DEVNULL)
    if done.returncode != 0:   # a time of a failing suite is no number to keep
        runs.fail(f"--tests: python -m pytest -q test_all.py failed (status {done.returncode}): "
                  "run it to see why; nothing written")
    return time.perf_counter() - t0


def measure(steps, tests):
    """Every number of the table, and its rows: [what, time, ratio]."""
    r, rows = {"load_average": os.getloadavg()[0]}, []   # other work on the machine, before any timing
    for name, k in (("paper", 1), ("improved", 2)):
        us, physics, visited, hover = env_side_by_side_us(PRESETS[name])
        r[f"env_step_us_{name}"], r[f"env_physics_us_{name}"] = us, physics
        r[f"env_mj_step_us_{name}"], r[f"mj_step_hover_us_{name}"] = visited, hover
        rows.append([f"1. QuadEnv.step(), {name} preset ({k} x 0.01 s)", f"{us:.1f} us",
                     f"{us / physics:.2f} x its own physics alone in the states it visits "
                     f"({physics:.1f} us); {us / visited:.2f} x bare mj_step there ({visited:.1f} us), "
                     f"{us / hover:.2f} x hovering ({hover:.1f} us)"])
    for name, (S, B) in (("paper", (29, dd.BATCH_SIZE)), ("improved", (47, PRESETS["improved"]["batch_size"]))):
        cfg = dict(PRESETS[name], dtype="float32", obs_extras="" if name == "paper" else PRESETS[name]["obs_extras"])
        learn = median_us(filled_agent(cfg, train.make_env(cfg)).learn, 200)
        floor = floor_us(S, B, np.float32)
        r[f"learn_us_{name}"], r[f"floor_us_{name}"] = learn, floor
        rows.append([f"2. learn() float32, S = {S}, B = {B}", f"{learn:.0f} us",
                     f"{learn / floor:.2f} x its numpy-call floor ({floor:.0f} us)"])
    cfg = PRESETS["improved"]
    loop, shares = loop_us(cfg, steps)
    alone = parts_alone_us(cfg)
    floor = sum(alone.values())
    r.update(loop_us=loop, loop_parts_us=shares, parts_alone_us=alone, loop_floor_us=floor)
    rows.append([f"3. training loop, improved preset, {steps:,} decisions", f"{loop:.0f} us per decision",
                 f"{loop / floor:.2f} x the sum of its parts alone ({floor:.0f} us: "
                 + ", ".join(f"{k} {v:.0f}" for k, v in alone.items()) + ")"])
    found = policy_decisions()
    if found:
        decisions, minutes = np.median([f[0] for f in found]), np.median([f[1] for f in found])
        r.update(policy_decisions_median=decisions, policy_minutes_median=minutes,
                 policy_floor_minutes=decisions * floor / 60e6)
        rows.append(["4. time to a policy, median seed of results/improved.json",
                     f"{minutes:.2f} min ({decisions:,.0f} decisions)",
                     f"{minutes / r['policy_floor_minutes']:.2f} x the loop's floor "
                     f"({r['policy_floor_minutes']:.2f} min)"])
    if tests:
        r["test_suite_s"] = test_suite_s()
        rows.append(["5. python -m pytest -q test_all.py", f"{r['test_suite_s']:.0f} s", ""])
    r["rows"] = rows
    return r


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    p.error = runs.fail
    p.add_argument("--json", help="also write the numbers to this file")
    p.add_argument("--steps", type=runs.POSITIVE_INT, default=20_000, help="decisions of the training loop timed in (3)")
    p.add_argument("--tests", action="store_true", help="also time the test suite (5)")
    try:
        args = p.parse_args(argv)
        r = measure(args.steps, args.tests)
    except runs.BadInput as error:
        return runs.report_bad_input("tools.bench", error)
    width = max(len(what) for what, _, _ in r["rows"]) + 2
    for what, t, ratio in r["rows"]:
        print(f"{what:<{width}}{t:>28}  {ratio}")
    if args.json:
        runs.write_json(args.json, r)
    return 0


if __name__ == "__main__":
    sys.exit(main())
