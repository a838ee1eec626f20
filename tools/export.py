"""A trained policy as dependency-free C, for a flight controller: python -m tools.export CHECKPOINT --out DIR

The C is fixed and lives in tools/c/: quad_policy (the actor mu(s) of eq. (4) between the
observation scaling and the action box, DDPG.act without noise), quad_memory (the memory inputs and
the pilot's command, as env.py and real_room/sensors.py build them), quad_hold (controllers/pd.py's
HoldPD and a residual policy's correction on it), quad_track (a commanded policy's setpoint, filter
and TrackPD). The export copies the ones a policy needs into DIR and writes DIR/quad_params.h beside
them: the checkpoint's numbers and the switches the C reads, as macros. --int8: 8-bit weights, one
float scale per matrix. --measure FILE: instead, the shipped policies' sizes, speed and flights.
"""
import argparse
import ctypes
import hashlib
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import textwrap
import time

import numpy as np

import runs

if __name__ == "__main__":
    runs.start("tools.export")   # before env.py imports mujoco: a bad MUJOCO_GL is one line
import env as quadenv  # noqa: E402
import evaluate  # noqa: E402
from controllers import pd, prevention  # noqa: E402
from real_room import commanded, commanded_eval, sensors  # noqa: E402
from real_room.residual import ResidualEnv  # noqa: E402
from real_room.train import env_of  # noqa: E402

HERE = runs.ROOT   # the repository
C_SOURCES = os.path.join(HERE, "tools", "c")   # the fixed C, copied as it is
SHIPPED = {name: os.path.join(HERE, "pretrained", name + ".npz") for name in ("improved", "robust")}
CFLAGS = ["-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-O2"]
TEST_FLIGHTS = 10              # IV.C: 10 Table III starts, seeds evaluate.TEST_SEEDS + i
BENCH_CALLS, BENCH_REPEATS = 2000, 50   # calls per timing, timings: the fastest is the one least disturbed
# The estimate for a Crazyflie 2.x flight controller (STM32F405, Cortex-M4F): assumptions, not
# measurements. A multiply-add is one VFMA.F32 (3 cycles in the Cortex-M4 Technical Reference
# Manual's FPU table) plus the loads of its weight and accumulator; a tanhf is a libm call.
MCU = {"name": "Cortex-M4F at 168 MHz (STM32F405, Crazyflie 2.x)", "hz": 168e6,
       "cycles_per_multiply_add": 6, "cycles_per_tanh": 100}
MEMORY_BLOCKS = {   # the blocks tools/c/quad_memory.c builds (at QUAD_<NAME>_AT), and the Python each mirrors
    "prev_action": "env.py", "range_delta": "env.py", "command": "real_room/sensors.py",
    "range_rate": "real_room/sensors.py", "flow": "real_room/sensors.py",
    "flow_velocity": "real_room/sensors.py", "flow_position": "real_room/sensors.py",
    "flow_climb": "real_room/sensors.py", "hits": "real_room/sensors.py"}


# ---- the numbers of an export
def quantise(W):
    """Symmetric 8-bit weights: W (n_in, n_out) ~ scale q, q int8 in [-127, 127], one scale."""
    scale = float(np.abs(W).max()) / 127 or 1.0                  # an all-zero W keeps scale 1
    return np.round(W / scale).astype(np.int8), scale


def layers(agent):
    """The actor's layers in order: (W (n_in, n_out), b (n_out,)) as float32."""
    p = agent.actor.params
    return [(p[f"W{l}"].astype(np.float32), p[f"b{l}"].astype(np.float32))
            for l in range(1, len(agent.actor.sizes))]


def sizes_of(agent):
    """Parameter count, bytes of weights as float and as int8, multiply-adds and tanh per decision."""
    pairs = [W.shape for W, _ in layers(agent)]
    weights, biases = sum(m * n for m, n in pairs), sum(n for _, n in pairs)
    tanh = sum(n for _, n in pairs[:-1]) + (pairs[-1][1] if agent.actor.out == "tanh" else 0)
    return {"parameters": weights + biases, "weights": weights, "biases": biases,
            "float_bytes": 4 * (weights + biases),
            "int8_bytes": weights + 4 * biases + 4 * len(pairs),     # q, float b, one scale each
            "multiply_adds": weights, "tanh": tanh}


