/* The kernel network's forward pass and gradient in float32 C (vk.viability.compiled_network): compiled
 * with the CasADi feature function's C source prepended (VK_FEATURES names it). */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#if defined(__AVX2__) && defined(__FMA__)
#include <immintrin.h>
#define VK_AVX2 1
#endif

/* the hidden matrices' storage (float32; float16 storage was measured 15-20 % faster per pass, not worth phi
   moving by up to 1e-3 relative) */
typedef float vk_w;
#define VK_LOAD8(p) _mm256_loadu_ps(p)

typedef struct {
    int nf, width, nhid, act, exp_out, raw;
    const double *W0, *c0, *wout;      /* W0 (width, nf) column-major (nf rows of width), c0, wout (width) */
    const vk_w *const *W;              /* nhid - 1 hidden matrices (width, width) row-major, vk_w */
    const double *const *c;            /* their biases */
    double cout, scale, shift;
    double *z, *h, *d, *g, *f, *J, *g0, *fw;
    float *h32, *z32;
    long long *fiw;
    const double *farg[1];
    double *fres[2];
} vk_net;

static double vk_softplus(double t) { return t > 30 ? t : log1p(exp(t)); }
static double vk_sigmoid(double t) { return 1.0 / (1.0 + exp(-t)); }

#ifdef VK_MVEC
/* erf and exp through glibc's vector math library (libmvec: 4 doubles per call with AVX2, within 4 ulp) */
__attribute__((__simd__("notinbranch"))) double erf(double);
__attribute__((__simd__("notinbranch"))) double exp(double);
#endif

static void vk_gelu(const double *restrict z, double *restrict h, double *restrict d, int n) {
    if (d) {
        #pragma omp simd
        for (int i = 0; i < n; i++) {
            double x = z[i], P = 0.5 * (1.0 + erf(x * 0.70710678118654752440));
            h[i] = x * P;
            d[i] = P + x * exp(-0.5 * x * x) * 0.39894228040143267794;
        }
    } else {
        #pragma omp simd
        for (int i = 0; i < n; i++) {
            double x = z[i];
            h[i] = x * (0.5 * (1.0 + erf(x * 0.70710678118654752440)));
        }
    }
}

static void vk_act(int kind, const double *z, double *h, double *d, int n) {
    if (kind == 0) { vk_gelu(z, h, d, n); return; }
    for (int i = 0; i < n; i++) {
        double x = z[i];
        switch (kind) {
        case 1: h[i] = x > 0 ? x : 0; if (d) d[i] = x > 0 ? 1 : 0; break;
        case 2: { double t = tanh(x); h[i] = t; if (d) d[i] = 1 - t * t; break; }
        case 3: { double s = vk_sigmoid(x); h[i] = x * s; if (d) d[i] = s * (1 + x * (1 - s)); break; }
        default: h[i] = vk_softplus(x); if (d) d[i] = vk_sigmoid(x); break;
        }
    }
}

#ifdef VK_AVX2
static inline float vk_hsum(__m256 a) {
    __m128 v = _mm_add_ps(_mm256_castps256_ps128(a), _mm256_extractf128_ps(a, 1));
    v = _mm_add_ps(v, _mm_movehl_ps(v, v));
    return _mm_cvtss_f32(_mm_add_ss(v, _mm_shuffle_ps(v, v, 1)));
}

/* zn[q] = row_q . x + c[q] for the four rows row_q = r0 + q n (n % 8 == 0), each with its own accumulator (one
   accumulator chain is bound by the FMA latency, not by the arithmetic) */
