"""The world that varies (past the paper): wind, gusts, mass, thrust, motor lag, sensor
noise, latency, pillars and the room's size, drawn anew each episode, so that a policy
meets the drones, air and rooms of the real world; and the real room's task, to stay where
it was put (hold_penalty). The paper's room is QuadEnv() with no world; env.py never
imports this file.

QuadEnv(world=World(ranges)) calls a world at these places and nowhere else:
  compile(spec)     once: the model, with rotors that lag if the ranges ask for it
  reset(env)        each episode, after the start is drawn: this episode's drone and air
  command(ctrl)     each decision: the rotor commands the motors receive now (latency)
  step(env)         each decision, before the physics: the gusts move on
  sense(truth, rng) each observation: what noisy sensors report
  reward_terms(pos) each decision, reward="improved": the world's own terms (the hold term)
It keeps state only within an episode: reset draws everything anew.
"""
import math
import numbers

import mujoco
import numpy as np

import env as quadenv

# Each entry is a range (low, high); every episode draws its value uniformly from it, with
# the environment's own generator. NOMINAL_WORLD puts every range at its nominal point.
NOMINAL_WORLD = {
    "wind": (0.0, 0.0),        # steady wind, m/s, from a random horizontal direction
    "gust": (0.0, 0.0),        # RMS speed of gusts, m/s, on top of the steady wind
    "mass": (1.0, 1.0),        # scale of mass and inertia (a payload, a bigger battery)
    "thrust": (1.0, 1.0),      # scale of each rotor's thrust gain, drawn per rotor
    "motor_lag": (0.0, 0.0),   # time constant of each rotor's first-order lag, s
    "noise": (0.0, 0.0),       # sensor noise, in multiples of SENSOR_NOISE
    "latency": (0, 0),         # decisions between a command and the rotors receiving it
    "pillars": (0, 0),         # floor-to-ceiling pillars at random places, never on the start
    "pillar_radius": (0.15, 0.15),   # m, drawn for each pillar
    "room": (4.5, 4.5),        # m from the centre to each wall: 4.5 is the paper's 9 x 9 m room
    "together": (0.0, 0.0),    # share of episodes whose drone and air vary as one (sample_world)
}
POSITIVE = ("mass", "thrust", "pillar_radius", "room")   # entries whose ranges start above 0
START_CLEARANCE = 1.0   # m between the start and the surface of any pillar
WALL_CLEARANCE = 0.3    # m between a pillar and a wall
PARKED = 100.0          # m: where a pillar not drawn this episode waits, out of every ray's reach
GUST_TIME = 2.0   # s, correlation time of the gusts' Ornstein-Uhlenbeck process
HOLD_CAP = 4.0    # m^2: each part of the hold term stops growing 2 m from the start
# Named worlds for train.py --world: the paper's room, and the real room the robust preset trains in:
# every variation at once, in half its episodes all mild or all severe together (sample_world)
WORLDS = {
    "nominal": {},
    "real-room": {"wind": (0.0, 5.0), "gust": (0.0, 4.0), "mass": (0.75, 1.25), "thrust": (0.9, 1.1),
                  "motor_lag": (0.0, 0.06), "noise": (0.0, 3.0), "latency": (0, 1), "pillars": (0, 8),
                  "pillar_radius": (0.1, 0.3), "room": (3.0, 7.0), "together": 0.5},
}
# One datasheet's worth of sensor noise, per reading. IMU: InvenSense MPU-6000/6050
# product specification, at its 100 Hz filter setting: gyro total RMS noise 0.05 deg/s;
# accelerometer noise density 400 ug/sqrt(Hz), so 4 mg RMS over 100 Hz. Biases: a flight
# controller calibrates at start-up, so what is left is the drift with temperature; the
# datasheet's ZRO variation (+-20 deg/s over -40 to 85 C) and zero-g change (+-35 mg over
# 0 to 70 C), for a 10 C change since calibration: 1.6 deg/s and 5 mg. Rangefinders: a
# VL53L1X-class time-of-flight sensor, about 1 % of the distance at 1 to 3 m, and a lost
# return (read as "no hit", 3 m, like MuJoCo's -1) on 1 % of readings (an assumption).
SENSOR_NOISE = {
    "acc": 4e-3 * 9.81,                # m/s^2, white, per reading
    "gyro": math.radians(0.05),        # rad/s, white, per reading
    "acc_bias": 5e-3 * 9.81,           # m/s^2, per episode and axis
    "gyro_bias": math.radians(1.6),    # rad/s, per episode and axis
    "range": 0.01,                     # fraction of the distance, per reading
    "dropout": 0.01,                   # probability that a reading is lost
}


