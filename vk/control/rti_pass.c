/* The fused line search and rollout check of the real-time iteration (vk.control.rti_pass describes it).
 * Appended to the CasADi-generated C of the stage function vk_stage (x, u) -> F(x, u) by
 * vk.control.rti_pass._library; the kernel's terminal function is called through a pointer into the
 * compiled network (vk.viability.compiled_network: vk_terminal). */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#define RP_NX 12
#define RP_NU 6
#define RP_NS (RP_NX + RP_NU)

typedef double (*rp_term_fn)(void *, const double *, const double *, const double *, double, double, double, int,
                             double *);

typedef struct {
    int N, nw;
    /* registered arrays (numpy buffers, owned by Python) */
    double *w, *dw, *H, *g, *lbw, *ubw, *x0, *klo, *khi, *blo, *bhi, *par, *out, *trial, *X, *U, *gap;
    /* par: [mu, gap_weight, (unused), stage r, line_search_steps, alpha, eps, b_max, radius, attitude_max,
             row (0 none, 1 hard), check (0: line search only), terminal (0 none, 1 kernel, 2 equilibrium),
             h at w (the row's value at the linearisation point)]; gap: w's dynamics gaps (N*12);
       out: [a, step, position excess, attitude excess, margin] */
    void *net;
    rp_term_fn term;
    const casadi_real **arg;
    casadi_real **res;
    casadi_int *iw;
    casadi_real *work;
    double xn[RP_NX];
} rp_ctx;

rp_ctx *rp_create(int N, void *net, void *term) {
    rp_ctx *s = calloc(1, sizeof(rp_ctx));
    if (!s) return NULL;
    s->N = N;
    s->nw = RP_NS * N + RP_NX;
    s->net = net;
    s->term = (rp_term_fn) term;
    casadi_int na, nr, ni, nwk;
    vk_stage_work(&na, &nr, &ni, &nwk);
    s->arg = calloc(na > 2 ? na : 2, sizeof(*s->arg));
    s->res = calloc(nr > 1 ? nr : 1, sizeof(*s->res));
    s->iw = calloc(ni > 1 ? ni : 1, sizeof(*s->iw));
    s->work = calloc(nwk > 1 ? nwk : 1, sizeof(*s->work));
    if (!s->arg || !s->res || !s->iw || !s->work) return NULL;
    return s;
}

void rp_free(rp_ctx *s) {
    if (!s) return;
    free(s->arg); free(s->res); free(s->iw); free(s->work); free(s);
}

void rp_register(rp_ctx *s, double *w, double *dw, double *H, double *g, double *lbw, double *ubw, double *x0,
                 double *klo, double *khi, double *blo, double *bhi, double *par, double *out, double *trial,
                 double *X, double *U, double *gap) {
    s->w = w; s->dw = dw; s->H = H; s->g = g; s->lbw = lbw; s->ubw = ubw; s->x0 = x0; s->klo = klo; s->khi = khi;
    s->blo = blo; s->bhi = bhi; s->par = par; s->out = out; s->trial = trial; s->X = X; s->U = U; s->gap = gap;
}

static double rp_bounds(const rp_ctx *s, const double *v) {
    double lo = 0.0, hi = 0.0;
    for (int i = 0; i < s->nw; i++) {
        double a = s->lbw[i] - v[i], b = v[i] - s->ubw[i];
        lo += a > 0.0 ? a : 0.0;
        hi += b > 0.0 ? b : 0.0;
    }
    return lo + hi;
}

static void rp_F(rp_ctx *s, const double *x, const double *u, double *xn) {
    s->arg[0] = x; s->arg[1] = u; s->res[0] = xn;
    vk_stage(s->arg, s->res, s->iw, s->work, 0);
}

static double rp_cost(const rp_ctx *s, const double *v) {
    double q = 0.0, l = 0.0;
    for (int i = 0; i < s->nw; i++) { q += v[i] * (s->H[i] * v[i]); l += s->g[i] * v[i]; }
    return 0.5 * q + l;
}

