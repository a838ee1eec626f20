/* quad_memory.h: the memory inputs of quad_policy's observation, built from the sensors, the
   last rotor commands sent and the pilot's command as env.py (QuadEnv._observation:
   prev_action, range_delta) and real_room/sensors.py (Sensors.block: command, range_rate,
   flow, flow_velocity, flow_position, flow_climb, hits) build them. Which blocks the policy reads,
   and where each sits in its observation, quad_params.h says (QUAD_<BLOCK>_AT).

   At the start of a flight quad_memory_reset(&m); then each decision
       quad_memory_observe(&m, base, prev_action, command, obs);  quad_policy(obs, action);
   then the controller that turns the action into rotor commands: none (action is what goes to
   the rotors), a residual policy's quad_hold_command (quad_hold.h), a commanded policy's
   quad_track_command (quad_track.h). Send them, and keep what was sent as the next
   prev_action. */
#ifndef QUAD_MEMORY_H
#define QUAD_MEMORY_H

#include "quad_policy.h"

#define QUAD_MEMORY_RANGES QUAD_RANGES                   /* the rangefinders, m */
#define QUAD_MEMORY_PAPER_DIM (15 + QUAD_MEMORY_RANGES)  /* the paper's s: R (9), acceleration (3),
                                                            angular velocity (3), ranges */
#define QUAD_MEMORY_FLOW QUAD_FLOW   /* the flow deck's flow x, y (rad/s), height (m), valid; or 0 */
#define QUAD_MEMORY_BASE_DIM (QUAD_MEMORY_PAPER_DIM + QUAD_MEMORY_FLOW)  /* what the sensors give */
#ifdef QUAD_HITS_AT
#define QUAD_MEMORY_TAKES QUAD_HITS_TAKES            /* hits: the takes of the rays' hits it keeps */
#define QUAD_MEMORY_HIT_RAYS QUAD_HITS_RAYS          /* and the horizontal rays of a take */
#else
#define QUAD_MEMORY_TAKES 1                          /* (no memory of hits: one slot, unused) */
#define QUAD_MEMORY_HIT_RAYS 1
#endif

struct quad_memory {
    float ranges_prev[QUAD_MEMORY_RANGES];  /* the ranges reported at the last decision, m */
    float rate[QUAD_MEMORY_RANGES];         /* range_rate: each range's low-passed rate, m/s */
    float flow_v[2];                        /* flow_velocity: the low-passed velocity, m/s */
    float pos[2];                           /* flow_position: the way since the start, world frame, m */
    float z0, climb;                        /* flow_climb: the first valid height, the climb since, m */
    int started, z0_seen;                   /* 0 until the first decision, the first valid height */
    float bias[3];                          /* flow_velocity: the gyro's bias (track_bias), rad/s */
    float R_prev[9];                        /* and R at the last decision, row-major */
    int R_prev_seen;                        /* 0 until R is seen once: no turn to measure yet */
    float hits[QUAD_MEMORY_TAKES][QUAD_MEMORY_HIT_RAYS][2];   /* hits: each take's, world frame, from the
                                                                 drone, m */
    int remembered[QUAD_MEMORY_TAKES][QUAD_MEMORY_HIT_RAYS];  /* and whether that ray saw something */
    int decisions;                          /* decisions so far: a take every QUAD_MEMORY_EVERY */
};

void quad_memory_reset(struct quad_memory *m);

/* base: the first QUAD_MEMORY_PAPER_DIM entries of env.QuadEnv.step's observation as the
   sensors read them, then, with a flow block, the flow deck's own reading (4);
   prev_action: the 4 commands sent at the last decision, quad_policy's action (for a residual
   or a commanded policy the rotor commands of quad_hold_command or quad_track_command), a
   null pointer at the first (hover);
   command: the pilot's velocity command now, (forward, left, up) m/s in the heading frame,
   within what real_room/commanded.py's check_command allows (not checked here); a null
   pointer for the stick let go (0, 0, 0); read only by a policy with a command block;
   obs: the whole observation, for quad_policy. */
void quad_memory_observe(struct quad_memory *m, const float base[QUAD_MEMORY_BASE_DIM],
                         const float prev_action[4], const float command[3],
                         float obs[QUAD_POLICY_OBS_DIM]);

#endif