static inline void vk_dot4(const vk_w *r0, const float *x, const double *c, double *zn, int n) {
    const vk_w *r1 = r0 + n, *r2 = r1 + n, *r3 = r2 + n;
    __m256 a0 = _mm256_setzero_ps(), a1 = a0, a2 = a0, a3 = a0;
    for (int j = 0; j < n; j += 8) {
        const __m256 xv = _mm256_loadu_ps(x + j);
        a0 = _mm256_fmadd_ps(VK_LOAD8(r0 + j), xv, a0);
        a1 = _mm256_fmadd_ps(VK_LOAD8(r1 + j), xv, a1);
        a2 = _mm256_fmadd_ps(VK_LOAD8(r2 + j), xv, a2);
        a3 = _mm256_fmadd_ps(VK_LOAD8(r3 + j), xv, a3);
    }
    zn[0] = (double) vk_hsum(a0) + c[0];
    zn[1] = (double) vk_hsum(a1) + c[1];
    zn[2] = (double) vk_hsum(a2) + c[2];
    zn[3] = (double) vk_hsum(a3) + c[3];
}

/* y += g[0] row_0 + g[1] row_1 + g[2] row_2 + g[3] row_3 for the four rows row_q = r0 + q n (n % 8 == 0) */
static inline void vk_axpy4(const vk_w *r0, const float *g, float *y, int n) {
    const vk_w *r1 = r0 + n, *r2 = r1 + n, *r3 = r2 + n;
    const __m256 g0 = _mm256_set1_ps(g[0]), g1 = _mm256_set1_ps(g[1]);
    const __m256 g2 = _mm256_set1_ps(g[2]), g3 = _mm256_set1_ps(g[3]);
    for (int j = 0; j < n; j += 8) {
        __m256 a = _mm256_fmadd_ps(g0, VK_LOAD8(r0 + j), _mm256_loadu_ps(y + j));
        __m256 b = _mm256_mul_ps(g1, VK_LOAD8(r1 + j));
        a = _mm256_fmadd_ps(g2, VK_LOAD8(r2 + j), a);
        b = _mm256_fmadd_ps(g3, VK_LOAD8(r3 + j), b);
        _mm256_storeu_ps(y + j, _mm256_add_ps(a, b));
    }
}
#endif

/* zn = M x + c (M: n x n row-major, x float32, float32 accumulation); four rows at a time (vk_dot4) */
static void vk_matvec(const vk_w *M, const float *x, const double *c, double *zn, int n) {
    int i = 0;
#ifdef VK_AVX2
    if (n % 8 == 0)
        for (; i + 4 <= n; i += 4) vk_dot4(M + (size_t) i * n, x, c + i, zn + i, n);
#endif
    for (; i < n; i++) {
        const vk_w *row = M + (size_t) i * n;
        float a = 0.0f;
        #pragma omp simd reduction(+:a)
        for (int j = 0; j < n; j++) a += (float) row[j] * x[j];
        zn[i] = (double) a + c[i];
    }
}

/* y = M' g (M: n x n row-major, float32); four rows of M per pass over y (vk_axpy4) */
static void vk_matvec_t(const vk_w *M, const float *g, float *y, int n) {
    for (int j = 0; j < n; j++) y[j] = 0.0f;
    int i = 0;
#ifdef VK_AVX2
    if (n % 8 == 0)
        for (; i + 4 <= n; i += 4) vk_axpy4(M + (size_t) i * n, g + i, y, n);
#endif
    for (; i < n; i++) {
        const vk_w *row = M + (size_t) i * n;
        const float gi = g[i];
        #pragma omp simd
        for (int j = 0; j < n; j++) y[j] += gi * (float) row[j];
    }
}

vk_net *vk_net_create(int nf, int width, int nhid, int act, int exp_out, int raw, const double *W0,
                      const double *c0, const vk_w *const *W, const double *const *c, const double *wout,
                      double cout, double scale, double shift, long long fiw_n, long long fw_n) {
    vk_net *s = calloc(1, sizeof(vk_net));
    if (!s) return NULL;
    s->nf = nf; s->width = width; s->nhid = nhid; s->act = act; s->exp_out = exp_out; s->raw = raw;
    s->W0 = W0; s->c0 = c0; s->W = W; s->c = c; s->wout = wout; s->cout = cout; s->scale = scale; s->shift = shift;
    s->z = calloc((size_t) width * nhid, sizeof(double));
    s->h = calloc((size_t) width * nhid, sizeof(double));
    s->d = calloc((size_t) width * nhid, sizeof(double));
    s->g = calloc(width, sizeof(double));
    s->f = calloc(nf, sizeof(double));
    s->J = calloc((size_t) nf * 15, sizeof(double));
    s->g0 = calloc(nf, sizeof(double));
    s->h32 = calloc(width, sizeof(float));
    s->z32 = calloc(width, sizeof(float));
    s->fiw = calloc(fiw_n + 1, sizeof(long long));
    s->fw = calloc(fw_n + 1, sizeof(double));
    return s;
}

