/* The greedy box of vk.geometry.shrinking in C: the scalar paths _shrink_small (shape "cube") and
 * _sphere_small (shape "sphere", r > 0), comparison for comparison and float operation for float operation
 * in the same order, with the same first-maximum tie rules, so that the box and the moves are bit-identical
 * to the Python reference (tests/geometry/test_compiled_box.py).  Compiled without FMA contraction
 * (-ffp-contract=off) and without fast-math: every + - * / sqrt is one IEEE double operation, as in Python.
 *
 * Faces p = 0..5 are x_lo, x_hi, y_lo, y_hi, z_lo, z_hi; axis a = p / 2; lo faces are the even ones.
 * Python's max(x, y) is x unless y > x, min(x, y) is x unless y < x: MAX1 / MIN1 below keep that.
 *
 * Every case the Python reference treats apart (an obstacle containing p0 or an r-sphere that is not free,
 * half_width < r, more than `limit` obstacles overlapping B_0, a zero-size side, a full move log) returns
 * VK_BOX_FALLBACK: the caller then runs the Python path, which raises or computes exactly as before.
 */
#include <math.h>
#include <stdint.h>

#define VK_BOX_OK 0
#define VK_BOX_FALLBACK 1

#define KIND_SHRINK 0
#define KIND_CORNER 1
#define KIND_REGROW 2

#define MAX1(x, y) ((y) > (x) ? (y) : (x)) /* Python max(x, y) */
#define MIN1(x, y) ((y) < (x) ? (y) : (x)) /* Python min(x, y) */

typedef struct {
    int64_t *mv; /* per move: face, kind, first excluded id (index into ex), count */
    double *mc;  /* per move: coordinate */
    int64_t *ex; /* excluded obstacle ids */
    int64_t nm, ne, cap_m, cap_e;
} Log;

static int log_move(Log *g, int face, int kind, double coord, int64_t start, int64_t count) {
    if (g->nm >= g->cap_m) return -1;
    int64_t *m = g->mv + 4 * g->nm;
    m[0] = face;
    m[1] = kind;
    m[2] = start;
    m[3] = count;
    g->mc[g->nm] = coord;
    g->nm++;
    return 0;
}

static int log_id(Log *g, int64_t id) {
    if (g->ne >= g->cap_e) return -1;
    g->ex[g->ne++] = id;
    return 0;
}

/* the regrowth of face p of the box [L, H]: out to the nearest obstacle face lim (when found), at most to the
   face of the bound [BL, BH]; the new coordinate in *nw, and 1 (the face moved) when it grows */
static int regrow_face(int p, int found, double lim, const double *BL, const double *BH, double *L, double *H,
                       double *nw) {
    const int a = p / 2;
    if (p % 2) {
        *nw = found ? MIN1(BH[a], lim) : MIN1(BH[a], INFINITY);
        if (!(*nw > H[a])) return 0;
        H[a] = *nw;
    } else {
        *nw = found ? MAX1(BL[a], lim) : MAX1(BL[a], -INFINITY);
        if (!(*nw < L[a])) return 0;
        L[a] = *nw;
    }
    return 1;
}

/* ---- shape "cube": _shrink_small ---------------------------------------------------------------- */

static int cube_overlaps(const double *ol, const double *oh, const double *L, const double *H) {
    return ol[0] < H[0] && ol[1] < H[1] && ol[2] < H[2] && L[0] < oh[0] && L[1] < oh[1] && L[2] < oh[2];
}