/* the weighted l1 violation of v: dynamics gaps (one shooting pass), the kernel row at stage r, the bounds */
static double rp_violation(rp_ctx *s, const double *v) {
    const int N = s->N;
    double gap = 0.0;
    for (int k = 0; k < N; k++) {
        const double *x = v + RP_NS * k;
        rp_F(s, x, x + RP_NX, s->xn);
        const double *xn = v + RP_NS * (k + 1);
        for (int i = 0; i < RP_NX; i++) gap += fabs(s->xn[i] - xn[i]);
    }
    double out = s->par[1] * gap;
    if ((int) s->par[10]) {
        const int r = (int) s->par[3];
        double h = s->term(s->net, v + RP_NS * r, s->klo, s->khi, s->par[5], s->par[6], s->par[7], 0, NULL);
        out += h < 0.0 ? -h : 0.0;
    }
    return out + rp_bounds(s, v);
}

/* backtracking on f + mu * violation from w along dw (SqpSolver._line_search), into trial; then, with check,
   the clipped inputs' rollout from x0 and what the feasibility check needs of it */
void rp_run(rp_ctx *s) {
    const int N = s->N, nw = s->nw, steps = (int) s->par[4];
    const double mu = s->par[0];
    double *t = s->trial;
    /* the violation at w from its gaps (the linearisation's) and h (SqpSolver._violation_of) */
    double gsum = 0.0;
    for (int i = 0; i < RP_NX * N; i++) gsum += fabs(s->gap[i]);
    const double h0 = s->par[13];
    const double v0 = s->par[1] * gsum + (((int) s->par[10]) && h0 < 0.0 ? -h0 : 0.0) + rp_bounds(s, s->w);
    double m0 = rp_cost(s, s->w) + mu * v0, slope = 0.0, dmax = 0.0;
    for (int i = 0; i < nw; i++) {
        slope += (s->H[i] * s->w[i] + s->g[i]) * s->dw[i];
        double d = fabs(s->dw[i]);
        if (d > dmax) dmax = d;
    }
    slope -= mu * v0;
    const double dec = 1e-4 * (slope < 0.0 ? slope : 0.0);
    double a = 1.0;
    int accepted = 0;
    for (int j = 0; j < steps; j++) {
        for (int i = 0; i < nw; i++) t[i] = s->w[i] + a * s->dw[i];
        double v = rp_violation(s, t);
        if (rp_cost(s, t) + mu * v <= m0 + a * dec) { accepted = 1; break; }
        a *= 0.5;
    }
    if (!accepted)  /* the smallest step tried, halved once more: still progress, the QP decides feasibility */
        for (int i = 0; i < nw; i++) t[i] = s->w[i] + a * s->dw[i];
    s->out[0] = a;
    s->out[1] = a * dmax;
    if (!(int) s->par[11]) return;
    /* the plan: inputs clipped to [0, 1], rolled out from x0 */
    double *X = s->X, *U = s->U;
    memcpy(X, s->x0, RP_NX * sizeof(double));
    for (int k = 0; k < N; k++) {
        for (int i = 0; i < RP_NU; i++) {
            double u = t[RP_NS * k + RP_NX + i];
            U[RP_NU * k + i] = u < 0.0 ? 0.0 : (u > 1.0 ? 1.0 : u);
        }
        rp_F(s, X + RP_NX * k, U + RP_NU * k, X + RP_NX * (k + 1));
    }
    const double rad = s->par[8];
    double over = -INFINITY, att = 0.0;
    for (int k = 1; k <= N; k++) {
        const double *x = X + RP_NX * k;
        for (int i = 0; i < 3; i++) {
            double lo = (s->blo[i] + rad) - x[i], hi = x[i] - (s->bhi[i] - rad);
            if (lo > over) over = lo;
            if (hi > over) over = hi;
        }
        for (int i = 3; i < 5; i++) if (fabs(x[i]) > att) att = fabs(x[i]);
    }
    s->out[2] = over;
    s->out[3] = att - s->par[9];
    const int kind = (int) s->par[12];
    const double *xN = X + RP_NX * N;
    if (kind == 1) {
        s->out[4] = s->term(s->net, xN, s->klo, s->khi, s->par[5], s->par[6], s->par[7], 2, NULL);
    } else if (kind == 2) {
        double n2 = 0.0;
        for (int i = 6; i < 12; i++) n2 += xN[i] * xN[i];
        s->out[4] = -sqrt(n2);
    } else {
        s->out[4] = INFINITY;
    }
}