def sha256(path):
    """The file's SHA-256 digest, hex: which checkpoint, whatever its name."""
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


# ---- quad_params.h: the numbers and switches of one export, as macros
def c_value(x):
    """A number as C: an integer as itself, a float as the shortest float32 literal that reads
    back the same; a macro's name as itself."""
    if isinstance(x, (str, int, np.integer)):
        return str(x)
    text = str(np.float32(x))
    return text + "f" if "." in text or "e" in text else text + ".0f"


def define(name, value, why=""):
    """#define QUAD_<name> value, why in a comment: a list of more than 8 continues on lines of 8,
    a matrix (n_in, n_out) row by row, each row under a comment naming its input."""
    matrix = np.ndim(value) == 2
    lines = []
    for i, row in enumerate(value if matrix else [np.ravel(value)]):
        lines += [f"/* input {i} */"] if matrix else []
        lines += [", ".join(map(c_value, row[k:k + 8])) + "," for k in range(0, len(row), 8)]
    lines[-1] = lines[-1].rstrip(",")
    line, beside = f"#define QUAD_{name:<20} {lines[0]}", f"   /* {why} */" if why else ""
    if len(lines) == 1 and len(f"{line:<40}{beside}") <= 110:    # a number or a short list, why beside it
        return f"{line:<40}{beside}".rstrip()
    above = textwrap.fill(why, 96, initial_indent="/* ", subsequent_indent="   ") + " */\n" if why else ""
    if len(lines) == 1:
        return above + line
    return above + f"#define QUAD_{name} \\\n" + " \\\n".join("    " + line for line in lines)


def checkpoint_text(agent, path, int8):
    """The account of the checkpoint that heads quad_params.h: path and digest, environment, sizes."""
    digest = sha256(path)[:16]
    shown = os.path.relpath(path, HERE) if os.path.abspath(path).startswith(HERE + os.sep) else path
    kwargs = ", ".join(f"{k}={json.dumps(v)}" for k, v in agent.env_kwargs.items())
    n = sizes_of(agent)
    kind = (f"{n['int8_bytes']:,} bytes as int8 (one float scale per matrix, float biases)"
            if int8 else f"{n['float_bytes']:,} bytes as float32")
    return (f"   checkpoint:   {shown} (sha256 {digest}...)\n"
            + textwrap.fill(f"real_room.train.env_of(dict({kwargs}))", 96, initial_indent="   environment:  ",
                            subsequent_indent=" " * 17) + "\n"
            f"   actor:        {' -> '.join(map(str, agent.actor.sizes))}, tanh hidden units, "
            f"{agent.actor.out} output (Fig. 4)\n"
            f"   parameters:   {n['parameters']:,} ({n['weights']:,} weights, {n['biases']:,} biases)\n"
            f"   weights:      {kind}\n"
            f"   per decision: {n['multiply_adds']:,} multiply-adds, {n['tanh']} tanh")


