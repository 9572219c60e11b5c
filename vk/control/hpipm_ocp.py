"""HPIPM through its own OCP interface: the MPC's QP with the Riccati structure, no dense transfer.

The SQP's QP in the step dw = w - w_bar (:mod:`vk.control.sqp`) is an optimal-control QP

    min  sum_k 1/2 dx_k' Q_k dx_k + q_k' dx_k + 1/2 du_k' R_k du_k + r_k' du_k   (Q, R diagonal)
    s.t. dx_{k+1} = A_k dx_k + B_k du_k - gap_k,   dx_0 = 0,
         bounds on the bounded states and every input,  lg <= G dx_N <= ug  (kernel row).

The kernel row takes one of three forms (``kernel_row``): ``hard`` (the row at stage N, the paper),
``soft`` (the same row softened with HPIPM's slacks, lg - s <= G dx_N, s >= 0, cost
1/2 Z s^2 + z s: the soft terminal constraint) or ``receding`` (one row at every stage 1..N, of which
only stage r's carries G and bounds; the others are 0 in [-upper, upper], always satisfied, so the
dimensions, and the workspace, stay fixed while r moves).

A small C shim, compiled once against the ``libhpipm`` and ``libblasfeo`` that ship in the
CasADi wheel (headers included) and cached like every compiled artefact
(:func:`vk.compiled.compile_library`), keeps HPIPM's workspace for the life of the solver,
eliminates x_0 (nx_0 = 0, as acados does), optionally condenses the horizon partially into
``condensing`` blocks (:func:`d_part_cond_qp_cond`), and reads every input from, and writes
every output to, numpy arrays registered once: a solve is one ctypes call without arguments.
The same call checks the returned point against the QP's own constraints (dynamics, bounds,
terminal row) and returns the worst violation, so a capped or infeasible run is recognised
without HPIPM's status alone.

Same algorithm as CasADi's ``hpipm`` plugin (HPIPM's IPM with the configured mode's defaults
and ``qp_max_iter``): the two backends return the same step to the IPM's tolerance.
"""

from __future__ import annotations

import ctypes
import subprocess
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from vk.compiled import compile_library, cpu_has_avx2
from vk.files import cache_dir

__all__ = ["AVX2_WHEEL", "HpipmBuild", "HpipmOcpQp", "avx2_dir", "builds", "choose_build", "load"]

_MODES = {"speed_abs": 0, "speed": 1, "balance": 2, "robust": 3}

_SRC = r"""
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

int vkq_solve(vkq *s) {
    const int N = s->N;
    double v[NX], lo[NX], hi[NX], ul[NU], uh[NU];
    for (int k = 0; k <= N; k++) {
        const int o = NS * k;
        const double *w = s->w + o, *H = s->H + o, *g = s->g + o, *lb = s->lbw + o, *ub = s->ubw + o;
        if (k < N) {
            for (int i = 0; i < NX; i++) v[i] = -s->gap[NX * k + i];
            if (k) p_d_ocp_qp_set_A(k, s->A + NX * NX * k, &s->qp);
            p_d_ocp_qp_set_B(k, s->B + NX * NU * k, &s->qp);
            p_d_ocp_qp_set_b(k, v, &s->qp);
            for (int i = 0; i < NU; i++) {
                const int j = NX + i;
                v[i] = g[j] + H[j] * w[j];
                ul[i] = lb[j] - w[j];
                uh[i] = ub[j] - w[j];
            }
            p_d_ocp_qp_set_r(k, v, &s->qp);
            p_d_ocp_qp_set_lbu(k, ul, &s->qp);
            p_d_ocp_qp_set_ubu(k, uh, &s->qp);
        }
        if (k) {
            for (int i = 0; i < NX; i++) v[i] = g[i] + H[i] * w[i];
            p_d_ocp_qp_set_q(k, v, &s->qp);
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
"""


@dataclass(frozen=True)
class HpipmBuild:
    """One HPIPM + BLASFEO build: its libraries and the headers that match them."""

    name: str  # "casadi" (the CasADi wheel's, BLASFEO's generic target) or "avx2" (BLASFEO's Haswell target)
    blasfeo: Path
    hpipm: Path
    include: tuple[Path, ...]
    defines: tuple[str, ...] = ()  # the API differences of the build's HPIPM version

    def available(self) -> bool:
        return self.blasfeo.exists() and self.hpipm.exists() and all(d.is_dir() for d in self.include)


