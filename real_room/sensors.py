"""The real room's extra inputs, past the improved preset's memory: the optical-flow deck, the
velocity over the floor it gives, the way and the climb it says the drone has made since its
start, and each rangefinder's smoothed rate (obs_extras "flow", "flow_velocity",
"flow_position", "flow_climb", "range_rate"; the robust preset has them all); and the pilot's
command, (forward, left, up) m/s in the heading frame (obs_extras "command",
real_room/commanded.py); and a memory of where the horizontal rays hit ("hits"): each take of
their hits every MEMORY_EVERY decisions, carried along by dead reckoning on the flow velocity and
forgotten after memory_time s, read as the nearest remembered hit in each of `sectors` directions
around the heading. The flow velocity leaves out the gyro's bias, estimated as the attitude
estimate sees it (body_rate).

QuadEnv(obs_extras=..., sensors=Sensors(obs_extras)) calls a Sensors object at reset and at each
observation, and nowhere else (the interface is QuadEnv's docstring); env.py never imports this
file, and real_room/train.py's env_of builds the Sensors an environment's obs_extras need.
"""
import math

import numpy as np

import env as quadenv
from controllers import pd, prevention
from evaluate import SEEN

NAMES = ("command", "range_rate", "flow", "flow_velocity", "flow_position", "flow_climb", "hits")
NEEDS = {"flow_velocity": "flow", "flow_position": "flow_velocity", "flow_climb": "flow",
         "hits": "flow_velocity"}   # block: what it reads
COMMAND_LIMIT = (2.0, 0.5)   # m/s: a pilot's command, (forward, left) at most 2 m/s across, up within 0.5
RANGE_RATE_TIME = 0.1   # s, "range_rate" and "flow_velocity" are low-passed over 0.1 s
HOLD_TIME = 5.0         # s, "flow_position" forgets over 5 s, so a gyro bias cannot run it away
BIAS_TIME = 2.0         # s, the gyro's bias is the gyro less R's turn averaged over 2 s (an
                        # assumption: the attitude estimator's bias tracking, as a complementary filter's)
MEMORY_TIME = 4.0       # s, "hits" forgets a take of the rays' hits after this (memory_time)
SECTORS = 16            # "hits": the nearest remembered hit in each of this many directions (sectors)
MEMORY_EVERY = 5        # decisions between two takes of the horizontal rays' hits
HORIZONTAL = 0.5        # a ray whose pointing's z is under this (body frame) is horizontal: "hits" keeps it

# The optical-flow deck ("flow"): a downward camera and a time-of-flight ranger under the drone,
# as Bitcraze's Flow deck v2 carries them (PixArt PMW3901, ST VL53L1x). It reports the flow of
# the floor seen through the camera, in rad/s, the height along its axis, and whether the
# reading is valid; one decision late.
FLOW_MAX_RATE = 7.4               # rad/s, PMW3901 datasheet: the fastest flow it tracks
FLOW_MIN_HEIGHT = 0.08            # m, PMW3901: its lens focuses from 80 mm
FLOW_MAX_HEIGHT = 4.0             # m, VL53L1x in its long-distance mode
FLOW_HALF_FOV = math.radians(21)  # PMW3901's 42 deg field of view: the floor fills it while the
                                  # drone tilts less than 90 - 21 deg
FLOW_NOISE = 0.2                  # rad/s per reading: an assumption, about a fifth of a pixel per 20 ms
FLOW_HEIGHT_NOISE = 0.01          # fraction of the height, as the rangefinders (an assumption)
FLOW_INVALID = [0.0, 0.0, 0.0, 0.0]   # what the deck reports when it cannot see the floor
FLOW_VELOCITY_LIMIT = (quadenv.GYRO_RANGE + FLOW_MAX_RATE) * FLOW_MAX_HEIGHT * 1.1   # m/s, its bound