def policy_params(agent, e, int8):
    """quad_policy.c's: the sizes, the decision time, the actor's shape and kind, the scaling and box."""
    act = ("a correction in [-1, 1] of HoldPD's u, quad_hold.h" if flown_by(e) == "hold" else
           "a in [-1, 1] moving TrackPD's setpoint, quad_track.h" if flown_by(e) == "track" else
           "rotor commands in [0, 1]" if e.action_kind == "rotor" else "u in [-1, 1] around hover")
    blocks = ["R (9), acceleration (3), angular velocity (3)", f"ranges ({e.n_ranges})"]
    blocks += [f"{name} ({e.extra_sizes[name]})" for name in e.obs_extras]
    return [("POLICY_OBS_DIM", agent.obs_dim, ", ".join(blocks)),
            ("POLICY_ACT_DIM", agent.act_dim, act), ("DT", e.dt, "s from one decision to the next"),
            ("LAYERS", len(agent.actor.sizes) - 1, "the actor's, Fig. 4"),
            ("SIZES", list(agent.actor.sizes), "its inputs, then each layer's units"),
            ("WIDEST", max(agent.actor.sizes)),
            (f"OUTPUT_{agent.actor.out.upper()}", 1, "the output kind (ddpg_numpy.py: OUTPUTS)"),
            ("INT8", int(int8), "1: each layer's W as 8-bit q and one float scale"),
            ("OBS_SCALE", agent.obs_scale, "DDPG's obs_scale, the observation's divisors"),
            ("A_OFF", agent.a_off, "a = A_OFF + A_GAIN y (DDPG.to_box)"), ("A_GAIN", agent.a_gain),
            ("ACT_LOW", agent.act_low, "a clipped to [ACT_LOW, ACT_HIGH]"), ("ACT_HIGH", agent.act_high)]


def weight_params(agent, int8):
    """The actor's weights and biases, layer by layer: float32, or int8 q and one scale per matrix."""
    pairs, rows = layers(agent), []
    stored = [quantise(W) if int8 else (W, 1.0) for W, _ in pairs]   # what is written: W, or q and its scale
    if int8:
        rows.append(("W_SCALE", [scale for _, scale in stored], "each layer's W ~ its scale q"))
    for l, ((W, b), (Q, scale)) in enumerate(zip(pairs, stored), start=1):
        (m, n), weighs = W.shape, f"W{l} ~ {c_value(scale)} q, q" if int8 else f"W{l}"
        rows += [(f"W{l}", Q, f"layer {l}, {m} inputs -> {n} units: {weighs}[i * {n} + j] weighs input i "
                              "into unit j"), (f"B{l}", b)]
    every = range(1, len(pairs) + 1)
    return rows + [("W", ", ".join(f"QUAD_W{l}" for l in every), "layer after layer"),
                   ("B", ", ".join(f"QUAD_B{l}" for l in every))]


def memory_params(e):
    """quad_memory.c's: the sizes it reads, where each block starts in obs, the filters' keep factors."""
    rows = [("RANGES", e.n_ranges, "the rangefinders"),
            ("FLOW", e.extra_sizes["flow"] if "flow" in e.obs_extras else 0, "the flow deck's reading, if any")]
    at = 15 + e.n_ranges                                   # after R, acceleration, angular velocity, ranges
    for name in e.obs_extras:
        last = at + e.extra_sizes[name] - 1
        rows.append((f"{name.upper()}_AT", at, f"obs[{at} .. {last}]: {name} ({MEMORY_BLOCKS[name]})"))
        at = last + 1
    u = e.action_kind == "hover" and not flown_by(e)       # else quad_hold's or quad_track's rotor commands
    return rows + [
        ("PREV_ACTION_IS_U", int(u), "1: prev_action is the action u around hover, 0: rotor commands"),
        ("HOVER_COMMAND", quadenv.HOVER_COMMAND, "the rotor command that balances gravity (V.B)"),
        ("AUTHORITY", e.authority, "u = (rotor - HOVER_COMMAND) / AUTHORITY"),
        ("RATE_KEEP", math.exp(-e.dt / sensors.RANGE_RATE_TIME),
         f"range_rate's and flow_velocity's low pass: exp(-DT / {sensors.RANGE_RATE_TIME:g} s)"),
        ("POS_KEEP", math.exp(-e.dt / sensors.HOLD_TIME),
         f"flow_position's leak: exp(-DT / {sensors.HOLD_TIME:g} s)"),
        ("BIAS_KEEP", math.exp(-e.dt / sensors.BIAS_TIME),
         f"the gyro bias's low pass: exp(-DT / {sensors.BIAS_TIME:g} s)")] + (hits_params(e) if "hits" in e.obs_extras else [])


