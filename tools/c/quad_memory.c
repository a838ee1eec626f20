/* quad_memory.c: the memory blocks of quad_policy's observation, each built as env.py or
   real_room/sensors.py builds it; see quad_memory.h.

   Plain C99, nothing but <math.h>. quad_params.h defines QUAD_<BLOCK>_AT, the block's first
   index in the observation, for each block the policy reads, and only those are built here;
   the decision time, the filters' keep factors and the hover command come from it too. */
#include <math.h>

#include "quad_memory.h"

void quad_memory_reset(struct quad_memory *m)
{
    for (int k = 0; k < QUAD_MEMORY_RANGES; k++) {
        m->ranges_prev[k] = 0.0f;
        m->rate[k] = 0.0f;                  /* range_rate starts at rest */
    }
    m->flow_v[0] = m->flow_v[1] = 0.0f;     /* and flow_velocity too */
    m->pos[0] = m->pos[1] = 0.0f;           /* flow_position: at the start */
    m->z0 = m->climb = 0.0f;                /* flow_climb: no height seen yet */
    m->started = m->z0_seen = 0;
    for (int k = 0; k < 3; k++)
        m->bias[k] = 0.0f;                  /* the gyro's bias: none known */
    for (int i = 0; i < 9; i++)
        m->R_prev[i] = 0.0f;
    m->R_prev_seen = 0;                     /* and no turn seen yet */
    for (int t = 0; t < QUAD_MEMORY_TAKES; t++)
        for (int k = 0; k < QUAD_MEMORY_HIT_RAYS; k++) {
            m->hits[t][k][0] = m->hits[t][k][1] = 0.0f;
            m->remembered[t][k] = 0;        /* hits: nothing remembered yet */
        }
    m->decisions = 0;
}

#ifdef QUAD_PREV_ACTION_AT
/* prev_action (env.py: QuadEnv.step's u): the command sent at the last decision as u around
   hover, (rotor - HOVER_COMMAND) / AUTHORITY, the rotor command clipped as
   env.QuadEnv.rotor_commands clips it; 0 before the first */
static void prev_action_block(const float prev_action[4], float u[4])
{
    for (int k = 0; k < 4; k++) {                 /* one per rotor */
        float rotor;

        if (!prev_action) {
            u[k] = 0.0f;
            continue;
        }
#if QUAD_PREV_ACTION_IS_U   /* action="hover": the policy's action is u in [-1, 1] */
        rotor = QUAD_HOVER_COMMAND + QUAD_AUTHORITY * fminf(fmaxf(prev_action[k], -1.0f), 1.0f);
#else                       /* rotor commands: the policy's own, quad_hold's or quad_track's */
        rotor = prev_action[k];
#endif
        rotor = fminf(fmaxf(rotor, 0.0f), 1.0f);                     /* a command in [0, 1] */
        u[k] = (rotor - QUAD_HOVER_COMMAND) / QUAD_AUTHORITY;
    }
}
#endif

#ifdef QUAD_RANGE_RATE_AT
/* range_rate (Sensors.block): each range's rate, m/s, low-passed so that its noise averages out */
static void range_rate_block(struct quad_memory *m, const float delta[QUAD_MEMORY_RANGES],
                             float rate[QUAD_MEMORY_RANGES])
{
    for (int k = 0; k < QUAD_MEMORY_RANGES; k++) {
        m->rate[k] = QUAD_RATE_KEEP * m->rate[k] + (1.0f - QUAD_RATE_KEEP) * delta[k] / QUAD_DT;
        rate[k] = m->rate[k];
    }
}
#endif

#ifdef QUAD_FLOW_VELOCITY_AT
/* D[i][j] of D = R0^T R1 (R0, R1 row-major): sum over k of R0[k][i] R1[k][j] */
static inline float turned(const float R0[9], const float R1[9], int i, int j)
{
    return R0[i] * R1[j] + R0[3 + i] * R1[3 + j] + R0[6 + i] * R1[6 + j];
}

/* sensors.body_rate: the body rates w (3,) rad/s that turn R0 into R1 in DT, the skew part of
   D = R0^T R1, which is I + [w]x DT for a small turn */
static void body_rate(const float R0[9], const float R1[9], float w[3])
{
    w[0] = (turned(R0, R1, 2, 1) - turned(R0, R1, 1, 2)) / (2.0f * QUAD_DT);
    w[1] = (turned(R0, R1, 0, 2) - turned(R0, R1, 2, 0)) / (2.0f * QUAD_DT);
    w[2] = (turned(R0, R1, 1, 0) - turned(R0, R1, 0, 1)) / (2.0f * QUAD_DT);
}

/* Sensors.track_bias: the gyro less the rate R turned at since the last decision, low-passed.
   R stands for an exact attitude estimate, so what is left is the gyro's bias and its noise,
   and the noise averages out. */
