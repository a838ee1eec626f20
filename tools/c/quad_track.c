/* quad_track.c: commanded flight's controller, as real_room/commanded.py's CommandedEnv.step
   computes it: the setpoint from the command in the observation and the policy's action
   (through controllers/prevention.py's filter when the policy corrects it), flown by
   controllers/pd.py's TrackPD on HoldPD's PID law (quad_hold.c); see quad_track.h.

   Plain C99, nothing but <math.h>. The gains, the filters' keep factors, the setpoint's reach,
   the residual, the filter's numbers and rays and where each input sits in the observation
   come from quad_params.h. */
#include <math.h>

#include "quad_track.h"

#define RAYS_AT 15   /* the rays, m, body frame, in layout order: after R, acc and gyro */

static const float REACH[3] = {QUAD_SETPOINT_REACH};        /* m/s, (forward, left, up) */
static const float RAYS[3 * QUAD_RANGES] = {QUAD_RAY_DIRECTIONS};   /* ray k at RAYS + 3 k */
#ifdef QUAD_HITS_AT
static const float SECTORS[3 * QUAD_HITS_SECTORS] = {QUAD_SECTOR_POINTING};   /* hits' sector k, heading frame */
#endif

void quad_track_reset(struct quad_track *t)
{
    quad_hold_reset(&t->hold);
    for (int k = 0; k < 3; k++)
        t->ref[k] = t->gyro[k] = 0.0f;      /* the start is the way and the climb held */
    t->late[0] = t->late[1] = 0.0f;
    t->v[0] = t->v[1] = t->way[0] = t->way[1] = 0.0f;
    t->gyro_seen = t->fused = t->braking = 0;
}

/* x limited to [lo, hi], as np.clip */
static inline float clampf(float x, float lo, float hi)
{
    return fminf(fmaxf(x, lo), hi);
}

/* pd.turn: xy (2,) turned by yaw rad into out (2,), from the heading frame into the world's,
   or back with -yaw */
static void turn(const float xy[2], float yaw, float out[2])
{
    float c = cosf(yaw), s = sinf(yaw);

    out[0] = c * xy[0] - s * xy[1];
    out[1] = s * xy[0] + c * xy[1];
}

/* prevention.stopping_speed: m/s, the fastest approach to something d m away that still stops
   PREVENT_MARGIN short of it, braking at PREVENT_ACCEL after PREVENT_DELAY */
static float stopping_speed(float d)
{
    float a = QUAD_PREVENT_ACCEL, tau = QUAD_PREVENT_DELAY;

    return sqrtf((a * tau) * (a * tau) + 2.0f * a * fmaxf(d - QUAD_PREVENT_MARGIN, 0.0f)) - a * tau;
}

/* v (3,) in place: the speed toward what a reading d m away along u sees capped at stopping_speed,
   only the component along u cut; a reading at its cut-off sees nothing */
static void cap(float v[3], float d, const float u[3])
{
    float excess = v[0] * u[0] + v[1] * u[1] + v[2] * u[2] - stopping_speed(d);

    if (d < QUAD_SEEN && excess > 0.0f)
        for (int j = 0; j < 3; j++)
            v[j] -= excess * u[j];
}

/* prevention.prevent, v (3,) m/s (forward, left, up) in place: its climb capped below
   PREVENT_CEILING over the floor by the flow deck's height (no climb at all while it is blind),
   then cut by each ray, and each sector's nearest remembered hit (commanded.filtered), as rays
   too; two passes, since a cut along one ray can raise another's */
static void prevent(const float obs[QUAD_POLICY_OBS_DIM], float v[3])
{
    const float *ranges = obs + RAYS_AT, *flow = obs + QUAD_FLOW_AT;   /* flow x, y, height, valid */
    float height = flow[2] * obs[8];                                    /* made vertical by R22 */
    float below = QUAD_PREVENT_MARGIN + QUAD_PREVENT_CEILING - height;  /* m: stops at the ceiling */

    v[2] = fminf(v[2], flow[3] != 0.0f ? stopping_speed(below) : 0.0f);
    for (int pass = 0; pass < 2; pass++) {
        for (int k = 0; k < QUAD_RANGES; k++)
            cap(v, ranges[k], RAYS + 3 * k);
#ifdef QUAD_HITS_AT
        for (int k = 0; k < QUAD_HITS_SECTORS; k++)
            cap(v, obs[QUAD_HITS_AT + k], SECTORS + 3 * k);
#endif
    }
}