def hits_params(e):
    """The hits block's: its takes, rays and sectors, and each horizontal ray's place, site and pointing."""
    s = e.sensors
    return [("HITS_TAKES", s.slots, f"takes kept: {s.memory_time:g} s of one every MEMORY_EVERY decisions"),
            ("HITS_RAYS", len(s.rays), "the horizontal rays"), ("HITS_SECTORS", s.sectors, "directions around the heading"),
            ("MEMORY_EVERY", sensors.MEMORY_EVERY, "decisions between two takes"),
            ("HITS_SEEN", evaluate.SEEN, "m: a ray reading less sees something"),
            ("RANGE_CUTOFF", quadenv.RANGE_CUTOFF, "m: what a sector with no hit reads"),
            ("HITS_RAY_INDEX", s.rays, "each one's place among the rays"),
            ("HITS_SITES", s.offsets, "m, body frame"), ("HITS_POINTING", s.pointing, "body frame")]


def hold_params(e):
    """quad_hold.c's: a residual's scale, where the deck's valid flag sits, HoldPD's gains."""
    residual = flown_by(e) == "hold"                      # TrackPD flies HoldPD's PID alone
    return (([("RESIDUAL_SCALE", e.scale, "u = clip(u_pd + RESIDUAL_SCALE a, -1, 1)")] if residual else [])
            + [("FLOW_VALID_AT", pd.flow_valid_at(e), "the flow deck's valid flag (pd.flow_valid_at)"),
               ("GRAVITY", evaluate.GRAVITY, "m/s^2"), ("UPRIGHT_FLOOR", pd.UPRIGHT_FLOOR, "R22 where 1/R22 stops")]
            + [(f"HOLD_{k.upper()}", v, "pd.HOLD_PD") for k, v in pd.HOLD_PD.items()]
            + [(f"PD_{k.upper()}", evaluate.PD[k], "evaluate.PD: the inner loop") for k in ("att_p", "att_d", "yaw_d")])


def track_params(e):
    """quad_track.c's: the setpoint rule, TrackPD's numbers, the filter's and its rays."""
    return ([("SETPOINT_REACH", commanded.SETPOINT_REACH, "m/s: setpoint = command + SETPOINT_REACH a, or"),
             ("COMMAND_RESIDUAL", e.residual, "m/s, if > 0: prevent(command) + COMMAND_RESIDUAL a"),
             ("TRACK_GAIN", pd.TRACK_GAIN, "1/s: TrackPD's velocity loop"), ("MOVING", pd.MOVING, "m/s"),
             ("FUSE_WEIGHT", 1 - math.exp(-e.dt / pd.FUSE_TIME), f"fused velocity, in the end: 1 - exp(-DT / {pd.FUSE_TIME:g} s)"),
             ("SINK", pd.SINK, "m/s: blind, with no floor in the down ray's reach"),
             ("STOPPED", pd.STOPPED, "m/s: let go, braking ends under this"),
             ("SEEN", evaluate.SEEN, "m: a ray reading less sees something")]
            + [(f"PREVENT_{k.upper()}", v, "prevention.PREVENTION") for k, v in prevention.PREVENTION.items()]
            + [("RAY_DIRECTIONS", prevention.ray_directions(e), "each ray's pointing (x, y, z), body frame")]
            + ([("SECTOR_POINTING", e.sensors.sector_pointing, "hits: each sector's pointing, heading frame")]
               if "hits" in e.obs_extras else []))


def params_text(agent, e, path, int8):
    """quad_params.h: the checkpoint's account, then the macros of each C file, the weights last."""
    sections = {"The policy (quad_policy.c)": policy_params(agent, e, int8),
                "The memory blocks (quad_memory.c)": memory_params(e) if e.obs_extras else [],
                "HoldPD, its PID and a residual on it (quad_hold.c)": hold_params(e) if flown_by(e) else [],
                "Commanded flight (quad_track.c)": track_params(e) if flown_by(e) == "track" else [],
                "The actor's weights (quad_policy.c)": weight_params(agent, int8)}
    body = "\n\n".join(f"/* {title} */\n" + "\n".join(define(*row) for row in rows)
                       for title, rows in sections.items() if rows)
    return (f"/* quad_params.h: the numbers of one trained quadrotor policy for the C beside it, copied\n"
            f"   from tools/c/; written by `python -m tools.export`, macros only.\n\n"
            f"{checkpoint_text(agent, path, int8)} */\n"
            f"#ifndef QUAD_PARAMS_H\n#define QUAD_PARAMS_H\n\n{body}\n\n#endif\n")