static int cube(const double *P, const double *IL, const double *IH, const double *olo, const double *ohi,
                int64_t n, double r, int robust, int64_t limit, double *L, double *H, int64_t *gid, double *cut,
                unsigned char *flags, int *cp, double *cc, Log *g) {
    /* obstacles.containing(p0): closed boxes, over every obstacle */
    for (int64_t i = 0; i < n; i++) {
        const double *ol = olo + 3 * i, *oh = ohi + 3 * i;
        if (ol[0] <= P[0] && ol[1] <= P[1] && ol[2] <= P[2] && P[0] <= oh[0] && P[1] <= oh[1] && P[2] <= oh[2])
            return VK_BOX_FALLBACK;
    }
    int64_t m = 0;
    for (int64_t i = 0; i < n; i++) {
        if (cube_overlaps(olo + 3 * i, ohi + 3 * i, IL, IH)) {
            if (m >= limit) return VK_BOX_FALLBACK;
            gid[m++] = i;
        }
    }
    /* flags[j * 8 + p]: bit 0 valid, bit 1 keeps; flags[j * 8 + 6]: over, flags[j * 8 + 7]: still over */
    for (int64_t j = 0; j < m; j++) {
        const double *ol = olo + 3 * gid[j], *oh = ohi + 3 * gid[j];
        double *c = cut + 6 * j;
        unsigned char *f = flags + 8 * j;
        for (int a = 0; a < 3; a++) {
            c[2 * a] = oh[a];
            c[2 * a + 1] = ol[a];
            f[2 * a] = (unsigned char) ((c[2 * a] < P[a]) | ((c[2 * a] <= P[a] - r) << 1));
            f[2 * a + 1] = (unsigned char) ((c[2 * a + 1] > P[a]) | ((c[2 * a + 1] >= P[a] + r) << 1));
        }
    }
    for (int a = 0; a < 3; a++) {
        L[a] = IL[a];
        H[a] = IH[a];
    }
    int any_move = 0;
    for (;;) {
        int any_over = 0;
        for (int64_t j = 0; j < m; j++) {
            const double *ol = olo + 3 * gid[j], *oh = ohi + 3 * gid[j];
            flags[8 * j + 6] = (unsigned char) cube_overlaps(ol, oh, L, H);
            any_over |= flags[8 * j + 6];
        }
        if (!any_over) break;
        /* face candidates: each face with associated obstacles, moved to exclude all of them */
        int nc = 0;
        for (int p = 0; p < 6; p++) {
            int a = p / 2, found = 0;
            double best = 0.0;
            for (int64_t j = 0; j < m; j++) {
                if (!flags[8 * j + 6] || !(flags[8 * j + p] & 1)) continue;
                const double *ol = olo + 3 * gid[j], *oh = ohi + 3 * gid[j];
                double c = cut[6 * j + p];
                if (p % 2 == 0 ? ol[a] < L[a] : oh[a] > H[a]) {
                    if (!found)
                        best = c, found = 1;
                    else if (p % 2 == 0 ? c > best : c < best)
                        best = c;
                }
            }
            if (found) cp[nc] = p, cc[nc] = best, nc++;
        }
        int ncore = 0;
        for (int k = 0; k < nc; k++) {
            int p = cp[k], a = p / 2;
            if (p % 2 == 0 ? cc[k] <= P[a] - r : cc[k] >= P[a] + r) ncore++;
        }
        int any_keep = 0;
        if (robust && !ncore) {
            for (int64_t j = 0; j < m && !any_keep; j++)
                if (flags[8 * j + 6])
                    for (int p = 0; p < 6; p++)
                        if ((flags[8 * j + p] & 3) == 3) any_keep = 1;
        }
        if (robust && ncore) {
            int k2 = 0;
            for (int k = 0; k < nc; k++) {
                int p = cp[k], a = p / 2;
                if (p % 2 == 0 ? cc[k] <= P[a] - r : cc[k] >= P[a] + r) cp[k2] = p, cc[k2] = cc[k], k2++;
            }
            nc = k2;
        } else if (robust && any_keep) {
            nc = 0; /* single cuts that keep the core, face-major then obstacle order */
            for (int p = 0; p < 6; p++)
                for (int64_t j = 0; j < m; j++)
                    if (flags[8 * j + 6] && (flags[8 * j + p] & 3) == 3) cp[nc] = p, cc[nc] = cut[6 * j + p], nc++;
        } else if (!nc) {
            for (int p = 0; p < 6; p++)
                for (int64_t j = 0; j < m; j++)
                    if (flags[8 * j + 6] && (flags[8 * j + p] & 1)) cp[nc] = p, cc[nc] = cut[6 * j + p], nc++;
        }
        if (!nc) return VK_BOX_FALLBACK; /* the reference raises */
        double size[3] = {H[0] - L[0], H[1] - L[1], H[2] - L[2]};
        double vol = size[0] * size[1] * size[2];
        int best = -1;
        double best_v = -INFINITY;
        for (int k = 0; k < nc; k++) {
            int p = cp[k], a = p / 2;
            if (size[a] == 0.0) return VK_BOX_FALLBACK; /* Python's ZeroDivisionError */
            double v = vol / size[a] * (p % 2 == 0 ? H[a] - cc[k] : cc[k] - L[a]);
            if (best < 0 || v > best_v) best = k, best_v = v;
        }
        int p = cp[best];
        double c = cc[best];
        if (p % 2 == 0)
            L[p / 2] = c;
        else
            H[p / 2] = c;
        int64_t start = g->ne, count = 0;
        for (int64_t j = 0; j < m; j++) {
            if (!flags[8 * j + 6]) continue;
            if (!cube_overlaps(olo + 3 * gid[j], ohi + 3 * gid[j], L, H)) {
                if (log_id(g, gid[j])) return VK_BOX_FALLBACK;
                count++;
            }
        }
        if (log_move(g, p, KIND_SHRINK, c, start, count)) return VK_BOX_FALLBACK;
        any_move = 1;
    }
    if (robust && any_move) {
        for (int p = 0; p < 6; p++) {
            int a = p / 2, b = a == 0 ? 1 : 0, c = a == 2 ? 1 : 2;
            if (p % 2 ? H[a] == IH[a] : L[a] == IL[a]) continue;
            int found = 0;
            double lim = 0.0;
            for (int64_t j = 0; j < m; j++) {
                const double *ol = olo + 3 * gid[j], *oh = ohi + 3 * gid[j];
                if (!(ol[b] < H[b] && L[b] < oh[b] && ol[c] < H[c] && L[c] < oh[c])) continue;
                if (p % 2) {
                    if (ol[a] >= H[a] && (!found || ol[a] < lim)) lim = ol[a], found = 1;
                } else {
                    if (oh[a] <= L[a] && (!found || oh[a] > lim)) lim = oh[a], found = 1;
                }
            }
            double nw;
            if (regrow_face(p, found, lim, IL, IH, L, H, &nw) && log_move(g, p, KIND_REGROW, nw, g->ne, 0))
                return VK_BOX_FALLBACK;
        }
    }
    return VK_BOX_OK;
}

