"""A trained policy in dependency-free C, for a flight controller: python export.py CHECKPOINT --out DIR

Writes DIR/quad_policy.h and DIR/quad_policy.c, plain C99 needing only <math.h>: the actor
mu(s) of eq. (4) with its weights as static const arrays, the observation scaling before it
and the action box after it, so that quad_policy(obs, action) equals DDPG.act(obs) without
noise. A policy with memory (obs_extras) also gets DIR/quad_memory.h and quad_memory.c, which
build those inputs from the sensors and the last action as env.py does. A residual policy
(train.py --residual) also gets DIR/quad_hold.h and quad_hold.c: residual.py's HoldPD, which
its action corrects, and the rotor commands of the two as ResidualEnv sends them; each decision
quad_memory_observe, quad_policy, then quad_hold_command is the whole controller. --int8 stores
each weight matrix as 8-bit integers with one float scale. python export.py --measure FILE
writes the sizes, speed and flights of the shipped policies (results/export.json).
"""
import runs  # noqa: I001  (first: it pins numpy's kernels before numpy loads)

import argparse
import ctypes
import functools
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

import env as quadenv
import evaluate
from controllers import pd
from real_room import sensors
from real_room.residual import ResidualEnv

HERE = runs.ROOT   # the repository
SHIPPED = {name: os.path.join(HERE, "pretrained", name + ".npz") for name in ("improved", "robust")}
CFLAGS = ["-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-O2"]
TEST_FLIGHTS = 10              # IV.C: 10 Table III starts, seeds evaluate.TEST_SEEDS + i
BENCH_CALLS, BENCH_REPEATS = 2000, 50   # calls per timing, timings: the fastest is the one least disturbed
# The estimate for a Crazyflie 2.x flight controller (STM32F405, Cortex-M4F): assumptions, not
# measurements. A multiply-add is one VFMA.F32 (3 cycles in the Cortex-M4 Technical Reference
# Manual's FPU table) plus the loads of its weight and accumulator; a tanhf is a libm call.
MCU = {"name": "Cortex-M4F at 168 MHz (STM32F405, Crazyflie 2.x)", "hz": 168e6,
       "cycles_per_multiply_add": 6, "cycles_per_tanh": 100}
OUTPUT_C = {   # the actor's output kind (ddpg_numpy.OUTPUTS) on one unit y[j]
    "clip": "y[j] = fminf(fmaxf(y[j], 0.0f), 1.0f);",
    "tanh": "y[j] = tanhf(y[j]);",
    "sigmoid": "y[j] = 1.0f / (1.0f + expf(-y[j]));",
}


class CompileError(Exception):
    """The C compiler refused a file; the message is the compiler's."""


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


# ---- writing C
def c_float(x):
    """A float32 as the shortest C literal that reads back to the same float."""
    text = str(np.float32(x))
    return text + "f" if "." in text or "e" in text else text + ".0f"


def c_array(ctype, name, values, row=None, per_line=8):
    """static const ctype name[n] = {...}; of values (n,), or (rows, cols) kept row-major with
    each row opened by a comment /* row i */."""
    values = np.asarray(values)
    text = (lambda v: str(int(v))) if values.dtype == np.int8 else c_float
    lines = [f"static const {ctype} {name}[{values.size}] = {{"]
    for i, r in enumerate(values.reshape(-1, values.shape[-1])):
        if values.ndim > 1:
            lines.append(f"    /* {row} {i} */")
        lines += ["    " + ", ".join(map(text, r[k:k + per_line])) + "," for k in range(0, len(r), per_line)]
    return "\n".join(lines + ["};"])


def sha256(path):
    """The file's SHA-256 digest, hex: which checkpoint, whatever its name."""
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def checkpoint_text(agent, path, int8):
    """The header's account of the checkpoint: path and digest, environment, sizes."""
    digest = sha256(path)[:16]
    shown = os.path.relpath(path, HERE) if os.path.abspath(path).startswith(HERE + os.sep) else path
    kwargs = ", ".join(f"{k}={json.dumps(v, separators=(',', ':'))}" for k, v in agent.env_kwargs.items())
    n = sizes_of(agent)
    kind = (f"{n['int8_bytes']:,} bytes as int8 (one float scale per matrix, float biases)"
            if int8 else f"{n['float_bytes']:,} bytes as float32")
    return (f"   checkpoint:   {shown} (sha256 {digest}...)\n"
            + textwrap.fill(f"evaluate.make_env({kwargs})", 96, initial_indent="   environment:  ",
                            subsequent_indent=" " * 17) + "\n"
            f"   actor:        {' -> '.join(map(str, agent.actor.sizes))}, tanh hidden units, "
            f"{agent.actor.out} output (Fig. 4)\n"
            f"   parameters:   {n['parameters']:,} ({n['weights']:,} weights, {n['biases']:,} biases)\n"
            f"   weights:      {kind}\n"
            f"   per decision: {n['multiply_adds']:,} multiply-adds, {n['tanh']} tanh")


