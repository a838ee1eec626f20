"""DDPG from scratch in numpy with manual backprop: the agent of "Collision Prevention in
Quadrotor using Deep Reinforcement Learning" (III.B, IV.A, Table I). It knows nothing of
MuJoCo: it sees observation vectors of size S and acts with vectors of size A."""

import json
import math
import os
import tempfile
import zipfile

import numpy as np

# Table I: the one place for the agent's numbers (train.py takes its flag defaults from here).
BUFFER_SIZE = 50000     # |D|, Table I: replay buffer capacity, transitions
BATCH_SIZE = 128        # B, Table I: minibatch size per update
CRITIC_LR = 0.002       # Table I: critic Adam step size
ACTOR_LR = 0.001        # Table I: actor Adam step size
HIDDEN = (64, 64)       # H, Table I, Fig. 4, Fig. 5: two tanh hidden layers of 64 units
GAMMA = 0.99            # gamma, eq. (3), Table I: discount
TAU = 0.995             # tau, eq. (5), (6), Table I: weight on the OLD target (paper's convention)
LAST_INIT = 0.003       # Keras DDPG example: actor's last weights ~ U(-0.003, 0.003)
ADAM_BETA1, ADAM_BETA2, ADAM_EPS = 0.9, 0.999, 1e-7   # Keras Adam defaults
FORMAT = "ddpg_numpy-2"     # checkpoint format marker

# Shapes in comments: B batch, S obs_dim, A act_dim, H hidden width; arrays are batch-major.

# Output kinds of the last layer, each forward beside its derivative. "clip" is the paper's actor
# (linear, clipped to [0, 1]: z == y is 1 inside, 0 where clipped, so a saturated policy never
# recovers); "sigmoid" (to [0, 1]) and "tanh" (to [-1, 1]) are the smooth alternatives.
OUTPUTS = {  # kind: (y = f(z),                                dy/dz from z and y)
    "linear":   (lambda z: z,                                  lambda z, y: 1.0),
    "clip":     (lambda z: np.minimum(np.maximum(z, 0.0), 1.0), lambda z, y: z == y),
    "sigmoid":  (lambda z: 1.0 / (1.0 + np.exp(-z)),           lambda z, y: y * (1.0 - y)),
    "tanh":     (np.tanh,                                      lambda z, y: 1.0 - y * y),
}
OUT_KINDS = tuple(OUTPUTS)


def glorot_uniform(rng, n_in, n_out, dtype):
    """(n_out, n_in) weights ~ U(-l, l), l = sqrt(6 / (n_in + n_out)) (Keras's default)."""
    limit = math.sqrt(6.0 / (n_in + n_out))
    return rng.uniform(-limit, limit, (n_out, n_in)).astype(dtype)


def soft_update(theta_targ, theta, tau):
    """theta_targ <- tau theta_targ + (1 - tau) theta, in place (tau weighs the old target)."""
    theta_targ *= tau
    theta_targ += (1 - tau) * theta                                  # eq. (5), (6)


def _columns(rows, S, A):
    """Views s, a, r, s2, d of a table whose rows are [s, a, r, s2, d]."""
    return (rows[:, :S], rows[:, S:S + A], rows[:, S + A], rows[:, S + A + 1:2 * S + A + 1],
            rows[:, 2 * S + A + 1])