/* ---- shape "sphere": _sphere_small -------------------------------------------------------------- */

static double sq_gap(double ol, double oh, double lo, double hi) {
    double a = ol - hi, b = lo - oh;
    double gg = a > b ? a : b;
    return gg > 0.0 ? gg * gg : 0.0;
}

/* sphere_cuts for one obstacle: 1 and its cut (6) when it is violating, else 0 */
static int sphere_cut(const double *ol, const double *oh, const double *L, const double *H, double r2, double r2t,
                      double *cut) {
    double s0 = sq_gap(ol[0], oh[0], L[0], H[0]);
    double s1 = sq_gap(ol[1], oh[1], L[1], H[1]);
    double s2 = sq_gap(ol[2], oh[2], L[2], H[2]);
    double t0 = s1 + s2;
    if (!(s0 + t0 < r2t)) return 0;
    double t1, t2;
    t0 = r2 - t0;
    t1 = r2 - (s0 + s2);
    t2 = r2 - (s0 + s1);
    double q0 = sqrt(t0 > 0.0 ? t0 : 0.0);
    double q1 = sqrt(t1 > 0.0 ? t1 : 0.0);
    double q2 = sqrt(t2 > 0.0 ? t2 : 0.0);
    cut[0] = oh[0] + q0;
    cut[1] = ol[0] - q0;
    cut[2] = oh[1] + q1;
    cut[3] = ol[1] - q1;
    cut[4] = oh[2] + q2;
    cut[5] = ol[2] - q2;
    return 1;
}

static double face_coord(int p, double c, double r, const double *IL, const double *IH) {
    int a = p / 2;
    return p % 2 == 0 ? MAX1(c - r, IL[a]) : MIN1(c + r, IH[a]);
}

