"""Silent bugs: python -m class_kit.silent_bugs BUG [train.py flags]

One-line mistakes a student is likely to make in DDPG. None of them raises an error; each
shows only in the learning curves. Each is applied from here to the reference for one run
of train.py: ddpg_numpy.py and train.py stay as they are. The walkthrough shows each bug's
curves and asks which bug gave them (python -m tools.experiments bug-NAME trains its seeds).
"""
import sys

import numpy as np

import runs

if __name__ == "__main__":
    runs.start("class_kit.silent_bugs")   # before env.py imports mujoco: a bad MUJOCO_GL is one line
import ddpg_numpy as dd  # noqa: E402
import train  # noqa: E402

BUGS = {   # name: the one line, as a student might write it
    "no-done-mask": "y = r + gamma * Q_targ(s2, mu_targ(s2)): the target bootstraps through a crash",
    "tau-reversed": "theta_targ <- (1 - tau) theta_targ + tau theta: the targets jump to the online nets",
    "no-target-networks": "y = r + gamma (1 - d) Q(s2, mu(s2)): the online nets chase themselves",
    "state-not-advanced": "the loop forgets s = s2: the agent acts on, and stores, the episode's first state",
    "actor-first": "the actor steps through the critic before the critic's update, not after",
}


def no_done_mask():
    reference = dd.DDPG.target
    dd.DDPG.target = lambda self, r, s2, d: reference(self, r, s2, np.zeros_like(d))


def tau_reversed():
    reference = dd.soft_update
    dd.soft_update = lambda theta_targ, theta, tau: reference(theta_targ, theta, 1 - tau)


def no_target_networks():
    def target(self, r, s2, d):
        mu = self.to_box(self.actor.forward(s2)[0])                        # mu, not mu_targ
        q, _ = self.critic.forward(np.concatenate([s2, mu], axis=1))       # Q, not Q_targ
        return r[:, None] + self.gamma * (1.0 - d[:, None]) * q
    dd.DDPG.target = target


def state_not_advanced():
    """As if train() never ran s = s2: act on, and remember, the first state of the episode."""
    first, start, explore, remember = {}, train.start_episode, train.explore, dd.DDPG.remember

    def start_episode(*args):
        first["s"], info = start(*args)
        return first["s"], info
    train.start_episode = start_episode
    train.explore = lambda cfg, agent, env, s, *rest: explore(cfg, agent, env, first.get("s", s), *rest)
    dd.DDPG.remember = lambda self, s, a, r, s2, terminal: remember(self, first.get("s", s), a, r, s2, terminal)


def actor_first():
    def learn(self):
        if len(self.buffer) < self.batch_size:
            return None
        s, a, r, s2, d = self.buffer.sample(self.batch_size, self.rng)
        y = self.target(r, s2, d)
        actor_loss = self.actor_grads(s)                  # through the critic before its step
        critic_loss, q_mean = self.critic_grads(s, a, y)
        self.critic_opt.step(self.critic.dtheta)
        self.actor_opt.step(self.actor.dtheta)
        dd.soft_update(self.critic_targ.theta, self.critic.theta, self.tau)
        dd.soft_update(self.actor_targ.theta, self.actor.theta, self.tau)
        self.steps += 1
        return {"critic_loss": critic_loss, "actor_loss": actor_loss, "q_mean": q_mean}
    dd.DDPG.learn = learn


APPLY = {"no-done-mask": no_done_mask, "tau-reversed": tau_reversed, "no-target-networks": no_target_networks,
         "state-not-advanced": state_not_advanced, "actor-first": actor_first}


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] not in BUGS:
        print(f"class_kit.silent_bugs: error: name a bug first ({', '.join(BUGS)}), then train.py's flags",
              file=sys.stderr)
        return 2
    APPLY[argv[0]]()
    print(f"silent bug {argv[0]}: {BUGS[argv[0]]}")
    return train.main(argv[1:], program=f"class_kit.silent_bugs {argv[0]}")


if __name__ == "__main__":
    sys.exit(main())
