/* Observer FMU model: the exact discrete update of nsomo_cosim.observers.
 *
 *   p~_k      = p_k - p^_k                        (p^_0 = p_0 on the first step, sigma_0 = 0, sgn(0) = 0)
 *   GM:    u_k = K p~_k                           r_k = u_k                 eq. (14)
 *   SOMO:  u_k = T |p~_k|^(1/2) sgn p~_k + sigma_k,  r_k = sigma_k (or u_k)   eq. (15)
 *          sigma_{k+1} = sigma_k + h Q sgn p~_k
 *   NSOMO: u_k = k/(mu + (1-mu) e^{-alpha|p~|}) (|p~|^(1-beta) + k2 |p~|^(1+beta)) sgn p~   eqs. (17)-(18)
 *   p^_{k+1} = p^_k + h (tau_k - beta_k + u_k - rho_k)      (rho: known internal disturbance, 0 by default)
 *
 * discretization (parameter): 0 "euler", the update above (the paper's); for GM 2 "exact" (the gain
 * (1 - e^{-K h})/h: K/(s+K) with a zero-order hold) and 3 "tustin" (trapezoidal momentum, the
 * correction solved linearly: u = K (p - P)/(1 + K h/2), P = p^ + (h/2)(tau - beta)); for SOMO and
 * NSOMO 1 "implicit": the law at the new error e+ = p~ - h u (SOMO: the set-valued sign resolved in
 * closed form; NSOMO: e+ + h phi(e+) = p~ solved by safeguarded Newton in ln|e+|, as
 * nsomo_cosim.reaching_laws.nrl_implicit); for NSOMO 2 "exact": the NRL's flow over the step, T(p~) - T(e+) = h with
 * the reaching time T by 32-point Gauss-Legendre (reaching_laws.nrl_exact). The schemes other than "euler" need h when the outputs
 * are computed, before fmi2DoStep tells it: they use the step that led to this time (0 before the
 * first step, when p~ = 0 and every correction is 0). The state then holds, per joint, sigma+ (SOMO)
 * and, for a split step (a quadrature other than the rectangle, GM tustin), p^_k; and the last step.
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
 * quadrature (parameter): 0 rectangle, the update above; 1 held-torque and 2 trapezoid (GM tustin takes 0 only):
 *   p^_{k+1} = p^_k + h (wt tau_k - wb (beta_k + rho_k) + u_k) + h ((1 - wt) tau_{k+1} - (1 - wb) (beta_{k+1} + rho_{k+1}))
 * with (wt, wb) = (1, 1/2) for held-torque, (1/2, 1/2) for trapezoid. fmi2DoStep adds the first part into p_hat and
 * the outputs at k+1 the second (they know its inputs), keeping p^_{k+1} in the state for the next step.
 * The operations are in the same order as the Python code, so the results agree to round-off.
 */
#include <math.h>

#include "config.h"
#include "glue.h"

#define ST_U(i) (m->st[(i)])
#define ST_SGN(i) (m->st[NJ + (i)])
#define ST_X(i) (m->st[2 * NJ + (i)]) /* SOMO implicit: sigma+ */
#define ST_PK(i) (m->st[3 * NJ + (i)]) /* a split step (quadrature, GM tustin): p^_k, where the next step starts */
#define ST_INITIALISED (m->st[4 * NJ])
#define ST_H (m->st[4 * NJ + 1])        /* the last step taken (s), 0 before the first */
#define ST_ITER_SUM (m->st[ST_INDEX_ITER_SUM]) /* NSOMO implicit: iterations over all joints at the last output */
#define ST_ITER_MAX (m->st[ST_INDEX_ITER_MAX]) /* ... and the most on one joint */
/* NSOMO implicit: the logarithms its bracket needs, per joint, computed when the gains are set (ln k2, ln mu) and
 * when the step changes (ln hk), instead of at every step: the same values, so the same results */
#define ST_LK2(i) (m->st[4 * NJ + 4 + (i)])
#define ST_LMU(i) (m->st[5 * NJ + 4 + (i)])
#define ST_LHK(i) (m->st[6 * NJ + 4 + (i)])
#define ST_LHK_H (m->st[7 * NJ + 4]) /* the step ST_LHK was computed for (0: none yet) */
#define ST_STABLE_H (m->st[7 * NJ + 5]) /* the step the explicit update's stability was last checked for (0: none) */

/* The weights of tau_k, of beta_k + rho_k and of u_k in a step's sample-k part (nsomo_cosim.observers): per
 * quadrature, and GM tustin's trapezoid on every input and on u (whose quadrature is the rectangle). The rest of
 * the inputs' share is added at the outputs of sample k+1, the rest of u's at sample k's own correction. Returns
 * whether the step is split so (else p^ + h (tau - beta + u - rho), the rectangle). */
