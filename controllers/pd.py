"""The flow deck's hand-written controllers of the real room (past the paper), beside evaluate.py's
range PD, whose inner loop they end in (attitude PD, yaw-rate damping and the rotors' mixer).

HoldPD: the flow deck's hold: a PID on the way and climb since the start that the flow deck gives
(real_room/sensors.py), pushed off whatever the rangefinders see near, and acting on the deck only
while it sees (real_room/stress.py's "hold"; the PD that the robust preset's learned correction
corrects, real_room/residual.py). TrackPD: HoldPD flying a velocity setpoint, as a stick commands
it (real_room/commanded.py).
"""
import math

import numpy as np

import env as quadenv
from evaluate import GRAVITY, SEEN, pd_inner_loop

# HoldPD's gains: a first guess, kept when a few others flew the stress test's "all of the
# above" no better; the walls' two: the second pair tried
HOLD_PD = {"p": 1.0, "d": 1.5, "i": 0.3, "max_tilt": 0.6, "z_p": 2.0, "z_d": 2.0, "z_i": 1.0,
           "wall_gain": 4.0, "wall_reach": 2.0}
HOLD_INPUTS = ("flow", "flow_velocity", "flow_position", "flow_climb")   # the blocks it reads (sensors.py)
UPRIGHT_FLOOR = 0.5  # R22 below which the collective's tilt boost 1 / R22 grows no more (2x at most)
TRACK_GAIN = 2.0     # 1/s: TrackPD's velocity loop, m/s^2 per m/s of error (a time constant of 0.5 s)
MOVING = 0.05        # m/s: a setpoint faster than this moves the drone; slower, TrackPD holds
FUSE_TIME = 0.6      # s: TrackPD's velocity trusts the accelerometer over this, the flow deck beyond
SINK = 0.3           # m/s: TrackPD sinks at this while the flow deck and the down ray see nothing below
STOPPED = 0.2        # m/s: a stick let go, TrackPD brakes until its velocity is under this, and holds there


def hold_problem(action, obs_extras):
    """Why HoldPD cannot fly an environment of this action and these obs_extras, or None."""
    if action != "hover" or not set(HOLD_INPUTS) <= set(obs_extras):
        return "needs --action hover and --obs-extras with " + ",".join(HOLD_INPUTS)
    return None


def block_at(env, name):
    """Where the block `name` of env's obs_extras begins in its observation."""
    before = env.obs_extras[:env.obs_extras.index(name)]
    return 15 + env.n_ranges + sum(env.extra_sizes[e] for e in before)


def flow_valid_at(env):
    """The index of the flow deck's valid flag (the flow block's 4th entry) in env's observation."""
    return block_at(env, "flow") + 3


def hold_inputs_at(env):
    """Where HoldPD's inputs sit in env's observation: the deck's valid flag, the flow velocity (2),
    the way (2) and the climb."""
    return {"valid": flow_valid_at(env), "velocity": block_at(env, "flow_velocity"),
            "way": block_at(env, "flow_position"), "climb": block_at(env, "flow_climb")}