/* CommandedEnv.setpoint: the command the observation holds, moved by a clipped to [-1, 1]:
   command + SETPOINT_REACH a, or, for a policy that corrects the filter (COMMAND_RESIDUAL > 0),
   prevent(command) + COMMAND_RESIDUAL a while the stick is moved (let go: the hold's, with no
   correction) -> sp (3,) m/s */
static void setpoint(const float obs[QUAD_POLICY_OBS_DIM], const float action[QUAD_POLICY_ACT_DIM],
                     float sp[3])
{
    int filtered = QUAD_COMMAND_RESIDUAL > 0.0f, moving = 0;

    for (int k = 0; k < 3; k++) {
        sp[k] = obs[QUAD_COMMAND_AT + k];
        moving = moving || sp[k] != 0.0f;
    }
    if (filtered)
        prevent(obs, sp);
    for (int k = 0; k < 3; k++)
        if (!filtered || moving)
            sp[k] += (filtered ? QUAD_COMMAND_RESIDUAL : REACH[k]) * clampf(action[k], -1.0f, 1.0f);
}

/* TrackPD.flow_velocity: the observation's flow velocity less its low-passed rotation error,
   m/s -> v (2,). The deck reads one decision late and its velocity is solved with the gyro of
   now: the gyro's change since the last reading, times the height, is that error. */
static void flow_velocity(struct quad_track *t, const float obs[QUAD_POLICY_OBS_DIM], float v[2])
{
    const float *gyro = obs + 12;
    float h = obs[QUAD_FLOW_AT + 2];                  /* m, along the deck's axis */

    if (t->gyro_seen) {    /* sensors.flow_velocity of the gyro now against the reading's gyro */
        float change[2] = {(gyro[1] - t->gyro[1]) * h, (t->gyro[0] - gyro[0]) * h};

        for (int k = 0; k < 2; k++)
            t->late[k] = QUAD_RATE_KEEP * t->late[k] + (1.0f - QUAD_RATE_KEEP) * change[k];
    }
    for (int k = 0; k < 3; k++)
        t->gyro[k] = gyro[k];
    t->gyro_seen = 1;
    for (int k = 0; k < 2; k++)
        v[k] = obs[QUAD_FLOW_VELOCITY_AT + k] - t->late[k];
}

/* TrackPD.fused_velocity: (forward, left) m/s -> v (2,), the accelerometer's acceleration over
   the floor integrated, pulled toward flow_velocity's: by the mean of the readings so far, then
   over FUSE_TIME (FUSE_WEIGHT per decision) */
static void fused_velocity(struct quad_track *t, const float obs[QUAD_POLICY_OBS_DIM], float yaw,
                           float v[2])
{
    const float *R = obs, *acc = obs + 9;             /* R row-major, the specific force, body */
    float flow[2], world[2], a[2], w;

    flow_velocity(t, obs, flow);
    t->fused++;
    w = fmaxf(1.0f / (float)t->fused, QUAD_FUSE_WEIGHT);
    world[0] = R[0] * acc[0] + R[1] * acc[1] + R[2] * acc[2];   /* (R acc)_x, _y: the acceleration */
    world[1] = R[3] * acc[0] + R[4] * acc[1] + R[5] * acc[2];   /* across, gravity being vertical */
    turn(world, -yaw, a);
    for (int k = 0; k < 2; k++)
        t->v[k] = t->fused > 1 ? (1.0f - w) * (t->v[k] + QUAD_DT * a[k]) + w * flow[k] : flow[k];
    v[0] = t->v[0];
    v[1] = t->v[1];
}

/* TrackPD's blind velocity along one axis: the rate of ray k (toward +) if it sees, else of ray
   k + 1 (toward -), else the setpoint's own (fallback) */