class MLP:
    """Fully connected net: tanh hidden layers, then an output kind. Layer l computes
    z = h @ W_l + b_l for its input h (B, n_in), with W_l (n_in, n_out) and b_l (n_out,)."""

    def __init__(self, sizes, out="linear", seed=0, dtype=np.float64, last_init=None):
        if out not in OUTPUTS:
            raise ValueError(f"out must be one of {OUT_KINDS}, got {out!r}")
        self.sizes, self.out, self.dtype = tuple(sizes), out, np.dtype(dtype)
        self.L = len(self.sizes) - 1
        # All parameters in one flat vector theta, params[...] views into it: Adam, the soft update
        # and a checkpoint see one array. Init as the Keras DDPG example: Glorot uniform weights
        # (drawn (n_out, n_in), then transposed), zero biases, the actor's last U(+-last_init): outputs near 0.
        pairs, rng = list(zip(self.sizes[:-1], self.sizes[1:])), np.random.default_rng(seed)
        self.theta = np.zeros(sum(m * n + n for m, n in pairs), self.dtype)
        self.dtheta = np.zeros_like(self.theta)                       # dL/dtheta, same layout
        self.params, self.grads, i = {}, {}, 0
        for l, (m, n) in enumerate(pairs, start=1):
            for key, shape in ((f"W{l}", (m, n)), (f"b{l}", (n,))):
                size = math.prod(shape)
                self.params[key] = self.theta[i:i + size].reshape(shape)
                self.grads[key] = self.dtheta[i:i + size].reshape(shape)
                i += size
            self.params[f"W{l}"][...] = glorot_uniform(rng, m, n, self.dtype).T
        # the same views as (W, b) pairs in layer order, for the loops of forward and backward
        self.layers = [(self.params[f"W{l}"], self.params[f"b{l}"]) for l in range(1, self.L + 1)]
        self.dlayers = [(self.grads[f"W{l}"], self.grads[f"b{l}"]) for l in range(1, self.L + 1)]
        if last_init is not None:
            m, n = pairs[-1]
            self.params[f"W{self.L}"][...] = rng.uniform(-last_init, last_init, (n, m)).T

    # np.dot rather than @: the same products, but matmul costs more per call at these sizes and
    # is slow for the critic's (B, 1) @ (1, H). Hidden layers add b and take tanh in place.
    def forward(self, x):
        """x (B, n_in) -> y (B, n_out), cache = (layer inputs, last pre-activation z, y)."""
        hs = [x]
        for W, b in self.layers[:-1]:
            z = np.dot(hs[-1], W)                       # (B, H) = (B, n_in) @ (n_in, H)
            z += b
            hs.append(np.tanh(z, out=z))                # hidden units: tanh (Fig. 4, 5)
        W, b = self.layers[-1]
        z = np.dot(hs[-1], W) + b                       # (B, n_out) = (B, H) @ (H, n_out)
        y = OUTPUTS[self.out][0](z)
        return y, (hs, z, y)

    def backward(self, dy, cache, grads=True, dx=slice(None)):
        """dy = dL/dy (B, n_out) -> dL/dx for the input columns dx (B, k), or None for dx=None
        (an input of data needs no gradient); fills self.grads with dL/dW, dL/db unless
        grads=False (the parameters held fixed)."""
        hs, z, y = cache
        dz = dy * OUTPUTS[self.out][1](z, y)            # through the output kind
        for l in reversed(range(self.L)):
            h, (W, _), (dW, db) = hs[l], self.layers[l], self.dlayers[l]
            if grads:
                np.dot(h.T, dz, out=dW)                 # into W: (n_in, B) @ (B, n_out)
                dz.sum(axis=0, out=db)                  # into b: (n_out,)
            if l == 0:
                return None if dx is None else np.dot(dz, W[dx].T)   # into x[:, dx]: (B, k)
            dz = np.dot(dz, W.T)                        # into the layer input: (B, n_in)
            dz *= 1.0 - h * h                           # through tanh: tanh' = 1 - tanh^2


class Adam:
    """Adam (Kingma & Ba) with Keras's defaults, updating one parameter vector theta in place."""

    def __init__(self, theta, lr, beta1=ADAM_BETA1, beta2=ADAM_BETA2, eps=ADAM_EPS):
        self.theta, self.lr, self.beta1, self.beta2, self.eps = theta, lr, beta1, beta2, eps
        self.m = np.zeros_like(theta)   # first moment
        self.v = np.zeros_like(theta)   # second raw moment
        self.t = 0

    def step(self, grad):
        """One update of theta from dL/dtheta (the same shape)."""
        self.t += 1
        b1, b2 = self.beta1, self.beta2
        # bias correction folded into alpha_t: Kingma & Ba's Section 2 form (eps as their eps-hat), as Keras
        alpha_t = self.lr * math.sqrt(1 - b2 ** self.t) / (1 - b1 ** self.t)
        self.m = b1 * self.m + (1 - b1) * grad
        self.v = b2 * self.v + (1 - b2) * grad * grad
        self.theta -= alpha_t * self.m / (np.sqrt(self.v) + self.eps)


