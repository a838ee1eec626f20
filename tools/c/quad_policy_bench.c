/* quad_policy_bench.c: n calls of quad_policy in a loop, for `python -m tools.export --measure`
   only (the time per decision in results/export.json); a flight needs none of it. */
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
