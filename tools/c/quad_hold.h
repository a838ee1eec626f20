/* quad_hold.h: the hand-written hold that a residual policy's action corrects
   (controllers/pd.py: HoldPD), and the rotor commands of the two together as
   real_room/residual.py's ResidualEnv.command and env.py's action="hover" send them.

   At the start of a flight quad_hold_reset(&h); then each decision, after quad_memory_observe
   and quad_policy (quad_memory.h),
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

/* obs: what quad_policy was given; action: what it gave, a correction in [-1, 1] per rotor;
   rotor: the commands in [0, 1] to send. Call it once per decision: the PD's rates and sums
   count the calls as decisions. */
void quad_hold_command(struct quad_hold *h, const float obs[QUAD_POLICY_OBS_DIM],
                       const float action[QUAD_POLICY_ACT_DIM], float rotor[QUAD_POLICY_ACT_DIM]);

#endif