def header_text(agent, e, path, int8):
    """quad_policy.h: the two sizes and the one function, under the checkpoint's account."""
    blocks = ", ".join([f"R (9), acceleration (3), angular velocity (3), ranges ({e.n_ranges})"]
                       + [f"{name} ({e.extra_sizes[name]})" for name in e.obs_extras])
    act = ("rotor commands in [0, 1]" if e.action_kind == "rotor" else
           f"u in [-1, 1] around hover: rotor = {quadenv.HOVER_COMMAND} + {e.authority} u")
    takes = "env.QuadEnv.step"
    if is_residual(e):   # the action is a correction: quad_hold_command makes the rotor commands
        act = f"a correction in [-1, 1]: u = clip(u_pd + {e.scale:g} a, -1, 1), quad_hold.h"
        takes = "residual.ResidualEnv.step"
    return f"""/* quad_policy.h: a trained quadrotor policy, exported to C by export.py.

{checkpoint_text(agent, path, int8)}

{textwrap.fill(f"quad_policy(obs, action): obs exactly as env.QuadEnv.step returns it (the scaling is "
                f"done inside); action exactly as {takes} takes it, every {e.dt:g} s: DDPG.act(obs) "
                "without noise, the box mapping and its clipping included. */", 96,
                initial_indent="   ", subsequent_indent="   ")}
#ifndef QUAD_POLICY_H
#define QUAD_POLICY_H

#define QUAD_POLICY_OBS_DIM {agent.obs_dim}  /* {blocks} */
#define QUAD_POLICY_ACT_DIM {agent.act_dim}  /* {act} */

void quad_policy(const float obs[QUAD_POLICY_OBS_DIM], float action[QUAD_POLICY_ACT_DIM]);

#endif
"""


DENSE_C = {
    False: """/* z (n_out,) = h (n_in,) W (n_in, n_out) + b: z starts at b and adds h[i] times row i of W */
static void dense(int n_in, int n_out, const float *h, const float *W, const float *b, float *z)
{
    for (int j = 0; j < n_out; j++)
        z[j] = b[j];
    for (int i = 0; i < n_in; i++)
        for (int j = 0; j < n_out; j++)
            z[j] += h[i] * W[i * n_out + j];
}""",
    True: """/* z (n_out,) = h (n_in,) (scale q) + b, q (n_in, n_out) int8: the sum in float, then scaled */
static void dense(int n_in, int n_out, const float *h, const signed char *q, float scale,
                  const float *b, float *z)
{
    for (int j = 0; j < n_out; j++)
        z[j] = 0.0f;
    for (int i = 0; i < n_in; i++)
        for (int j = 0; j < n_out; j++)
            z[j] += h[i] * (float)q[i * n_out + j];
    for (int j = 0; j < n_out; j++)
        z[j] = b[j] + scale * z[j];
}"""}


def layer_text(l, W, b, last, out_kind, int8):
    """Layer l's constants under a comment, and its lines in mu(): W (n_in, n_out), b (n_out,)."""
    (m, n), name = W.shape, "Output layer" if last else f"Layer {l}"
    what = f"{n} outputs ({out_kind})" if last else f"{n} tanh units"
    title = f"/* {name}: {m} inputs -> {what}; W{l}[i * {n} + j] weighs input i into unit j */\n"
    if int8:
        q, scale = quantise(W)
        constants = (title + c_array("signed char", f"W{l}", q, "input")
                     + f"\nstatic const float W{l}_SCALE = {c_float(scale)};   /* W{l} ~ W{l}_SCALE q */")
        weights, shown = f"W{l}, W{l}_SCALE", f"W{l}_SCALE W{l}"
    else:
        constants, weights, shown = title + c_array("float", f"W{l}", W, "input"), f"W{l}", f"W{l}"
    h_in, h = "s" if l == 1 else f"h{l - 1}", "y" if last else f"h{l}"
    f, unit = (out_kind, OUTPUT_C[out_kind]) if last else ("tanh", f"h{l}[j] = tanhf(h{l}[j]);")
    lines = (f"    dense({m}, {n}, {h_in}, {weights}, b{l}, {h});   /* {h} = {f}({h_in} {shown} + b{l}) */\n"
             f"    for (int j = 0; j < {n}; j++)\n        {unit}")
    return constants + "\n\n" + c_array("float", f"b{l}", b), lines


