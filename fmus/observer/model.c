/* Observer FMU model: the exact discrete update of nsomo_cosim.observers.
 *
 *   p~_k      = p_k - p^_k                        (p^_0 = p_0 on the first step, sigma_0 = 0, sgn(0) = 0)
 *   GM:    u_k = K p~_k                           r_k = u_k                 eq. (14)
 *   SOMO:  u_k = T |p~_k|^(1/2) sgn p~_k + sigma_k,  r_k = sigma_k (or u_k)   eq. (15)
 *          sigma_{k+1} = sigma_k + h Q sgn p~_k
 *   NSOMO: u_k = k/(mu + (1-mu) e^{-alpha|p~|}) (|p~|^(1-beta) + k2 |p~|^(1+beta)) sgn p~   eqs. (17)-(18)
 *   p^_{k+1} = p^_k + h (tau_k - beta_k + u_k)
 *
 * Detection: delta = clip(W, w_min, w_max) theta (eq. 44; the features clipped to their identified
 * range), envelope [delta - v_lower, delta + v_upper] (eq. 46),
 * collision[i] = r_i outside the envelope (eq. 49) or |r_i| > threshold_i without TVDT;
 * collided_link = the highest flagged joint (eq. 50), 0 for none.
 *
 * Step-size bound: the explicit update of GM is stable only for h K < 2 (its error obeys
 * e+ = (1 - h K) e); for NSOMO the same bound is applied to the NRL's gain at |p~| = 1 N·m·s,
 * h k (1 + k2) / mu < 2 (the gain is between k and k/mu, times |p~|^(-beta) + k2 |p~|^beta). A doStep
 * beyond it returns fmi2Discard with a message and leaves the state as it was (retry with a smaller
 * step). SOMO has no such bound (its square-root term has an unbounded slope at 0).
 * The operations are in the same order as the Python code, so the results agree to round-off.
 */
#include <math.h>

#include "config.h"
#include "glue.h"

#define ST_U(i) (m->st[(i)])
#define ST_SGN(i) (m->st[NJ + (i)])
#define ST_INITIALISED (m->st[2 * NJ])

static double sgn(double x) { return (x > 0) - (x < 0); }

void model_reset(ModelInstance *m) { (void)m; }

fmi2Status model_exit_init(ModelInstance *m) {
    for (int k = 0; k < NJ * N_THETA; ++k)
        if (m->r[VR_W_MIN + k] > m->r[VR_W_MAX + k]) {
            glue_log(m, fmi2Error, "logStatusError", "%s > %s", REAL_VARS[VR_W_MIN + k].name,
                     REAL_VARS[VR_W_MAX + k].name);
            return fmi2Error;
        }
    return fmi2OK;
}

static fmi2Status check_inputs(ModelInstance *m) {
    static const int groups[6] = {VR_TAU, VR_P, VR_BETA, VR_Q, VR_DQ, VR_DDQ};
    for (int g = 0; g < 6; ++g)
        for (int i = 0; i < NJ; ++i) {
            double x = m->r[groups[g] + i];
            if (!isfinite(x)) {
                glue_log(m, fmi2Error, "logStatusError", "input %s is NaN or infinite",
                         REAL_VARS[groups[g] + i].name);
                return fmi2Error;
            }
        }
    return fmi2OK;
}