class ReplayBuffer:
    """Ring buffer D of transitions (s, a, r, s2, d), preallocated. The five arrays are column
    views of one (N, 2S + A + 2) table, so a minibatch is a single gather."""

    def __init__(self, capacity, obs_dim, act_dim, dtype=np.float64):
        S, A = obs_dim, act_dim
        self.capacity, self.ptr, self.size = capacity, 0, 0
        self.data = np.zeros((capacity, 2 * S + A + 2), dtype)    # rows [s, a, r, s2, d]
        self.s, self.a, self.r, self.s2, self.d = _columns(self.data, S, A)

    def add(self, s, a, r, s2, d):
        """Store one transition over the oldest slot."""
        i = self.ptr
        self.s[i], self.a[i], self.r[i], self.s2[i], self.d[i] = s, a, r, s2, d
        self.ptr = (i + 1) % self.capacity                        # ring: wrap around
        self.size = min(self.size + 1, self.capacity)

    def sample(self, batch_size, rng):
        """Uniform minibatch, with replacement: s (B, S), a (B, A), r (B,), s2 (B, S), d (B,)."""
        rows = self.data[rng.integers(0, self.size, batch_size)]  # (B, 2S + A + 2)
        return _columns(rows, self.s.shape[1], self.a.shape[1])

    def __len__(self):
        return self.size


