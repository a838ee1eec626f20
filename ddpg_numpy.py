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
FORMAT = "ddpg_numpy-1"  # checkpoint format marker

# Output kinds. "clip" is the paper's actor (linear, clipped to [0, 1]), but a clipped output
# has zero gradient once saturated, so a policy stuck at 0 or 1 never recovers; "sigmoid"
# (to [0, 1]) and "tanh" (to [-1, 1]) are the smooth alternatives.
OUT_KINDS = ("linear", "clip", "sigmoid", "tanh")

# Shapes in comments: B batch, S obs_dim, A act_dim, H hidden width.


class CheckpointError(ValueError):
    """A checkpoint file that is missing, truncated, corrupt or not ours."""


def glorot_uniform(rng, n_in, n_out, dtype):
    """(n_out, n_in) weights ~ U(-l, l), l = sqrt(6 / (n_in + n_out)) (Keras's default)."""
    limit = math.sqrt(6.0 / (n_in + n_out))
    return rng.uniform(-limit, limit, (n_out, n_in)).astype(dtype)


def soft_update(theta_targ, theta, tau):
    """theta_targ <- tau theta_targ + (1 - tau) theta, in place (tau weighs the old target)."""
    theta_targ *= tau
    theta_targ += (1 - tau) * theta                                # eq. (5), (6)


def _columns(rows, S, A):
    """Views s, a, r, s2, d of a table whose rows are [s, a, r, s2, d]."""
    return (rows[:, :S], rows[:, S:S + A], rows[:, S + A], rows[:, S + A + 1:2 * S + A + 1],
            rows[:, 2 * S + A + 1])


def _fill(dst, src, name):
    """Copy a loaded array into place, refusing a shape mismatch."""
    if dst.shape != src.shape:
        raise ValueError(f"{name} has shape {src.shape}, expected {dst.shape}")
    dst[...] = src


