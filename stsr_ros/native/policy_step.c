/* One step of an exported type policy (stsr_train.method.networks.TypePolicy) for one agent, in one call.
 *
 * The function of stsr_ros/numpy_policy.py, computed in float32 with the weights in torch's (out, in) row-major
 * layout, so every product is a dot product along a contiguous row:
 *   x      = clip((obs - shift) / divisor, -clip, clip)            (only when normalize)
 *   e      = relu(W_obs x + b_obs + W_act[:, last_action])           (the one-hot product is one column)
 *   latent = relu(W_shared e + b_shared)
 *   r, z   = sigmoid(W_i{r,z} latent + b_i{r,z} + W_h{r,z} h + b_h{r,z})
 *   n      = tanh(W_in latent + b_in + r * (W_hn h + b_hn));  h' = (1 - z) n + z h
 *   q      = W_head h' + b_head, -inf where the mask forbids; action = first index of the largest q
 * Returns the action (>= 0), or STSR_BAD_OBSERVATION (a non-finite observation value: nothing is written),
 * STSR_EMPTY_MASK (nothing is written), STSR_BAD_OUTPUT (a non-finite Q of an allowed action or hidden value: q and
 * h_out are written, the caller resets its state). No allocation, no global state: one call per agent and step.
 */
#include <math.h>
#include <stdint.h>

#define STSR_BAD_OBSERVATION (-1)
#define STSR_EMPTY_MASK (-2)
#define STSR_BAD_OUTPUT (-3)

typedef struct {
    int32_t obs_size, n_actions, embed_size, latent_size, hidden_size, normalize;
    float clip;
    const float *shift, *divisor;                 /* (obs) */
    const float *w_obs, *b_obs, *w_act;           /* (embed, obs), (embed), (embed, actions) */
    const float *w_shared, *b_shared;             /* (latent, embed), (latent) */
    const float *w_ih, *w_hh, *b_ih, *b_hh;       /* (3H, latent), (3H, H), (3H), (3H): gates r, z, n */
    const float *w_head, *b_head;                 /* (actions, H), (actions) */
    float *x, *e, *latent, *gi, *gh;              /* scratch: (obs), (embed), (latent), (3H), (3H) */
} stsr_policy;

/* Four partial sums (then added pairwise): fixed order, so every call gives the same bits, and the compiler can
 * keep four multiply-adds in flight. */
static float dot(const float *restrict w, const float *restrict v, int n) {
    float s0 = 0.0f, s1 = 0.0f, s2 = 0.0f, s3 = 0.0f;
    int j = 0;
    for (; j + 4 <= n; j += 4) {
        s0 += w[j] * v[j];
        s1 += w[j + 1] * v[j + 1];
        s2 += w[j + 2] * v[j + 2];
        s3 += w[j + 3] * v[j + 3];
    }
    for (; j < n; ++j) s0 += w[j] * v[j];
    return (s0 + s1) + (s2 + s3);
}

int stsr_policy_step(const stsr_policy *p, const float *restrict obs, const uint8_t *restrict mask,
                     int32_t last_action, const float *restrict h, float *restrict h_out, float *restrict q) {
    const int n_obs = p->obs_size, n_act = p->n_actions, n_e = p->embed_size, n_l = p->latent_size;
    const int n_h = p->hidden_size;
    int any = 0;
    for (int a = 0; a < n_act; ++a) any |= mask[a] != 0;
    if (!any) return STSR_EMPTY_MASK;
    for (int j = 0; j < n_obs; ++j) {
        float v = obs[j];
        if (!isfinite(v)) return STSR_BAD_OBSERVATION;
        if (p->normalize) {
            v = (v - p->shift[j]) / p->divisor[j];
            v = v < -p->clip ? -p->clip : (v > p->clip ? p->clip : v);
        }
        p->x[j] = v;
    }
    for (int i = 0; i < n_e; ++i) {
        float v = dot(p->w_obs + (long)i * n_obs, p->x, n_obs) + p->b_obs[i];
        if (last_action >= 0 && last_action < n_act) v += p->w_act[(long)i * n_act + last_action];
        p->e[i] = v > 0.0f ? v : 0.0f;
    }
    for (int i = 0; i < n_l; ++i) {
        float v = dot(p->w_shared + (long)i * n_e, p->e, n_e) + p->b_shared[i];
        p->latent[i] = v > 0.0f ? v : 0.0f;
    }
    for (int i = 0; i < 3 * n_h; ++i) {
        p->gi[i] = dot(p->w_ih + (long)i * n_l, p->latent, n_l) + p->b_ih[i];
        p->gh[i] = dot(p->w_hh + (long)i * n_h, h, n_h) + p->b_hh[i];
    }
    int finite = 1;
    for (int i = 0; i < n_h; ++i) {
        float r = 1.0f / (1.0f + expf(-(p->gi[i] + p->gh[i])));
        float z = 1.0f / (1.0f + expf(-(p->gi[n_h + i] + p->gh[n_h + i])));
        float n = tanhf(p->gi[2 * n_h + i] + r * p->gh[2 * n_h + i]);
        float v = (1.0f - z) * n + z * h[i];
        finite &= isfinite(v) != 0;
        h_out[i] = v;
    }
    int best = -1;
    for (int a = 0; a < n_act; ++a) {
        float v = dot(p->w_head + (long)a * n_h, h_out, n_h) + p->b_head[a];
        if (!mask[a]) {
            q[a] = -INFINITY;
            continue;
        }
        q[a] = v;
        if (!isfinite(v)) finite = 0;
        else if (best < 0 || v > q[best]) best = a;
    }
    return finite ? best : STSR_BAD_OUTPUT;
}