# ---- exporting, compiling, calling
def flown_by(e):
    """Which C turns e's action into rotor commands: "hold" (residual.py's), "track" (commanded.py's), None."""
    return {ResidualEnv: "hold", commanded.CommandedEnv: "track"}.get(type(e))


def load_agent(path):
    """(agent, its environment) of a checkpoint; one clear line if it is not one."""
    agent = evaluate.load_agent(path, env_of)
    e = env_of(agent.env_kwargs)
    missing = [name for name in e.obs_extras if name not in MEMORY_BLOCKS]
    if missing:
        runs.fail(f"{path}: its memory input {missing[0]} has no C version here "
                  "(tools/export.py: MEMORY_BLOCKS, tools/c/quad_memory.c)")
    return agent, e


def write_export(agent, e, path, out, int8=False):
    """The C of the checkpoint at path (agent, its environment e) in folder out: quad_params.h,
    written, then the sources of tools/c/ it needs, copied. Returns their paths."""
    if not all(np.all(np.isfinite(W)) and np.all(np.isfinite(b)) for W, b in layers(agent)):
        runs.fail(f"{path}: the actor holds weights that are not finite numbers")
    names = ["quad_policy.h", "quad_policy.c"]                        # what this policy needs of tools/c/
    names += ["quad_memory.h", "quad_memory.c"] if e.obs_extras else []
    names += ["quad_hold.h", "quad_hold.c"] if flown_by(e) else []
    names += ["quad_track.h", "quad_track.c"] if flown_by(e) == "track" else []
    text = params_text(agent, e, path, int8)
    try:
        os.makedirs(out, exist_ok=True)
        with open(os.path.join(out, "quad_params.h"), "w") as f:
            f.write(text)
        for name in names:
            shutil.copyfile(os.path.join(C_SOURCES, name), os.path.join(out, name))
    except OSError as err:
        runs.fail(f"--out {out}: cannot write the C files there ({err.strerror or err})")
    return [os.path.join(out, name) for name in ["quad_params.h"] + names]


def compile_library(sources, library):
    """cc CFLAGS -shared -fPIC sources -o library -lm; a refusal raises, the compiler's words on stderr."""
    command = [shutil.which("cc") or "cc", *CFLAGS, "-shared", "-fPIC", "-o", library, *sources, "-lm"]
    subprocess.run(command, check=True)
    return library


def c_policy(library, S, A):
    """The library's quad_policy as a controller: obs (S,) -> action (A,), through ctypes."""
    f = ctypes.CDLL(os.path.abspath(library)).quad_policy
    f.argtypes, f.restype = [ctypes.c_void_p, ctypes.c_void_p], None
    obs32, action32 = np.zeros(S, np.float32), np.zeros(A, np.float32)   # what the C reads, writes

    def act(obs):
        if np.shape(obs) != (S,):
            raise ValueError(f"obs must have shape ({S},), got {np.shape(obs)}")
        obs32[:] = obs
        f(obs32.ctypes.data, action32.ctypes.data)
        return action32.astype(np.float64)
    return act


# ---- measuring: sizes, time per decision, flights, and the flight controller's estimate
def table_iii_flights(agent, controller):
    """Survived or not, the 10 Table III test flights (evaluate.TEST_SEEDS on) of a controller; a
    commanded policy's each with the training pilot its seed draws (real_room/commanded.py)."""
    e = env_of(agent.env_kwargs)
    survived = [evaluate.run_episode(e, controller, evaluate.TEST_SEEDS + i, {"init": "test"})["survived"]
                for i in range(TEST_FLIGHTS)]
    return {"survived": sum(survived), "of": len(survived),
            "crashed_seeds": [evaluate.TEST_SEEDS + i for i, ok in enumerate(survived) if not ok]}