def source_text(agent, path, int8):
    """quad_policy.c: the constants, one block per layer, then mu(s) and quad_policy."""
    S, A, L = agent.obs_dim, agent.act_dim, len(agent.actor.sizes) - 1
    if not all(np.all(np.isfinite(W)) and np.all(np.isfinite(b)) for W, b in layers(agent)):
        runs.fail(f"{path}: the actor holds weights that are not finite numbers")
    blocks = [layer_text(l, W, b, l == L, agent.actor.out, int8)
              for l, (W, b) in enumerate(layers(agent), start=1)]
    box = "\n".join(c_array("float", name, getattr(agent, attr).astype(np.float32)) for name, attr in
                    (("A_OFF", "a_off"), ("A_GAIN", "a_gain"), ("ACT_LOW", "act_low"), ("ACT_HIGH", "act_high")))
    hidden = ", ".join(f"h{l}[{n}]" for l, n in enumerate(agent.actor.sizes[1:-1], start=1))
    return f"""/* quad_policy.c: the actor mu(s) of eq. (4) and Fig. 4, exported by export.py; see
   quad_policy.h. Plain C99: no allocation, no state, nothing but <math.h>.

{checkpoint_text(agent, path, int8)} */
#include <math.h>

#include "quad_policy.h"

/* Observation divisors (agent.obs_scale): each input block to about [-1, 1] */
{c_array("float", "OBS_SCALE", agent.obs_scale)}

{chr(10).join(constants + chr(10) for constants, _ in blocks)}
/* The action box: a = A_OFF + A_GAIN y (DDPG.to_box), clipped to [ACT_LOW, ACT_HIGH] */
{box}

{DENSE_C[int8]}

/* mu(s): the actor of eq. (4), trained to maximise Q(s, mu(s)); s ({S},) scaled -> y ({A},) */
static void mu(const float s[{S}], float y[{A}])
{{
    float {hidden};

{chr(10).join(lines for _, lines in blocks)}
}}

void quad_policy(const float obs[QUAD_POLICY_OBS_DIM], float action[QUAD_POLICY_ACT_DIM])
{{
    float s[QUAD_POLICY_OBS_DIM], y[QUAD_POLICY_ACT_DIM];

    for (int i = 0; i < QUAD_POLICY_OBS_DIM; i++)
        s[i] = obs[i] / OBS_SCALE[i];                    /* the agent's fixed input scaling */
    mu(s, y);
    for (int k = 0; k < QUAD_POLICY_ACT_DIM; k++)         /* as DDPG.act: to the box, clipped */
        action[k] = fminf(fmaxf(A_OFF[k] + A_GAIN[k] * y[k], ACT_LOW[k]), ACT_HIGH[k]);
}}
"""


def memory_header_text(e):
    """quad_memory.h: the state of the memory inputs and the two calls that keep it."""
    flow = e.extra_sizes["flow"] if "flow" in e.obs_extras else 0
    base = 15 + e.n_ranges + flow
    if is_residual(e):   # the policy corrects quad_hold's PD: what goes to the rotors is quad_hold's
        loop = ("quad_memory_reset(&m); quad_hold_reset(&h); then each decision\n"
                "       quad_memory_observe(&m, base, prev_action, obs);  quad_policy(obs, action);\n"
                "       quad_hold_command(&h, obs, action, rotor);\n"
                "   send rotor to the rotors and keep it as the next prev_action.")
        prev = "the rotor commands quad_hold_command gave at the last decision"
    else:
        loop = ("quad_memory_reset(&m); then each decision\n"
                "       quad_memory_observe(&m, base, prev_action, obs);  quad_policy(obs, action);\n"
                "   send action to the rotors and keep it as the next prev_action.")
        prev = "what quad_policy gave at the last decision"
    return f"""/* quad_memory.h: the memory inputs of quad_policy's observation ({', '.join(e.obs_extras)}),
   built from the sensors and the last action as env.py builds them. At the start of a flight
   {loop} */
#ifndef QUAD_MEMORY_H
#define QUAD_MEMORY_H

#include "quad_policy.h"

#define QUAD_MEMORY_PAPER_DIM {15 + e.n_ranges}  /* the paper's s: R, acceleration, angular velocity, ranges */
#define QUAD_MEMORY_BASE_DIM {base}  /* the sensors: the paper's s{", then the flow deck's reading" if flow else ""} */
#define QUAD_MEMORY_RANGES {e.n_ranges}
#define QUAD_MEMORY_FLOW {flow}     /* the flow deck's flow x, y (rad/s), height (m), valid */

struct quad_memory {{
    float ranges_prev[QUAD_MEMORY_RANGES];  /* the ranges reported at the last decision, m */
    float rate[QUAD_MEMORY_RANGES];         /* range_rate: each range's low-passed rate, m/s */
    float flow_v[2];                        /* flow_velocity: the low-passed velocity, m/s */
    float pos[2];                           /* flow_position: the way since the start, world frame, m */
    float z0, climb;                        /* flow_climb: the first valid height, the climb since, m */
    int started, z0_seen;                   /* 0 until the first decision, the first valid height */
    float bias[3];                          /* gyro_bias, unbiased_flow: the gyro's bias, rad/s */
    float R_prev[9];                        /* and R at the last decision, row-major */
    int R_prev_seen;                        /* 0 until R is seen once: no turn to measure yet */
}};

void quad_memory_reset(struct quad_memory *m);

/* base: the first {15 + e.n_ranges} entries of env.QuadEnv.step's observation, as the sensors read
   them{", then its flow block (the deck's own reading)" if flow else ""};
   prev_action: {prev} (a null pointer at the first: hover) */
void quad_memory_observe(struct quad_memory *m, const float base[QUAD_MEMORY_BASE_DIM],
                         const float prev_action[QUAD_POLICY_ACT_DIM], float obs[QUAD_POLICY_OBS_DIM]);

#endif
"""


