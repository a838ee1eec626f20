/* quad_policy.c: the actor mu(s) of eq. (4) and Fig. 4, with the observation scaling before it
   and the action box after it, as ddpg_numpy.py's DDPG.act computes them without noise.

   Plain C99: no allocation, no state, nothing but <math.h>. Every number (the sizes, the
   weights, the scaling, the box) and every switch (float or int8 weights, the output kind) is
   a macro of quad_params.h, written for one checkpoint by tools/export.py. */
#include <math.h>

#include "quad_policy.h"

/* Observation divisors (DDPG's obs_scale): each input block to about [-1, 1] */
static const float OBS_SCALE[QUAD_POLICY_OBS_DIM] = {QUAD_OBS_SCALE};

/* The actor's layers, input first (MLP.sizes): layer l takes SIZES[l] inputs to SIZES[l + 1]
   units. W holds each layer's W (n_in, n_out) row-major, layer after layer, so that layer 1's
   W[i * n_out + j] is params["W1"][i, j]; B holds the layers' b the same way. */
static const int SIZES[QUAD_LAYERS + 1] = {QUAD_SIZES};
static const float B[] = {QUAD_B};
#if QUAD_INT8
/* 8-bit weights (tools/export.py: quantise): layer l's W is W_SCALE[l] q, q in [-127, 127] */
static const signed char W[] = {QUAD_W};
static const float W_SCALE[QUAD_LAYERS] = {QUAD_W_SCALE};
#else
static const float W[] = {QUAD_W};
#endif

/* The action box: a = A_OFF + A_GAIN y (DDPG.to_box), clipped to [ACT_LOW, ACT_HIGH] */
static const float A_OFF[QUAD_POLICY_ACT_DIM] = {QUAD_A_OFF};
static const float A_GAIN[QUAD_POLICY_ACT_DIM] = {QUAD_A_GAIN};
static const float ACT_LOW[QUAD_POLICY_ACT_DIM] = {QUAD_ACT_LOW};
static const float ACT_HIGH[QUAD_POLICY_ACT_DIM] = {QUAD_ACT_HIGH};

#if QUAD_INT8
/* z (n_out,) = h (n_in,) (scale q) + b, q (n_in, n_out) int8: the sum in float, scaled once */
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
}
#else
/* z (n_out,) = h (n_in,) W (n_in, n_out) + b, MLP.forward's h @ W + b: z starts at b and adds
   h[i] times row i of W */
static void dense(int n_in, int n_out, const float *h, const float *W, const float *b, float *z)
{
    for (int j = 0; j < n_out; j++)
        z[j] = b[j];
    for (int i = 0; i < n_in; i++)
        for (int j = 0; j < n_out; j++)
            z[j] += h[i] * W[i * n_out + j];
}
#endif

/* A hidden layer's n units, in place: tanh (Fig. 4) */
static void hidden_units(int n, float *h)
{
    for (int j = 0; j < n; j++)
        h[j] = tanhf(h[j]);
}

/* The output layer's n units, in place: the actor's output kind (ddpg_numpy.py: OUTPUTS) */
static void output_units(int n, float *y)
{
    for (int j = 0; j < n; j++) {
#if defined(QUAD_OUTPUT_CLIP)
        y[j] = fminf(fmaxf(y[j], 0.0f), 1.0f);   /* the paper's: linear, clipped to [0, 1] */
#elif defined(QUAD_OUTPUT_TANH)
        y[j] = tanhf(y[j]);
#elif defined(QUAD_OUTPUT_SIGMOID)
        y[j] = 1.0f / (1.0f + expf(-y[j]));
#else
#error "quad_params.h names no output kind: QUAD_OUTPUT_CLIP, QUAD_OUTPUT_TANH or QUAD_OUTPUT_SIGMOID"
#endif
    }
}

/* mu(s): the actor of eq. (4), trained to maximise Q(s, mu(s)); s (S,) scaled -> y (A,).
   Layer after layer h = tanh(h W + b) (h1 = tanh(s W1 + b1), then h2, ...), the last layer
   with the output kind instead of tanh. */
static void mu(const float s[QUAD_POLICY_OBS_DIM], float y[QUAD_POLICY_ACT_DIM])
{
    float h[QUAD_WIDEST], z[QUAD_WIDEST];   /* a layer's input (s at first) and its output */
    int w = 0, b = 0;                       /* where the layer's W and b start in W and B */

    for (int i = 0; i < QUAD_POLICY_OBS_DIM; i++)
        h[i] = s[i];
    for (int l = 0; l < QUAD_LAYERS; l++) {
        int n_in = SIZES[l], n_out = SIZES[l + 1];

#if QUAD_INT8
        dense(n_in, n_out, h, W + w, W_SCALE[l], B + b, z);   /* z = h (W_SCALE q) + b */
#else
        dense(n_in, n_out, h, W + w, B + b, z);               /* z = h W + b */
#endif
        w += n_in * n_out;                  /* the next layer's W and b follow */
        b += n_out;
        if (l < QUAD_LAYERS - 1)
            hidden_units(n_out, z);
        else
            output_units(n_out, z);
        for (int j = 0; j < n_out; j++)
            h[j] = z[j];                     /* the next layer's input */
    }
    for (int k = 0; k < QUAD_POLICY_ACT_DIM; k++)
        y[k] = h[k];
}

void quad_policy(const float obs[QUAD_POLICY_OBS_DIM], float action[QUAD_POLICY_ACT_DIM])
{
    float s[QUAD_POLICY_OBS_DIM], y[QUAD_POLICY_ACT_DIM];

    for (int i = 0; i < QUAD_POLICY_OBS_DIM; i++)
        s[i] = obs[i] / OBS_SCALE[i];                    /* the agent's fixed input scaling */
    mu(s, y);
    for (int k = 0; k < QUAD_POLICY_ACT_DIM; k++)         /* as DDPG.act: to the box, clipped */
        action[k] = fminf(fmaxf(A_OFF[k] + A_GAIN[k] * y[k], ACT_LOW[k]), ACT_HIGH[k]);
}