void vk_net_free(vk_net *s) {
    if (!s) return;
    free(s->z); free(s->h); free(s->d); free(s->g); free(s->f); free(s->J); free(s->g0);
    free(s->h32); free(s->z32); free(s->fiw); free(s->fw); free(s);
}

/* one hidden matrix (nhid == 2) with the gradient: the forward product zn = M x + c and the backward product
   y = M' (wout .* act'(zn)) in one pass over M, four rows at a time (a row's backward weight needs only its own
   zn: the output's derivative dphi is a common factor, applied by the caller); the activation's values and
   derivatives of the four rows into hn, dn. Half the memory traffic of the two passes for the same products. */
static void vk_fused(int act, const vk_w *M, const float *x, const double *c, const double *wout, double *zn,
                     double *hn, double *dn, float *y, int n) {
#ifdef VK_AVX2
    for (int j = 0; j < n; j++) y[j] = 0.0f;
    for (int i = 0; i < n; i += 4) {
        const vk_w *r0 = M + (size_t) i * n;
        vk_dot4(r0, x, c + i, zn + i, n);
        vk_act(act, zn + i, hn + i, dn + i, 4);
        float g[4];
        for (int q = 0; q < 4; q++) g[q] = (float) (wout[i + q] * dn[i + q]);
        vk_axpy4(r0, g, y, n);  /* the four rows are in L1 now */
    }
#else
    (void) act; (void) M; (void) x; (void) c; (void) wout; (void) zn; (void) hn; (void) dn; (void) y; (void) n;
#endif
}

/* phi at x (15); with grad != NULL also dphi/dx (15) */
double vk_net_eval(vk_net *s, const double *x, double *grad) {
    const int nf = s->nf, W_ = s->width, L = s->nhid, der = grad != NULL;
    if (s->raw) {
        memcpy(s->f, x, 15 * sizeof(double));
    } else {
        s->farg[0] = x; s->fres[0] = s->f; s->fres[1] = s->J;
        VK_FEATURES(s->farg, s->fres, (void *) s->fiw, s->fw, 0);
    }
    double *z = s->z, *h = s->h, *d = s->d;
    for (int i = 0; i < W_; i++) z[i] = s->c0[i];
    for (int j = 0; j < nf; j++) {  /* W0 stored transposed: column j of the first layer is contiguous */
        const double *col = s->W0 + (size_t) j * W_, fj = s->f[j];
        #pragma omp simd
        for (int i = 0; i < W_; i++) z[i] += col[i] * fj;
    }
    int fused = 0;
#ifdef VK_AVX2
    fused = der && L == 2 && W_ % 8 == 0;
#endif
    for (int l = 0; l < L; l++) {
        if (fused && l == 1) break;  /* the second layer's activations came with the fused products */
        vk_act(s->act, z + (size_t) l * W_, h + (size_t) l * W_, der ? d + (size_t) l * W_ : NULL, W_);
        if (l + 1 < L) {
            const double *hl = h + (size_t) l * W_;
            for (int j = 0; j < W_; j++) s->h32[j] = (float) hl[j];
            if (fused)
                vk_fused(s->act, s->W[0], s->h32, s->c[0], s->wout, z + W_, h + W_, d + W_, s->z32, W_);
            else
                vk_matvec(s->W[l], s->h32, s->c[l], z + (size_t) (l + 1) * W_, W_);
        }
    }
    const double *hL = h + (size_t) (L - 1) * W_;
    double t = s->cout;
    for (int i = 0; i < W_; i++) t += s->wout[i] * hL[i];
    t = t * s->scale + s->shift;
    double phi, dphi;
    if (s->exp_out) { phi = exp(t); dphi = phi; } else { phi = vk_softplus(t); dphi = vk_sigmoid(t); }
    if (!der) return phi;
    double *g = s->g;
    if (fused) {  /* z32 = M' (wout .* act'(z_1)): times the output's derivative */
        const double k = dphi * s->scale;
        for (int j = 0; j < W_; j++) g[j] = (double) s->z32[j] * k;
    } else {
        for (int i = 0; i < W_; i++) g[i] = s->wout[i] * dphi * s->scale;
    }
    for (int l = fused ? 0 : L - 1; l > 0; l--) {
        const double *dl = d + (size_t) l * W_;
        for (int i = 0; i < W_; i++) s->z32[i] = (float) (g[i] * dl[i]);
        vk_matvec_t(s->W[l - 1], s->z32, s->h32, W_);
        for (int j = 0; j < W_; j++) g[j] = (double) s->h32[j];
    }
    for (int i = 0; i < W_; i++) g[i] *= d[i];
    for (int j = 0; j < nf; j++) {
        const double *col = s->W0 + (size_t) j * W_;
        double a = 0.0;
        #pragma omp simd reduction(+:a)
        for (int i = 0; i < W_; i++) a += g[i] * col[i];
        s->g0[j] = a;
    }
    if (s->raw) {
        memcpy(grad, s->g0, 15 * sizeof(double));
    } else {  /* grad = J' g0, J (nf, 15) column-major as CasADi writes it */
        for (int k = 0; k < 15; k++) {
            double a = 0.0;
            for (int j = 0; j < nf; j++) a += s->J[j + (size_t) nf * k] * s->g0[j];
            grad[k] = a;
        }
    }
    return phi;
}