MEMORY_BLOCKS = {   # name: (its size, what it holds, a statement once per decision before the block's
    # loop, the loop's body for the block at obs[o]; {gyro_x}, {gyro_y}: the gyro flow_velocity reads)
    "prev_action": ("QUAD_POLICY_ACT_DIM", "the command sent at the last decision, around hover", "",
                    "obs[{o} + k] = prev_action ? around_hover(prev_action[k]) : 0.0f;"),
    "range_delta": ("QUAD_MEMORY_RANGES", "m, each range's change since the last decision", "",
                    "obs[{o} + k] = delta[k];"),
    "range_rate": ("QUAD_MEMORY_RANGES", "m/s, each range's rate, low-passed so noise averages out", "",
                   "m->rate[k] = RATE_KEEP * m->rate[k] + (1.0f - RATE_KEEP) * delta[k] / DT;\n"
                   "        obs[{o} + k] = m->rate[k];"),
    "flow": ("QUAD_MEMORY_FLOW", "the flow deck's reading, a sensor: passed through from base", "",
             "obs[{o} + k] = base[QUAD_MEMORY_PAPER_DIM + k];"),
    "flow_velocity": ("2", "m/s, the body's velocity over the floor that the flow and the gyro less its "
                           "bias give, low-passed as range_rate, held while the deck is blind",
                      "estimate_bias(m, R, gyro);",
                      "if (flow[3] != 0.0f)   /* valid: (omega_y - flow_x) h, (-omega_x - flow_y) h */\n"
                      "            m->flow_v[k] = RATE_KEEP * m->flow_v[k] + (1.0f - RATE_KEEP)\n"
                      "                           * ((k == 0 ? {gyro_y} - flow[0] : -{gyro_x} - flow[1]) * flow[2]);\n"
                      "        obs[{o} + k] = m->flow_v[k];"),
    "flow_position": ("2", "m, the way since the start: flow_velocity turned into the world by R and "
                           "integrated, leaking, then seen from the heading",
                      "for (int j = 0; j < 2; j++)   /* sensors.dead_reckon; blind: only the leak */\n"
                      "        m->pos[j] = POS_KEEP * m->pos[j] + (flow[3] != 0.0f ? DT * (R[3 * j] * m->flow_v[0]\n"
                      "                    + R[3 * j + 1] * m->flow_v[1]) : 0.0f);",
                      "float yaw = atan2f(R[3], R[0]);   /* sensors.heading_frame */\n"
                      "        obs[{o} + k] = k == 0 ? cosf(yaw) * m->pos[0] + sinf(yaw) * m->pos[1]\n"
                      "                              : -sinf(yaw) * m->pos[0] + cosf(yaw) * m->pos[1];"),
    "flow_climb": ("1", "m, the deck's height along its axis made vertical (x R_22), less its first valid "
                        "one; held while blind", "",
                   "if (flow[3] != 0.0f) {{\n"
                   "            if (!m->z0_seen)\n"
                   "                m->z0 = flow[2] * R[8], m->z0_seen = 1;\n"
                   "            m->climb = flow[2] * R[8] - m->z0;\n"
                   "        }}\n"
                   "        obs[{o} + k] = m->climb;"),
}


BIAS_C = """
/* D[i][j] of D = R0^T R1 (R0, R1 row-major): sum over k of R0[k][i] R1[k][j] */
static inline float turned(const float R0[9], const float R1[9], int i, int j)
{
    return R0[i] * R1[j] + R0[3 + i] * R1[3 + j] + R0[6 + i] * R1[6 + j];
}

/* The body rates w (3,) rad/s that turn R0 into R1 in DT (sensors.body_rate): the skew part
   of D = R0^T R1, which is I + [w]x DT for a small turn */
static void body_rate(const float R0[9], const float R1[9], float w[3])
{
    w[0] = (turned(R0, R1, 2, 1) - turned(R0, R1, 1, 2)) / (2.0f * DT);
    w[1] = (turned(R0, R1, 0, 2) - turned(R0, R1, 2, 0)) / (2.0f * DT);
    w[2] = (turned(R0, R1, 1, 0) - turned(R0, R1, 0, 1)) / (2.0f * DT);
}

/* gyro_bias (and unbiased_flow, its estimate unseen): the gyro less the rate R turned at since
   the last decision, low-passed. R stands for an exact attitude estimate, so what is left is
   the gyro's bias and its noise, and the noise averages out. Once per block, as sensors.py. */
static void estimate_bias(struct quad_memory *m, const float R[9], const float gyro[3])
{
    if (m->R_prev_seen) {
        float w[3];

        body_rate(m->R_prev, R, w);
        for (int k = 0; k < 3; k++)
            m->bias[k] = BIAS_KEEP * m->bias[k] + (1.0f - BIAS_KEEP) * (gyro[k] - w[k]);
    }
    for (int i = 0; i < 9; i++)
        m->R_prev[i] = R[i];
    m->R_prev_seen = 1;
}
"""


