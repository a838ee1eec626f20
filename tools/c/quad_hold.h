/* quad_hold.h: the hand-written hold of controllers/pd.py (HoldPD), the PID law that
   quad_track.h's TrackPD flies too, and the rotor commands of a residual policy's correction
   on the hold as real_room/residual.py's ResidualEnv.command and env.py's action="hover" send
   them.

   A residual policy: at the start of a flight quad_hold_reset(&h); then each decision, after
   quad_memory_observe and quad_policy (quad_memory.h),
       quad_hold_command(&h, obs, action, rotor);
   send rotor to the rotors and keep it as the next prev_action. */
#ifndef QUAD_HOLD_H
#define QUAD_HOLD_H

#include "quad_policy.h"

struct quad_hold {
    float sum[3];    /* the way (2) and the climb (1) summed over time, m s: the PID's integral */
    float climb;     /* the climb at the last decision, m: the height's rate is the change */
    int climb_seen;  /* 0 until the first decision: no rate yet */
};

void quad_hold_reset(struct quad_hold *h);

/* HoldPD.pid: the PID law on the velocity errors v (2), vz m/s and the way and climb errors
   error (3, m), pushed off what the rays see near if walls, through the inner loop to rotor
   commands cmd (4,); it adds error to the sums, once per call */
void quad_hold_pid(struct quad_hold *h, const float obs[QUAD_POLICY_OBS_DIM], const float v[2],
                   float vz, const float error[3], int walls, float cmd[4]);

#ifdef QUAD_RESIDUAL_SCALE   /* a residual policy's (quad_params.h) */
/* obs: what quad_policy was given; action: what it gave, a correction in [-1, 1] per rotor;
   rotor: the commands in [0, 1] to send. Call it once per decision: the PD's rates and sums
   count the calls as decisions. */
void quad_hold_command(struct quad_hold *h, const float obs[QUAD_POLICY_OBS_DIM],
                       const float action[QUAD_POLICY_ACT_DIM], float rotor[QUAD_POLICY_ACT_DIM]);
#endif

#endif