fmi2Status model_update_outputs(ModelInstance *m) {
    fmi2Status s = check_inputs(m);
    if (s != fmi2OK) return s;
    const int obs = m->iv[IX_OBSERVER];
    const int full = m->bv[BX_SOMO_FULL];
    const int tvdt = m->bv[BX_TVDT_ENABLED];
    const double gamma = m->r[VR_GAMMA];
    int last = 0;
    for (int i = 0; i < NJ; ++i) {
        const double p = m->r[VR_P + i];
        const double phat = ST_INITIALISED ? m->r[VR_P_HAT + i] : p; /* p^_0 = p_0 */
        const double pt = p - phat;
        const double s_ = sgn(pt);
        double u, r;
        if (obs == OBS_GM) {
            u = m->r[VR_GM_K + i] * pt;
            r = u;
        } else if (obs == OBS_SOMO) {
            const double sigma = m->r[VR_SIGMA + i];
            u = m->r[VR_SOMO_T + i] * sqrt(fabs(pt)) * s_ + sigma;
            r = full ? u : sigma;
        } else {
            const double k = m->r[VR_NSOMO_K + i], mu = m->r[VR_NSOMO_MU + i];
            const double al = m->r[VR_NSOMO_ALPHA + i], be = m->r[VR_NSOMO_BETA + i], k2 = m->r[VR_NSOMO_K2 + i];
            const double a = fabs(pt);
            const double g = k / (mu + (1.0 - mu) * exp(-al * a));
            /* |p~|^(1-beta) (1 + k2 |p~|^(2 beta)) with one log and two exp (cheaper than two pow; equal to
               round-off; a = 0 gives log = -inf and both powers 0) */
            const double la = log(a);
            const double low = exp((1.0 - be) * la);
            u = g * (low + k2 * (low * exp(2.0 * be * la))) * s_; /* eq. (17)-(18): u = -NRL(p~) */
            r = u;
        }
        if (!isfinite(u)) {
            glue_log(m, fmi2Error, "logStatusError", "tau_ext[%d] is not finite (p[%d] = %g, p_hat = %g)", i + 1,
                     i + 1, p, phat);
            return fmi2Error;
        }
        ST_U(i) = u;
        ST_SGN(i) = s_;
        m->r[VR_TAU_EXT + i] = r;
        /* detection, eq. (49) */
        int hit;
        if (tvdt) {
            const double q = m->r[VR_Q + i], dq = m->r[VR_DQ + i], ddq = m->r[VR_DDQ + i];
            const double *th = &m->r[VR_THETA + N_THETA * i];
            const double *lo = &m->r[VR_W_MIN + N_THETA * i], *hi = &m->r[VR_W_MAX + N_THETA * i];
            const double w[N_THETA] = {fabs(ddq), dq * dq, fabs(q), exp(-gamma * dq * dq), dq != 0.0 ? 1.0 : 0.0};
            double delta = 0.0;
            for (int j = 0; j < N_THETA; ++j) delta += th[j] * fmin(fmax(w[j], lo[j]), hi[j]);
            hit = (r > delta + m->r[VR_V_UPPER + i]) || (r < delta - m->r[VR_V_LOWER + i]);
        } else {
            hit = fabs(r) > m->r[VR_THRESHOLD + i];
        }
        m->bv[BX_COLLISION + i] = hit;
        if (hit) last = i + 1;
    }
    m->iv[IX_COLLIDED_LINK] = last; /* eq. (50) */
    return fmi2OK;
}

fmi2Status model_do_step(ModelInstance *m, double t, double h) {
    (void)t;
    const int obs = m->iv[IX_OBSERVER];
    for (int i = 0; i < NJ && obs != OBS_SOMO; ++i) {
        const double gain = obs == OBS_GM ? m->r[VR_GM_K + i]
                                          : m->r[VR_NSOMO_K + i] * (1.0 + m->r[VR_NSOMO_K2 + i]) / m->r[VR_NSOMO_MU + i];
        if (h * gain >= 2.0) {
            glue_log(m, fmi2Discard, "logStatusWarning",
                     "fmi2DoStep: step %g s times the %s gain %g on joint %d is %g >= 2: the explicit update is "
                     "unstable; take steps below %g s",
                     h, obs == OBS_GM ? "GM" : "NSOMO", gain, i + 1, h * gain, 2.0 / gain);
            return fmi2Discard;
        }
    }
    if (!ST_INITIALISED) {
        for (int i = 0; i < NJ; ++i) {
            m->r[VR_P_HAT + i] = m->r[VR_P + i];
            m->r[VR_SIGMA + i] = 0.0;
        }
        ST_INITIALISED = 1.0;
    }
    const int somo = m->iv[IX_OBSERVER] == OBS_SOMO;
    for (int i = 0; i < NJ; ++i) {
        const double rate = m->r[VR_TAU + i] - m->r[VR_BETA + i] + ST_U(i);
        m->r[VR_P_HAT + i] = m->r[VR_P_HAT + i] + h * rate;
        if (somo) m->r[VR_SIGMA + i] = m->r[VR_SIGMA + i] + h * m->r[VR_SOMO_Q + i] * ST_SGN(i);
    }
    /* the outputs stay r_k (those of the sample just stepped) until an input is set again */
    return fmi2OK;
}