def flow_reading(R, z, vel, angvel):
    """What the flow deck measures, without noise: [flow_x, flow_y (rad/s), height (m), 1], or
    FLOW_INVALID. R: 9 floats row-major, z: height of the body (m), vel: world velocity (3),
    angvel: body rates (3). A floor point straight below moves across the camera at
    (omega_y - v_x / h, -omega_x - v_y / h), v the velocity in the body frame and h the
    distance along the camera's axis: no privileged velocity, only velocity over height."""
    cos_tilt = R[8]                                            # the camera looks along body -z
    if cos_tilt <= math.sin(FLOW_HALF_FOV):                    # tilted too far to see only floor
        return FLOW_INVALID
    h = z / cos_tilt
    vx = R[0] * vel[0] + R[3] * vel[1] + R[6] * vel[2]         # (R^T v)_x: body frame
    vy = R[1] * vel[0] + R[4] * vel[1] + R[7] * vel[2]
    flow_x, flow_y = angvel[1] - vx / h, -angvel[0] - vy / h
    if not FLOW_MIN_HEIGHT <= h <= FLOW_MAX_HEIGHT or max(abs(flow_x), abs(flow_y)) > FLOW_MAX_RATE:
        return FLOW_INVALID
    return [flow_x, flow_y, h, 1.0]


def flow_velocity(reading, gyro):
    """The body-frame velocity over the floor [vx, vy] m/s that a flow reading says: flow_reading
    solved for v with the gyro's rates; [0, 0] while the deck cannot see the floor."""
    flow_x, flow_y, h, valid = reading
    return [(gyro[1] - flow_x) * h, (-gyro[0] - flow_y) * h] if valid else [0.0, 0.0]


def dead_reckon(pos, v, R, dt, keep):
    """flow_position's step: the displacement pos [x, y] (m, world frame), leaking as keep, moved
    on for dt by the body-frame velocity v [vx, vy] (m/s) turned into the world, (R v)_x, (R v)_y."""
    world = (R[0] * v[0] + R[1] * v[1], R[3] * v[0] + R[4] * v[1])
    return [keep * p + dt * x for p, x in zip(pos, world)]


def body_rate(R0, R1, dt):
    """The body rates [wx, wy, wz] (rad/s) that turn attitude R0 into R1 (9 floats each,
    row-major) in dt: the skew part of D = R0^T R1, which is I + [w]x dt for a small turn."""
    def d(i, j):   # D[i][j] = sum_k R0[k][i] R1[k][j]
        return R0[i] * R1[j] + R0[3 + i] * R1[3 + j] + R0[6 + i] * R1[6 + j]
    return [(d(2, 1) - d(1, 2)) / (2 * dt), (d(0, 2) - d(2, 0)) / (2 * dt), (d(1, 0) - d(0, 1)) / (2 * dt)]


def heading_frame(pos, R):
    """A world-frame [x, y] seen from the drone's heading (the yaw of R): what a policy can steer by."""
    yaw = math.atan2(R[3], R[0])
    c, s = math.cos(yaw), math.sin(yaw)
    return [c * pos[0] + s * pos[1], -s * pos[0] + c * pos[1]]