static float ray_velocity(const float obs[QUAD_POLICY_OBS_DIM], int k, float fallback)
{
    const float *r = obs + RAYS_AT, *rates = obs + QUAD_RANGE_RATE_AT;

    return r[k] < QUAD_SEEN ? -rates[k] : r[k + 1] < QUAD_SEEN ? rates[k + 1] : fallback;
}

/* TrackPD.__call__: the setpoint flown -> rotor commands cmd (4,). Across, a velocity loop
   while the setpoint moves (or the deck is blind), the way held at a zero setpoint (its own way,
   the velocity integrated, no leak: the start's, or where it stopped, under STOPPED, after the
   stick was let go); the climb held moves with sp's up; blind with no floor
   within the down ray's reach, it sinks at SINK. */
static void track_pd(struct quad_track *t, const float obs[QUAD_POLICY_OBS_DIM], const float setpoint[3],
                     float cmd[4])
{
    float yaw = atan2f(obs[3], obs[0]);               /* the heading of R */
    float climb = obs[QUAD_FLOW_CLIMB_AT], sp[3] = {setpoint[0], setpoint[1], setpoint[2]};
    int sees = obs[QUAD_FLOW_VALID_AT] != 0.0f;
    float v[2], vz, moved[2], error[3] = {0.0f, 0.0f, 0.0f};   /* m/s; the way and climb errors, m */

    if (sees) {                                       /* the flow deck's velocity and climb rate */
        fused_velocity(t, obs, yaw, v);
        vz = t->hold.climb_seen ? (climb - t->hold.climb) / QUAD_DT : 0.0f;
    } else {                                          /* blind: the rays' rates, where they see */
        if (!(obs[RAYS_AT + 5] < QUAD_SEEN))          /* no floor within the down ray's reach */
            sp[2] = fminf(sp[2], -QUAD_SINK);
        v[0] = ray_velocity(obs, 0, sp[0]);           /* +x -x, +y -y, up down */
        v[1] = ray_velocity(obs, 2, sp[1]);
        vz = ray_velocity(obs, 4, sp[2]);
    }
    turn(v, yaw, moved);
    t->way[0] += QUAD_DT * moved[0];
    t->way[1] += QUAD_DT * moved[1];
    t->hold.climb = climb;
    t->hold.climb_seen = 1;
    t->ref[2] = sees ? t->ref[2] + QUAD_DT * sp[2] : climb;   /* blind: held where it is */
    error[2] = climb - t->ref[2];
    t->braking = sp[0] * sp[0] + sp[1] * sp[1] > QUAD_MOVING * QUAD_MOVING
                 || (t->braking && v[0] * v[0] + v[1] * v[1] > QUAD_STOPPED * QUAD_STOPPED);
    if (!sees || t->braking) {
        float dv[2];                                  /* flying the stick across: */

        t->ref[0] = t->way[0];                        /* the way held is where it is now */
        t->ref[1] = t->way[1];
        for (int k = 0; k < 2; k++)                   /* the PID's d term gives TRACK_GAIN */
            dv[k] = QUAD_TRACK_GAIN / QUAD_HOLD_D * (v[k] - sp[k]);
        quad_hold_pid(&t->hold, obs, dv, vz - sp[2], error, 0, cmd);
    } else {                                          /* the way held, in the heading frame */
        float gap[2] = {t->way[0] - t->ref[0], t->way[1] - t->ref[1]};

        turn(gap, -yaw, error);
        quad_hold_pid(&t->hold, obs, v, vz - sp[2], error, 0, cmd);
    }
}

void quad_track_command(struct quad_track *t, const float obs[QUAD_POLICY_OBS_DIM],
                        const float action[QUAD_POLICY_ACT_DIM], float rotor[4])
{
    float sp[3], cmd[4];

    setpoint(obs, action, sp);
    track_pd(t, obs, sp, cmd);
    for (int k = 0; k < 4; k++) {
        /* CommandedEnv.step: u = clip((rotor - HOVER_COMMAND) / AUTHORITY, -1, 1) */
        float u = clampf((cmd[k] - QUAD_HOVER_COMMAND) / QUAD_AUTHORITY, -1.0f, 1.0f);

        rotor[k] = QUAD_HOVER_COMMAND + QUAD_AUTHORITY * u;   /* env.QuadEnv.rotor_commands, "hover" */
    }
}