static int step_weights(const ModelInstance *m, double *wt, double *wb, double *wu) {
    const int quad = m->iv[IX_QUADRATURE];
    if (m->iv[IX_OBSERVER] == OBS_GM && m->iv[IX_DISCRETIZATION] == DISC_TUSTIN) {
        *wt = *wb = *wu = 0.5;
        return 1;
    }
    *wt = QUAD_WT[quad];
    *wb = QUAD_WB[quad];
    *wu = 1.0;
    return quad != QUAD_RECTANGLE;
}

#define NRL_IMPLICIT_MAX_ITER 60 /* as in nsomo_cosim.reaching_laws */
#define NRL_IMPLICIT_TOL 1e-9

static double sgn(double x) { return (x > 0) - (x < 0); }

void model_reset(ModelInstance *m) { (void)m; }

/* ln|e+| = ln of the root a of a + h phi(a) = c (c > 0), and phi(a): nsomo_cosim.reaching_laws.nrl_implicit, the same
 * operations in the same order. */
static double nrl_implicit(double c, double h, double k, double mu, double alpha, double beta, double k2,
                           double lhk, double lk2, double lmu, double *phi, int *iterations) {
    const double lc = log(c);
    double z_hi = fmin(lc, fmin((lc - lhk) / (1.0 - beta), (lc - lhk - lk2) / (1.0 + beta)));
    const double l3 = lc - log(3.0), lhkm = lhk - lmu;
    double z_lo = fmin(l3, fmin((l3 - lhkm) / (1.0 - beta), (l3 - lhkm - lk2) / (1.0 + beta)));
    double z = z_hi;
    int it = 0;
    /* with ab = a^beta: a + h phi(a) = a^(1-beta) W, W = ab + h g (1 + k2 ab^2); G = (1-beta) z - ln c + ln W */
    double ph = 0.0;
    while (it < NRL_IMPLICIT_MAX_ITER) {
        const double a = exp(z), ab = exp(beta * z);
        const double E = exp(-alpha * a), D = mu + (1.0 - mu) * E;
        const double hg = h * k / D, ab2 = ab * ab;
        const double tail = hg * (1.0 + k2 * ab2);
        const double W = ab + tail;
        const double G = (1.0 - beta) * z - lc + log(W);
        const double dg = a * (1.0 - mu) * alpha * E / D;
        const double dG = (1.0 - beta) + (beta * ab + hg * dg * (1.0 + k2 * ab2) + 2.0 * beta * hg * k2 * ab2) / W;
        if (G > 0.0) z_hi = z; else z_lo = z;
        double zn = z - G / dG;
        if (!(zn >= z_lo && zn <= z_hi)) zn = 0.5 * (z_lo + z_hi);
        /* phi at zn from this evaluation (see reaching_laws.nrl_implicit) */
        const double s_ = (1.0 - beta) + dg + 2.0 * beta * k2 * ab2 / (1.0 + k2 * ab2);
        const double x = G + s_ * (zn - z);
        ph = (c / h) * (tail / W) * (1.0 + x + 0.5 * x * x);
        const double step = fabs(zn - z);
        z = zn;
        ++it;
        if (!(step > NRL_IMPLICIT_TOL && G != 0.0)) break;
    }
    *iterations = it;
    *phi = ph;
    return z;
}

/* The 32-point Gauss-Legendre rule on [0, 1] of nsomo_cosim.reaching_laws (numpy's leggauss, to 17 digits): a
 * constant table, so instances in several threads share nothing they write. */
#define NRL_TIME_NODES 32 /* as in nsomo_cosim.reaching_laws */
#define NRL_TIME_CUT 40.0
static const double GL_V[NRL_TIME_NODES] = {
    0.0013680690752592151, 0.0071942442273658092, 0.017618872206246805, 0.032546962031130167,
    0.051839422116973954, 0.075316193133715015, 0.10275810201602881, 0.13390894062985514,
    0.16847786653489238, 0.20614212137961885, 0.24655004553388532, 0.28932436193468236,
    0.33406569885893617, 0.38035631887393145, 0.42776401920860174, 0.47584616715613082,
    0.52415383284386918, 0.57223598079139826, 0.61964368112606849, 0.66593430114106389,
    0.71067563806531764, 0.75344995446611462, 0.79385787862038115, 0.83152213346510762,
    0.86609105937014486, 0.89724189798397114, 0.92468380686628504, 0.94816057788302599,
    0.96745303796886983, 0.98238112779375319, 0.99280575577263419, 0.99863193092474078};