class HoldPD:
    """The flow deck's hold, obs (S,) -> rotor commands (4,), a decision every dt s: PID on the
    way and climb since the start (at: where hold_inputs_at finds them in obs), the flow velocity its
    damping, the climb's rate the height's; the tilt it asks for capped at HOLD_PD["max_tilt"].
    Pushed off anything the +-x, +-y, top and bottom rays (obs[15:21], layout a or b) see nearer
    than wall_reach, wall_gain m/s^2 per m nearer. While the flow deck's valid flag is 0 (above
    the ranger's 4 m, tilted past the camera's
    view) the velocity and the way are the last ones seen, stale, and damping a stale velocity
    can run the drone into a wall: the PD leaves them out then, levels, and holds its height and
    the walls' push."""

    def __init__(self, dt, at, walls=True):
        self.dt, self.walls = dt, walls
        self.blind_at, self.v_at, self.way_at, self.climb_at = at["valid"], at["velocity"], at["way"], at["climb"]
        self.reset()

    def reset(self):
        self.sum, self.climb = np.zeros(3), None      # the error summed over time (m s); the last climb

    def __call__(self, obs):
        v = obs[self.v_at:self.v_at + 2]                      # m/s; the way (2) and the climb (1), m
        error = np.array([obs[self.way_at], obs[self.way_at + 1], obs[self.climb_at]])
        if obs[self.blind_at] == 0.0:                         # the deck sees nothing now
            v, error = np.zeros(2), np.array([0.0, 0.0, error[2]])
        vz = 0.0 if self.climb is None else (error[2] - self.climb) / self.dt
        self.climb = error[2]
        return self.pid(obs, v, vz, error)

    def pid(self, obs, v, vz, error):
        """The PID law on the velocity errors v (2), vz (m/s) and the way and climb errors (3, m),
        pushed off what the rays see near, through the inner loop to rotor commands (4,)."""
        k, g = HOLD_PD, GRAVITY
        self.sum = self.sum + self.dt * error
        ax, ay = -k["p"] * error[:2] - k["d"] * v - k["i"] * self.sum[:2]
        az = -k["z_p"] * error[2] - k["z_d"] * vz - k["z_i"] * self.sum[2]
        if self.walls:
            px, nx, py, ny, top, bottom = obs[15:21]          # m, body frame: +x, -x, +y, -y, up, down
            push = self.push
            ax, ay, az = ax + push(nx) - push(px), ay + push(ny) - push(py), az + push(bottom) - push(top)
        pitch_ref = np.clip(ax / g, -k["max_tilt"], k["max_tilt"])   # +pitch tilts thrust to +x
        roll_ref = np.clip(-ay / g, -k["max_tilt"], k["max_tilt"])   # +roll tilts thrust to -y
        T = quadenv.HOVER_COMMAND * (1 + az / g) / max(obs[8], UPRIGHT_FLOOR)
        return pd_inner_loop(obs, roll_ref, pitch_ref, T)

    @staticmethod
    def push(r):
        """m/s^2 away from something r m away."""
        return HOLD_PD["wall_gain"] * max(0.0, HOLD_PD["wall_reach"] - r)


def hold_pd(env):
    """The HoldPD of env (whose observation hold_problem accepts)."""
    return HoldPD(env.dt, hold_inputs_at(env))


