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
#include <string.h>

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
/* NSOMO implicit's warm start: per joint the last root ln|e+|, its ln c and d ln|e+| / d ln c there (0: none, or
 * the step has changed since) */
#define ST_WZ(i) (m->st[7 * NJ + 6 + (i)])
#define ST_WLC(i) (m->st[8 * NJ + 6 + (i)])
#define ST_WS(i) (m->st[9 * NJ + 6 + (i)])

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
#define NRL_IMPLICIT_TOL 1e-9 /* a Newton or bisection step */
#define NRL_IMPLICIT_TOL_HALLEY 1e-6 /* a Halley step */

static double sgn(double x) { return (x > 0) - (x < 0); }

void model_reset(ModelInstance *m) { (void)m; }

/* At z = ln a: G(z) = ln(a + h phi(a)) - lc and its first two derivatives, with what phi at the root needs; with
 * ab = a^beta, a + h phi(a) = a^(1-beta) W, W = ab + h g (1 + k2 ab^2), so G = (1-beta) z - ln c + ln W
 * (reaching_laws.nrl_implicit, the same operations in the same order) */
typedef struct {
    double G, dG, d2G;
    double tail_invW, dg, q2, Q, m; /* h g (1 + k2 ab^2) / W, d ln g / dz, k2 ab^2, 1 + k2 ab^2, alpha a */
} NrlImplicitTerms;

static inline NrlImplicitTerms nrl_implicit_terms(double z, double lc, double hk, double mu, double alpha, double beta,
                                                  double k2) {
    NrlImplicitTerms e;
    const double omu = 1.0 - mu, b1 = 1.0 - beta, bb = beta * beta;
    const double a = exp(z), ab = exp(beta * z);
    const double E = exp(-alpha * a), invD = 1.0 / (mu + omu * E);
    const double hg = hk * invD;
    e.m = alpha * a;
    e.q2 = k2 * ab * ab;
    e.Q = 1.0 + e.q2;
    const double dQ = 2.0 * beta * e.q2, tail = hg * e.Q, invW = 1.0 / (ab + tail);
    e.G = b1 * z - lc + log(ab + tail);
    e.dg = e.m * omu * E * invD;
    const double W1 = (beta * ab + hg * (e.dg * e.Q + dQ)) * invW; /* W'/W */
    const double W2 = (bb * ab + hg * (e.Q * e.dg * (2.0 * e.dg + 1.0 - e.m) + 2.0 * e.dg * dQ + 2.0 * beta * dQ)) * invW;
    e.dG = b1 + W1;
    e.d2G = W2 - W1 * W1;
    e.tail_invW = tail * invW;
    return e;
}

/* joint i's first-guess table for the step h: the roots at NRL_GUESS_N points of ln c spanning the
 * scales where the law's terms cross ((hk)^(1/beta), (mu/(hk k2))^(1/beta), 1/alpha) by a margin, each by bracketed
 * Newton to 1e-13 from the last node's root */
static void nrl_guess_build(NrlGuess *g, double h, double k, double mu, double alpha, double beta, double k2) {
    const double hk = h * k;
    const double s1 = log(hk) / beta, s2 = log(mu / (hk * k2)) / beta, s3 = -log(alpha);
    /* beyond the crossings one term dominates, and the others fall as e^(-beta (distance)): 16 / beta e-folds of
       margin leave them below 1e-7 (at most 60) */
    const double margin = fmin(16.0 / beta, 60.0);
    const double zmin = fmin(s1, fmin(s2, s3)) - margin, zmax = fmax(s1, fmax(s2, s3)) + margin;
    const double x0 = nrl_implicit_terms(zmin, 0.0, hk, mu, alpha, beta, k2).G; /* ln c at the ends */
    const double x1 = nrl_implicit_terms(zmax, 0.0, hk, mu, alpha, beta, k2).G;
    g->x0 = x0;
    g->dx = (x1 - x0) / (NRL_GUESS_N - 1);
    g->inv_dx = 1.0 / g->dx;
    double z = zmin;
    for (int j = 0; j < NRL_GUESS_N; ++j) {
        const double lc = x0 + g->dx * j;
        double lo = zmin - 50.0, hi = lc; /* the root is below ln c and above a far lower bound */
        for (int it = 0; it < 100; ++it) {
            const NrlImplicitTerms e = nrl_implicit_terms(z, lc, hk, mu, alpha, beta, k2);
            if (e.G > 0.0) hi = z; else lo = z;
            double zn = z - e.G / e.dG;
            if (!(zn > lo && zn < hi)) zn = 0.5 * (lo + hi);
            const double step = fabs(zn - z);
            z = zn;
            if (!(step > 1e-13)) break;
        }
        g->z[j] = z;
        g->dz[j] = 1.0 / nrl_implicit_terms(z, lc, hk, mu, alpha, beta, k2).dG;
    }
    g->key[0] = h; g->key[1] = k; g->key[2] = mu; g->key[3] = alpha; g->key[4] = beta; g->key[5] = k2;
}