class MLP:
    """Fully connected net with tanh hidden layers. Inside, activations are columns (n, B) and
    layer l is one block [b | W] of shape (n_out, 1 + n_in) in the flat vector theta: a row of
    ones on top of every layer input folds the bias into the product (CS231n's "bias trick").
    params["W1"] (n_out, n_in) and params["b1"] (n_out,) are views into theta."""

    def __init__(self, sizes, out="linear", seed=0, dtype=np.float64, last_init=None):
        if out not in OUT_KINDS:
            raise ValueError(f"out must be one of {OUT_KINDS}, got {out!r}")
        self.sizes, self.out, self.dtype = tuple(sizes), out, np.dtype(dtype)
        pairs = list(zip(self.sizes[:-1], self.sizes[1:]))
        self.L = len(pairs)
        self.theta = np.zeros(sum(n * (1 + m) for m, n in pairs), self.dtype)  # all parameters
        self.dtheta = np.zeros_like(self.theta)                                # their gradients
        self.params, self.grads, self.Wb, self.dWb, i = {}, {}, [], [], 0
        for l, (m, n) in enumerate(pairs, start=1):
            Wb = self.theta[i:i + n * (1 + m)].reshape(n, 1 + m)     # [b | W]
            dWb = self.dtheta[i:i + n * (1 + m)].reshape(n, 1 + m)
            self.params[f"W{l}"], self.params[f"b{l}"] = Wb[:, 1:], Wb[:, 0]
            self.grads[f"W{l}"], self.grads[f"b{l}"] = dWb[:, 1:], dWb[:, 0]
            self.Wb.append(Wb)
            self.dWb.append(dWb)
            i += n * (1 + m)
        self.WT = [Wb[:, 1:].T for Wb in self.Wb]                    # W.T views (n_in, n_out)
        # Keras DDPG example init: Glorot uniform weights, zero biases; the actor's last
        # weights U(-last_init, last_init) so that its first outputs sit near zero.
        rng = np.random.default_rng(seed)
        for l, (m, n) in enumerate(pairs, start=1):
            self.params[f"W{l}"][...] = glorot_uniform(rng, m, n, self.dtype)
        if last_init is not None:
            W = self.params[f"W{self.L}"]
            W[...] = rng.uniform(-last_init, last_init, W.shape)

    def workspace(self, B, x=None):
        """Arrays for forward/backward at batch size B (reused, so learn() hardly allocates).
        x: an existing (1 + n_in, B) input slot to share, its row 0 all ones."""
        n, dt = self.sizes[1:], self.dtype
        h = [np.ones((1 + self.sizes[0], B), dt) if x is None else x]
        h += [np.ones((1 + k, B), dt) for k in n[:-1]]                # row 0 stays 1: bias trick
        return {"h": h,                                                # layer inputs (1 + n, B)
                "o": [hk[1:] for hk in h[1:]] + [np.empty((n[-1], B), dt)],  # layer outputs
                "y": np.empty((n[-1], B), dt),                         # after the output kind
                "d": [np.empty((k, B), dt) for k in n],                # dz of each layer
                "t": np.empty((max(n), B), dt), "dx": {}}              # scratch for tanh'; dx

    def forward(self, x, ws=None):
        """x (B, n_in) -> y (B, n_out), cache. x=None: ws["h"][0][1:] already holds x.T.
        With ws from workspace(B) the cache lives in ws, valid until its next forward."""
        ws = self.workspace(len(x)) if ws is None else ws
        if x is not None:
            ws["h"][0][1:] = x.T
        h, o = ws["h"], ws["o"]
        for l in range(self.L - 1):
            z = np.matmul(self.Wb[l], h[l], out=o[l])      # (H, B) = (H, 1 + n) @ (1 + n, B)
            np.tanh(z, out=z)                               # hidden units: tanh (Fig. 4, 5)
        z = np.matmul(self.Wb[-1], h[-1], out=o[-1])        # (out, B) = (out, 1 + H) @ (1 + H, B)
        y = ws["y"]
        if self.out == "linear":
            y = z
        elif self.out == "clip":
            np.minimum(np.maximum(z, 0.0, out=y), 1.0, out=y)
        elif self.out == "sigmoid":
            np.reciprocal(np.exp(np.negative(z, out=y), out=y) + 1.0, out=y)
        else:
            np.tanh(z, out=y)
        return y.T, ws

    def backward(self, dy, cache, param_grads=True, dx_from=0):
        """dy (B, n_out) -> dx (B, n_in - dx_from), filling self.grads if param_grads.
        dx_from=None skips dx; dx_from=S gives only columns S: (the critic's action part)."""
        ws = cache
        h, o, d, t = ws["h"], ws["o"], ws["d"], ws["t"]
        # backprop through the output kind
        dz, z, y = dy.T, o[-1], ws["y"]                              # (out, B)
        if self.out == "clip":
            dz = np.multiply(dz, z == y, out=d[-1])                  # zero where clipped
        elif self.out == "sigmoid":
            dz = np.multiply(dz, y * (1.0 - y), out=d[-1])
        elif self.out == "tanh":
            dz = np.multiply(dz, 1.0 - y * y, out=d[-1])
        for l in range(self.L - 1, -1, -1):
            if param_grads:
                np.matmul(dz, h[l].T, out=self.dWb[l])      # [db | dW]: (n, B) @ (B, 1 + m)
            if l == 0:
                break
            dh = np.matmul(self.WT[l], dz, out=d[l - 1])    # into h: (m, B) = (m, n) @ (n, B)
            tanh_prime = np.multiply(o[l - 1], o[l - 1], out=t[:len(dh)])
            np.subtract(1.0, tanh_prime, out=tanh_prime)             # 1 - h^2
            dz = np.multiply(dh, tanh_prime, out=dh)                 # through tanh
        if dx_from is None:
            return None
        dx = ws["dx"].get(dx_from)
        if dx is None:
            dx = ws["dx"][dx_from] = np.empty((self.sizes[0] - dx_from, dz.shape[1]), self.dtype)
        return np.matmul(self.WT[0][dx_from:], dz, out=dx).T         # (B, n_in - dx_from)