/* the terminal constraint at state x (12) in the box [lo, hi]: mode 0 value (smooth norm), 1 value and
   gradient (smooth norm, grad (12)), 2 the exact margin (1 - alpha) phi(eta, nu/||nu||, b) - ||nu|| */
double vk_terminal(vk_net *s, const double *x, const double *lo, const double *hi, double alpha, double eps,
                   double bmax, int mode, double *grad) {
    const double *nu = x + 6;
    double n2 = 0.0;
    for (int i = 0; i < 6; i++) n2 += nu[i] * nu[i];
    double sn = mode == 2 ? sqrt(n2) : sqrt(n2 + eps * eps);
    if (mode == 2 && sn == 0.0) return INFINITY;
    double z[15], gz[15];
    for (int i = 0; i < 3; i++) z[i] = x[3 + i];
    for (int i = 0; i < 6; i++) z[3 + i] = sn > 0 ? nu[i] / sn : 0.0;
    int clip_lo[3], clip_hi[3];
    for (int a = 0; a < 3; a++) {
        double bl = lo[a] - x[a], bh = hi[a] - x[a];
        clip_lo[a] = !(bl > -bmax); clip_hi[a] = !(bh < bmax);
        z[9 + 2 * a] = clip_lo[a] ? -bmax : bl;
        z[10 + 2 * a] = clip_hi[a] ? bmax : bh;
    }
    const double k = 1.0 - alpha;
    double phi = vk_net_eval(s, z, mode == 1 ? gz : NULL);
    if (mode != 1) return k * phi - sn;
    for (int i = 0; i < 3; i++) grad[3 + i] = k * gz[i];
    double ndg = 0.0;
    for (int i = 0; i < 6; i++) ndg += nu[i] * gz[3 + i];
    for (int i = 0; i < 6; i++) grad[6 + i] = k * (gz[3 + i] / sn - nu[i] * ndg / (sn * sn * sn)) - nu[i] / sn;
    for (int a = 0; a < 3; a++)
        grad[a] = -k * (gz[9 + 2 * a] * !clip_lo[a] + gz[10 + 2 * a] * !clip_hi[a]);
    return k * phi - sn;
}