/* the table's guess of ln|e+| at ln c = lc (cubic Hermite), or NAN outside it */
static double nrl_guess(const NrlGuess *g, double lc) {
    const double t = (lc - g->x0) * g->inv_dx;
    if (!(t >= 0.0 && t < NRL_GUESS_N - 1)) return NAN;
    const int j = (int)t;
    const double s = t - j, s1 = 1.0 - s;
    return (1.0 + 2.0 * s) * s1 * s1 * g->z[j] + s * s1 * s1 * g->dx * g->dz[j] + s * s * (3.0 - 2.0 * s) * g->z[j + 1] +
           s * s * (s - 1.0) * g->dx * g->dz[j + 1];
}

/* whether joint i's first-guess table holds this step and these gains */
static int nrl_guess_valid(const ModelInstance *m, int i, double h) {
    const NrlGuess *g = &m->guess[i];
    return g->key[0] == h && g->key[1] == m->r[VR_NSOMO_K + i] && g->key[2] == m->r[VR_NSOMO_MU + i] &&
           g->key[3] == m->r[VR_NSOMO_ALPHA + i] && g->key[4] == m->r[VR_NSOMO_BETA + i] &&
           g->key[5] == m->r[VR_NSOMO_K2 + i];
}

/* ln|e+| = ln of the root a of a + h phi(a) = c[i] (c[i] > 0; joints with c[i] = 0 get phi = 0), and phi(a), for
 * every joint: nsomo_cosim.reaching_laws.nrl_implicit, the same operations in the same order. The joints iterate in
 * lockstep (each iteration over the joints still active), so the processor overlaps their independent chains of
 * exp, log and division instead of waiting on one joint's. */
