/* quad_track.h: commanded flight (real_room/commanded.py): the pilot's velocity command, moved
   by a commanded policy's action, flown by controllers/pd.py's TrackPD, as rotor commands the
   way CommandedEnv.step and env.py's action="hover" send them.

   At the start of a flight quad_memory_reset(&m) and quad_track_reset(&t); then each decision
       quad_memory_observe(&m, base, rotor, command, obs);   (rotor: the last ones sent, or NULL)
       quad_policy(obs, action);
       quad_track_command(&t, obs, action, rotor);
   and send rotor to the rotors. command is the pilot's stick as it stands at this decision
   (quad_memory.h); the setpoint reads it from obs. */
#ifndef QUAD_TRACK_H
#define QUAD_TRACK_H

#include "quad_hold.h"

struct quad_track {
    struct quad_hold hold;   /* HoldPD's part: the PID's sums, the last climb */
    float ref[3];            /* the way held (2, world frame) and the climb held (1), m */
    float gyro[3];           /* the gyro at the deck's last valid reading, rad/s */
    float late[2];           /* the flow velocity's low-passed rotation error, m/s */
    float v[2];              /* the fused velocity (forward, left), m/s */
    float way[2];            /* the way from the start (world frame), m: the velocity integrated */
    int gyro_seen, fused;    /* 0 until the deck first sees: no gyro to compare; readings fused */
    int braking;             /* the stick moved, or was let go and the drone has not stopped yet */
};

void quad_track_reset(struct quad_track *t);

/* obs: what quad_policy was given; action: what it gave, a in [-1, 1]^3 (clipped here too);
   rotor: the commands in [0, 1] to send. Call it once per decision: TrackPD's rates, sums and
   filters count the calls as decisions. */
void quad_track_command(struct quad_track *t, const float obs[QUAD_POLICY_OBS_DIM],
                        const float action[QUAD_POLICY_ACT_DIM], float rotor[4]);

#endif
