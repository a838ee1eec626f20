"""Write the math yourself: the blanks of the paper's equations, each checked.

Fill in a body below, then ask whether it is right:

    python -m pytest -q test_all.py -k exercise      # a blank is skipped; a wrong answer says why

Each blank has the reference's arguments and returns what it returns (ddpg_numpy.py and
env.py hold the reference: try before you look). Once yours pass, fly with them in place
of the reference, those you have written and the rest the reference's:

    python -m class_kit.exercises --reward improved             # any flags of train.py

The checkers are below the blanks; nothing in the core imports this file.
"""
import math
import os
import sys

import numpy as np

import runs

if __name__ == "__main__":
    runs.start("class_kit.exercises")   # before env.py imports mujoco: a bad MUJOCO_GL is one line
import ddpg_numpy as dd  # noqa: E402
import env as quadenv  # noqa: E402
import train  # noqa: E402


class NotWritten(NotImplementedError):
    """A blank that has not been filled in yet."""


# ---- the blanks
def target(agent, r, s2, d):
    """eq. (3)'s target y = r + gamma (1 - d) Q_targ(s2, mu_targ(s2)), shape (B, 1), for
    r, d (B,) and scaled s2 (B, S). Use agent.actor_targ.forward, agent.to_box,
    agent.critic_targ.forward (its input is [s, a] side by side) and agent.gamma."""
    raise NotWritten("target")


def critic_grads(agent, s, a, y):
    """eq. (3)'s loss L = mean (Q(s, a) - y)^2 for s (B, S), a (B, A), fixed y (B, 1): fill
    agent.critic.grads with dL/dW, dL/db (agent.critic.forward, then .backward of dL/dQ,
    with dx=None) and return (L, mean Q) as two floats."""
    raise NotWritten("critic_grads")


def actor_grads(agent, s):
    """eq. (4): J = -mean Q(s, mu(s)) for s (B, S), to minimise. Fill agent.actor.grads with
    dJ/dtheta_mu: backprop through the critic, its parameters held fixed (grads=False), to its
    action input (dx=agent.action_columns), then through agent.to_box into the actor. Return J."""
    raise NotWritten("actor_grads")


def soft_update(theta_targ, theta, tau):
    """eq. (5), (6): theta_targ <- tau theta_targ + (1 - tau) theta, in place (the paper's
    tau weighs the old target)."""
    raise NotWritten("soft_update")


def mlp_backward(net, dy, cache, grads=True, dx=slice(None)):
    """MLP.backward: dy = dL/dy (B, n_out) -> dL/dx for the input columns dx (B, k), None for
    dx=None; fill net.grads[f"W{l}"], net.grads[f"b{l}"] unless grads=False. cache is what
    net.forward returned: (the input of every layer, the last pre-activation z, the output y);
    net.layers holds (W, b) in order, W (n_in, n_out); dd.OUTPUTS[net.out][1](z, y) is dy/dz
    of the output; a hidden layer's derivative is 1 - h^2 of its tanh output h."""
    raise NotWritten("mlp_backward")


def orientation_reward(roll, pitch):
    """eq. (7): minus the Euclidean norm of (roll, pitch), radians."""
    raise NotWritten("orientation_reward")


def range_reward(ranges):
    """eq. (8): ranges (n,) in m -> the sum of each reading / 3, where a normalised reading
    below 1/3 (closer than 1 m) counts as -14 instead."""
    raise NotWritten("range_reward")