def fastest(timed):
    """{name: (f, n)} -> {name: microseconds per call}: the fastest of BENCH_REPEATS timings of
    each f() of n calls, taken in turns so that a busy moment of the machine hits each alike."""
    best = {name: math.inf for name in timed}
    for f, _ in timed.values():
        f()                                            # warm up: first touch of code and weights
    for _ in range(BENCH_REPEATS):
        for name, (f, n) in timed.items():
            start = time.perf_counter()
            f()
            best[name] = min(best[name], (time.perf_counter() - start) / n * 1e6)
    return best


def mcu_estimate(n, dt):
    """ESTIMATE of one decision on MCU from the operation counts n (sizes_of), against dt s."""
    cycles = n["multiply_adds"] * MCU["cycles_per_multiply_add"] + n["tanh"] * MCU["cycles_per_tanh"]
    ms = cycles / MCU["hz"] * 1e3
    return {"label": "ESTIMATE for the float export from the operation counts and assumed cycle "
                     "costs (cortex_m4f_assumptions), not a measurement",
            "cycles": cycles, "ms_per_decision": round(ms, 3), "decision_period_ms": round(dt * 1e3, 3),
            "share_of_period": round(ms / (dt * 1e3), 4)}


def measure_policy(path, folder):
    """Every number of one policy: sizes, C and numpy time per decision, flights, the estimate."""
    agent, e = load_agent(path)
    obs = e.reset(seed=evaluate.TEST_SEEDS, options={"init": "test"})[0]      # a real reading
    obs32, c, timed = obs.astype(np.float32), {}, {}
    for kind, int8 in (("c_float", False), ("c_int8", True)):
        out = os.path.join(folder, kind)
        sources = [f for f in write_export(agent, e, path, out, int8) if f.endswith(".c")]
        bench = shutil.copy(os.path.join(C_SOURCES, "quad_policy_bench.c"), out)
        library = compile_library(sources + [bench], os.path.join(out, "libquad_policy.so"))
        c[kind] = c_policy(library, agent.obs_dim, agent.act_dim)
        f = ctypes.CDLL(os.path.abspath(library)).quad_policy_bench
        f.argtypes, f.restype = [ctypes.c_void_p, ctypes.c_int], ctypes.c_double
        timed[kind] = (lambda f=f: f(obs32.ctypes.data, BENCH_CALLS)), BENCH_CALLS   # a loop in C
    timed["numpy_act"] = (lambda: [agent.act(obs) for _ in range(200)]), 200     # 200 calls
    us = fastest(timed)
    gaps = {"c_float_vs_numpy_act": [], "c_int8_vs_c_float": []}

    def watched(obs):
        """The C float policy in control; numpy's and the int8's actions asked on the same reading."""
        a = c["c_float"](obs)
        gaps["c_float_vs_numpy_act"].append(np.abs(agent.act(obs) - a).max())
        gaps["c_int8_vs_c_float"].append(np.abs(c["c_int8"](obs) - a).max())
        return a
    flights = {"numpy_act": table_iii_flights(agent, agent.act),
               "c_float": table_iii_flights(agent, watched),
               "c_int8": table_iii_flights(agent, c["c_int8"])}
    n = sizes_of(agent)
    return {"checkpoint": os.path.relpath(path, HERE), "sha256": sha256(path),
            "actor": list(agent.actor.sizes), **n,
            "us_per_decision": {k: round(v, 3) for k, v in us.items()},
            "table_iii_flights": flights,
            "action_gap_on_the_c_float_flights": {   # per decision, the largest over the A rotors
                k: {"decisions": len(v), "largest": float(max(v)), "mean": float(np.mean(v))}
                for k, v in gaps.items()},
            "cortex_m4f": mcu_estimate(n, e.dt)}


