/* quad_hold.c: controllers/pd.py's HoldPD with its pd_inner_loop, its PID law (HoldPD.pid,
   which quad_track.c's TrackPD flies too), and a residual policy's correction added as
   real_room/residual.py's ResidualEnv.command adds it; see quad_hold.h.

   Plain C99, nothing but <math.h>. The gains, the residual's scale, the decision time and
   where the hold's inputs sit in the observation come from quad_params.h; the residual's part
   is built where quad_params.h defines QUAD_RESIDUAL_SCALE. */
#include <math.h>

#include "quad_hold.h"

#define RAYS_AT 15   /* the rays +x, -x, +y, -y, up, down, m, body frame: after R, acc and gyro */

void quad_hold_reset(struct quad_hold *h)
{
    for (int k = 0; k < 3; k++)
        h->sum[k] = 0.0f;                   /* nothing summed yet */
    h->climb = 0.0f;
    h->climb_seen = 0;                      /* and no climb seen */
}

/* x limited to [lo, hi], as np.clip */
static inline float clampf(float x, float lo, float hi)
{
    return fminf(fmaxf(x, lo), hi);
}

/* HoldPD.push: m/s^2 away from something r m away */
static inline float push(float r)
{
    return QUAD_HOLD_WALL_GAIN * fmaxf(0.0f, QUAD_HOLD_WALL_REACH - r);
}

/* pd.pd_inner_loop: the attitude PD to (roll_ref, pitch_ref) rad and yaw-rate damping from R
   and the gyro, mixed about the collective T into rotor commands cmd (4,); rotors 1..4 sit at
   +x+y, -x+y, -x-y, +x-y (quad.xml) */
static void inner_loop(const float obs[QUAD_POLICY_OBS_DIM], float roll_ref, float pitch_ref, float T,
                       float cmd[4])
{
    const float *R = obs, *omega = obs + 12;          /* R row-major, the gyro */
    float roll = atan2f(R[7], R[8]);                   /* env.euler_zyx: atan2(R21, R22) */
    float pitch = asinf(clampf(-R[6], -1.0f, 1.0f));   /* -asin(R20) */
    float tau_r = QUAD_PD_ATT_P * (roll_ref - roll) - QUAD_PD_ATT_D * omega[0];
    float tau_p = QUAD_PD_ATT_P * (pitch_ref - pitch) - QUAD_PD_ATT_D * omega[1];
    float tau_y = -QUAD_PD_YAW_D * omega[2];

    /* the mixer: roll torque ~ sum y_i f_i, pitch torque ~ -sum x_i f_i, yaw: rotors 1, 3 + */
    cmd[0] = T + tau_r - tau_p + tau_y;
    cmd[1] = T + tau_r + tau_p - tau_y;
    cmd[2] = T - tau_r + tau_p + tau_y;
    cmd[3] = T - tau_r - tau_p - tau_y;
}

void quad_hold_pid(struct quad_hold *h, const float obs[QUAD_POLICY_OBS_DIM], const float v[2],
                   float vz, const float error[3], int walls, float cmd[4])
{
    const float *r = obs + RAYS_AT;

    for (int k = 0; k < 3; k++)
        h->sum[k] = h->sum[k] + QUAD_DT * error[k];
    float ax = -QUAD_HOLD_P * error[0] - QUAD_HOLD_D * v[0] - QUAD_HOLD_I * h->sum[0];  /* m/s^2 */
    float ay = -QUAD_HOLD_P * error[1] - QUAD_HOLD_D * v[1] - QUAD_HOLD_I * h->sum[1];
    float az = -QUAD_HOLD_Z_P * error[2] - QUAD_HOLD_Z_D * vz - QUAD_HOLD_Z_I * h->sum[2];

    if (walls) {
        ax = ax + push(r[1]) - push(r[0]);     /* off what the -x and +x rays see near */
        ay = ay + push(r[3]) - push(r[2]);
        az = az + push(r[5]) - push(r[4]);     /* off the floor and the ceiling */
    }
    /* the tilt that gives the acceleration, capped: +pitch tilts thrust to +x, +roll to -y */
    float pitch_ref = clampf(ax / QUAD_GRAVITY, -QUAD_HOLD_MAX_TILT, QUAD_HOLD_MAX_TILT);
    float roll_ref = clampf(-ay / QUAD_GRAVITY, -QUAD_HOLD_MAX_TILT, QUAD_HOLD_MAX_TILT);
    /* the collective that gives the vertical acceleration, more when tilted */
    float T = QUAD_HOVER_COMMAND * (1.0f + az / QUAD_GRAVITY) / fmaxf(obs[8], QUAD_UPRIGHT_FLOOR);

    inner_loop(obs, roll_ref, pitch_ref, T, cmd);
}

#ifdef QUAD_RESIDUAL_SCALE
/* HoldPD.__call__: a PID on the flow deck's way and climb since the start, its velocity the
   damping and the climb's change the height's, pushed off whatever the rays see near; the tilt
   it asks for capped at HOLD_MAX_TILT -> rotor commands cmd (4,) */
static void hold_pd(struct quad_hold *h, const float obs[QUAD_POLICY_OBS_DIM], float cmd[4])
{
    float v[2] = {obs[QUAD_FLOW_VELOCITY_AT], obs[QUAD_FLOW_VELOCITY_AT + 1]};     /* m/s */
    float e[3] = {obs[QUAD_FLOW_POSITION_AT], obs[QUAD_FLOW_POSITION_AT + 1],      /* way (2), m */
                  obs[QUAD_FLOW_CLIMB_AT]};                                        /* climb, m */

    if (obs[QUAD_FLOW_VALID_AT] == 0.0f) {   /* the deck sees nothing: velocity and way are stale */
        v[0] = v[1] = 0.0f;
        e[0] = e[1] = 0.0f;
    }
    float vz = h->climb_seen ? (e[2] - h->climb) / QUAD_DT : 0.0f;
    h->climb = e[2];
    h->climb_seen = 1;
    quad_hold_pid(h, obs, v, vz, e, 1, cmd);
}

void quad_hold_command(struct quad_hold *h, const float obs[QUAD_POLICY_OBS_DIM],
                       const float action[QUAD_POLICY_ACT_DIM], float rotor[QUAD_POLICY_ACT_DIM])
{
    float cmd[4];

    hold_pd(h, obs, cmd);
    for (int k = 0; k < QUAD_POLICY_ACT_DIM; k++) {
        /* ResidualEnv.command: u = clip(u_pd + scale a, -1, 1), both around hover */
        float u_pd = (cmd[k] - QUAD_HOVER_COMMAND) / QUAD_AUTHORITY;
        float u = clampf(u_pd + QUAD_RESIDUAL_SCALE * action[k], -1.0f, 1.0f);

        rotor[k] = QUAD_HOVER_COMMAND + QUAD_AUTHORITY * u;   /* env.QuadEnv.rotor_commands, "hover" */
    }
}
#endif