static const double GL_W[NRL_TIME_NODES] = {
    0.0035093050047352529, 0.0081371973654528716, 0.012696032654631012, 0.017136931456510882,
    0.021417949011113418, 0.025499029631188046, 0.029342046739267783, 0.032911111388180841,
    0.036172897054424169, 0.039096947893535114, 0.041655962113473353, 0.043826046502201892,
    0.04558693934788189, 0.046922199540402255, 0.047819360039637354, 0.04827004425736383,
    0.04827004425736383, 0.047819360039637354, 0.046922199540402255, 0.04558693934788189,
    0.043826046502201892, 0.041655962113473353, 0.039096947893535114, 0.036172897054424169,
    0.032911111388180841, 0.029342046739267783, 0.025499029631188046, 0.021417949011113418,
    0.017136931456510882, 0.012696032654631012, 0.0081371973654528716, 0.0035093050047352529};

/* E(t) = exp(-alpha (tan t / r)^(1/beta)), r = sqrt(k2): reaching_laws._nrl_E */
static double nrl_E(double theta, double alpha, double beta, double r) {
    return exp(-alpha * pow(tan(theta) / r, 1.0 / beta));
}

/* I(t) = mu t + (1 - mu) int_0^t E: reaching_laws._nrl_I */
static double nrl_I(double theta, double mu, double alpha, double beta, double r) {
    const double top = fmin(theta, atan(r * pow(NRL_TIME_CUT / alpha, beta)));
    double s = 0.0;
    for (int j = 0; j < NRL_TIME_NODES; ++j) {
        const double v = GL_V[j];
        s += GL_W[j] * nrl_E(top * (v * v * v), alpha, beta, r) * 3.0 * v * v;
    }
    return mu * theta + (1.0 - mu) * (s * top);
}

/* |e+| after the NRL's flow over h from c > 0, and the mean correction (c - a)/h: reaching_laws.nrl_exact */
static double nrl_exact(double c, double h, double k, double mu, double alpha, double beta, double k2, double *phi,
                        int *iterations) {
    const double r = sqrt(k2), H = h * k * beta * r;
    const double Tc = atan(r * pow(c, beta));
    const double target = nrl_I(Tc, mu, alpha, beta, r) - H;
    int it = 0;
    double a = 0.0;
    if (target > 0.0) {
        double th = fmax(Tc - H / mu, 0.0);
        while (it < NRL_IMPLICIT_MAX_ITER) {
            const double G = nrl_I(th, mu, alpha, beta, r) - target;
            const double step = -G / (mu + (1.0 - mu) * nrl_E(th, alpha, beta, r));
            th = fmin(th + step, Tc);
            ++it;
            if (!(fabs(step) > 1e-15)) break;
        }
        a = pow(tan(th) / r, 1.0 / beta);
    }
    *iterations = it;
    *phi = (c - a) / h;
    return a;
}

fmi2Status model_exit_init(ModelInstance *m) {
    const int obs = m->iv[IX_OBSERVER], disc = m->iv[IX_DISCRETIZATION];
    if (obs < 1 || obs >= N_OBS_NUMBERS || !OBS_DISC_MASK[obs]) {
        glue_log(m, fmi2Error, "logStatusError", "observer %d is not one of the table's", obs);
        return fmi2Error;
    }
    if (disc < 0 || disc > 30 || !((OBS_DISC_MASK[obs] >> disc) & 1)) {
        glue_log(m, fmi2Error, "logStatusError", "discretization %d is not one of %s's (%s)", disc, OBS_NAME[obs],
                 OBS_DISC_TEXT[obs]);
        return fmi2Error;
    }
    const int quad = m->iv[IX_QUADRATURE];
    if (quad < QUAD_RECTANGLE || quad > QUAD_TRAPEZOID || (quad != QUAD_RECTANGLE && obs == OBS_GM && disc == DISC_TUSTIN)) {
        glue_log(m, fmi2Error, "logStatusError", "quadrature %d is not one of %s", quad,
                 disc == DISC_TUSTIN ? "GM tustin's (0 rectangle: it is trapezoidal in every input already)"
                                     : "0 rectangle, 1 held-torque, 2 trapezoid");
        return fmi2Error;
    }
    for (int i = 0; i < NJ; ++i) { /* NSOMO implicit's constant logarithms (the gains are fixed parameters) */
        ST_LK2(i) = log(m->r[VR_NSOMO_K2 + i]);
        ST_LMU(i) = log(m->r[VR_NSOMO_MU + i]);
    }
    ST_LHK_H = 0.0;
    for (int k = 0; k < NJ * N_THETA; ++k)
        if (m->r[VR_W_MIN + k] > m->r[VR_W_MAX + k]) {
            glue_log(m, fmi2Error, "logStatusError", "%s > %s", REAL_VARS[VR_W_MIN + k].name,
                     REAL_VARS[VR_W_MAX + k].name);
            return fmi2Error;
        }
    return fmi2OK;
}