static void track_bias(struct quad_memory *m, const float R[9], const float gyro[3])
{
    if (m->R_prev_seen) {
        float w[3];

        body_rate(m->R_prev, R, w);
        for (int k = 0; k < 3; k++)
            m->bias[k] = QUAD_BIAS_KEEP * m->bias[k] + (1.0f - QUAD_BIAS_KEEP) * (gyro[k] - w[k]);
    }
    for (int i = 0; i < 9; i++)
        m->R_prev[i] = R[i];
    m->R_prev_seen = 1;
}

/* flow_velocity (Sensors.block): the body's velocity over the floor, m/s, the flow reading
   solved for v with the gyro less its bias (sensors.flow_velocity: (omega_y - flow_x) h,
   (-omega_x - flow_y) h), low-passed as range_rate; held while the deck is blind */
static void flow_velocity_block(struct quad_memory *m, const float R[9], const float gyro[3],
                                const float flow[4], float v_out[2])
{
    track_bias(m, R, gyro);
    if (flow[3] != 0.0f) {
        float wx = gyro[0] - m->bias[0], wy = gyro[1] - m->bias[1];
        float v[2] = {(wy - flow[0]) * flow[2], (-wx - flow[1]) * flow[2]};

        for (int k = 0; k < 2; k++)
            m->flow_v[k] = QUAD_RATE_KEEP * m->flow_v[k] + (1.0f - QUAD_RATE_KEEP) * v[k];
    }
    v_out[0] = m->flow_v[0];
    v_out[1] = m->flow_v[1];
}
#endif

#ifdef QUAD_FLOW_POSITION_AT
/* flow_position (Sensors.block): the way since the start, m: flow_velocity turned into the
   world by R and integrated, leaking (sensors.dead_reckon; blind: only the leak), then seen
   from the drone's heading (sensors.heading_frame) */
static void flow_position_block(struct quad_memory *m, const float R[9], const float flow[4],
                                float way[2])
{
    float yaw = atan2f(R[3], R[0]);

    for (int j = 0; j < 2; j++)
        m->pos[j] = QUAD_POS_KEEP * m->pos[j] + (flow[3] != 0.0f ? QUAD_DT * (R[3 * j] * m->flow_v[0]
                    + R[3 * j + 1] * m->flow_v[1]) : 0.0f);
    way[0] = cosf(yaw) * m->pos[0] + sinf(yaw) * m->pos[1];
    way[1] = -sinf(yaw) * m->pos[0] + cosf(yaw) * m->pos[1];
}
#endif

#ifdef QUAD_FLOW_CLIMB_AT
/* flow_climb (Sensors.block): the deck's height along its axis made vertical (x R22), less its
   first valid one, m; held while blind */
static void flow_climb_block(struct quad_memory *m, const float R[9], const float flow[4],
                             float climb[1])
{
    if (flow[3] != 0.0f) {
        if (!m->z0_seen)
            m->z0 = flow[2] * R[8], m->z0_seen = 1;
        m->climb = flow[2] * R[8] - m->z0;
    }
    climb[0] = m->climb;
}
#endif

#ifdef QUAD_HITS_AT
#define PI 3.14159265358979f   /* the C99 <math.h> has no M_PI */
static const int HIT_RAYS[QUAD_HITS_RAYS] = {QUAD_HITS_RAY_INDEX};     /* among the rays, obs order */
static const float HIT_SITES[3 * QUAD_HITS_RAYS] = {QUAD_HITS_SITES};  /* m, body frame */
static const float HIT_POINTING[3 * QUAD_HITS_RAYS] = {QUAD_HITS_POINTING};

/* hits (Sensors.remember): every take moved by flow_velocity's dead reckoning, the drone having
   moved; a take of the horizontal rays' hits (site + d u, turned into the world by R) every
   QUAD_MEMORY_EVERY decisions over the oldest; then the nearest remembered hit in each of
   QUAD_HITS_SECTORS sectors around the heading, RANGE_CUTOFF where none is */