static int sphere(const double *P, const double *IL, const double *IH, const double *olo, const double *ohi,
                  int64_t n, double r, double rel_tol, int robust, int64_t limit, double *L, double *H, double *CL,
                  double *CH, int64_t *gid, int64_t *V, int64_t *near, double *cut, int *cp, double *cc, Log *g) {
    double L0[3], H0[3];
    for (int a = 0; a < 3; a++) L0[a] = IL[a] + r, H0[a] = IH[a] - r;
    if (L0[0] > H0[0] || L0[1] > H0[1] || L0[2] > H0[2]) return VK_BOX_FALLBACK;
    int64_t m = 0;
    for (int64_t i = 0; i < n; i++) {
        if (cube_overlaps(olo + 3 * i, ohi + 3 * i, IL, IH)) {
            if (m >= limit) return VK_BOX_FALLBACK;
            gid[m++] = i;
        }
    }
    double r2 = r * r;
    double r2t = r2 * (1.0 - rel_tol);
    double r_2 = 2 * r;
    for (int64_t j = 0; j < m; j++) {
        const double *ol = olo + 3 * gid[j], *oh = ohi + 3 * gid[j];
        double d2 = sq_gap(ol[0], oh[0], P[0], P[0]) + sq_gap(ol[1], oh[1], P[1], P[1]) +
                    sq_gap(ol[2], oh[2], P[2], P[2]);
        if (d2 < r2t) return VK_BOX_FALLBACK; /* the reference raises PositionInObstacleError */
    }
    for (int a = 0; a < 3; a++) L[a] = L0[a], H[a] = H0[a];
    /* cut[j * 6 + p] for the local obstacle j (0..m-1), kept for the obstacles in V */
    int64_t nv = 0;
    for (int64_t j = 0; j < m; j++)
        if (sphere_cut(olo + 3 * gid[j], ohi + 3 * gid[j], L, H, r2, r2t, cut + 6 * j)) near[nv] = j, V[nv] = j, nv++;
    int64_t n_near = nv;
    int any_move = 0;
    while (nv) {
        int nc = 0;
        for (int p = 0; p < 6; p++) {
            int a = p / 2, found = 0;
            double pa = P[a], best_c = 0.0;
            if (p % 2 == 0) {
                double la = L[a] - r;
                for (int64_t k = 0; k < nv; k++) {
                    int64_t j = V[k];
                    double c = cut[6 * j + p];
                    if (c <= pa && olo[3 * gid[j] + a] < la && (!found || c > best_c)) best_c = c, found = 1;
                }
            } else {
                double ha = H[a] + r;
                for (int64_t k = 0; k < nv; k++) {
                    int64_t j = V[k];
                    double c = cut[6 * j + p];
                    if (c >= pa && ohi[3 * gid[j] + a] > ha && (!found || c < best_c)) best_c = c, found = 1;
                }
            }
            if (found) cp[nc] = p, cc[nc] = best_c, nc++;
        }
        if (!nc) {
            for (int p = 0; p < 6; p++)
                for (int64_t k = 0; k < nv; k++) {
                    double c = cut[6 * V[k] + p];
                    if (p % 2 == 0 ? c <= P[p / 2] : c >= P[p / 2]) cp[nc] = p, cc[nc] = c, nc++;
                }
        }
        int64_t first = g->nm; /* this step's moves, their excluded ids filled in below */
        if (nc) {
            double size[3] = {H[0] - L[0] + r_2, H[1] - L[1] + r_2, H[2] - L[2] + r_2};
            double vol = size[0] * size[1] * size[2];
            int best = 0;
            double best_v = -INFINITY;
            for (int k = 0; k < nc; k++) {
                int p = cp[k], a = p / 2;
                if (size[a] == 0.0) return VK_BOX_FALLBACK; /* Python's ZeroDivisionError */
                double v = vol / size[a] * ((p % 2 == 0 ? H[a] - cc[k] : cc[k] - L[a]) + r_2);
                if (k == 0 || v > best_v) best = k, best_v = v;
            }
            int p = cp[best];
            double c = cc[best];
            if (p % 2 == 0)
                L[p / 2] = c;
            else
                H[p / 2] = c;
            if (log_move(g, p, KIND_SHRINK, face_coord(p, c, r, IL, IH), 0, 0)) return VK_BOX_FALLBACK;
        } else { /* the corner move (sphere_corner with the core p0) */
            int found = 0;
            double best_v = -INFINITY, bl[3] = {0, 0, 0}, bh[3] = {0, 0, 0};
            for (int64_t k = 0; k < nv; k++) {
                const double *ol = olo + 3 * gid[V[k]], *oh = ohi + 3 * gid[V[k]];
                double ab[3], be[3], u[3], t_lo[3], t_hi[3], nl[3], nh[3];
                for (int a = 0; a < 3; a++) {
                    ab[a] = ol[a] - P[a];
                    be[a] = P[a] - oh[a];
                    u[a] = ab[a] > 0 ? ab[a] : (be[a] > 0 ? be[a] : 0.0);
                }
                double nn = sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2]);
                double f = MIN1(r / (nn > 0 ? nn : INFINITY), 1.0);
                for (int a = 0; a < 3; a++) {
                    t_lo[a] = be[a] > 0 ? MIN1(oh[a] + u[a] * f, P[a]) : -INFINITY;
                    t_hi[a] = ab[a] > 0 ? MAX1(ol[a] - u[a] * f, P[a]) : INFINITY;
                    nl[a] = MAX1(L[a], t_lo[a]);
                    nh[a] = MIN1(H[a], t_hi[a]);
                }
                double v = (nh[0] - nl[0] + r_2) * (nh[1] - nl[1] + r_2) * (nh[2] - nl[2] + r_2);
                if (!found || v > best_v) {
                    found = 1, best_v = v;
                    for (int a = 0; a < 3; a++) bl[a] = nl[a], bh[a] = nh[a];
                }
            }
            for (int p = 0; p < 6; p++) {
                int a = p / 2;
                double nw = p % 2 == 0 ? bl[a] : bh[a];
                double *cur = p % 2 == 0 ? L + a : H + a;
                if (nw != *cur) {
                    *cur = nw;
                    if (log_move(g, p, KIND_CORNER, face_coord(p, nw, r, IL, IH), 0, 0)) return VK_BOX_FALLBACK;
                }
            }
        }
        /* re-evaluate the obstacles still violating; the others are done */
        int64_t start = g->ne, count = 0, nv2 = 0;
        for (int64_t k = 0; k < nv; k++) {
            int64_t j = V[k];
            if (sphere_cut(olo + 3 * gid[j], ohi + 3 * gid[j], L, H, r2, r2t, cut + 6 * j)) {
                V[nv2++] = j;
            } else {
                if (log_id(g, gid[j])) return VK_BOX_FALLBACK;
                count++;
            }
        }
        for (int64_t i = first; i < g->nm; i++) g->mv[4 * i + 2] = start, g->mv[4 * i + 3] = count;
        if (g->nm == first && !count) return VK_BOX_FALLBACK; /* a fixed point: the reference would loop */
        any_move |= g->nm > first;
        nv = nv2;
    }
    if (robust && any_move) {
        for (int p = 0; p < 6; p++) {
            int a = p / 2, b = a == 0 ? 1 : 0, c = a == 2 ? 1 : 2;
            if (p % 2 ? H[a] == H0[a] : L[a] == L0[a]) continue;
            int found = 0;
            double lim = 0.0;
            for (int64_t k = 0; k < n_near; k++) {
                const double *ol = olo + 3 * gid[near[k]], *oh = ohi + 3 * gid[near[k]];
                double other = sq_gap(ol[b], oh[b], L[b], H[b]) + sq_gap(ol[c], oh[c], L[c], H[c]);
                if (other < r2 && (p % 2 ? ol[a] >= H[a] : oh[a] <= L[a])) {
                    double q = r2 - other;
                    q = sqrt(q > 0.0 ? q : 0.0);
                    double v = p % 2 ? ol[a] - q : oh[a] + q;
                    if (!found || (p % 2 ? v < lim : v > lim)) lim = v, found = 1;
                }
            }
            double nw;
            if (regrow_face(p, found, lim, L0, H0, L, H, &nw) &&
                log_move(g, p, KIND_REGROW, face_coord(p, nw, r, IL, IH), g->ne, 0))
                return VK_BOX_FALLBACK;
        }
    }
    for (int a = 0; a < 3; a++) {
        CL[a] = L[a];
        CH[a] = H[a];
    }
    return VK_BOX_OK;
}