def check_world(world):
    """NOMINAL_WORLD with the entries of `world`, each a range (low, high) or one fixed value."""
    out = dict(NOMINAL_WORLD)
    for key, value in (world or {}).items():
        if key not in NOMINAL_WORLD:
            raise ValueError(f"unknown world entry {key!r}: choose from {', '.join(NOMINAL_WORLD)}")
        kind = type(NOMINAL_WORLD[key][0])          # int for latency, float for the rest
        pair = (value, value) if np.isscalar(value) else tuple(value)
        if len(pair) != 2 or not all(isinstance(x, numbers.Real) for x in pair):
            raise ValueError(f"world {key!r} must be a number or a range (low, high), got {value!r}")
        low, high = pair
        if not 0 <= low <= high or (key in POSITIVE and low <= 0) or kind(low) != low \
                or kind(high) != high:
            raise ValueError(f"world {key!r} must be a range 0 <= low <= high"
                             f"{' of integers' if kind is int else ''}, got {value!r}")
        out[key] = (kind(low), kind(high))
    return out


def scale_world(world, strength):
    """Each range of `world` moved toward its nominal point: strength 1 is the world
    itself, 0 the nominal one (a curriculum on how much the world varies)."""
    out = {}
    for key, (low, high) in check_world(world).items():
        nominal = NOMINAL_WORLD[key][0]
        low, high = nominal + strength * (low - nominal), nominal + strength * (high - nominal)
        out[key] = (int(round(low)), int(round(high))) if type(nominal) is int else (low, high)
    return out


def together_point(rng, share):
    """In a share of the episodes (share: a range, drawn), one point u in [0, 1] at which every
    variation of drone and air sits in its range; None in the others (no draw for a share of 0)."""
    if share[1] == 0:
        return None
    chance, p = rng.uniform(), rng.uniform(*share)
    return rng.uniform() if chance < p else None


def sample_world(rng, world):
    """One episode's world, each value uniform in its range of `world` (see NOMINAL_WORLD). In a
    share world["together"] of the episodes wind, gusts, mass, motor lag, noise and latency sit at
    one point u of their ranges (together_point): every one mild, or every one severe."""
    u = together_point(rng, world["together"])
    draw = {k: rng.uniform(*world[k]) if u is None else world[k][0] + u * (world[k][1] - world[k][0])
            for k in ("wind", "gust", "mass", "motor_lag", "noise")}
    heading, (low, high) = rng.uniform(-math.pi, math.pi), world["latency"]
    return {"wind": draw["wind"] * np.array([math.cos(heading), math.sin(heading)]),   # (2,) m/s
            "gust_rms": draw["gust"], "gust": draw["gust"] / math.sqrt(2) * rng.standard_normal(2),
            "mass": draw["mass"], "thrust": rng.uniform(*world["thrust"], 4),
            "motor_lag": draw["motor_lag"], "noise": draw["noise"],
            "latency": (int(rng.integers(low, high + 1)) if u is None
                        else min(low + int(u * (high - low + 1)), high)),
            "acc_bias": SENSOR_NOISE["acc_bias"] * rng.standard_normal(3),
            "gyro_bias": SENSOR_NOISE["gyro_bias"] * rng.standard_normal(3),
            "room": rng.uniform(*world["room"]),
            "pillar_radii": rng.uniform(*world["pillar_radius"],
                                        int(rng.integers(world["pillars"][0], world["pillars"][1] + 1)))}


def place_pillars(rng, radii, half_width, start):
    """Pillar centres [(x, y)] in a room of this half width: inside it, clear of the walls,
    and at least START_CLEARANCE from the start (x, y) to their surface; a pillar that finds
    no place in 100 draws is left out."""
    centres = []
    for r in radii:
        reach = half_width - r - WALL_CLEARANCE
        for _ in range(100):
            c = rng.uniform(-reach, reach, 2)
            if math.hypot(c[0] - start[0], c[1] - start[1]) >= r + START_CLEARANCE:
                centres.append(c.tolist())
                break
    return centres


