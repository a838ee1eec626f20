/* quad_policy.h: a trained quadrotor policy in plain C99, the call a flight controller makes
   once per decision.

   quad_policy(obs, action) is ddpg_numpy.py's DDPG.act(obs) without noise: obs exactly as
   env.QuadEnv.step returns it (the scaling is done inside), action exactly as the policy's
   environment takes it (env.QuadEnv.step; real_room/residual.py's ResidualEnv.step for a
   residual policy, whose action quad_hold.h turns into rotor commands; real_room/commanded.py's
   CommandedEnv.step for a commanded one, whose action quad_track.h turns into rotor commands).

   The sizes, like every number of one policy, come from quad_params.h, which
   `python -m tools.export CHECKPOINT --out DIR` writes beside this file; its first comment
   names the checkpoint. This file and the other sources are copied from tools/c/ unchanged. */
#ifndef QUAD_POLICY_H
#define QUAD_POLICY_H

#include "quad_params.h"   /* QUAD_POLICY_OBS_DIM inputs, QUAD_POLICY_ACT_DIM outputs */

void quad_policy(const float obs[QUAD_POLICY_OBS_DIM], float action[QUAD_POLICY_ACT_DIM]);

#endif