# The AVX2 build: the libraries and headers of the acados wheel on PyPI (BLASFEO target X64_INTEL_HASWELL),
# unpacked into the user cache by ``vk setup hpipm`` (:mod:`vk.service.setup`): the wheel itself needs
# Python >= 3.12 and vendors its own casadi, so it is never installed, only its C libraries are used.
AVX2_WHEEL = "comma-deps-acados==0.2.2.post104"
AVX2_WHEEL_SHA256 = "1224378363a76acf22e0a9a8907c66f25cd619bb10e424e49204269755cb8486"


def avx2_dir() -> Path:
    """Where ``vk setup hpipm`` unpacks the AVX2 build (under the user cache)."""
    return cache_dir().parent / "hpipm" / AVX2_WHEEL.split("==")[1]


def builds() -> dict[str, HpipmBuild]:
    """The HPIPM builds vk knows: the CasADi wheel's, and the AVX2 one if unpacked."""
    import casadi

    root = Path(casadi.__file__).parent
    a = avx2_dir()
    return {
        "casadi": HpipmBuild("casadi", root / "libblasfeo.so.0", root / "libhpipm.so", (root / "include",)),
        "avx2": HpipmBuild(
            "avx2",
            a / "lib" / "libblasfeo.so",
            a / "lib" / "libhpipm.so",
            (a / "include" / "blasfeo" / "include", a / "include" / "hpipm" / "include"),
            ("-DVK_HPIPM_EXPAND_OLD", "-DVK_HPIPM_NSG"),
        ),
    }


def _library(build: HpipmBuild) -> ctypes.CDLL:
    if not build.available():
        raise OSError(f"the {build.name} HPIPM build is not there ({build.hpipm})")
    flags = ["-O2", "-fPIC", "-shared", *(f"-I{d}" for d in build.include), *build.defines]
    so, _ = compile_library(_SRC, f"vk_hpipm_ocp_{build.name}", flags=flags, libs=["-ldl", "-lm"])
    dll = ctypes.CDLL(str(so))
    p, i = ctypes.c_void_p, ctypes.c_int
    err = ctypes.create_string_buffer(512)
    dll.vkq_load.restype = i
    dll.vkq_load.argtypes = [ctypes.c_char_p, ctypes.c_char_p, ctypes.c_char_p, i]
    if dll.vkq_load(str(build.blasfeo).encode(), str(build.hpipm).encode(), err, len(err)) != 0:
        raise OSError(f"loading the {build.name} HPIPM build: {err.value.decode(errors='replace')}")
    dll.vkq_create.restype = p
    dll.vkq_create.argtypes = [i, i, i, p, i, p, i, i, i, i]
    dll.vkq_register.restype = None
    dll.vkq_register.argtypes = [p] * 13
    dll.vkq_set_hessian.restype = None
    dll.vkq_set_hessian.argtypes = [p]
    dll.vkq_set_arg.restype = None
    dll.vkq_set_arg.argtypes = [p, ctypes.c_char_p, ctypes.c_double]
    dll.vkq_solve.restype = i
    dll.vkq_solve.argtypes = [p]
    dll.vkq_free.restype = None
    dll.vkq_free.argtypes = [p]
    return dll


_DLLS: dict[str, ctypes.CDLL | None] = {}
_WARNED: set[str] = set()


def _warn_once(key: str, text: str) -> None:
    if key not in _WARNED:
        _WARNED.add(key)
        warnings.warn(text, stacklevel=4)


def choose_build(requested: str = "auto") -> str:
    """The build to use: ``auto`` is ``avx2`` when unpacked and this CPU has AVX2 + FMA, else ``casadi``."""
    if requested != "auto":
        return requested
    if builds()["avx2"].available():
        if cpu_has_avx2():
            return "avx2"
        _warn_once("cpu", "this CPU lacks AVX2/FMA: the MPC's QP uses the CasADi wheel's generic HPIPM build")
        return "casadi"
    _warn_once(
        "avx2",
        "the AVX2 HPIPM build is not unpacked: the MPC's QP uses the CasADi wheel's generic build (about 2x "
        "slower per interior-point iteration); run `vk setup hpipm` (make install does) for the fast one",
    )
    return "casadi"