def memory_source_text(e):
    """quad_memory.c: one loop per memory block, in the observation's order (env.QuadEnv._observation)."""
    biased = "flow_velocity" in e.obs_extras   # the gyro less its bias
    gyro = {f"gyro_{x}": f"(gyro[{k}] - m->bias[{k}])" if biased else f"gyro[{k}]" for k, x in enumerate("xy")}
    loops, o = [], 15 + e.n_ranges
    for name in e.obs_extras:
        size, what, once, body = MEMORY_BLOCKS[name]
        width = e.extra_sizes[name]
        where = f"obs[{o} .. {o + width - 1}]" if width else "no inputs of its own"
        loop = f"\n    for (int k = 0; k < {size}; k++) {{\n        {body.format(o=o, **gyro)}\n    }}" if width else ""
        loops.append(f"    /* {name}: {where}, {what} */" + (f"\n    {once}" if once else "") + loop)
        o += width
    delta = ("\n    float delta[QUAD_MEMORY_RANGES];\n\n    for (int k = 0; k < QUAD_MEMORY_RANGES; k++)"
             "   /* 0 at the first decision */\n        delta[k] = m->started ? ranges[k] - "
             "m->ranges_prev[k] : 0.0f;" if {"range_delta", "range_rate"} & set(e.obs_extras) else "")
    command = ("a;   /* a residual policy: prev_action is quad_hold_command's rotor command */"
               if is_residual(e) else "a;   /* action rotor: a is the command */" if e.action_kind == "rotor"
               else "HOVER_COMMAND + AUTHORITY * fminf(fmaxf(a, -1.0f), 1.0f);   /* u in [-1, 1] */")
    reads = {"R = base": {"flow_position", "flow_climb", "flow_velocity"},
             "gyro = base + 12": {"flow_velocity"},
             "flow = base + QUAD_MEMORY_PAPER_DIM": {"flow_velocity", "flow_position", "flow_climb"}}
    used = [name for name, blocks in reads.items() if blocks & set(e.obs_extras)]   # as reported
    flow = f"\n    const float *{', *'.join(used)};   /* R row-major, as reported */" if used else ""
    unused = ("" if "prev_action" in e.obs_extras
              else "\n    (void)prev_action;                     /* not an input of this policy */")
    keep = c_float(math.exp(-e.dt / sensors.RANGE_RATE_TIME))
    return f"""/* quad_memory.c: the memory inputs of quad_policy's observation, as env.py builds them
   (QuadEnv._observation and step), exported by export.py with quad_policy.c. */
#include <math.h>

#include "quad_memory.h"

#define HOVER_COMMAND {c_float(quadenv.HOVER_COMMAND):<12}/* the rotor command that balances gravity (V.B) */
#define AUTHORITY     {c_float(e.authority):<12}/* prev_action is (rotor - HOVER_COMMAND) / AUTHORITY */
#define DT            {c_float(e.dt):<12}/* s per decision */
#define RATE_KEEP     {keep:<12}/* range_rate's low pass: exp(-DT / {sensors.RANGE_RATE_TIME:g} s) */
#define POS_KEEP      {c_float(math.exp(-e.dt / sensors.HOLD_TIME)):<12}/* flow_position's leak: exp(-DT / {sensors.HOLD_TIME:g} s) */
#define BIAS_KEEP     {c_float(math.exp(-e.dt / sensors.BIAS_TIME)):<12}/* gyro_bias's low pass: exp(-DT / {sensors.BIAS_TIME:g} s) */

void quad_memory_reset(struct quad_memory *m)
{{
    for (int k = 0; k < QUAD_MEMORY_RANGES; k++) {{
        m->ranges_prev[k] = 0.0f;
        m->rate[k] = 0.0f;                  /* range_rate starts at rest */
    }}
    m->flow_v[0] = m->flow_v[1] = 0.0f;     /* and flow_velocity too */
    m->pos[0] = m->pos[1] = 0.0f;           /* flow_position: at the start */
    m->z0 = m->climb = 0.0f;                /* flow_climb: no height seen yet */
    m->started = m->z0_seen = 0;
    for (int k = 0; k < 3; k++)
        m->bias[k] = 0.0f;                  /* gyro_bias: none known */
    for (int i = 0; i < 9; i++)
        m->R_prev[i] = 0.0f;
    m->R_prev_seen = 0;                     /* and no turn seen yet */
}}
{BIAS_C if biased else ""}
/* A rotor's command for action a, clipped as env.QuadEnv.rotor_commands does, around hover */
static inline float around_hover(float a)
{{
    float rotor = {command}

    rotor = fminf(fmaxf(rotor, 0.0f), 1.0f);                           /* a command in [0, 1] */
    return (rotor - HOVER_COMMAND) / AUTHORITY;
}}

void quad_memory_observe(struct quad_memory *m, const float base[QUAD_MEMORY_BASE_DIM],
                         const float prev_action[QUAD_POLICY_ACT_DIM], float obs[QUAD_POLICY_OBS_DIM])
{{
    const float *ranges = base + 15;       /* after R (9), acceleration (3), angular velocity (3) */{flow}{delta}{unused}

    for (int i = 0; i < QUAD_MEMORY_PAPER_DIM; i++)
        obs[i] = base[i];
{chr(10).join(loops)}
    for (int k = 0; k < QUAD_MEMORY_RANGES; k++)   /* the next decision's delta starts here */
        m->ranges_prev[k] = ranges[k];
    m->started = 1;
}}
"""