def turn(xy, yaw):
    """A 2-vector turned by yaw (rad): from the heading frame into the world's, or back with -yaw."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([c * xy[0] - s * xy[1], s * xy[0] + c * xy[1]])


class TrackPD(HoldPD):
    """HoldPD flying a velocity setpoint (forward, left, up) m/s in the heading frame, set in
    .setpoint each decision, as a position mode flies a stick: while the setpoint moves the drone
    across, a velocity loop of gain TRACK_GAIN tracks it and the way held is where the drone is;
    at a zero setpoint across it holds the way (HoldPD's PID, its integral the trim): the start's, or
    where the drone came to rest (below STOPPED) after the stick was let go. The way is
    its own: the fused velocity turned into the world and integrated from the start, with no leak,
    so that the hold comes back to where it was let go (the flow deck's noise still walks it, about
    0.3 m in 20 s at 3 m). The climb held moves with the setpoint's up, so that the height's
    integral trims a heavier drone. It pushes off nothing: keeping off is another's
    (controllers/prevention.py, or a policy). While the flow deck is blind it damps the velocity
    that the rays' range rates give (rates_at: where range_rate begins in obs), and, while the down
    ray does not see the floor either, it sinks at SINK until the deck sees again. The flow
    velocity it damps is the observation's less what its rotation term gets wrong: the flow deck
    reads one decision late, its velocity is solved with the gyro of now, and when the drone
    pitches fast the gyro's change times the height is an error of the velocity (keep: the flow
    velocity's low pass per decision, flow_at: the flow block's place in obs). That velocity,
    noisy at a few metres' height, is fused with the accelerometer's: integrated, and pulled toward
    the flow's, as the mean of the readings so far at first and then over FUSE_TIME."""

    def __init__(self, dt, at, rates_at, keep):
        super().__init__(dt, at, walls=False)
        self.rates_at, self.keep, self.flow_at = rates_at, keep, at["valid"] - 3
        self.fuse_weight = 1 - math.exp(-dt / FUSE_TIME)     # the flow's weight per decision, in the end

    def reset(self):
        super().reset()
        self.ref, self.setpoint = np.zeros(3), np.zeros(3)   # world-frame way (2), climb (1); the setpoint
        self.gyro, self.late = None, np.zeros(2)             # the last gyro; the low-passed rotation error
        self.v, self.fused = None, 0                         # the fused velocity (forward, left), m/s; readings
        self.way, self.braking = np.zeros(2), False          # m, world frame, from the start: v integrated

    def fused_velocity(self, obs, yaw):
        """(forward, left) m/s: the accelerometer's acceleration over the floor integrated, pulled
        toward the flow velocity: by the mean of the readings so far, then over FUSE_TIME."""
        R, flow = obs[:9].reshape(3, 3), self.flow_velocity(obs)
        a = turn((R @ obs[9:12])[:2], -yaw)                  # specific force: gravity is vertical
        self.fused += 1
        w = max(1.0 / self.fused, self.fuse_weight)
        self.v = flow if self.v is None else (1 - w) * (self.v + self.dt * a) + w * flow
        return self.v

    def flow_velocity(self, obs):
        """The observation's flow velocity (2,) less its low-passed rotation error, m/s."""
        gyro, h = obs[12:15], obs[self.flow_at + 2]
        if self.gyro is not None:   # sensors.flow_velocity of the gyro now against the gyro of the reading
            change = np.array([gyro[1] - self.gyro[1], self.gyro[0] - gyro[0]]) * h
            self.late = self.keep * self.late + (1 - self.keep) * change
        self.gyro = gyro.copy()
        return obs[self.v_at:self.v_at + 2] - self.late

    def __call__(self, obs):
        sp, yaw = self.setpoint.copy(), math.atan2(obs[3], obs[0])   # the heading of R
        climb, sees = obs[self.climb_at], obs[self.blind_at] != 0.0
        if sees:                                              # the flow deck's velocity and climb rate
            v, vz = self.fused_velocity(obs, yaw), 0.0 if self.climb is None else (climb - self.climb) / self.dt
        else:                                                 # blind: the rays' rates, where they see
            rates, seen = obs[self.rates_at:self.rates_at + 6], obs[15:21] < SEEN   # +x -x +y -y up down
            if not seen[5]:                                   # no floor within the down ray's reach: too high
                sp[2] = min(sp[2], -SINK)
            pick = lambda k, fallback: -rates[k] if seen[k] else rates[k + 1] if seen[k + 1] else fallback
            v, vz = np.array([pick(0, sp[0]), pick(2, sp[1])]), pick(4, sp[2])
        self.way = self.way + self.dt * turn(v, yaw)
        self.climb = climb
        self.ref[2] = self.ref[2] + self.dt * sp[2] if sees else climb   # the climb held moves with the stick
        climb_error = climb - self.ref[2]
        moving = sp[:2] @ sp[:2] > MOVING ** 2                # the stick moved, or let go and still braking:
        self.braking = moving or (self.braking and v @ v > STOPPED ** 2)
        if not sees or self.braking:                          # flying the stick across: hold where it is now
            self.ref[:2] = self.way
            return self.pid(obs, TRACK_GAIN / HOLD_PD["d"] * (v - sp[:2]), vz - sp[2], np.array([0.0, 0.0, climb_error]))
        return self.pid(obs, v, vz - sp[2], np.array([*turn(self.way - self.ref[:2], -yaw), climb_error]))


def track_pd(env):
    """The TrackPD of env (whose observation hold_problem accepts, with range_rate among its inputs)."""
    return TrackPD(env.dt, hold_inputs_at(env), block_at(env, "range_rate"), env.sensors.keep)