static void hits_block(struct quad_memory *m, const float R[9], const float ranges[QUAD_MEMORY_RANGES],
                       float nearest[QUAD_HITS_SECTORS])
{
    float moved[2] = {R[0] * m->flow_v[0] + R[1] * m->flow_v[1], R[3] * m->flow_v[0] + R[4] * m->flow_v[1]};
    float yaw = atan2f(R[3], R[0]), c = cosf(yaw), s = sinf(yaw);

    for (int t = 0; t < QUAD_MEMORY_TAKES; t++)
        for (int k = 0; k < QUAD_MEMORY_HIT_RAYS; k++)
            for (int j = 0; j < 2; j++)
                m->hits[t][k][j] -= QUAD_DT * moved[j];
    if (m->decisions % QUAD_MEMORY_EVERY == 0) {
        int take = (m->decisions / QUAD_MEMORY_EVERY) % QUAD_MEMORY_TAKES;

        for (int k = 0; k < QUAD_MEMORY_HIT_RAYS; k++) {
            float d = ranges[HIT_RAYS[k]], body[3];

            for (int j = 0; j < 3; j++)
                body[j] = HIT_SITES[3 * k + j] + d * HIT_POINTING[3 * k + j];
            for (int j = 0; j < 2; j++)
                m->hits[take][k][j] = R[3 * j] * body[0] + R[3 * j + 1] * body[1] + R[3 * j + 2] * body[2];
            m->remembered[take][k] = d < QUAD_HITS_SEEN;
        }
    }
    m->decisions++;
    for (int i = 0; i < QUAD_HITS_SECTORS; i++)
        nearest[i] = QUAD_RANGE_CUTOFF;
    for (int t = 0; t < QUAD_MEMORY_TAKES; t++)
        for (int k = 0; k < QUAD_MEMORY_HIT_RAYS; k++) {
            const float *p = m->hits[t][k];
            float forward = c * p[0] + s * p[1], left = -s * p[0] + c * p[1];      /* heading frame */
            int i = (int)floorf(atan2f(left, forward) * (QUAD_HITS_SECTORS / (2.0f * PI)) + 0.5f);

            i = (i % QUAD_HITS_SECTORS + QUAD_HITS_SECTORS) % QUAD_HITS_SECTORS;   /* sector 0 straight ahead */

            if (m->remembered[t][k])
                nearest[i] = fminf(nearest[i], hypotf(forward, left));
        }
}
#endif

void quad_memory_observe(struct quad_memory *m, const float base[QUAD_MEMORY_BASE_DIM],
                         const float prev_action[4], const float command[3],
                         float obs[QUAD_POLICY_OBS_DIM])
{
    const float *ranges = base + 15;        /* after R (9), acceleration (3), angular velocity (3) */
#if defined(QUAD_RANGE_DELTA_AT) || defined(QUAD_RANGE_RATE_AT)
    float delta[QUAD_MEMORY_RANGES];        /* m, each range's change since the last decision */

    for (int k = 0; k < QUAD_MEMORY_RANGES; k++)   /* 0 at the first decision, as env.py */
        delta[k] = m->started ? ranges[k] - m->ranges_prev[k] : 0.0f;
#endif
    for (int i = 0; i < QUAD_MEMORY_PAPER_DIM; i++)
        obs[i] = base[i];

    /* Each block into its place; flow_velocity before flow_position, which reads it
       (sensors.NEEDS keeps that order in the observation too) */
#ifdef QUAD_PREV_ACTION_AT
    prev_action_block(prev_action, obs + QUAD_PREV_ACTION_AT);
#else
    (void)prev_action;                      /* not an input of this policy */
#endif
#ifdef QUAD_COMMAND_AT
    for (int k = 0; k < 3; k++)             /* command (Sensors.block): the pilot's, as it stands */
        obs[QUAD_COMMAND_AT + k] = command ? command[k] : 0.0f;
#else
    (void)command;                          /* nor this */
#endif
#ifdef QUAD_RANGE_DELTA_AT
    for (int k = 0; k < QUAD_MEMORY_RANGES; k++)   /* range_delta (env.py) */
        obs[QUAD_RANGE_DELTA_AT + k] = delta[k];
#endif
#ifdef QUAD_RANGE_RATE_AT
    range_rate_block(m, delta, obs + QUAD_RANGE_RATE_AT);
#endif
#ifdef QUAD_FLOW_AT
    for (int k = 0; k < QUAD_MEMORY_FLOW; k++)     /* flow: the deck's reading, a sensor */
        obs[QUAD_FLOW_AT + k] = base[QUAD_MEMORY_PAPER_DIM + k];
#endif
#ifdef QUAD_FLOW_VELOCITY_AT
    flow_velocity_block(m, base, base + 12, base + QUAD_MEMORY_PAPER_DIM, obs + QUAD_FLOW_VELOCITY_AT);
#endif
#ifdef QUAD_FLOW_POSITION_AT
    flow_position_block(m, base, base + QUAD_MEMORY_PAPER_DIM, obs + QUAD_FLOW_POSITION_AT);
#endif
#ifdef QUAD_FLOW_CLIMB_AT
    flow_climb_block(m, base, base + QUAD_MEMORY_PAPER_DIM, obs + QUAD_FLOW_CLIMB_AT);
#endif
#ifdef QUAD_HITS_AT
    hits_block(m, base, ranges, obs + QUAD_HITS_AT);   /* after flow_velocity, which it reads */
#endif

    for (int k = 0; k < QUAD_MEMORY_RANGES; k++)   /* the next decision's delta starts here */
        m->ranges_prev[k] = ranges[k];
    m->started = 1;
}