def hold_header_text(e):
    """quad_hold.h: HoldPD's memory, and the call that sends its command and the policy's correction."""
    return f"""/* quad_hold.h: the hand-written hold that a residual policy's action corrects (controllers/pd.py's
   HoldPD), and the rotor commands of the two together as
   residual.ResidualEnv.command and env.py's action="hover" send them, exported by export.py.
   At the start of a flight quad_hold_reset(&h); then each decision, after quad_memory_observe
   and quad_policy (quad_memory.h),
       quad_hold_command(&h, obs, action, rotor);
   send rotor to the rotors and keep it as the next prev_action. */
#ifndef QUAD_HOLD_H
#define QUAD_HOLD_H

#include "quad_policy.h"

struct quad_hold {{
    float sum[3];    /* the way (2) and the climb (1) summed over time, m s: the PID's integral */
    float climb;     /* the climb at the last decision, m: the height's rate is the change */
    int climb_seen;  /* 0 until the first decision: no rate yet */
}};

void quad_hold_reset(struct quad_hold *h);

/* obs: what quad_policy was given; action: what it gave, a correction in [-1, 1] per rotor;
   rotor: the commands in [0, 1] to send. Call it once per decision: the PD's rates and sums
   count the calls as decisions. */
void quad_hold_command(struct quad_hold *h, const float obs[QUAD_POLICY_OBS_DIM],
                       const float action[QUAD_POLICY_ACT_DIM], float rotor[QUAD_POLICY_ACT_DIM]);

#endif
"""


def c_defines(prefix, gains):
    """#define PREFIX_NAME value lines of a dict of gains, in its order."""
    return "\n".join(f"#define {prefix}{k.upper():<12}{c_float(v)}" for k, v in gains.items())


BLIND_C = ("    if (obs[BLIND_AT] == 0.0f) {   /* the deck sees nothing now: its velocity and way are stale */\n"
           "        v[0] = v[1] = 0.0f;\n"
           "        e[0] = e[1] = 0.0f;\n"
           "    }\n")