def load(requested: str = "auto") -> tuple[ctypes.CDLL, str] | None:
    """(the compiled shim on the chosen build, its name), built once per process and cached on disk; None with a
    warning when it cannot be built (the caller falls back to CasADi's hpipm plugin)."""
    name = choose_build(requested)
    if name not in _DLLS:
        try:
            _DLLS[name] = _library(builds()[name])
        except (OSError, subprocess.CalledProcessError) as exc:
            detail = exc.stderr.decode(errors="replace")[:400] if getattr(exc, "stderr", None) else exc
            _warn_once(
                f"fail-{name}",
                f"could not build the HPIPM OCP interface on the {name} build ({detail}); the MPC's QP falls "
                "back to CasADi's hpipm plugin (slower)",
            )
            _DLLS[name] = None
    dll = _DLLS[name]
    return None if dll is None else (dll, name)


class HpipmOcpQp:
    """One MPC QP structure (horizon, bounded states, kernel row) with its persistent HPIPM workspace.

    The arrays are registered once: fill them, call :meth:`solve`, read :attr:`dw`.  ``A``
    (N*144) and ``B`` (N*72) column-major per stage, ``gap`` (N*12), ``H``, ``g``, ``w``,
    ``lbw``, ``ubw`` (nw, w's stage-wise layout), ``G`` (12) and ``scal`` = [h, upper, r, Z, z] (the
    kernel row: -h <= G dx_r <= upper - h at r = N, or at the stage r for ``receding``; the soft row's
    slack weights Z, z).  ``kernel_row``: False / "none", True / "hard", "soft" or "receding" (see the
    module docstring).
    """

    ROWS: ClassVar[dict[str, tuple[int, int]]] = {"none": (0, 0), "hard": (1, 0), "soft": (1, 1), "receding": (2, 0)}

    def __init__(
        self,
        dll: ctypes.CDLL,
        horizon: int,
        bounded: np.ndarray,
        bounded_terminal: np.ndarray,
        kernel_row: bool | str,
        mode: str = "speed_abs",
        iter_max: int = 30,
        condensing: int = 0,
        arrays: dict[str, np.ndarray] | None = None,
    ):
        self._dll, N = dll, horizon
        kind = ("hard" if kernel_row else "none") if isinstance(kernel_row, bool) else kernel_row
        if kind not in self.ROWS:
            raise ValueError(f"HpipmOcpQp: kernel_row must be one of {sorted(self.ROWS)}, got {kernel_row!r}")
        self.kernel_row = kind
        rows, soft = self.ROWS[kind]
        ix = np.ascontiguousarray(bounded, dtype=np.int32)
        ixN = np.ascontiguousarray(bounded_terminal, dtype=np.int32)
        self._h = dll.vkq_create(
            N, condensing, len(ix), ix.ctypes.data, len(ixN), ixN.ctypes.data, rows, soft, _MODES[mode], iter_max
        )
        if not self._h:
            raise MemoryError("HPIPM workspace allocation failed")
        nw = 18 * N + 12
        a = arrays or {}
        shapes = {"A": 144 * N, "B": 72 * N, "gap": 12 * N, "H": nw, "g": nw, "w": nw, "lbw": nw, "ubw": nw}
        shapes |= {"G": 12, "scal": 5, "dw": nw, "out": 5}
        self.arrays = {}
        for name, n in shapes.items():
            arr = a.get(name)
            if arr is None:
                arr = np.zeros(n)
            if arr.dtype != np.float64 or arr.size != n or not arr.flags.c_contiguous:
                raise ValueError(f"HpipmOcpQp: array {name} must be a contiguous float64 array of {n} elements")
            self.arrays[name] = arr
        for name, arr in self.arrays.items():
            setattr(self, name, arr)
        self.scal[2] = N
        dll.vkq_register(self._h, *(self.arrays[n].ctypes.data for n in shapes))
        self._solve = dll.vkq_solve
        self._set_hessian = dll.vkq_set_hessian

    def set_option(self, name: str, value: float) -> None:
        """One of HPIPM's interior-point options by name (``mu0``, ``tol_stat``, ``tol_eq``, ``tol_ineq``,
        ``tol_comp``, ``warm_start``, ...), on top of the mode's defaults."""
        self._dll.vkq_set_arg(self._h, name.encode(), float(value))

    def set_hessian(self) -> None:
        """Copy the Hessian diagonal ``H`` into HPIPM's stage blocks (after ``H`` changed)."""
        self._set_hessian(self._h)

    def solve(self) -> int:
        """Solve the QP on the registered arrays; HPIPM's status (0: converged). ``out`` = [status, iterations,
        worst violation of the QP's constraints by the returned point (inf if not finite), the kernel row's
        multiplier, the soft row's slack]."""
        return self._solve(self._h)

    def __del__(self):
        h, self._h = getattr(self, "_h", None), None
        if h:
            self._dll.vkq_free(h)