def machine():
    """This machine's processor and compiler: the timings' context."""
    cpu = [line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo")
           if line.startswith("model name")] if os.path.isfile("/proc/cpuinfo") else []
    cc = subprocess.run([shutil.which("cc"), "--version"], capture_output=True, text=True)
    return {"cpu": cpu[0] if cpu else os.uname().machine, "cc": cc.stdout.splitlines()[0], "cflags": CFLAGS,
            "load_average": os.getloadavg()[0]}   # other work on the machine slows every timing


def measure(out):
    """Measure each shipped policy and write the numbers as JSON to out."""
    if shutil.which("cc") is None:
        runs.fail("--measure needs a C compiler, and cc is not on PATH")
    shipped = dict(SHIPPED, commanded=commanded_eval.SHIPPED)
    for path in shipped.values():
        if not os.path.isfile(path):
            runs.fail(f"{path}: no such file (--measure measures the shipped policies)")
    folder = os.path.dirname(os.path.abspath(out))
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError as err:
        runs.fail(f"--measure {out}: cannot make its folder ({err.strerror or err})")
    if os.path.isdir(out) or not os.access(folder, os.W_OK):   # found before a minute of flights
        runs.fail(f"--measure {out}: cannot write a file there")
    with tempfile.TemporaryDirectory() as work:
        numbers = {"command": f"python -m tools.export --measure {out}", "machine": machine(),
                   "cortex_m4f_assumptions": MCU,
                   "policies": {name: measure_policy(path, os.path.join(work, name))
                                for name, path in shipped.items()}}
    runs.write_json(out, numbers)                  # the old file or the new, never half
    return numbers


def summary(name, p):
    """One line of a policy's numbers."""
    t, flown, mcu = p["us_per_decision"], p["table_iii_flights"], p["cortex_m4f"]
    survived = ", ".join(f"{k} {v['survived']}/{v['of']}" for k, v in flown.items())
    return (f"{name}: {p['parameters']:,} parameters ({p['float_bytes']:,} B float, {p['int8_bytes']:,} B "
            f"int8), {p['multiply_adds']:,} multiply-adds; us per decision: C {t['c_float']:.2f}, int8 "
            f"{t['c_int8']:.2f}, numpy {t['numpy_act']:.1f}; Table III survived: {survived}; "
            f"Cortex-M4F ESTIMATE {mcu['ms_per_decision']:.2f} of {mcu['decision_period_ms']:g} ms")


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    p.error = runs.fail
    p.add_argument("checkpoint", nargs="?", help="the checkpoint (.npz) to export")
    p.add_argument("--out", help="folder for the C files (made if need be)")
    p.add_argument("--int8", action="store_true", help="8-bit weights, one float scale per matrix")
    p.add_argument("--measure", metavar="FILE", help="instead, measure the shipped policies and "
                   "write the numbers here as JSON (results/export.json)")
    args = p.parse_args(argv)
    if args.measure is not None and (args.checkpoint or args.out or args.int8):
        runs.fail("--measure measures the shipped policies: give it alone")
    if args.measure is None and (args.checkpoint is None or args.out is None):
        runs.fail("give CHECKPOINT --out DIR, or --measure FILE")
    return args


def main(argv=None):
    try:
        args = parse_args(argv)
        if args.measure is not None:
            for name, p in measure(args.measure)["policies"].items():
                print(summary(name, p))
            print(f"wrote {args.measure}")
            return 0
        agent, e = load_agent(args.checkpoint)
        params, *copied = write_export(agent, e, args.checkpoint, args.out, args.int8)
        print(checkpoint_text(agent, args.checkpoint, args.int8))
        print(f"wrote {params}; copied from tools/c/: {', '.join(map(os.path.basename, copied))}")
        return 0
    except runs.BadInput as e:
        return runs.report_bad_input("tools.export", e)


if __name__ == "__main__":
    sys.exit(main())