# ---- the checkers: each returns what is wrong, [] when nothing is
def close(a, b, tol=1e-6):
    """Relative error under tol, its denominator floored (CS231n's gradient check)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    return a.shape == b.shape and bool(np.all(np.abs(a - b) / np.maximum(1e-8, np.abs(a) + np.abs(b)) < tol))


def numerical_grad(f, x, h=1e-5):
    """Centred finite differences of the scalar f() with respect to the array x (in place)."""
    g = np.zeros(x.shape)
    for i in np.ndindex(x.shape):
        old = x[i]
        x[i] = old + h
        fp = f()
        x[i] = old - h
        fm = f()
        x[i] = old
        g[i] = (fp - fm) / (2 * h)
    return g


def compare(name, got, want, tol=1e-6):
    """What is off between an answer and the truth, in words; [] if they agree."""
    got, want = np.asarray(got, float), np.asarray(want, float)
    if got.shape != want.shape:
        return [f"{name} has shape {got.shape}, expected {want.shape}"]
    if close(got, want, tol):
        return []
    err = np.abs(got - want) / np.maximum(1e-8, np.abs(got) + np.abs(want))
    worst = np.unravel_index(np.argmax(err), err.shape)
    hint = ""
    if close(got, -want, 1e-4):
        hint = ": the sign is flipped"
    elif not np.any(got):
        hint = ": nothing was written there"
    elif close(got, 2 * want, 1e-4) or close(2 * got, want, 1e-4):
        hint = ": off by a factor of 2"
    return [f"{name}: {int(np.sum(err >= tol))} of {err.size} entries off, the worst at {tuple(map(int, worst))}: "
            f"expected {float(want[worst]):.6g} (finite differences or the equation), got {float(got[worst]):.6g}{hint}"]


def small_agent(seed=0, actor_out="tanh"):
    """S = 3, A = 2, H = (5, 4), float64: small enough for finite differences."""
    agent = dd.DDPG(3, 2, seed=seed, hidden=(5, 4), buffer_size=64, batch_size=8, actor_out=actor_out,
                    act_low=-1.0, act_high=1.0)
    rng = np.random.default_rng(seed)
    for net in (agent.actor, agent.critic, agent.actor_targ, agent.critic_targ):
        net.theta[...] = 0.5 * rng.standard_normal(net.theta.shape)     # away from the small init
    return agent, rng


def check_target(fn):
    """y against eq. (3) by hand, terminal and non-terminal rows apart."""
    agent, rng = small_agent(1)
    r, s2, d = rng.standard_normal(6), rng.standard_normal((6, 3)), np.array([1.0, 0, 0, 1, 0, 0])
    got = np.asarray(fn(agent, r, s2, d), float)
    q = lambda actor, critic: critic.forward(np.hstack([s2, agent.to_box(actor.forward(s2)[0])]))[0][:, 0]
    bootstrap = r + agent.gamma * q(agent.actor_targ, agent.critic_targ)     # every row, no mask
    online = r + agent.gamma * q(agent.actor, agent.critic)                  # the online networks
    if got.shape != (6, 1):
        return [f"y has shape {got.shape}, expected (B, 1) = (6, 1)"]
    problems, end, on = [], d == 1, d == 0
    if not close(got[end, 0], r[end]):
        problems.append("after a terminal state (d = 1) y must be r alone"
                        + (": the done mask (1 - d) is missing" if close(got[end, 0], bootstrap[end]) else ""))
    if not close(got[on, 0], bootstrap[on]):
        problems.append("y is off where d = 0" + (": it bootstraps from the online networks, not the targets"
                                                  if close(got[on, 0], online[on]) else ""))
    return problems


def check_critic_grads(fn):
    """The loss and mean Q against their formulas, every gradient against finite differences."""
    agent, rng = small_agent(2)
    s, a, y = rng.standard_normal((8, 3)), rng.uniform(-1, 1, (8, 2)), rng.standard_normal((8, 1))
    loss = lambda: float(np.mean((agent.critic.forward(np.hstack([s, a]))[0] - y) ** 2))
    q_mean = float(np.mean(agent.critic.forward(np.hstack([s, a]))[0]))
    agent.critic.dtheta[...] = 0.0
    out = fn(agent, s, a, y)
    problems = [] if isinstance(out, tuple) and len(out) == 2 else ["return (L, mean Q)"]
    if not problems:
        problems += compare("L", out[0], loss()) + compare("mean Q", out[1], q_mean)
    for k in agent.critic.params:
        problems += compare(f"critic.grads[{k!r}]", agent.critic.grads[k], numerical_grad(loss, agent.critic.params[k]), 1e-5)
    return problems


def check_actor_grads(fn):
    """J against eq. (4), the actor's gradient against finite differences, the critic untouched."""
    agent, rng = small_agent(3)
    s = rng.standard_normal((8, 3))
    J = lambda: -float(np.mean(agent.critic.forward(np.hstack([s, agent.to_box(agent.actor.forward(s)[0])]))[0]))
    critic = agent.critic.theta.copy()
    agent.actor.dtheta[...] = 0.0
    problems = compare("J", fn(agent, s), J())
    if not np.array_equal(agent.critic.theta, critic):
        problems.append("the critic's parameters changed: eq. (4) moves the actor only")
    for k in agent.actor.params:
        problems += compare(f"actor.grads[{k!r}]", agent.actor.grads[k], numerical_grad(J, agent.actor.params[k]), 1e-5)
    return problems