def gust_step(gust, rms, dt, rng):
    """Exact Ornstein-Uhlenbeck step of the gust vector (2,) m/s: it forgets itself over
    GUST_TIME, and each axis keeps the stationary spread rms / sqrt(2)."""
    keep = math.exp(-dt / GUST_TIME)
    return keep * gust + rms / math.sqrt(2) * math.sqrt(1 - keep ** 2) * rng.standard_normal(2)


def hold_penalty(pos, home, w):
    """Stay where you were put: -w |p - p_start|^2 over the floor, -w (z - z_start)^2 (m), each
    capped at HOLD_CAP so that a drone far from its start is never paid to end its episode."""
    floor = -w * min((pos[0] - home[0]) ** 2 + (pos[1] - home[1]) ** 2, HOLD_CAP)
    return floor - w * min((pos[2] - home[2]) ** 2, HOLD_CAP)


def noisy_readings(truth, w, rng):
    """The sensors' report of the true readings (15 + n,) at this episode's noise level
    k = w["noise"] (SENSOR_NOISE): the IMU with white noise and its bias; each range off
    by a fraction of itself, or lost. R stands for an attitude estimate and stays exact."""
    k, noise, n = w["noise"], SENSOR_NOISE, len(truth) - 15
    obs = truth.copy()
    obs[9:12] += k * (w["acc_bias"] + noise["acc"] * rng.standard_normal(3))
    obs[12:15] += k * (w["gyro_bias"] + noise["gyro"] * rng.standard_normal(3))
    ranges = truth[15:] * (1.0 + k * noise["range"] * rng.standard_normal(n))
    lost = rng.uniform(size=n) < k * noise["dropout"]
    obs[15:] = np.where(lost, quadenv.RANGE_CUTOFF, np.clip(ranges, 0.0, quadenv.RANGE_CUTOFF))
    return obs