class Sensors:
    """The blocks of NAMES that obs_extras asks for, and their state within an episode."""

    def __init__(self, obs_extras, memory_time=MEMORY_TIME, sectors=SECTORS):
        extras = list(obs_extras)
        for name, needs in NEEDS.items():
            if name in extras and needs not in extras[:extras.index(name)]:
                raise ValueError(f"obs_extras: {name} reads {needs}: give {needs} before it")
        self.names = NAMES              # the blocks it can make
        self.remembers = "hits" in extras
        if self.remembers and not 0 < memory_time < math.inf:
            raise ValueError(f"memory_time: must be a number of seconds > 0, got {memory_time!r}")
        if self.remembers and not (int(sectors) == sectors and sectors > 0):
            raise ValueError(f"sectors: must be an integer > 0, got {sectors!r}")
        self.memory_time, self.sectors = float(memory_time), int(sectors)

    def settings(self):
        """What rebuilds these sensors, beyond obs_extras: the memory's, where it is asked for."""
        return {"memory_time": self.memory_time, "sectors": self.sectors} if self.remembers else {}

    def attach(self, env):
        """Sizes, bounds (low list, high list) and scales of the blocks for env (its ranges
        and decision time)."""
        n, self.keep, self.dt = env.n_ranges, math.exp(-env.dt / RANGE_RATE_TIME), env.dt
        self.keep_pos, self.keep_bias = math.exp(-env.dt / HOLD_TIME), math.exp(-env.dt / BIAS_TIME)
        d = env.data   # views made once (they follow every step): the body's R, qpos, qvel
        self.R, self.qpos, self.qvel = d.xmat[env.model.body("quad").id], d.qpos, d.qvel
        self.n = n
        self.sizes = {"command": 3, "range_rate": n, "flow": len(FLOW_INVALID), "flow_velocity": 2,
                      "flow_position": 2, "flow_climb": 1, "hits": self.sectors}
        self.attach_memory(env)
        far = 2 * FLOW_VELOCITY_LIMIT * env.dt / (1 - self.keep_pos)   # m: the leak bounds flow_position
        rate = quadenv.RANGE_CUTOFF / env.dt                   # m/s: a whole range in one decision
        across, up = COMMAND_LIMIT
        self.bounds = {"command": ([-across, -across, -up], [across, across, up]),
                       "range_rate": ([-rate] * n, [rate] * n),
                       "flow": ([-FLOW_MAX_RATE, -FLOW_MAX_RATE, 0.0, 0.0],
                                [FLOW_MAX_RATE, FLOW_MAX_RATE, FLOW_MAX_HEIGHT * 1.1, 1.0]),
                       "flow_velocity": ([-FLOW_VELOCITY_LIMIT] * 2, [FLOW_VELOCITY_LIMIT] * 2),
                       "flow_position": ([-far] * 2, [far] * 2),
                       "flow_climb": ([-FLOW_MAX_HEIGHT * 1.1], [FLOW_MAX_HEIGHT * 1.1]),
                       "hits": ([0.0] * self.sectors, [quadenv.RANGE_CUTOFF] * self.sectors)}
        self.scale = {"command": [across, across, up], "range_rate": [1.0] * n, "flow": [1.0, 1.0, FLOW_MAX_HEIGHT, 1.0],
                      "flow_velocity": [1.0, 1.0], "flow_position": [1.0, 1.0], "flow_climb": [1.0],
                      "hits": [quadenv.RANGE_CUTOFF] * self.sectors}
        self.command = [0.0, 0.0, 0.0]   # the pilot's (real_room/commanded.py sets it), not the episode's
        self.reset()

    def reset(self):
        """Every block at rest at the start of an episode."""
        self.rate = [0.0] * self.n     # range_rate starts at rest
        self.flow = None               # the flow deck's first reading is its own
        self.flow_v = [0.0, 0.0]       # and flow_velocity starts at rest
        self.pos = [0.0, 0.0]          # flow_position: at the start
        self.z0, self.climb = None, 0.0  # flow_climb: no height seen yet
        self.bias, self.R_prev = [0.0, 0.0, 0.0], None   # the gyro's bias: none known, no turn seen yet
        self.hits = np.zeros((self.slots, len(self.rays), 2))   # m, world frame, from the drone: nothing
        self.remembered = np.zeros((self.slots, len(self.rays)), bool)   # remembered yet
        self.decisions = 0

    def attach_memory(self, env):
        """"hits": the horizontal rays (their index in obs order, their site and pointing in the
        body frame), the takes it keeps, and the sectors' pointing in the heading frame (S, 3)."""
        m, rays, pointing = env.model, quadenv.LAYOUTS[env.layout], prevention.ray_directions(env)
        self.rays = [k for k, u in enumerate(pointing) if abs(u[2]) < HORIZONTAL]
        self.offsets = np.array([m.site_pos[m.site(rays[k]).id] for k in self.rays])          # (R, 3) m
        self.pointing = np.array([pointing[k] for k in self.rays])                              # (R, 3)
        self.slots = math.ceil(self.memory_time / (MEMORY_EVERY * env.dt))
        angles = np.arange(self.sectors) * 2 * math.pi / self.sectors      # sector 0 straight ahead
        self.sector_pointing = np.stack([np.cos(angles), np.sin(angles), np.zeros(self.sectors)], axis=1)

    def block(self, name, env, ranges, delta, imu):
        """One block of the observation, a list; ranges (n floats) as reported, delta (n floats):
        each range's change since the last decision, imu (6 floats): the accelerometer and gyro as
        reported."""
        if name == "command":                          # the pilot's stick as it stands now
            return list(self.command)
        if name == "hits":                             # where the horizontal rays hit, remembered
            return self.remember(ranges)
        if name == "flow":                             # a sensor, one decision late
            now = self.flow_now(env)
            self.seen, self.flow = (now if self.flow is None else self.flow), now
            return self.seen
        if name == "flow_velocity":                    # the flow reported above, solved for v with the
            self.track_bias(imu[3:])                   # gyro less its bias, low-passed like range_rate;
            if self.seen[3]:                           # held while blind
                gyro = [g - b for g, b in zip(imu[3:], self.bias)]
                v, keep = flow_velocity(self.seen, gyro), self.keep
                self.flow_v = [keep * a + (1 - keep) * b for a, b in zip(self.flow_v, v)]
            return self.flow_v
        if name == "flow_position":                    # flow_velocity integrated in the world frame
            R = self.R.tolist()                        # (R: the attitude the observation holds)
            if self.seen[3]:
                self.pos = dead_reckon(self.pos, self.flow_v, R, self.dt, self.keep_pos)
            else:                                      # blind: no motion seen, only the leak
                self.pos = [self.keep_pos * p for p in self.pos]
            return heading_frame(self.pos, R)
        if name == "flow_climb":                       # the deck's height above the floor, less its
            if self.seen[3]:                           # first valid one: held while blind
                z = self.seen[2] * float(self.R[8])    # along the camera's axis -> vertical
                self.z0 = z if self.z0 is None else self.z0
                self.climb = z - self.z0
            return [self.climb]
        keep, dt = self.keep, self.dt                  # "range_rate": m/s, low-passed, so that
        self.rate = [keep * r + (1 - keep) * d / dt for r, d in zip(self.rate, delta)]  # noise averages out
        return self.rate

    def remember(self, ranges):
        """"hits": every take moved by the flow velocity's dead reckoning (the drone moved, so they
        moved the other way); a take of the horizontal rays' hits every MEMORY_EVERY decisions, over
        the oldest (a take lasts memory_time s); then the nearest remembered hit in each sector
        around the heading (S floats), RANGE_CUTOFF where none is."""
        R = np.array(self.R).reshape(3, 3)
        moved = R[:2, :2] @ np.array(self.flow_v)                 # m/s, world frame: (R v)_x, (R v)_y
        self.hits -= self.dt * moved
        if self.decisions % MEMORY_EVERY == 0:
            take = (self.decisions // MEMORY_EVERY) % self.slots
            d = np.array(ranges)[self.rays]
            self.hits[take] = ((self.offsets + d[:, None] * self.pointing) @ R.T)[:, :2]   # site + d u, world
            self.remembered[take] = d < SEEN
        self.decisions += 1
        yaw = math.atan2(R[1, 0], R[0, 0])
        forward, left = pd.turn(self.hits[self.remembered].T, -yaw)     # the heading frame
        # sector i holds the bearings within half a sector of i sectors to the left: the rays (every
        # 45 deg) point into the middle of one, not at a border that rounding would move them over
        sector = np.floor(np.arctan2(left, forward) * (self.sectors / (2 * math.pi)) + 0.5).astype(int) % self.sectors
        nearest = np.full(self.sectors, quadenv.RANGE_CUTOFF)
        np.minimum.at(nearest, sector, np.hypot(forward, left))
        return nearest.tolist()

    def track_bias(self, gyro):
        """The gyro's bias estimate moves on: the gyro (3 floats) less the rate R turned at since
        the last decision, low-passed. R is exact, so the difference is the bias and the noise."""
        R = self.R.tolist()
        if self.R_prev is not None:
            seen = [g - w for g, w in zip(gyro, body_rate(self.R_prev, R, self.dt))]
            self.bias = [self.keep_bias * b + (1 - self.keep_bias) * x for b, x in zip(self.bias, seen)]
        self.R_prev = R

    def flow_now(self, env):
        """The flow deck's reading of env's current state (flow_reading), with its noise."""
        qvel, rng = self.qvel.tolist(), env.np_random
        reading = flow_reading(self.R.tolist(), float(self.qpos[2]), qvel[:3], qvel[3:])
        if reading[3]:                                 # the noisy reading stays within the deck's range
            flow = [quadenv.clip(x + FLOW_NOISE * rng.standard_normal(), -FLOW_MAX_RATE, FLOW_MAX_RATE)
                    for x in reading[:2]]
            reading = flow + [reading[2] * (1.0 + FLOW_HEIGHT_NOISE * rng.standard_normal()), 1.0]
        return reading