/* The inputs tau, p, beta, rho, q, dq, ddq are the first 7 NJ Reals of the table (spec.observer_spec), so one pass
 * over them finds a NaN or infinity: x - x is 0 for every finite x and NaN otherwise, and the loop has no branch;
 * the input is named only when one is found. */
#if VR_TAU != 0 || VR_P != NJ || VR_BETA != 2 * NJ || VR_RHO != 3 * NJ || VR_Q != 4 * NJ || VR_DQ != 5 * NJ || \
    VR_DDQ != 6 * NJ
#error "the observer's inputs are not the first 7 NJ Reals of its variable table"
#endif
static fmi2Status check_inputs(ModelInstance *m) {
    double acc[4] = {0.0, 0.0, 0.0, 0.0}; /* four independent sums of x - x: no branch, no long add chain */
    int i = 0;
    for (; i + 4 <= 7 * NJ; i += 4)
        for (int j = 0; j < 4; ++j) acc[j] += m->r[i + j] - m->r[i + j];
    for (; i < 7 * NJ; ++i) acc[0] += m->r[i] - m->r[i];
    if (acc[0] + acc[1] + acc[2] + acc[3] == 0.0) return fmi2OK;
    for (i = 0; i < 7 * NJ; ++i)
        if (!isfinite(m->r[i])) {
            glue_log(m, fmi2Error, "logStatusError", "input %s is NaN or infinite", REAL_VARS[i].name);
            return fmi2Error;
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
    const int disc = m->iv[IX_DISCRETIZATION];
    const double h = ST_H; /* the step that led here; 0 before the first */
    double wt, wb, wu;
    const int split = step_weights(m, &wt, &wb, &wu);
    int last = 0, iter_sum = 0, iter_max = 0;
    const int initialised = ST_INITIALISED != 0.0;
    const int u_split = split && wu != 1.0 && h > 0.0; /* GM tustin: part of u at sample k */
    for (int i = 0; i < NJ; ++i) {
        const double p = m->r[VR_P + i];
        double phat = initialised ? m->r[VR_P_HAT + i] : p; /* p^_0 = p_0 */
        if (split) { /* the rest of the inputs' share of the step, from this sample's inputs */
            if (h > 0.0)
                phat = phat + h * ((1.0 - wt) * m->r[VR_TAU + i] - (1.0 - wb) * m->r[VR_BETA + i] -
                                   (1.0 - wb) * m->r[VR_RHO + i]);
            ST_PK(i) = phat;
        }
        const double pt = p - phat;
        double s_ = sgn(pt);
        double u, r;
        if (obs == OBS_GM) {
            const double K = m->r[VR_GM_K + i];
            if (disc == DISC_TUSTIN && h > 0.0)
                u = (K / (1.0 + 0.5 * h * K)) * pt;
            else if (disc == DISC_EXACT && h > 0.0)
                u = (-expm1(-K * h) / h) * pt;
            else
                u = K * pt;
            r = u;
        } else if (obs == OBS_SOMO) {
            const double sigma = m->r[VR_SIGMA + i];
            const double T = m->r[VR_SOMO_T + i], Q = m->r[VR_SOMO_Q + i];
            if (disc == DISC_IMPLICIT && h > 0.0) {
                const double w = pt - h * sigma, room = h * h * Q, excess = fabs(w) - room;
                const double ex = excess > 0.0 ? excess : 0.0;
                s_ = excess <= 0.0 ? w / room : sgn(w);
                const double x = 2.0 * ex / (h * T + sqrt((h * T) * (h * T) + 4.0 * ex));
                const double sigma_next = sigma + h * Q * s_;
                u = T * x * s_ + sigma_next;
                ST_X(i) = sigma_next;
                r = full ? u : sigma_next;
            } else {
                u = T * sqrt(fabs(pt)) * s_ + sigma;
                r = full ? u : sigma;
            }
        } else if ((disc == DISC_IMPLICIT || disc == DISC_EXACT) && h > 0.0) {
            double phi = 0.0;
            int it = 0;
            if (pt != 0.0 && disc == DISC_EXACT)
                nrl_exact(fabs(pt), h, m->r[VR_NSOMO_K + i], m->r[VR_NSOMO_MU + i], m->r[VR_NSOMO_ALPHA + i],
                          m->r[VR_NSOMO_BETA + i], m->r[VR_NSOMO_K2 + i], &phi, &it);
            else if (pt != 0.0) {
                if (ST_LHK_H != h) { /* a new step: ln(h k) of every joint */
                    for (int j = 0; j < NJ; ++j) ST_LHK(j) = log(h * m->r[VR_NSOMO_K + j]);
                    ST_LHK_H = h;
                }
                nrl_implicit(fabs(pt), h, m->r[VR_NSOMO_K + i], m->r[VR_NSOMO_MU + i], m->r[VR_NSOMO_ALPHA + i],
                             m->r[VR_NSOMO_BETA + i], m->r[VR_NSOMO_K2 + i], ST_LHK(i), ST_LK2(i), ST_LMU(i), &phi,
                             &it);
            }
            iter_sum += it;
            if (it > iter_max) iter_max = it;
            u = phi * s_;
            r = u;
        } else {
            const double k = m->r[VR_NSOMO_K + i], mu = m->r[VR_NSOMO_MU + i];
            const double al = m->r[VR_NSOMO_ALPHA + i], be = m->r[VR_NSOMO_BETA + i], k2 = m->r[VR_NSOMO_K2 + i];
            const double a = fabs(pt);
            const double g = k / (mu + (1.0 - mu) * exp(-al * a));
            /* |p~|^(1-beta) + k2 |p~|^(1+beta) = a/ab + k2 a ab with ab = |p~|^beta: one log and one exp (cheaper
               than two pow; equal to round-off). ab > 0 for every a > 0 (beta ln a >= -744.5 beta > -745), and
               a = 0 gives u = 0 (the limit). */
            const double ab = a > 0.0 ? exp(be * log(a)) : 1.0;
            u = g * (a / ab + k2 * (a * ab)) * s_; /* eq. (17)-(18): u = -NRL(p~) */
            r = u;
        }
        if (!isfinite(u)) {
            glue_log(m, fmi2Error, "logStatusError", "tau_ext[%d] is not finite (p[%d] = %g, p_hat = %g)", i + 1,
                     i + 1, p, phat);
            return fmi2Error;
        }
        ST_U(i) = u;
        ST_SGN(i) = s_;
        if (u_split) ST_PK(i) = ST_PK(i) + ((1.0 - wu) * h) * u; /* GM tustin's u at sample k */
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
    ST_ITER_SUM = iter_sum;
    ST_ITER_MAX = iter_max;
    return fmi2OK;
}

fmi2Status model_do_step(ModelInstance *m, double t, double h) {
    (void)t;
    const int obs = m->iv[IX_OBSERVER], disc = m->iv[IX_DISCRETIZATION];
    /* the explicit update's stability, checked again only when the step changes (the gains are fixed parameters) */
    for (int i = 0; i < NJ && obs != OBS_SOMO && disc == DISC_EULER && h != ST_STABLE_H; ++i) {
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
    ST_STABLE_H = h;
    if (!ST_INITIALISED) {
        for (int i = 0; i < NJ; ++i) {
            m->r[VR_P_HAT + i] = m->r[VR_P + i];
            m->r[VR_SIGMA + i] = 0.0;
        }
        ST_INITIALISED = 1.0;
    }
    const int somo = obs == OBS_SOMO;
    double wt, wb, wu;
    const int split = step_weights(m, &wt, &wb, &wu);
    if (split) /* one loop per case: no branch inside */
        for (int i = 0; i < NJ; ++i)
            m->r[VR_P_HAT + i] = ST_PK(i) + h * ((wt * m->r[VR_TAU + i] - wb * m->r[VR_BETA + i] -
                                                  wb * m->r[VR_RHO + i]) + wu * ST_U(i));
    else
        for (int i = 0; i < NJ; ++i)
            m->r[VR_P_HAT + i] = m->r[VR_P_HAT + i] + h * (m->r[VR_TAU + i] - m->r[VR_BETA + i] + ST_U(i) -
                                                           m->r[VR_RHO + i]);
    if (somo && disc == DISC_IMPLICIT)
        for (int i = 0; i < NJ; ++i) m->r[VR_SIGMA + i] = ST_X(i);
    else if (somo)
        for (int i = 0; i < NJ; ++i) m->r[VR_SIGMA + i] = m->r[VR_SIGMA + i] + h * m->r[VR_SOMO_Q + i] * ST_SGN(i);
    ST_H = h;
    /* the outputs stay r_k (those of the sample just stepped) until an input is set again */
    return fmi2OK;
}