def hold_source_text(e):
    """quad_hold.c: HoldPD, its inner loop, and the correction added, with their constants."""
    hold = e.pd                             # the HoldPD the environment flies: its dt, blind flag
    hold_at = e.obs_dim - sum(e.extra_sizes[name] for name in pd.HOLD_INPUTS)
    blind = f"#define BLIND_AT      {hold.blind_at:<12}/* the flow deck's valid flag (pd.flow_valid_at) */\n"
    inner = {k: pd.PD[k] for k in ("att_p", "att_d", "yaw_d")}
    return f"""/* quad_hold.c: residual.py's HoldPD  with evaluate.py's pd_inner_loop, and the
   policy's correction added as residual.ResidualEnv.command adds it; exported by export.py with
   quad_policy.c, see quad_hold.h. Plain C99: no allocation, nothing but <math.h>. */
#include <math.h>

#include "quad_hold.h"

#define HOVER_COMMAND {c_float(quadenv.HOVER_COMMAND):<12}/* the rotor command that balances gravity (V.B) */
#define AUTHORITY     {c_float(e.authority):<12}/* action="hover": rotor = HOVER_COMMAND + AUTHORITY u */
#define SCALE         {c_float(e.scale):<12}/* residual: u = u_pd + SCALE a, a the policy's action */
#define DT            {c_float(hold.dt):<12}/* s per decision */
#define GRAVITY       {c_float(pd.GRAVITY):<12}/* m/s^2: an acceleration over GRAVITY is a tilt */
#define UPRIGHT_FLOOR {c_float(pd.UPRIGHT_FLOOR):<12}/* R22 below which the tilt boost 1 / R22 stops */
#define HOLD_AT       {hold_at:<12}/* v (2) m/s, way (2) m, climb (1) m: the observation's last five */
#define RAYS_AT       {15:<12}/* the rays +x, -x, +y, -y, up, down, m, body frame (either layout) */
{blind}
/* HoldPD's gains (residual.py: HOLD_PD): P, D, I on the way, Z_ on the climb, MAX_TILT rad,
   WALL_GAIN m/s^2 per m nearer than WALL_REACH m */
{c_defines("HOLD_", pd.HOLD_PD)}

/* its inner loop's (evaluate.py: PD): attitude P and D, yaw-rate damping */
{c_defines("PD_", inner)}

void quad_hold_reset(struct quad_hold *h)
{{
    for (int k = 0; k < 3; k++)
        h->sum[k] = 0.0f;                   /* nothing summed yet */
    h->climb = 0.0f;
    h->climb_seen = 0;                      /* and no climb seen */
}}

/* x limited to [lo, hi], as np.clip */
static inline float clampf(float x, float lo, float hi)
{{
    return fminf(fmaxf(x, lo), hi);
}}

/* m/s^2 away from something r m away (HoldPD.push, walls on) */
static inline float push(float r)
{{
    return HOLD_WALL_GAIN * fmaxf(0.0f, HOLD_WALL_REACH - r);
}}

/* evaluate.pd_inner_loop: the attitude PD to (roll_ref, pitch_ref) rad and yaw-rate damping from
   R and the gyro, mixed about the collective T into rotor commands cmd (4,); rotors 1..4 sit
   at +x+y, -x+y, -x-y, +x-y */
static void inner_loop(const float obs[QUAD_POLICY_OBS_DIM], float roll_ref, float pitch_ref, float T,
                       float cmd[4])
{{
    const float *R = obs, *omega = obs + 12;          /* R row-major, the gyro */
    float roll = atan2f(R[7], R[8]);                   /* env.euler_zyx: atan2(R21, R22) */
    float pitch = asinf(clampf(-R[6], -1.0f, 1.0f));   /* -asin(R20) */
    float tau_r = PD_ATT_P * (roll_ref - roll) - PD_ATT_D * omega[0];
    float tau_p = PD_ATT_P * (pitch_ref - pitch) - PD_ATT_D * omega[1];
    float tau_y = -PD_YAW_D * omega[2];

    /* the mixer: roll torque ~ sum y_i f_i, pitch torque ~ -sum x_i f_i, yaw: rotors 1, 3 + */
    cmd[0] = T + tau_r - tau_p + tau_y;
    cmd[1] = T + tau_r + tau_p - tau_y;
    cmd[2] = T - tau_r + tau_p + tau_y;
    cmd[3] = T - tau_r - tau_p - tau_y;
}}

/* HoldPD: a PID on the flow deck's way and climb since the start, its velocity the damping and
   the climb's change the height's, pushed off whatever the rays see near; the tilt it asks for
   capped at HOLD_MAX_TILT -> rotor commands cmd (4,) */
static void hold_pd(struct quad_hold *h, const float obs[QUAD_POLICY_OBS_DIM], float cmd[4])
{{
    const float *r = obs + RAYS_AT;
    float v[2] = {{obs[HOLD_AT], obs[HOLD_AT + 1]}};                        /* m/s */
    float e[3] = {{obs[HOLD_AT + 2], obs[HOLD_AT + 3], obs[HOLD_AT + 4]}};   /* way (2), climb, m */

{BLIND_C}    float vz = h->climb_seen ? (e[2] - h->climb) / DT : 0.0f;
    h->climb = e[2];
    h->climb_seen = 1;
    for (int k = 0; k < 3; k++)
        h->sum[k] = h->sum[k] + DT * e[k];
    float ax = -HOLD_P * e[0] - HOLD_D * v[0] - HOLD_I * h->sum[0] + push(r[1]) - push(r[0]);
    float ay = -HOLD_P * e[1] - HOLD_D * v[1] - HOLD_I * h->sum[1] + push(r[3]) - push(r[2]);
    float az = -HOLD_Z_P * e[2] - HOLD_Z_D * vz - HOLD_Z_I * h->sum[2] + push(r[5]) - push(r[4]);
    float pitch_ref = clampf(ax / GRAVITY, -HOLD_MAX_TILT, HOLD_MAX_TILT);    /* +pitch tilts thrust to +x */
    float roll_ref = clampf(-ay / GRAVITY, -HOLD_MAX_TILT, HOLD_MAX_TILT);    /* +roll tilts thrust to -y */
    float T = HOVER_COMMAND * (1.0f + az / GRAVITY) / fmaxf(obs[8], UPRIGHT_FLOOR);   /* more when tilted */

    inner_loop(obs, roll_ref, pitch_ref, T, cmd);
}}

void quad_hold_command(struct quad_hold *h, const float obs[QUAD_POLICY_OBS_DIM],
                       const float action[QUAD_POLICY_ACT_DIM], float rotor[QUAD_POLICY_ACT_DIM])
{{
    float cmd[4];

    hold_pd(h, obs, cmd);
    for (int k = 0; k < QUAD_POLICY_ACT_DIM; k++) {{
        /* ResidualEnv.command: u = clip(u_pd + SCALE a, -1, 1), both around hover */
        float u = clampf((cmd[k] - HOVER_COMMAND) / AUTHORITY + SCALE * action[k], -1.0f, 1.0f);

        rotor[k] = HOVER_COMMAND + AUTHORITY * u;     /* env.QuadEnv.rotor_commands: u within [-1, 1] */
    }}
}}
"""