def check_soft_update(fn):
    """In place, and tau on the old target."""
    old, theta = np.array([1.0, 2.0, -4.0]), np.array([3.0, 0.0, 4.0])
    targ = old.copy()
    fn(targ, theta, 0.995)
    if np.array_equal(targ, old):
        return ["theta_targ did not change: update it in place (theta_targ *= ..., theta_targ += ...); "
                "a new array bound to the name inside the function changes nothing outside it"]
    if close(targ, 0.005 * old + 0.995 * theta):
        return ["tau the wrong way round: the paper's tau = 0.995 weighs the OLD target"]
    return compare("theta_targ", targ, 0.995 * old + 0.005 * theta)


def check_mlp_backward(fn):
    """dL/dx and every parameter gradient against finite differences, for each output kind."""
    problems, rng = [], np.random.default_rng(4)
    for out in dd.OUT_KINDS:
        net = dd.MLP([3, 5, 4, 2], out=out, seed=1)
        net.params["b3"][...] = 0.5                     # a clip output inside (0, 1), with a gradient
        x, w = rng.uniform(-1, 1, (7, 3)), rng.standard_normal((7, 2))
        f = lambda: float(np.sum(w * net.forward(x)[0]))
        net.dtheta[...] = 0.0
        dx = fn(net, w, net.forward(x)[1])
        problems += compare(f"{out}: dL/dx", dx, numerical_grad(f, x))
        for k in net.params:
            problems += compare(f"{out}: grads[{k!r}]", net.grads[k], numerical_grad(f, net.params[k]))
    net.dtheta[...] = 0.0
    if fn(net, w, net.forward(x)[1], grads=False, dx=None) is not None or np.any(net.dtheta):
        problems.append("grads=False, dx=None: fill no gradient and return None")
    part = fn(net, w, net.forward(x)[1], grads=False, dx=slice(1, 3))
    problems += compare("dx=slice(1, 3): dL/dx[:, 1:3]", part, numerical_grad(f, x)[:, 1:3])
    return problems


def check_orientation_reward(fn):
    """Hand-worked cases of eq. (7)."""
    cases = [((0.3, -0.4), -0.5), ((0.0, 0.0), 0.0), ((-0.6, 0.8), -1.0)]
    return [f"orientation_reward{args} = {fn(*args)}, expected {want} (eq. (7): -sqrt(roll^2 + pitch^2))"
            for args, want in cases if not math.isclose(fn(*args), want, abs_tol=1e-12)]


def check_range_reward(fn):
    """Hand-worked cases of eq. (8)."""
    far = [3.0] * 12
    cases = [([0.99, 1.01] + far, -14 + 1.01 / 3 + 12), ([1.5, 2.4] + far, 0.5 + 0.8 + 12),
             ([3.0] * 14, 14.0), ([0.2] * 14, -14.0 * 14)]
    return [f"range_reward of {r[:2]} and 12 rays at 3 m = {fn(np.array(r)):.4f}, expected {want:.4f} (eq. (8): "
            "d / 3, or -14 closer than 1 m)" for r, want in cases if not math.isclose(fn(np.array(r)), want, rel_tol=1e-9)]


# ---- each blank (by its name above): the reference it replaces, and its checker
EXERCISES = {
    "target": ((dd.DDPG, "target"), check_target),
    "critic_grads": ((dd.DDPG, "critic_grads"), check_critic_grads),
    "actor_grads": ((dd.DDPG, "actor_grads"), check_actor_grads),
    "soft_update": ((dd, "soft_update"), check_soft_update),
    "mlp_backward": ((dd.MLP, "backward"), check_mlp_backward),
    "orientation_reward": ((quadenv, "orientation_reward"), check_orientation_reward),
    "range_reward": ((quadenv, "range_reward"), check_range_reward),
}


def check(name, fn=None):
    """(written, problems) of one exercise: fn defaults to the blank of that name."""
    try:
        return True, EXERCISES[name][1](fn or globals()[name])
    except NotWritten:
        return False, []


def use_yours():
    """Put every blank that is written and passes its checker in place of the reference;
    returns {name: "yours" | "not written" | "wrong, ...: the first problem"}."""
    said = {}
    for name, ((owner, attr), _) in EXERCISES.items():
        written, problems = check(name)
        if written and not problems:
            setattr(owner, attr, globals()[name])
        said[name] = "yours" if written and not problems else \
            "not written" if not written else f"wrong, the reference flies: {problems[0]}"
    return said


FOLDER = os.path.join("runs", "exercises")   # its runs: never train.py's, nor runs/latest


def main(argv=None):
    """Train with your answers in place of the reference: python -m class_kit.exercises [train.py
    flags], into runs/exercises/ (evaluate.py --run names one there)."""
    for name, state in use_yours().items():
        print(f"{name}: {state}")
    return train.main(argv, program="class_kit.exercises", folder=FOLDER)


if __name__ == "__main__":
    sys.exit(main())