static void nrl_implicit_all(ModelInstance *m, const double *c, double h, double *phi, int *iterations,
                             int use_table) {
    double z[NJ], z_lo[NJ], z_hi[NJ], lc[NJ];
    int active[NJ], n_active = 0;
    for (int i = 0; i < NJ; ++i) {
        phi[i] = 0.0;
        iterations[i] = 0;
        active[i] = c[i] > 0.0;
        if (!active[i]) continue;
        ++n_active;
        const double beta = m->r[VR_NSOMO_BETA + i], lhk = ST_LHK(i), lk2 = ST_LK2(i);
        lc[i] = log(c[i]);
        z_hi[i] = fmin(lc[i], fmin((lc[i] - lhk) / (1.0 - beta), (lc[i] - lhk - lk2) / (1.0 + beta)));
        const double l3 = lc[i] - log(3.0), lhkm = lhk - ST_LMU(i);
        z_lo[i] = fmin(l3, fmin((l3 - lhkm) / (1.0 - beta), (l3 - lhkm - lk2) / (1.0 + beta)));
        /* from the step's first-guess table, else the last root moved along its tangent, when inside the bracket;
           else the upper bound */
        const double zt = use_table ? nrl_guess(&m->guess[i], lc[i]) : NAN;
        const double zw = ST_WZ(i) + (lc[i] - ST_WLC(i)) * ST_WS(i);
        z[i] = zt > z_lo[i] && zt < z_hi[i] ? zt : ST_WS(i) != 0.0 && zw > z_lo[i] && zw < z_hi[i] ? zw : z_hi[i];
    }
    for (int it = 0; it < NRL_IMPLICIT_MAX_ITER && n_active > 0; ++it) {
        for (int i = 0; i < NJ; ++i) {
            if (!active[i]) continue;
            const double beta = m->r[VR_NSOMO_BETA + i], b1 = 1.0 - beta, bb = beta * beta, zi = z[i];
            const NrlImplicitTerms e = nrl_implicit_terms(zi, lc[i], h * m->r[VR_NSOMO_K + i], m->r[VR_NSOMO_MU + i],
                                                          m->r[VR_NSOMO_ALPHA + i], beta, m->r[VR_NSOMO_K2 + i]);
            const double G = e.G, dG = e.dG, d2G = e.d2G;
            if (G > 0.0) z_hi[i] = zi; else z_lo[i] = zi;
            double tol = NRL_IMPLICIT_TOL_HALLEY;
            double zn = zi - 2.0 * G * dG / (2.0 * dG * dG - G * d2G); /* Halley: next error of the step cubed */
            if (!(zn >= z_lo[i] && zn <= z_hi[i])) { zn = zi - G / dG; tol = NRL_IMPLICIT_TOL; } /* Newton: squared */
            if (!(zn >= z_lo[i] && zn <= z_hi[i])) { zn = 0.5 * (z_lo[i] + z_hi[i]); tol = NRL_IMPLICIT_TOL; }
            const double d = zn - zi;
            z[i] = zn;
            ++iterations[i];
            if (!(fabs(d) > tol && G != 0.0)) {
                /* phi at zn from this evaluation: ln phi = ln g + (1-beta) z + ln(1 + k2 a^(2 beta)), whose first
                   and second derivatives in z are s1, s2 (see reaching_laws.nrl_implicit) */
                const double s1 = b1 + e.dg + 2.0 * beta * e.q2 / e.Q;
                const double s2 = e.dg * (1.0 - e.m + e.dg) + 4.0 * bb * e.q2 / (e.Q * e.Q);
                const double x = G + d * (s1 + 0.5 * s2 * d);
                phi[i] = (c[i] / h) * e.tail_invW * (1.0 + x + 0.5 * x * x);
                ST_WZ(i) = zn;
                ST_WLC(i) = lc[i];
                ST_WS(i) = 1.0 / dG;
                active[i] = 0;
                --n_active;
            }
        }
    }
}

/* The NRL's reaching-time function I(y), y = ln|S|, tabulated per joint when initialisation ends (the gains are
 * fixed parameters): reaching_laws.NRLTable, the same construction (Chebyshev interpolation of (1 - E) dtheta/dy on
 * NRL_TAB_M intervals, term-by-term integration, I = theta - (1 - mu) K interpolated and kept in powers of x). The
 * table lives outside the FMU state (it follows from the parameters) and carries the parameters it was built for. */
#define NRL_TIME_CUT 40.0 /* as in nsomo_cosim.reaching_laws */
#define NRL_TABLE_LOW 1e-8
#define NRL_TABLE_Q 0.25
#define NRL_TABLE_MIN_BETA 0.01
#define NRL_TABLE_SERIES 28
#define NRL_EXACT_TOL 1e-8
#define NRL_TAB_N (NRL_TAB_P + 1)

/* K below the table: reaching_laws._nrl_K_low */
static double nrl_K_low(double u, double alpha, double beta, double r, double k2) {
    const double q = -k2 * u * u, ib = 1.0 / beta;
    double w = 1.0, s1 = 0.0, s2 = 0.0;
    for (int m = 0; m < NRL_TABLE_SERIES; ++m) {
        s1 += w / (ib + 2 * m + 1.0);
        s2 += w / (2 * ib + 2 * m + 1.0);
        w *= q;
    }
    const double s = pow(u, ib);
    return alpha * r * u * s * (s1 - 0.5 * alpha * s * s2);
}