class Adam:
    """Adam (Kingma & Ba) with Keras's defaults, updating params (a dict of arrays) in place.
    Bias correction from t = 1, folded into the step size alpha as Keras does."""

    def __init__(self, params, lr, beta1=ADAM_BETA1, beta2=ADAM_BETA2, eps=ADAM_EPS):
        self.params, self.lr, self.beta1, self.beta2, self.eps = params, lr, beta1, beta2, eps
        self.m = {k: np.zeros_like(p) for k, p in params.items()}   # first moment
        self.v = {k: np.zeros_like(p) for k, p in params.items()}   # second moment
        self.tmp = {k: np.zeros_like(p) for k, p in params.items()}  # scratch: nothing allocated
        self.t = 0

    def step(self, grads):
        """One update of every params[k] from grads[k] (same keys and shapes):
        m = b1 m + (1 - b1) g;  v = b2 v + (1 - b2) g^2;  p -= alpha m / (sqrt(v) + eps)."""
        self.t += 1
        b1, b2, eps = self.beta1, self.beta2, self.eps
        alpha = self.lr * math.sqrt(1 - b2 ** self.t) / (1 - b1 ** self.t)   # bias correction
        for k, g in grads.items():
            m, v, t = self.m[k], self.v[k], self.tmp[k]      # t: scratch, so nothing is allocated
            m += np.multiply(1 - b1, np.subtract(g, m, out=t), out=t)                  # m
            v += np.multiply(1 - b2, np.subtract(np.square(g, out=t), v, out=t), out=t)  # v
            sqrt_v_eps = np.add(np.sqrt(v, out=t), eps, out=t)
            self.params[k] -= np.multiply(alpha, np.divide(m, sqrt_v_eps, out=t), out=t)  # p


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
        if actor_out not in ("clip", "sigmoid", "tanh"):
            raise ValueError(f"actor_out must be 'clip', 'sigmoid' or 'tanh', got {actor_out!r}")
        S, A, dt = obs_dim, act_dim, np.dtype(dtype)
        self.config = dict(obs_dim=S, act_dim=A, seed=seed, hidden=list(hidden),
                           buffer_size=buffer_size, batch_size=batch_size, actor_lr=actor_lr,
                           critic_lr=critic_lr, gamma=gamma, tau=tau, dtype=dt.name,
                           actor_out=actor_out, act_low=np.broadcast_to(act_low, A).tolist(),
                           act_high=np.broadcast_to(act_high, A).tolist())
        self.obs_dim, self.act_dim, self.dtype = S, A, dt
        self.batch_size, self.gamma, self.tau = batch_size, gamma, tau
        self.obs_scale = np.ones(S, dt) if obs_scale is None else np.array(obs_scale, dt)  # (S,)
        self.act_low = np.array(self.config["act_low"], dt)      # (A,) the action box
        self.act_high = np.array(self.config["act_high"], dt)
        # a = a_off + a_gain y maps the actor's output y ([0, 1]; [-1, 1] for tanh) onto the box
        span = self.act_high - self.act_low
        if actor_out == "tanh":
            self.a_off, self.a_gain = self.act_low + span / 2, span / 2
        else:
            self.a_off, self.a_gain = self.act_low.copy(), span
        self._unit_box = bool(np.all(self.a_off == 0) and np.all(self.a_gain == 1))
        self.actor = MLP([S, *hidden, A], actor_out, (seed, 1), dt, last_init=LAST_INIT)  # Fig. 4
        self.critic = MLP([S + A, *hidden, 1], "linear", (seed, 2), dt)                  # Fig. 5
        # the critic approximates Q^mu(s, a) of eq. (2); Q(s, mu(s)) is then V^mu(s), eq. (1)
        self.actor_targ = MLP([S, *hidden, A], actor_out, (seed, 1), dt)
        self.critic_targ = MLP([S + A, *hidden, 1], "linear", (seed, 2), dt)
        self.actor_targ.theta[...] = self.actor.theta      # targets start as exact copies
        self.critic_targ.theta[...] = self.critic.theta    # targets start as exact copies
        # one flat vector per network: an Adam step is a dozen numpy calls, not a dozen per layer
        self.actor_opt = Adam({"theta": self.actor.theta}, actor_lr)
        self.critic_opt = Adam({"theta": self.critic.theta}, critic_lr)
        self._actor_g, self._critic_g = {"theta": self.actor.dtheta}, {"theta": self.critic.dtheta}
        self.buffer = ReplayBuffer(buffer_size, S, A, dt)
        self.rng = np.random.default_rng(seed)             # minibatches (and act()'s default noise)
        self.steps = 0                                      # learn() updates done
        self.env_kwargs, self.meta = {}, {}                 # saved with the agent
        self._ws = {}
        self._ws1 = self.actor.workspace(1)                 # act()'s single observation

    def _work(self, B):
        """Work arrays for batch size B, made once per size. x = [1; s; a] is the critic's input
        slot and its top 1 + S rows the actor's; x2 = [1; s2; mu_targ(s2)] likewise for targets."""
        if B not in self._ws:
            x, x2 = (np.ones((1 + self.obs_dim + self.act_dim, B), self.dtype) for _ in range(2))
            top = 1 + self.obs_dim
            self._ws[B] = {"x": x, "x2": x2, "actor": self.actor.workspace(B, x[:top]),
                           "critic": self.critic.workspace(B, x),
                           "actor_targ": self.actor_targ.workspace(B, x2[:top]),
                           "critic_targ": self.critic_targ.workspace(B, x2),
                           "dJ_dq": np.full((B, 1), -1.0 / B, self.dtype)}   # J = -mean Q, eq. (4)
        return self._ws[B]

    def _to_box(self, y, out):
        """Actor output y (B, A) -> action a_off + a_gain y, written into out (A, B)."""
        if self._unit_box:
            out[...] = y.T                                           # box [0, 1]: a = y
        else:
            np.add(np.multiply(y.T, self.a_gain[:, None], out=out), self.a_off[:, None], out=out)

    def act(self, obs, noise_mean=0.0, noise_std=0.0, rng=None):
        """obs (S,) -> action (A,): mu(s) plus Gaussian noise N(mean, std) (IV.B), clipped to
        the box. The noise comes from rng, else from the agent's own self.rng."""
        np.divide(obs, self.obs_scale, out=self._ws1["h"][0][1:, 0])
        y, _ = self.actor.forward(None, self._ws1)                   # (1, A)
        a = y[0] if self._unit_box else self.a_off + self.a_gain * y[0]
        if noise_std > 0 or noise_mean != 0:
            noise = (self.rng if rng is None else rng).normal(noise_mean, noise_std, self.act_dim)
            a = a + noise.astype(self.dtype)
        return np.minimum(np.maximum(a, self.act_low), self.act_high)   # a new array, in the box

    def remember(self, s, a, r, s2, terminal):
        """Store a transition; terminal means a crash, not a time limit (that one bootstraps)."""
        self.buffer.add(s / self.obs_scale, a, r, s2 / self.obs_scale, float(terminal))

    def target(self, r, s2, d):
        """y (B, 1) = r + gamma (1 - d) Q_targ(s2, mu_targ(s2)) for r, d (B,), scaled s2 (B, S)."""
        w, S = self._work(len(r)), self.obs_dim
        w["x2"][1:1 + S] = s2.T
        y2, _ = self.actor_targ.forward(None, w["actor_targ"])      # (B, A)
        self._to_box(y2, out=w["x2"][1 + S:])
        q2, _ = self.critic_targ.forward(None, w["critic_targ"])     # (B, 1)
        # the done mask: no bootstrap after a terminal state
        return r[:, None] + self.gamma * (1.0 - d[:, None]) * q2     # eq. (3)

    def critic_grads(self, s, a, y):
        """Loss eq. (3), mean (Q(s, a) - y)^2, for scaled s (B, S), a (B, A), fixed y (B, 1);
        fills critic.grads. Returns (loss, mean Q)."""
        w, S, B = self._work(len(s)), self.obs_dim, len(s)
        w["x"][1:1 + S], w["x"][1 + S:] = s.T, a.T                  # x = [1; s; a]
        q, cache = self.critic.forward(None, w["critic"])            # (B, 1)
        err = q - y                                                  # (B, 1)
        loss = float(np.dot(err[:, 0], err[:, 0])) / B               # eq. (3)
        self.critic.backward(err * (2.0 / B), cache, dx_from=None)   # dL/dQ; no dx needed
        return loss, float(np.add.reduce(q[:, 0])) / B

    def actor_grads(self, s):
        """Objective eq. (4) as a loss, J = -mean Q(s, mu(s)), for scaled s (B, S); fills
        actor.grads only (the critic's are left alone). Returns J."""
        w, S, B = self._work(len(s)), self.obs_dim, len(s)
        w["x"][1:1 + S] = s.T                                        # x = [1; s; mu(s)]
        y, actor_cache = self.actor.forward(None, w["actor"])       # (B, A)
        self._to_box(y, out=w["x"][1 + S:])
        q, critic_cache = self.critic.forward(None, w["critic"])     # (B, 1)
        # the hand-off: the critic's input gradient at its action columns (rows W1[:, S:] only)
        dQ_da = self.critic.backward(w["dJ_dq"], critic_cache, param_grads=False, dx_from=S)
        dy = dQ_da if self._unit_box else dQ_da * self.a_gain       # (B, A), through the box map
        self.actor.backward(dy, actor_cache, dx_from=None)
        return -float(np.add.reduce(q[:, 0])) / B                    # eq. (4)

    def learn(self):
        """One update: critic step eq. (3), actor step eq. (4) through the updated critic,
        soft targets eq. (5), (6). None until the buffer holds batch_size transitions."""
        if len(self.buffer) < self.batch_size:
            return None
        s, a, r, s2, d = self.buffer.sample(self.batch_size, self.rng)
        y = self.target(r, s2, d)                                    # (B, 1), eq. (3)
        critic_loss, q_mean = self.critic_grads(s, a, y)             # eq. (3)
        self.critic_opt.step(self._critic_g)
        actor_loss = self.actor_grads(s)                             # eq. (4)
        self.actor_opt.step(self._actor_g)
        soft_update(self.critic_targ.theta, self.critic.theta, self.tau)  # eq. (5)
        soft_update(self.actor_targ.theta, self.actor.theta, self.tau)    # eq. (6)
        self.steps += 1
        return {"critic_loss": critic_loss, "actor_loss": actor_loss, "q_mean": q_mean}

    def save(self, path, buffer=False, meta=None):
        """Write one .npz atomically: four networks, Adam states, rng, config, env_kwargs, meta
        (default self.meta) and, if buffer, the replay buffer."""
        meta = self.meta if meta is None else meta
        z = {"format": np.array(FORMAT), "config": np.array(json.dumps(self.config)),
             "steps": np.array(self.steps), "obs_scale": self.obs_scale,
             "rng_state": np.array(json.dumps(self.rng.bit_generator.state)),
             "env_kwargs": np.array(json.dumps(self.env_kwargs)),
             "meta": np.array(json.dumps(meta))}
        for name in ("actor", "critic", "actor_targ", "critic_targ"):
            z[name] = getattr(self, name).theta
        for name in ("actor_opt", "critic_opt"):
            opt = getattr(self, name)
            z[name + "_m"], z[name + "_v"] = opt.m["theta"], opt.v["theta"]
            z[name + "_t"] = np.array(opt.t)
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
        try:
            with np.load(path, allow_pickle=False) as npz:
                z = {k: npz[k] for k in npz.files}
        except (OSError, EOFError, ValueError, KeyError, TypeError, AttributeError,
                zipfile.BadZipFile) as e:
            raise CheckpointError(f"{path}: unreadable ({type(e).__name__}: {e})") from None
        if str(z.get("format", "")) != FORMAT:
            raise CheckpointError(f"{path}: not a {FORMAT} checkpoint (no matching 'format' key)")
        try:
            config = json.loads(str(z["config"]))
            agent = cls(**config, obs_scale=z["obs_scale"])
            for name in ("actor", "critic", "actor_targ", "critic_targ"):
                _fill(getattr(agent, name).theta, z[name], name)
            for name in ("actor_opt", "critic_opt"):
                opt = getattr(agent, name)
                _fill(opt.m["theta"], z[name + "_m"], name + "_m")
                _fill(opt.v["theta"], z[name + "_v"], name + "_v")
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