/* The caller's workspace (vk/geometry/compiled_box.py mirrors it): the inputs, the results, the scratch arrays. */
typedef struct {
    double in[8];       /* p0 (3), half_width (3), r, the sphere's relative tolerance on r^2 */
    const double *olo;  /* the obstacles (n, 3) */
    const double *ohi;
    int64_t n;
    int64_t mode;       /* bit 0: robust, bit 1: the sphere shape */
    int64_t limit;      /* at most this many obstacles overlapping B_0 (more: the fallback) */
    double out[18];     /* B_0 lo, hi; the box lo, hi; (sphere) the centre box lo, hi */
    int64_t cap;        /* obstacles the scratch arrays hold (the limit is clipped to it) */
    int64_t cap_m;      /* moves the scratch log holds */
    int64_t cap_e;      /* excluded ids the scratch log holds */
    int64_t cap_log;    /* doubles the move log holds */
    double *log;        /* cap_log: the moves, each face, kind, coordinate, k, then its k excluded obstacle ids */
    int64_t *mv;        /* 4 * cap_m: per move face, kind, first excluded id, count (scratch) */
    double *mc;         /* cap_m: per move its coordinate (scratch) */
    int64_t *ex;        /* cap_e (scratch) */
    int64_t *iwork;     /* 3 * cap */
    double *dwork;      /* 6 * cap */
    int *cpw;           /* 6 * cap + 6 */
    double *ccw;        /* 6 * cap + 6 */
} VkBoxWork;