static void nrl_table_build(NrlTable *t, double mu, double alpha, double beta, double k2) {
    const double PI = 3.14159265358979323846;
    const double r = sqrt(k2);
    t->mu = mu; t->alpha = alpha; t->beta = beta; t->k2 = k2; t->r = r;
    t->y_lo = fmin(log(NRL_TABLE_LOW / alpha), log(NRL_TABLE_Q / k2) / (2.0 * beta));
    t->y_hi = log(NRL_TIME_CUT / alpha);
    const double w = (t->y_hi - t->y_lo) / NRL_TAB_M;
    t->w = w;
    double x[NRL_TAB_N], to_coef[NRL_TAB_N][NRL_TAB_N], T[NRL_TAB_N][NRL_TAB_N + 1], pw[NRL_TAB_N][NRL_TAB_N];
    for (int j = 0; j < NRL_TAB_N; ++j) x[j] = -cos(PI * (j + 0.5) / NRL_TAB_N);
    for (int n = 0; n < NRL_TAB_N; ++n)
        for (int j = 0; j < NRL_TAB_N; ++j)
            to_coef[n][j] = (n == 0 ? 1.0 : 2.0) / NRL_TAB_N * cos(n * PI * (NRL_TAB_N - 1 - j + 0.5) / NRL_TAB_N);
    for (int j = 0; j < NRL_TAB_N; ++j)
        for (int n = 0; n <= NRL_TAB_N; ++n) T[j][n] = cos(n * acos(x[j]));
    /* the power-series coefficients of T_n: T_0 = 1, T_1 = x, T_{n+1} = 2x T_n - T_{n-1} */
    memset(pw, 0, sizeof pw);
    pw[0][0] = 1.0;
    if (NRL_TAB_N > 1) pw[1][1] = 1.0;
    for (int n = 1; n + 1 < NRL_TAB_N; ++n)
        for (int k = 0; k < NRL_TAB_N; ++k)
            pw[n + 1][k] = (k > 0 ? 2.0 * pw[n][k - 1] : 0.0) - pw[n - 1][k];
    double K_left = nrl_K_low(exp(beta * t->y_lo), alpha, beta, r, k2);
    for (int iv = 0; iv < NRL_TAB_M; ++iv) {
        const double yl = t->y_lo + w * iv;
        double Y[NRL_TAB_N], u[NRL_TAB_N], f[NRL_TAB_N], c[NRL_TAB_N + 2], A[NRL_TAB_N + 1], Iv[NRL_TAB_N];
        for (int j = 0; j < NRL_TAB_N; ++j) {
            Y[j] = yl + 0.5 * w * (x[j] + 1.0);
            u[j] = exp(beta * Y[j]);
            f[j] = -expm1(-alpha * exp(Y[j])) * (beta * r) * u[j] / (1.0 + k2 * u[j] * u[j]);
        }
        for (int n = 0; n < NRL_TAB_N; ++n) {
            double acc = 0.0;
            for (int j = 0; j < NRL_TAB_N; ++j) acc += f[j] * to_coef[n][j];
            c[n] = acc;
        }
        c[NRL_TAB_N] = c[NRL_TAB_N + 1] = 0.0;
        A[1] = c[0] - 0.5 * c[2];
        for (int n = 2; n <= NRL_TAB_N; ++n) A[n] = (c[n - 1] - c[n + 1]) / (2.0 * n);
        double a0 = 0.0;
        for (int n = 1; n <= NRL_TAB_N; ++n) a0 -= A[n] * ((n & 1) ? -1.0 : 1.0);
        A[0] = a0;
        double total = 0.0;
        for (int n = 0; n <= NRL_TAB_N; ++n) {
            A[n] *= 0.5 * w;
            total += A[n];
        }
        for (int j = 0; j < NRL_TAB_N; ++j) {
            double K = 0.0;
            for (int n = 0; n <= NRL_TAB_N; ++n) K += A[n] * T[j][n];
            Iv[j] = atan(r * u[j]) - (1.0 - mu) * (K_left + K);
        }
        K_left += total;
        double ch[NRL_TAB_N];
        for (int n = 0; n < NRL_TAB_N; ++n) {
            double acc = 0.0;
            for (int j = 0; j < NRL_TAB_N; ++j) acc += Iv[j] * to_coef[n][j];
            ch[n] = acc;
        }
        double lo = 0.0, hi = 0.0, dlo = 0.0, dhi = 0.0;
        for (int k = 0; k < NRL_TAB_N; ++k) {
            double acc = 0.0;
            for (int n = 0; n < NRL_TAB_N; ++n) acc += ch[n] * pw[n][k];
            t->c[iv][k] = acc;
            const double sg = (k & 1) ? -1.0 : 1.0;
            lo += acc * sg;
            hi += acc;
            dlo += acc * (k * -sg);
            dhi += acc * k;
        }
        t->lo[iv] = lo;
        t->hi[iv] = hi;
        t->dlo[iv] = dlo * (2.0 / w);
        t->dhi[iv] = dhi * (2.0 / w);
    }
    t->C_top = t->hi[NRL_TAB_M - 1] - mu * atan(r * exp(beta * t->y_hi));
    t->key[0] = mu; t->key[1] = alpha; t->key[2] = beta; t->key[3] = k2;
}