BENCH_C = """/* quad_policy_bench.c: n calls of quad_policy in a loop, for export.py --measure only. */
#include "quad_policy.h"

double quad_policy_bench(const float obs[QUAD_POLICY_OBS_DIM], int n);

/* The sum of the actions of n calls on obs: a result that needs every call. */
double quad_policy_bench(const float obs[QUAD_POLICY_OBS_DIM], int n)
{
    float action[QUAD_POLICY_ACT_DIM];
    double sum = 0.0;

    for (int t = 0; t < n; t++) {
        quad_policy(obs, action);
        for (int k = 0; k < QUAD_POLICY_ACT_DIM; k++)
            sum += action[k];
    }
    return sum;
}
"""


# ---- exporting, compiling, calling
def is_residual(e):
    """Whether environment e is flown by residual.py's HoldPD, the policy's action its correction."""
    return isinstance(e, ResidualEnv)


def load_agent(path):
    """(agent, its environment) of a checkpoint; one clear line if it is not one."""
    agent = evaluate.load_agent(path)
    e = evaluate.make_env(**agent.env_kwargs)
    missing = [name for name in e.obs_extras if name not in MEMORY_BLOCKS]
    if missing:
        runs.fail(f"{path}: its memory input {missing[0]} has no C version here (export.py: MEMORY_BLOCKS)")
    return agent, e


def write_export(agent, e, path, out, int8=False):
    """The C files of the checkpoint at path (agent, its environment e) into folder out:
    quad_policy.h, .c, quad_memory.h, .c for a policy with memory, and quad_hold.h, .c for a
    residual policy. Returns their paths."""
    files = {"quad_policy.h": header_text(agent, e, path, int8),
             "quad_policy.c": source_text(agent, path, int8)}
    if e.obs_extras:
        files.update({"quad_memory.h": memory_header_text(e), "quad_memory.c": memory_source_text(e)})
    if is_residual(e):      # the policy's action corrects HoldPD: the PD goes to C too
        files.update({"quad_hold.h": hold_header_text(e), "quad_hold.c": hold_source_text(e)})
    try:
        os.makedirs(out, exist_ok=True)
        for name, text in files.items():
            with open(os.path.join(out, name), "w") as f:
                f.write(text)
    except OSError as err:
        runs.fail(f"--out {out}: cannot write the C files there ({err.strerror or err})")
    return [os.path.join(out, name) for name in files]


def compile_library(sources, library):
    """cc CFLAGS -shared -fPIC sources -o library -lm; CompileError holds the compiler's words."""
    command = [shutil.which("cc") or "cc", *CFLAGS, "-shared", "-fPIC", "-o", library, *sources, "-lm"]
    done = subprocess.run(command, capture_output=True, text=True)
    if done.returncode != 0:
        raise CompileError(f"{' '.join(command)}\n{done.stderr}")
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
    """Survived or not, the 10 Table III test flights (evaluate.TEST_SEEDS on) of a controller."""
    e = evaluate.make_env(**agent.env_kwargs)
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
        with open(os.path.join(out, "quad_policy_bench.c"), "w") as f:
            f.write(BENCH_C)
        library = compile_library(sources + [f.name], os.path.join(out, "libquad_policy.so"))
        c[kind] = c_policy(library, agent.obs_dim, agent.act_dim)
        bench = ctypes.CDLL(os.path.abspath(library)).quad_policy_bench
        bench.argtypes, bench.restype = [ctypes.c_void_p, ctypes.c_int], ctypes.c_double
        timed[kind] = functools.partial(bench, obs32.ctypes.data, BENCH_CALLS), BENCH_CALLS  # a C loop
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
    for path in SHIPPED.values():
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
        numbers = {"command": f"python export.py --measure {out}", "machine": machine(),
                   "cortex_m4f_assumptions": MCU,
                   "policies": {name: measure_policy(path, os.path.join(work, name))
                                for name, path in SHIPPED.items()}}
    with open(out + ".tmp", "w") as f:
        json.dump(numbers, f, indent=2)
    os.replace(out + ".tmp", out)                  # the old file or the new, never half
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
        files = write_export(agent, e, args.checkpoint, args.out, args.int8)
        print(checkpoint_text(agent, args.checkpoint, args.int8))
        print("wrote " + ", ".join(files))
        return 0
    except runs.BadInput as e:
        return runs.report_bad_input("tools.export", e)


if __name__ == "__main__":
    sys.exit(main())
