/* The C shim of vk.control.hpipm_ocp (its module docstring describes it): HPIPM's OCP QP solver with a
 * persistent workspace, inputs and outputs in numpy arrays registered once. Compiled by
 * vk.control.hpipm_ocp._library against the chosen HPIPM + BLASFEO build. */
#include <stdlib.h>
#include <string.h>
#include <math.h>
#include <stdio.h>
#include <dlfcn.h>
#include <blasfeo_target.h>
#include <blasfeo_common.h>
#include <hpipm_common.h>
#include <hpipm_d_ocp_qp_dim.h>
#include <hpipm_d_ocp_qp.h>
#include <hpipm_d_ocp_qp_sol.h>
#include <hpipm_d_ocp_qp_ipm.h>
#include <hpipm_d_part_cond.h>

#define NX 12
#define NU 6
#define NS (NX + NU)

#define VK_FUNCS(X) \
    X(d_ocp_qp_dim_memsize) \
    X(d_ocp_qp_dim_create) \
    X(d_ocp_qp_dim_set) \
    X(d_ocp_qp_memsize) \
    X(d_ocp_qp_create) \
    X(d_ocp_qp_sol_memsize) \
    X(d_ocp_qp_sol_create) \
    X(d_ocp_qp_set_idxbx) \
    X(d_ocp_qp_set_idxbu) \
    X(d_part_cond_qp_compute_block_size) \
    X(d_part_cond_qp_compute_dim) \
    X(d_part_cond_qp_arg_memsize) \
    X(d_part_cond_qp_arg_create) \
    X(d_part_cond_qp_arg_set_default) \
    X(d_part_cond_qp_ws_memsize) \
    X(d_part_cond_qp_ws_create) \
    X(d_ocp_qp_ipm_arg_memsize) \
    X(d_ocp_qp_ipm_arg_create) \
    X(d_ocp_qp_ipm_arg_set_default) \
    X(d_ocp_qp_ipm_arg_set_iter_max) \
    X(d_ocp_qp_ipm_arg_set) \
    X(d_ocp_qp_ipm_ws_memsize) \
    X(d_ocp_qp_ipm_ws_create) \
    X(d_ocp_qp_set_Q) \
    X(d_ocp_qp_set_R) \
    X(d_ocp_qp_set_A) \
    X(d_ocp_qp_set_B) \
    X(d_ocp_qp_set_b) \
    X(d_ocp_qp_set_r) \
    X(d_ocp_qp_set_lbu) \
    X(d_ocp_qp_set_ubu) \
    X(d_ocp_qp_set_q) \
    X(d_ocp_qp_set_lbx) \
    X(d_ocp_qp_set_ubx) \
    X(d_ocp_qp_set_C) \
    X(d_ocp_qp_set_lg) \
    X(d_ocp_qp_set_ug) \
    X(d_ocp_qp_set_Zl) \
    X(d_ocp_qp_set_Zu) \
    X(d_ocp_qp_set_zl) \
    X(d_ocp_qp_set_zu) \
    X(d_ocp_qp_set_idxs) \
    X(d_ocp_qp_sol_get_sl) \
    X(d_ocp_qp_sol_get_su) \
    X(d_part_cond_qp_cond) \
    X(d_ocp_qp_ipm_solve) \
    X(d_part_cond_qp_expand_sol) \
    X(d_ocp_qp_ipm_get_status) \
    X(d_ocp_qp_ipm_get_iter) \
    X(d_ocp_qp_sol_get_x) \
    X(d_ocp_qp_sol_get_u) \
    X(d_ocp_qp_sol_get_lam_lg) \
    X(d_ocp_qp_sol_get_lam_ug)
#define VK_DECL(f) static __typeof__(&f) p_##f;
VK_FUNCS(VK_DECL)