/* the joint's table, rebuilt if the parameters are not those it was built for (after fmi2SetFMUstate) */
static const NrlTable *nrl_table(ModelInstance *m, int i) {
    NrlTable *t = &m->nrl[i];
    const double mu = m->r[VR_NSOMO_MU + i], al = m->r[VR_NSOMO_ALPHA + i], be = m->r[VR_NSOMO_BETA + i],
                 k2 = m->r[VR_NSOMO_K2 + i];
    if (t->key[0] != mu || t->key[1] != al || t->key[2] != be || t->key[3] != k2) nrl_table_build(t, mu, al, be, k2);
    return t;
}

/* I(y) and dI/dy on table interval j (Horner in x) */
static double nrl_I_poly(const NrlTable *t, int j, double y, double *dI) {
    const double x = 2.0 * ((y - t->y_lo) / t->w - j) - 1.0;
    const double *c = t->c[j];
    double v = c[NRL_TAB_P], d = 0.0;
    for (int k = NRL_TAB_P - 1; k >= 0; --k) {
        d = d * x + v;
        v = v * x + c[k];
    }
    *dI = d * (2.0 / t->w);
    return v;
}

/* I at y = ln|S|: reaching_laws._nrl_I_of_y */
static double nrl_I_of_y(const NrlTable *t, double y) {
    if (y < t->y_lo) {
        const double u = exp(t->beta * y);
        return atan(t->r * u) - (1.0 - t->mu) * nrl_K_low(u, t->alpha, t->beta, t->r, t->k2);
    }
    if (y >= t->y_hi) return t->mu * atan(t->r * exp(t->beta * y)) + t->C_top;
    int j = (int)floor((y - t->y_lo) / t->w);
    if (j > NRL_TAB_M - 1) j = NRL_TAB_M - 1;
    double dI;
    return nrl_I_poly(t, j, y, &dI);
}

/* |e+| after the NRL's flow over h from c[i] (c[i] = 0: phi = 0), and the mean correction (c - a)/h, for every joint:
 * reaching_laws.nrl_exact. The joints inside the table iterate in lockstep, as in nrl_implicit_all. */