/* The greedy box around p0 in B_0 = p0 -+ half_width among the obstacles, radius r (all in w).
 * Returns the length of the move log w->log (the results in w), or -1: the fallback. */
int64_t vk_greedy_box(VkBoxWork *w) {
    const double *P = w->in, *h = w->in + 3, r = w->in[6], rel_tol = w->in[7];
    double *out = w->out, *IL = out, *IH = out + 3, *L = out + 6, *H = out + 9;
    int64_t cap = w->cap, limit = w->limit, n = w->n;
    if (!(isfinite(P[0]) && isfinite(P[1]) && isfinite(P[2])) || limit < 0) return -1;
    for (int a = 0; a < 3; a++) {
        IL[a] = P[a] - h[a];
        IH[a] = P[a] + h[a];
    }
    if (limit > cap) limit = cap;
    Log g = {w->mv, w->mc, w->ex, 0, 0, w->cap_m, w->cap_e};
    int rc, robust = (int) (w->mode & 1);
    if (w->mode & 2) {
        double L_[3], H_[3];
        rc = sphere(P, IL, IH, w->olo, w->ohi, n, r, rel_tol, robust, limit, L_, H_, out + 12, out + 15, w->iwork,
                    w->iwork + cap, w->iwork + 2 * cap, w->dwork, w->cpw, w->ccw, &g);
        if (rc == VK_BOX_OK)
            for (int a = 0; a < 3; a++) {
                L[a] = MAX1(L_[a] - r, IL[a]); /* the implied box, clipped to B_0 */
                H[a] = MIN1(H_[a] + r, IH[a]);
            }
    } else {
        rc = cube(P, IL, IH, w->olo, w->ohi, n, r, robust, limit, L, H, w->iwork, w->dwork,
                  (unsigned char *) (w->iwork + cap), w->cpw, w->ccw, &g);
    }
    if (rc != VK_BOX_OK) return -1;
    int64_t k = 0; /* the log: one flat array, one read on the Python side */
    for (int64_t i = 0; i < g.nm; i++) {
        const int64_t *m = g.mv + 4 * i;
        if (k + 4 + m[3] > w->cap_log) return -1;
        w->log[k++] = (double) m[0];
        w->log[k++] = (double) m[1];
        w->log[k++] = g.mc[i];
        w->log[k++] = (double) m[3];
        for (int64_t e = 0; e < m[3]; e++) w->log[k++] = (double) g.ex[m[2] + e];
    }
    return k;
}