class World:
    """The ranges each episode's drone and air are drawn from, and that episode's draw; with a
    hold weight, the improved reward's term for staying at the start (hold_penalty)."""

    def __init__(self, ranges, hold_weight=0.0):
        self.ranges = check_world(ranges)   # {entry: (low, high)}, see NOMINAL_WORLD
        self.episode = None                 # this episode's draw (sample_world)
        self.pending = []                   # commands sent, not yet applied (latency)
        if not float(hold_weight) >= 0.0:
            raise ValueError(f"hold_weight: must be >= 0, got {hold_weight}")
        self.hold, self.home = float(hold_weight), [0.0, 0.0, 0.0]
        self.pinned = []                    # pillar centres the next episode puts first (a pilot's)

    def compile(self, spec):
        """The model of spec, with what these ranges need: each rotor a first-order lag on its
        command (MuJoCo's exact filter, time constant in dynprm[0]; actearly: the thrust is the
        lagged command at the end of the step, so a time constant of 0 is no lag at all); walls
        on mocap bodies, long enough for the largest room, and pillars: each a mocap body with
        a floor-to-ceiling cylinder, moved every episode. A mocap body moves with data.mocap_pos
        and keeps its own collision bounds, where a geom of the world body would not; contacts
        between it and the room are never made (neither can move)."""
        if self.ranges["motor_lag"][1] > 0:
            for rotor in spec.actuators:
                rotor.dyntype, rotor.actearly = mujoco.mjtDyn.mjDYN_FILTEREXACT, True
        moving = self.ranges["room"] != NOMINAL_WORLD["room"]
        widest = self.ranges["room"][1] + 0.1
        for g in list(spec.geoms):
            if moving and g.name in ("floor", "ceiling"):
                g.size = [widest, widest, g.size[2]]
            elif moving and g.name.startswith("wall_"):
                size = [g.size[0], widest, g.size[2]] if g.name.endswith("x") else [widest, g.size[1], g.size[2]]
                wall = dict(name=g.name, type=g.type, size=size, rgba=list(g.rgba), contype=g.contype,
                            conaffinity=g.conaffinity)
                pos = list(g.pos)
                spec.delete(g)
                spec.worldbody.add_body(name=wall["name"], mocap=True, pos=pos).add_geom(**wall)
        floor = spec.geom("floor")
        for k in range(self.ranges["pillars"][1]):
            body = spec.worldbody.add_body(name=f"pillar{k}", mocap=True, pos=[PARKED + 2 * k, PARKED, 3.0])
            body.add_geom(name=f"pillar{k}", type=mujoco.mjtGeom.mjGEOM_CYLINDER, rgba=floor.rgba,
                          size=[self.ranges["pillar_radius"][1], quadenv.ROOM_HEIGHT / 2 + 0.1, 0],
                          contype=floor.contype, conaffinity=floor.conaffinity)
        m = spec.compile()
        self.nominal = {"mass": m.body_mass.copy(), "inertia": m.body_inertia.copy(),
                        "subtreemass": m.body_subtreemass.copy(), "gear": m.actuator_gear.copy()}
        self.walls = {s: m.body_mocapid[m.body(f"wall_{s}").id] for s in ("px", "nx", "py", "ny")} if moving else {}
        self.pillars = [(m.body_mocapid[m.body(f"pillar{k}").id], m.geom(f"pillar{k}").id,
                         m.body_bvhadr[m.body(f"pillar{k}").id]) for k in range(self.ranges["pillars"][1])]
        return m

    def reset(self, env):
        """Draw this episode's world (after the start state, from env's generator) into env."""
        self.home = env.data.qpos[:3].tolist()    # where hold_penalty measures from
        self.episode = sample_world(env.np_random, self.ranges)
        radii, pinned, self.pinned = self.episode["pillar_radii"], self.pinned, []
        pinned = [list(c) for c in pinned[:len(radii)]]     # where a pilot asked for them, the rest drawn
        self.episode["pillars"] = pinned + place_pillars(env.np_random, radii[len(pinned):],
                                                         self.episode["room"], env.data.qpos[:2])
        self.apply(env)
        env.data.act[:] = quadenv.HOVER_COMMAND   # lagged rotors start at hover (empty without a lag)
        self.pending = [[quadenv.HOVER_COMMAND] * env.act_dim] * self.episode["latency"]

    def apply(self, env):
        """Set this episode's draw into env's model and data: mass and inertia, thrust gains,
        motor time constant, wind (MuJoCo's fluid forces act on the velocity relative to it),
        the walls (env.half_width too) and the pillars."""
        w, nom, m, d = self.episode, self.nominal, env.model, env.data
        body = m.body("quad").id
        m.body_mass[body] = nom["mass"][body] * w["mass"]
        m.body_inertia[body] = nom["inertia"][body] * w["mass"]   # the same box, heavier
        extra = m.body_mass[body] - nom["mass"][body]             # MuJoCo's centre of mass
        m.body_subtreemass[:] = nom["subtreemass"] + extra * np.isin(np.arange(m.nbody), (0, body))
        m.actuator_gear[:] = nom["gear"] * np.asarray(w["thrust"])[:, None]   # thrust and yaw torque
        m.actuator_dynprm[:, 0] = w["motor_lag"]
        m.opt.wind[:2] = w["wind"] + w["gust"]
        env.half_width, half = w["room"], w["room"] + 0.05         # the walls are 0.1 m thick
        for side, mocap in self.walls.items():
            axis, sign = {"px": (0, 1), "nx": (0, -1), "py": (1, 1), "ny": (1, -1)}[side]
            d.mocap_pos[mocap, axis] = sign * half
        for k, (mocap, g, bvh) in enumerate(self.pillars):
            drawn = k < len(w["pillars"])
            r = w["pillar_radii"][k] if drawn else self.ranges["pillar_radius"][1]
            d.mocap_pos[mocap, :2] = w["pillars"][k] if drawn else (PARKED + 2 * k, PARKED)
            m.geom_size[g, 0] = m.geom_aabb[g, 3] = m.geom_aabb[g, 4] = r   # its collision bounds
            m.bvh_aabb[bvh, 3:5] = r                                         # follow the radius
            m.geom_rbound[g] = math.hypot(r, m.geom_size[g, 1])

    def command(self, ctrl):
        """The rotor commands applied now: with a latency, those sent decisions ago."""
        self.pending.append(ctrl)
        return self.pending.pop(0)

    def step(self, env):
        """One decision of gusts: the wind moves on, with an OU step of its gust part."""
        w = self.episode
        if w["gust_rms"] > 0:
            w["gust"] = gust_step(w["gust"], w["gust_rms"], env.dt, env.np_random)
            env.model.opt.wind[:2] = w["wind"] + w["gust"]

    def sense(self, truth, rng):
        """What the sensors report of the true readings (15 + n,)."""
        return noisy_readings(truth, self.episode, rng)

    def reward_terms(self, pos):
        """The world's terms of the improved reward at pos (3,): the hold term, with a hold weight."""
        return {"hold": hold_penalty(pos.tolist(), self.home, self.hold)} if self.hold else {}