static void nrl_exact_all(ModelInstance *m, const double *c, double h, double *phi, int *iterations) {
    const NrlTable *tab[NJ];
    double y[NJ], T[NJ], y0[NJ], y1[NJ];
    int jv[NJ], active[NJ], n_active = 0;
    for (int i = 0; i < NJ; ++i) {
        const NrlTable *t = tab[i] = nrl_table(m, i);
        active[i] = 0;
        iterations[i] = 0;
        phi[i] = 0.0;
        y[i] = -INFINITY; /* a = 0 */
        if (!(c[i] > 0.0)) continue;
        T[i] = nrl_I_of_y(t, log(c[i])) - h * m->r[VR_NSOMO_K + i] * t->beta * t->r;
        if (!(T[i] > 0.0)) continue; /* the sliding set is reached inside the step */
        if (T[i] >= t->hi[NRL_TAB_M - 1]) { /* E dropped: I = mu theta + C_top */
            y[i] = log(tan((T[i] - t->C_top) / t->mu) / t->r) / t->beta;
        } else if (T[i] < t->lo[0]) { /* Newton on the series */
            double z = log(tan(T[i]) / t->r) / t->beta;
            int it = 0;
            while (it < NRL_IMPLICIT_MAX_ITER) {
                const double u = exp(t->beta * z);
                const double G = atan(t->r * u) - (1.0 - t->mu) * nrl_K_low(u, t->alpha, t->beta, t->r, t->k2) - T[i];
                const double dI = (t->mu + (1.0 - t->mu) * exp(-t->alpha * exp(z))) * t->beta * t->r * u /
                                  (1.0 + t->k2 * u * u);
                const double zn = z - G / dI, step = fabs(zn - z);
                z = zn;
                ++it;
                if (!(step > NRL_EXACT_TOL && G != 0.0)) break;
            }
            y[i] = z;
            iterations[i] = it;
        } else {
            int lo = 0, hi = NRL_TAB_M; /* the last interval whose left end is <= T */
            while (hi - lo > 1) {
                const int mid = (lo + hi) / 2;
                if (t->lo[mid] <= T[i]) lo = mid; else hi = mid;
            }
            const int j = jv[i] = lo;
            const double I0 = t->lo[j], D = t->hi[j] - I0;
            y0[i] = t->y_lo + t->w * j;
            y1[i] = y0[i] + t->w;
            const double s = (T[i] - I0) / D, s1 = 1.0 - s; /* cubic Hermite inverse */
            const double z = (1.0 + 2.0 * s) * s1 * s1 * y0[i] + s * s1 * s1 * D / t->dlo[j] +
                             s * s * (3.0 - 2.0 * s) * y1[i] + s * s * (s - 1.0) * D / t->dhi[j];
            y[i] = fmin(fmax(z, y0[i]), y1[i]);
            active[i] = 1;
            ++n_active;
        }
    }
    for (int it = 0; it < NRL_IMPLICIT_MAX_ITER && n_active > 0; ++it)
        for (int i = 0; i < NJ; ++i) {
            if (!active[i]) continue;
            double dI;
            const double G = nrl_I_poly(tab[i], jv[i], y[i], &dI) - T[i];
            if (G < 0.0) y0[i] = y[i];
            if (G > 0.0) y1[i] = y[i];
            double yn = y[i] - G / dI;
            if (!(yn >= y0[i] && yn <= y1[i])) yn = 0.5 * (y0[i] + y1[i]);
            const double step = fabs(yn - y[i]);
            y[i] = yn;
            ++iterations[i];
            if (!(step > NRL_EXACT_TOL && G != 0.0)) {
                active[i] = 0;
                --n_active;
            }
        }
    for (int i = 0; i < NJ; ++i)
        if (c[i] > 0.0) phi[i] = (c[i] - fmin(exp(y[i]), c[i])) / h;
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
    if (obs == OBS_NSOMO && disc == DISC_EXACT)
        for (int i = 0; i < NJ; ++i) {
            if (!(m->r[VR_NSOMO_BETA + i] >= NRL_TABLE_MIN_BETA)) {
                glue_log(m, fmi2Error, "logStatusError",
                         "discretization exact needs %s >= %g (its tabulated reaching time holds 1e-9 there), got %g; "
                         "use implicit", REAL_VARS[VR_NSOMO_BETA + i].name, NRL_TABLE_MIN_BETA,
                         m->r[VR_NSOMO_BETA + i]);
                return fmi2Error;
            }
            nrl_table(m, i); /* built here, not in the first step */
        }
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

/* p^ at this sample: the state, and for a split step the rest of the inputs' share of the step, from this sample's
 * inputs (p^_0 = p_0 before the first step) */
static inline double phat_at(const ModelInstance *m, int i, int split, int initialised, double h, double wt,
                             double wb) {
    double phat = initialised ? m->r[VR_P_HAT + i] : m->r[VR_P + i];
    if (split && h > 0.0)
        phat = phat + h * ((1.0 - wt) * m->r[VR_TAU + i] - (1.0 - wb) * m->r[VR_BETA + i] -
                           (1.0 - wb) * m->r[VR_RHO + i]);
    return phat;
}

/* NSOMO implicit and exact: phi and the iterations of every joint at this sample */
static void nrl_solve_all(ModelInstance *m, int disc, int split, int initialised, double h, double wt, double wb,
                          double *phi, int *iterations) {
    double c[NJ];
    for (int i = 0; i < NJ; ++i) c[i] = fabs(m->r[VR_P + i] - phat_at(m, i, split, initialised, h, wt, wb));
    if (disc == DISC_EXACT) {
        nrl_exact_all(m, c, h, phi, iterations);
        return;
    }
    if (ST_LHK_H != h) { /* a new step: ln(h k) of every joint */
        for (int j = 0; j < NJ; ++j) {
            ST_LHK(j) = log(h * m->r[VR_NSOMO_K + j]);
            ST_WS(j) = 0.0; /* no warm start across a change of step */
        }
        ST_LHK_H = h;
    }
    /* the first-guess tables, once this step has come NRL_GUESS_AFTER times in a row (a log whose steps jitter
       never builds them) */
    if (h == m->guess_h) {
        if (m->guess_seen < NRL_GUESS_AFTER) ++m->guess_seen;
    } else {
        m->guess_h = h;
        m->guess_seen = 1;
    }
    int use_table = m->guess_seen >= NRL_GUESS_AFTER;
    for (int i = 0; i < NJ && use_table; ++i)
        if (!nrl_guess_valid(m, i, h))
            nrl_guess_build(&m->guess[i], h, m->r[VR_NSOMO_K + i], m->r[VR_NSOMO_MU + i], m->r[VR_NSOMO_ALPHA + i],
                            m->r[VR_NSOMO_BETA + i], m->r[VR_NSOMO_K2 + i]);
    nrl_implicit_all(m, c, h, phi, iterations, use_table);
}

/* |u| of the explicit NSOMO at p~, eq. (17)-(18): u = -NRL(p~) */
static inline double nrl_explicit(const ModelInstance *m, int i, double pt) {
    const double k = m->r[VR_NSOMO_K + i], mu = m->r[VR_NSOMO_MU + i];
    const double al = m->r[VR_NSOMO_ALPHA + i], be = m->r[VR_NSOMO_BETA + i], k2 = m->r[VR_NSOMO_K2 + i];
    const double a = fabs(pt);
    const double g = k / (mu + (1.0 - mu) * exp(-al * a));
    /* |p~|^(1-beta) + k2 |p~|^(1+beta) = a/ab + k2 a ab with ab = |p~|^beta: one log and one exp (cheaper than two
       pow; equal to round-off). ab > 0 for every a > 0 (beta ln a >= -744.5 beta > -745), and a = 0 gives u = 0 (the
       limit). */
    const double ab = a > 0.0 ? exp(be * log(a)) : 1.0;
    return g * (a / ab + k2 * (a * ab));
}

/* the explicit NSOMO with fixed thresholds and the rectangle (the paper's case): the update of the general loop
 * below, without its other cases' branches; a non-finite correction is found after the loop (x - x is NaN for it) */
static fmi2Status nsomo_explicit_outputs(ModelInstance *m, int initialised) {
    double acc = 0.0;
    int last = 0;
    for (int i = 0; i < NJ; ++i) {
        const double p = m->r[VR_P + i];
        const double pt = p - (initialised ? m->r[VR_P_HAT + i] : p);
        const double s_ = sgn(pt);
        const double u = nrl_explicit(m, i, pt) * s_;
        acc += u - u;
        ST_U(i) = u;
        ST_SGN(i) = s_;
        m->r[VR_TAU_EXT + i] = u;
        const int hit = fabs(u) > m->r[VR_THRESHOLD + i]; /* eq. (49) */
        m->bv[BX_COLLISION + i] = hit;
        last = hit ? i + 1 : last;
    }
    if (acc != 0.0 || acc != acc)
        for (int i = 0; i < NJ; ++i)
            if (!isfinite(ST_U(i))) {
                const double p = m->r[VR_P + i];
                glue_log(m, fmi2Error, "logStatusError", "tau_ext[%d] is not finite (p[%d] = %g, p_hat = %g)", i + 1,
                         i + 1, p, initialised ? m->r[VR_P_HAT + i] : p);
                return fmi2Error;
            }
    m->iv[IX_COLLIDED_LINK] = last; /* eq. (50) */
    ST_ITER_SUM = 0;
    ST_ITER_MAX = 0;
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
    if (obs == OBS_NSOMO && disc == DISC_EULER && !tvdt && !split) return nsomo_explicit_outputs(m, initialised);
    const int u_split = split && wu != 1.0 && h > 0.0; /* GM tustin: part of u at sample k */
    /* NSOMO implicit and exact: the corrections of all joints first (the implicit ones in lockstep) */
    double nphi[NJ];
    int nit[NJ];
    const int nrl_solved = obs == OBS_NSOMO && (disc == DISC_IMPLICIT || disc == DISC_EXACT) && h > 0.0;
    if (nrl_solved) nrl_solve_all(m, disc, split, initialised, h, wt, wb, nphi, nit);
    for (int i = 0; i < NJ; ++i) {
        const double p = m->r[VR_P + i];
        const double phat = phat_at(m, i, split, initialised, h, wt, wb);
        if (split) ST_PK(i) = phat;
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
        } else if (nrl_solved) {
            const int it = nit[i];
            iter_sum += it;
            if (it > iter_max) iter_max = it;
            u = nphi[i] * s_;
            r = u;
        } else {
            u = nrl_explicit(m, i, pt) * s_;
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