/* HPIPM and BLASFEO loaded by absolute path, locally: two builds (CasADi's, an AVX2 one) never clash */
int vkq_load(const char *blasfeo, const char *hpipm, char *err, int n) {
    if (!dlopen(blasfeo, RTLD_NOW | RTLD_LOCAL)) { snprintf(err, n, "%s", dlerror()); return -1; }
    void *h = dlopen(hpipm, RTLD_NOW | RTLD_LOCAL);
    if (!h) { snprintf(err, n, "%s", dlerror()); return -1; }
#define VK_LOAD(f) p_##f = (__typeof__(&f)) dlsym(h, #f); \
    if (!p_##f) { snprintf(err, n, "%s has no symbol %s", hpipm, #f); return -2; }
    VK_FUNCS(VK_LOAD)
    return 0;
}

typedef struct {
    int N, N2, rows, soft, nbxN, nbx;
    int *nx, *nu, *nbx_, *nbu, *ng, *ns;
    int idxbx[NX], idxbxN[NX], idxbu[NU];
    /* registered arrays (numpy buffers, owned by Python) */
    double *A, *B, *gap, *H, *g, *w, *lbw, *ubw, *G, *scal, *dw, *out;
    /* scal: [h, upper, stage, Z, z] (the kernel row: -h <= G dx_r <= upper - h, r = N unless receding;
       the soft row's slack weights); out: [status, iterations, violation, lambda of the row, slack] */
    struct d_ocp_qp_dim dim, dim2;
    struct d_ocp_qp qp, qp2;
    struct d_ocp_qp_sol sol, sol2;
    struct d_ocp_qp_ipm_arg arg;
    struct d_ocp_qp_ipm_ws ws;
    struct d_part_cond_qp_arg carg;
    struct d_part_cond_qp_ws cws;
    int *block;
    void *mem[12];
    int nmem;
} vkq;

static void *vk_alloc(vkq *s, size_t n) {
    void *p = NULL;
    if (posix_memalign(&p, 64, n ? n : 64)) return NULL;
    memset(p, 0, n ? n : 64);
    s->mem[s->nmem++] = p;
    return p;
}

void vkq_free(vkq *s) {
    if (!s) return;
    for (int i = 0; i < s->nmem; i++) free(s->mem[i]);
    free(s->nx); free(s->nu); free(s->nbx_); free(s->nbu); free(s->ng); free(s->ns); free(s->block);
    free(s);
}

/* idxbx: bounded state components at stages 1..N-1; idxbxN: at stage N; rows: the kernel row (0: none,
   1: at stage N, 2: one at every stage 1..N); soft: the stage-N row softened (rows 1 only) */
vkq *vkq_create(int N, int N2, int nbx, const int *idxbx, int nbxN, const int *idxbxN, int rows, int soft,
                int mode, int iter_max) {
    vkq *s = calloc(1, sizeof(vkq));
    if (!s) return NULL;
    s->N = N; s->N2 = (N2 > 0 && N2 < N) ? N2 : N; s->rows = rows; s->soft = rows == 1 && soft;
    s->nbx = nbx; s->nbxN = nbxN;
    for (int j = 0; j < nbx; j++) s->idxbx[j] = idxbx[j];
    for (int j = 0; j < nbxN; j++) s->idxbxN[j] = idxbxN[j];
    for (int j = 0; j < NU; j++) s->idxbu[j] = j;
    int n1 = N + 1;
    s->nx = calloc(n1, sizeof(int)); s->nu = calloc(n1, sizeof(int)); s->nbx_ = calloc(n1, sizeof(int));
    s->nbu = calloc(n1, sizeof(int)); s->ng = calloc(n1, sizeof(int)); s->ns = calloc(n1, sizeof(int));
    for (int k = 0; k <= N; k++) {
        s->nx[k] = k ? NX : 0;
        s->nu[k] = k < N ? NU : 0;
        s->nbx_[k] = k == 0 ? 0 : (k < N ? nbx : nbxN);
        s->nbu[k] = k < N ? NU : 0;
        s->ng[k] = rows == 1 ? (k == N) : (rows == 2 ? (k > 0) : 0);
        s->ns[k] = k == N ? s->soft : 0;
    }
    p_d_ocp_qp_dim_create(N, &s->dim, vk_alloc(s, p_d_ocp_qp_dim_memsize(N)));
    for (int k = 0; k <= N; k++) {
        p_d_ocp_qp_dim_set("nx", k, s->nx[k], &s->dim);
        p_d_ocp_qp_dim_set("nu", k, s->nu[k], &s->dim);
        p_d_ocp_qp_dim_set("nbx", k, s->nbx_[k], &s->dim);
        p_d_ocp_qp_dim_set("nbu", k, s->nbu[k], &s->dim);
        p_d_ocp_qp_dim_set("ng", k, s->ng[k], &s->dim);
#ifdef VK_HPIPM_NSG
        p_d_ocp_qp_dim_set("nsg", k, s->ns[k], &s->dim);
#else
        p_d_ocp_qp_dim_set("ns", k, s->ns[k], &s->dim);
#endif
    }
    p_d_ocp_qp_create(&s->dim, &s->qp, vk_alloc(s, p_d_ocp_qp_memsize(&s->dim)));
    p_d_ocp_qp_sol_create(&s->dim, &s->sol, vk_alloc(s, p_d_ocp_qp_sol_memsize(&s->dim)));
    for (int k = 1; k <= N; k++) p_d_ocp_qp_set_idxbx(k, k < N ? s->idxbx : s->idxbxN, &s->qp);
    for (int k = 0; k < N; k++) p_d_ocp_qp_set_idxbu(k, s->idxbu, &s->qp);
    if (s->soft) {
        int idxs = nbxN;  /* the row's index among stage N's [bu, bx, g] constraints */
        p_d_ocp_qp_set_idxs(N, &idxs, &s->qp);
    }
    struct d_ocp_qp_dim *solve_dim = &s->dim;
    if (s->N2 < N) {
        s->block = calloc(s->N2 + 1, sizeof(int));
        p_d_ocp_qp_dim_create(s->N2, &s->dim2, vk_alloc(s, p_d_ocp_qp_dim_memsize(s->N2)));
        p_d_part_cond_qp_compute_block_size(N, s->N2, s->block);
        p_d_part_cond_qp_compute_dim(&s->dim, s->block, &s->dim2);
        p_d_part_cond_qp_arg_create(s->N2, &s->carg, vk_alloc(s, p_d_part_cond_qp_arg_memsize(s->N2)));
        p_d_part_cond_qp_arg_set_default(&s->carg);
        p_d_part_cond_qp_ws_create(&s->dim, s->block, &s->dim2, &s->carg, &s->cws,
                                 vk_alloc(s, p_d_part_cond_qp_ws_memsize(&s->dim, s->block, &s->dim2, &s->carg)));
        p_d_ocp_qp_create(&s->dim2, &s->qp2, vk_alloc(s, p_d_ocp_qp_memsize(&s->dim2)));
        p_d_ocp_qp_sol_create(&s->dim2, &s->sol2, vk_alloc(s, p_d_ocp_qp_sol_memsize(&s->dim2)));
        solve_dim = &s->dim2;
    }
    p_d_ocp_qp_ipm_arg_create(solve_dim, &s->arg, vk_alloc(s, p_d_ocp_qp_ipm_arg_memsize(solve_dim)));
    p_d_ocp_qp_ipm_arg_set_default((enum hpipm_mode) mode, &s->arg);
    p_d_ocp_qp_ipm_arg_set_iter_max(&iter_max, &s->arg);
    p_d_ocp_qp_ipm_ws_create(solve_dim, &s->arg, &s->ws, vk_alloc(s, p_d_ocp_qp_ipm_ws_memsize(solve_dim, &s->arg)));
    return s;
}

void vkq_register(vkq *s, double *A, double *B, double *gap, double *H, double *g, double *w, double *lbw,
                  double *ubw, double *G, double *scal, double *dw, double *out) {
    s->A = A; s->B = B; s->gap = gap; s->H = H; s->g = g; s->w = w; s->lbw = lbw; s->ubw = ubw;
    s->G = G; s->scal = scal; s->dw = dw; s->out = out;
}

/* the constant Hessian blocks (diagonal), from H (nw, the stage-wise w layout) */
void vkq_set_hessian(vkq *s) {
    double Q[NX * NX], R[NU * NU];
    for (int k = 0; k <= s->N; k++) {
        const double *h = s->H + NS * k;
        memset(Q, 0, sizeof(Q)); memset(R, 0, sizeof(R));
        for (int i = 0; i < NX; i++) Q[i * NX + i] = h[i];
        if (k) p_d_ocp_qp_set_Q(k, Q, &s->qp);
        if (k < s->N) {
            for (int i = 0; i < NU; i++) R[i * NU + i] = h[NX + i];
            p_d_ocp_qp_set_R(k, R, &s->qp);
        }
    }
}

/* an HPIPM IPM option by name ("mu0", "tol_comp", ..., "iter_max"): a double, or an int where HPIPM takes one */
void vkq_set_arg(vkq *s, char *field, double value) {
    static const char *ints[] = {"iter_max", "stat_max", "warm_start", "pred_corr", "cond_pred_corr", "ric_alg",
                                 "comp_dual_sol_eq", "comp_res_exit", "comp_res_pred", "split_step",
                                 "var_init_scheme", "t_lam_min", "t0_init", "update_fact_exit", "abs_form", NULL};
    int is_int = 0;
    for (int i = 0; ints[i]; i++) is_int |= !strcmp(field, ints[i]);
    if (is_int) {
        int v = (int) value;
        p_d_ocp_qp_ipm_arg_set(field, &v, &s->arg);
    } else {
        p_d_ocp_qp_ipm_arg_set(field, &value, &s->arg);
    }
}

/* the QP's data that does not depend on x_0 nor on the box: the dynamics of stages 1..N-1 and the gradients
   (w's inputs and x_1..x_N are the linearisation point's) */
static void vkq_set_prepared(vkq *s) {
    const int N = s->N;
    double v[NX];
    for (int k = 0; k <= N; k++) {
        const int o = NS * k;
        const double *w = s->w + o, *H = s->H + o, *g = s->g + o;
        if (k < N) {
            if (k) {
                for (int i = 0; i < NX; i++) v[i] = -s->gap[NX * k + i];
                p_d_ocp_qp_set_A(k, s->A + NX * NX * k, &s->qp);
                p_d_ocp_qp_set_B(k, s->B + NX * NU * k, &s->qp);
                p_d_ocp_qp_set_b(k, v, &s->qp);
            }
            for (int i = 0; i < NU; i++) v[i] = g[NX + i] + H[NX + i] * w[NX + i];
            p_d_ocp_qp_set_r(k, v, &s->qp);
        }
        if (k) {
            for (int i = 0; i < NX; i++) v[i] = g[i] + H[i] * w[i];
            p_d_ocp_qp_set_q(k, v, &s->qp);
        }
    }
}

/* the preparation of a split real-time iteration: vkq_set_prepared on the registered arrays (A, B, gap of
   stages 1..N-1, H, g, w); vkq_feedback then completes and solves the QP */
void vkq_prepare(vkq *s) { vkq_set_prepared(s); }

static int vkq_finish(vkq *s);

/* the feedback: stage 0's dynamics (at the measured x_0), the bounds (the box), the kernel row, then the solve */
int vkq_feedback(vkq *s) {
    double v[NX];
    for (int i = 0; i < NX; i++) v[i] = -s->gap[i];
    p_d_ocp_qp_set_B(0, s->B, &s->qp);
    p_d_ocp_qp_set_b(0, v, &s->qp);
    return vkq_finish(s);
}

int vkq_solve(vkq *s) {
    vkq_set_prepared(s);
    return vkq_feedback(s);
}

static int vkq_finish(vkq *s) {
    const int N = s->N;
    double lo[NX], hi[NX], ul[NU], uh[NU];
    for (int k = 0; k <= N; k++) {
        const int o = NS * k;
        const double *w = s->w + o, *lb = s->lbw + o, *ub = s->ubw + o;
        if (k < N) {
            for (int i = 0; i < NU; i++) {
                const int j = NX + i;
                ul[i] = lb[j] - w[j];
                uh[i] = ub[j] - w[j];
            }
            p_d_ocp_qp_set_lbu(k, ul, &s->qp);
            p_d_ocp_qp_set_ubu(k, uh, &s->qp);
        }
        if (k) {
            const int nb = k < N ? s->nbx : s->nbxN;
            const int *idx = k < N ? s->idxbx : s->idxbxN;
            for (int j = 0; j < nb; j++) {
                lo[j] = lb[idx[j]] - w[idx[j]];
                hi[j] = ub[idx[j]] - w[idx[j]];
            }
            p_d_ocp_qp_set_lbx(k, lo, &s->qp);
            p_d_ocp_qp_set_ubx(k, hi, &s->qp);
        }
    }
    const int r = s->rows == 2 ? (int) s->scal[2] : N;
    if (s->rows == 1) {
        double lg = -s->scal[0], ug = s->scal[1] - s->scal[0];
        p_d_ocp_qp_set_C(N, s->G, &s->qp);
        p_d_ocp_qp_set_lg(N, &lg, &s->qp);
        p_d_ocp_qp_set_ug(N, &ug, &s->qp);
        if (s->soft) {
            double Z = s->scal[3], z = s->scal[4];
            p_d_ocp_qp_set_Zl(N, &Z, &s->qp);
            p_d_ocp_qp_set_Zu(N, &Z, &s->qp);
            p_d_ocp_qp_set_zl(N, &z, &s->qp);
            p_d_ocp_qp_set_zu(N, &z, &s->qp);
        }
    } else if (s->rows == 2) {
        double zero[NX] = {0}, lg, ug;
        for (int k = 1; k <= N; k++) {
            lg = k == r ? -s->scal[0] : -s->scal[1];
            ug = k == r ? s->scal[1] - s->scal[0] : s->scal[1];
            p_d_ocp_qp_set_C(k, k == r ? s->G : zero, &s->qp);
            p_d_ocp_qp_set_lg(k, &lg, &s->qp);
            p_d_ocp_qp_set_ug(k, &ug, &s->qp);
        }
    }
    int status = 0, iter = 0;
    if (s->N2 < N) {
        p_d_part_cond_qp_cond(&s->qp, &s->qp2, &s->carg, &s->cws);
        p_d_ocp_qp_ipm_solve(&s->qp2, &s->sol2, &s->arg, &s->ws);
#ifdef VK_HPIPM_EXPAND_OLD
        p_d_part_cond_qp_expand_sol(&s->qp, &s->qp2, &s->sol2, &s->sol, &s->carg, &s->cws);
#else
        p_d_part_cond_qp_expand_sol(&s->qp, &s->sol2, &s->sol, &s->carg, &s->cws);
#endif
    } else {
        p_d_ocp_qp_ipm_solve(&s->qp, &s->sol, &s->arg, &s->ws);
    }
    p_d_ocp_qp_ipm_get_status(&s->ws, &status);
    p_d_ocp_qp_ipm_get_iter(&s->ws, &iter);
    /* dw in the w layout (dx_0 = 0) */
    double *dw = s->dw;
    memset(dw, 0, NX * sizeof(double));
    for (int k = 0; k <= N; k++) {
        if (k) p_d_ocp_qp_sol_get_x(k, &s->sol, dw + NS * k);
        if (k < N) p_d_ocp_qp_sol_get_u(k, &s->sol, dw + NS * k + NX);
    }
    /* the returned point against the QP's own constraints */
    double worst = 0.0;
    int finite = 1;
    const int nw = NS * N + NX;
    for (int i = 0; i < nw; i++) {
        if (!isfinite(dw[i])) finite = 0;
        double a = (s->lbw[i] - s->w[i]) - dw[i], b = dw[i] - (s->ubw[i] - s->w[i]);
        if (a > worst) worst = a;
        if (b > worst) worst = b;
    }
    for (int k = 0; k < N; k++) {
        const double *A = s->A + NX * NX * k, *B = s->B + NX * NU * k;
        const double *dx = dw + NS * k, *du = dx + NX, *dxn = dw + NS * (k + 1);
        for (int i = 0; i < NX; i++) {
            double r = -s->gap[NX * k + i] - dxn[i];
            for (int j = 0; j < NX; j++) r += A[i + NX * j] * dx[j];
            for (int j = 0; j < NU; j++) r += B[i + NX * j] * du[j];
            r = fabs(r);
            if (r > worst) worst = r;
        }
    }
    double lam = 0.0, sl = 0.0, su = 0.0;
    if (s->rows && r >= 1 && r <= N) {
        double row = 0.0, l = 0.0, u = 0.0;
        for (int j = 0; j < NX; j++) row += s->G[j] * dw[NS * r + j];
        if (s->soft) {  /* the slacks relax the row; they are >= 0 */
            p_d_ocp_qp_sol_get_sl(N, &s->sol, &sl);
            p_d_ocp_qp_sol_get_su(N, &s->sol, &su);
            if (!isfinite(sl) || !isfinite(su)) finite = 0;
            if (-sl > worst) worst = -sl;
            if (-su > worst) worst = -su;
        }
        double a = -s->scal[0] - row - sl, b = row - (s->scal[1] - s->scal[0]) - su;
        if (a > worst) worst = a;
        if (b > worst) worst = b;
        p_d_ocp_qp_sol_get_lam_lg(r, &s->sol, &l);
        p_d_ocp_qp_sol_get_lam_ug(r, &s->sol, &u);
        lam = u - l;
    }
    s->out[0] = status; s->out[1] = iter; s->out[2] = finite ? worst : INFINITY; s->out[3] = lam; s->out[4] = sl;
    return status;
}