class DDPG:
    """DDPG agent: actor mu (Fig. 4), critic Q (Fig. 5), their targets, replay buffer D, Adam.
    Observations are divided by obs_scale on the way in; D stores them scaled."""

    def __init__(self, obs_dim, act_dim, seed=0, hidden=HIDDEN, buffer_size=BUFFER_SIZE,
                 batch_size=BATCH_SIZE, actor_lr=ACTOR_LR, critic_lr=CRITIC_LR, gamma=GAMMA,
                 tau=TAU, obs_scale=None, dtype=np.float64, actor_out="clip", act_low=0.0,
                 act_high=1.0):
        for name, value, ok, what in (
                ("actor_out", actor_out, actor_out in ("clip", "sigmoid", "tanh"), "one of clip, sigmoid, tanh"),
                ("gamma", gamma, 0 < gamma <= 1, "in (0, 1]"), ("tau", tau, 0 <= tau < 1, "in [0, 1)")):
            if not ok:
                raise ValueError(f"{name}: must be {what}, got {value!r}")
        S, A, dt = obs_dim, act_dim, np.dtype(dtype)
        self.config = dict(obs_dim=S, act_dim=A, seed=seed, hidden=list(hidden),
                           buffer_size=buffer_size, batch_size=batch_size, actor_lr=actor_lr,
                           critic_lr=critic_lr, gamma=gamma, tau=tau, dtype=dt.name,
                           actor_out=actor_out, act_low=np.broadcast_to(act_low, A).tolist(),
                           act_high=np.broadcast_to(act_high, A).tolist())
        self.obs_dim, self.act_dim, self.dtype = S, A, dt
        self.batch_size, self.gamma, self.tau = batch_size, gamma, tau
        self.obs_scale = np.ones(S, dt) if obs_scale is None else np.array(obs_scale, dt)  # (S,)
        self.act_low, self.act_high = (np.array(self.config[k], dt) for k in ("act_low", "act_high"))  # (A,)
        # a = a_off + a_gain y maps the actor's output y ([0, 1]; [-1, 1] for tanh) onto the box
        span = self.act_high - self.act_low
        self.a_off, self.a_gain = ((self.act_low + span / 2, span / 2) if actor_out == "tanh"
                                   else (self.act_low.copy(), span))
        self.actor = MLP([S, *hidden, A], actor_out, (seed, 1), dt, last_init=LAST_INIT)  # Fig. 4
        self.critic = MLP([S + A, *hidden, 1], "linear", (seed, 2), dt)                  # Fig. 5
        self.action_columns = slice(S, S + A)              # where a sits in the critic's input [s, a]
        # the critic approximates Q^mu(s, a) of eq. (2); Q(s, mu(s)) is then V^mu(s), eq. (1)
        self.actor_targ = MLP([S, *hidden, A], actor_out, (seed, 1), dt)
        self.critic_targ = MLP([S + A, *hidden, 1], "linear", (seed, 2), dt)
        self.actor_targ.theta[...], self.critic_targ.theta[...] = self.actor.theta, self.critic.theta  # copies
        self.actor_opt = Adam(self.actor.theta, actor_lr)
        self.critic_opt = Adam(self.critic.theta, critic_lr)
        self.buffer = ReplayBuffer(buffer_size, S, A, dt)
        self.rng = np.random.default_rng(seed)             # minibatches (and act()'s default noise)
        self.steps = 0                                      # learn() updates done
        self.env_kwargs, self.meta = {}, {}                 # saved with the agent

    def to_box(self, y):
        """Actor output y (B, A) or (A,) -> action a = a_off + a_gain y, same shape, in the box."""
        return self.a_off + self.a_gain * y

    def act(self, obs, noise_mean=0.0, noise_std=0.0, rng=None):
        """obs (S,) -> action (A,): mu(s) plus Gaussian noise N(mean, std) (IV.B), clipped to
        the box. The noise comes from rng, else from the agent's own self.rng."""
        s = (obs / self.obs_scale).astype(self.dtype)                # (S,)
        a = self.to_box(self.actor.forward(s[None])[0][0])           # (A,)
        if noise_std > 0 or noise_mean != 0:
            noise = (self.rng if rng is None else rng).normal(noise_mean, noise_std, self.act_dim)
            a = a + noise.astype(self.dtype)
        return np.minimum(np.maximum(a, self.act_low), self.act_high)   # a new array, in the box

    def remember(self, s, a, r, s2, terminal):
        """Store a transition; terminal means a crash, not a time limit (that one bootstraps)."""
        self.buffer.add(s / self.obs_scale, a, r, s2 / self.obs_scale, float(terminal))

    def target(self, r, s2, d):
        """y = r + gamma (1 - d) Q_targ(s2, mu_targ(s2)) (B, 1), for r, d (B,), scaled s2 (B, S)."""
        mu_targ = self.to_box(self.actor_targ.forward(s2)[0])        # mu_targ(s2) (B, A)
        q_targ, _ = self.critic_targ.forward(np.concatenate([s2, mu_targ], axis=1))   # (B, 1)
        # the done mask (1 - d): no bootstrap after a terminal state
        return r[:, None] + self.gamma * (1.0 - d[:, None]) * q_targ                # eq. (3)

    def critic_grads(self, s, a, y):
        """Loss L = mean (Q(s, a) - y)^2 for scaled s (B, S), a (B, A), fixed y (B, 1); fills
        critic.grads. Returns (L, mean Q)."""
        B = len(s)
        q, cache = self.critic.forward(np.concatenate([s, a], axis=1))   # Q(s, a) (B, 1)
        err = q - y                                                       # (B, 1)
        self.critic.backward(err * (2.0 / B), cache, dx=None)             # dL/dQ (B, 1)
        return float((err * err).sum()) / B, float(q.sum()) / B           # eq. (3)

    def actor_grads(self, s):
        """Loss J = -mean Q(s, mu(s)), eq. (4) to maximise, for scaled s (B, S); fills
        actor.grads. Returns J."""
        B = len(s)
        y, actor_cache = self.actor.forward(s)                            # (B, A)
        mu = self.to_box(y)                                               # mu(s) (B, A)
        q, critic_cache = self.critic.forward(np.concatenate([s, mu], axis=1))   # (B, 1)
        dJ_dq = np.full_like(q, -1.0 / B)                                 # (B, 1): J = -mean Q
        # backprop through the critic, held fixed (eq. (4) moves mu only), into its input a
        dJ_da = self.critic.backward(dJ_dq, critic_cache, grads=False, dx=self.action_columns)
        self.actor.backward(dJ_da * self.a_gain, actor_cache, dx=None)    # the hand-off (B, A)
        return -float(q.sum()) / B                                        # eq. (4)

    def learn(self):
        """One update of Algorithm 1 (Lillicrap et al.): critic step and its soft target update,
        actor step through the updated critic and its target's. None until D holds batch_size
        transitions."""
        if len(self.buffer) < self.batch_size:
            return None
        s, a, r, s2, d = self.buffer.sample(self.batch_size, self.rng)   # a minibatch from D
        y = self.target(r, s2, d)                                         # eq. (3)
        critic_loss, q_mean = self.critic_grads(s, a, y)                  # eq. (3)
        self.critic_opt.step(self.critic.dtheta)
        soft_update(self.critic_targ.theta, self.critic.theta, self.tau)  # eq. (5)
        actor_loss = self.actor_grads(s)                                  # eq. (4)
        self.actor_opt.step(self.actor.dtheta)
        soft_update(self.actor_targ.theta, self.actor.theta, self.tau)    # eq. (6)
        self.steps += 1
        return {"critic_loss": critic_loss, "actor_loss": actor_loss, "q_mean": q_mean}

    def save(self, path, buffer=False, meta=None):
        """Write one .npz atomically: four networks, Adam states, rng, config, env_kwargs, meta
        (default self.meta) and, if buffer, the replay buffer."""
        z = {"format": np.array(FORMAT), "config": np.array(json.dumps(self.config)),
             "steps": np.array(self.steps), "obs_scale": self.obs_scale,
             "rng_state": np.array(json.dumps(self.rng.bit_generator.state)),
             "env_kwargs": np.array(json.dumps(self.env_kwargs)),
             "meta": np.array(json.dumps(self.meta if meta is None else meta))}
        for name in ("actor", "critic", "actor_targ", "critic_targ"):
            z[name] = getattr(self, name).theta
        for name in ("actor_opt", "critic_opt"):
            opt = getattr(self, name)
            z.update({name + "_m": opt.m, name + "_v": opt.v, name + "_t": np.array(opt.t)})
        if buffer:
            D, n = self.buffer, self.buffer.size
            z.update(buffer_s=D.s[:n], buffer_a=D.a[:n], buffer_r=D.r[:n], buffer_s2=D.s2[:n],
                     buffer_d=D.d[:n], buffer_ptr=np.array(D.ptr), buffer_size=np.array(n))
        folder = os.path.dirname(os.path.abspath(path))
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".tmp_", delete=False) as f:
            try:
                np.savez(f, **z)                   # a file object: numpy appends no .npz
                f.flush()
                os.fsync(f.fileno())
            except BaseException:
                f.close()
                os.unlink(f.name)
                raise
        os.chmod(f.name, 0o644)                   # tempfile makes 0600; a checkpoint is shared
        os.replace(f.name, path)                   # atomic: the old file or the new, never half

    @classmethod
    def load(cls, path):
        """An agent that acts and learns exactly as the saved one; CheckpointError if not."""
        if not os.path.isfile(path):
            raise CheckpointError(f"{path}: no such file")
        if not zipfile.is_zipfile(path):   # an .npz is a zip archive; np.load would talk of pickles
            raise CheckpointError(f"{path}: not a checkpoint of this project (not a whole .npz "
                                  "archive: another kind of file, or a damaged one)")
        try:
            with np.load(path, allow_pickle=False) as npz:
                z = {k: npz[k] for k in npz.files}
        except (OSError, EOFError, ValueError, KeyError, TypeError, AttributeError,
                zipfile.BadZipFile) as e:
            raise CheckpointError(f"{path}: unreadable ({type(e).__name__}: {e})") from None
        if str(z.get("format", "")) != FORMAT:
            raise CheckpointError(f"{path}: not a checkpoint of this project (no '{FORMAT}' format key)")
        try:
            config = json.loads(str(z["config"]))
            agent = cls(**config, obs_scale=z["obs_scale"])
            for name in ("actor", "critic", "actor_targ", "critic_targ"):
                _fill(getattr(agent, name).theta, z[name], name)
            for name in ("actor_opt", "critic_opt"):
                opt = getattr(agent, name)
                for key in ("m", "v"):
                    _fill(getattr(opt, key), z[f"{name}_{key}"], f"{name}_{key}")
                opt.t = int(z[name + "_t"])
            agent.steps = int(z["steps"])
            agent.rng.bit_generator.state = json.loads(str(z["rng_state"]))
            agent.env_kwargs = json.loads(str(z["env_kwargs"]))
            agent.meta = json.loads(str(z["meta"]))
            if "buffer_s" in z:
                D, n = agent.buffer, int(z["buffer_size"])
                for key in ("s", "a", "r", "s2", "d"):
                    _fill(getattr(D, key)[:n], z["buffer_" + key], "buffer_" + key)
                D.ptr, D.size = int(z["buffer_ptr"]), n
        except (KeyError, ValueError, TypeError) as e:
            raise CheckpointError(f"{path}: bad contents ({type(e).__name__}: {e})") from None
        return agent


# ---- checkpoint helpers
class CheckpointError(ValueError):
    """A checkpoint file that is missing, truncated, corrupt or not ours."""


def _fill(dst, src, name):
    """Copy a loaded array into place, refusing a shape mismatch."""
    if dst.shape != src.shape:
        raise ValueError(f"{name} has shape {src.shape}, expected {dst.shape}")
    dst[...] = src
