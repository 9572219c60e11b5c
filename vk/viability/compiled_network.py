"""The kernel at one point in compiled C: phi, dphi/dx, and the terminal constraint's h and dh/dx.

The MPC evaluates phi three times per control step at single points (the linearisation's value
and gradient, the line search, the rollout check).  :class:`vk.viability.network.Float32Network`
does it in numpy with ~30 small calls (~0.1-0.2 ms); this module does the same arithmetic in one
C call: the features (CasADi-generated C of :func:`vk.viability.features.casadi_features` and
its Jacobian), the first layer in float64, the hidden 512 x 512 layers in float32 with float32
accumulation (as the numpy evaluator; phi within ~1e-6 relative of float64), the activations
and their derivatives in float64, one backward pass, and, for the terminal constraint of
:mod:`vk.control.terminal`, the chain through d = nu/||nu||_eps and b(p) = [lo - p, hi - p]
clipped to b_max:

    h(x) = (1 - alpha) phi(eta, d, b(p)) - ||nu||_eps,    dh/dx (12).

The C is compiled once (:func:`vk.compiled.compile_library`, cached by source, compiler and
flags: AVX2 + FMA code where the CPU has them) and the weights are passed by pointer (never
copied into the source), so one library serves every kernel with the same features.  Any
failure to build falls back to the numpy evaluator with a warning (:meth:`vk.viability.kernel.Kernel.compiled`).
"""

from __future__ import annotations

import ctypes

import numpy as np

from vk.compiled import compile_library, cpu_has_avx2
from vk.viability.features import N_INPUTS, casadi_features

__all__ = ["SUPPORTED_ACTIVATIONS", "CompiledNetwork"]

SUPPORTED_ACTIVATIONS = {"gelu": 0, "relu": 1, "tanh": 2, "silu": 3, "softplus": 4}

_NET_SRC = r"""
#include <math.h>
#include <stdlib.h>
#include <string.h>

typedef struct {
    int nf, width, nhid, act, exp_out, raw;
    const double *W0, *c0, *wout;      /* W0 (width, nf) row-major, c0 (width), wout (width) */
    const float *const *W;             /* nhid - 1 hidden matrices (width, width) row-major, float32 */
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

static void vk_act(int kind, const double *z, double *h, double *d, int n) {
    for (int i = 0; i < n; i++) {
        double x = z[i];
        switch (kind) {
        case 0: { double P = 0.5 * (1.0 + erf(x * 0.70710678118654752440));
                  h[i] = x * P; if (d) d[i] = P + x * exp(-0.5 * x * x) * 0.39894228040143267794; break; }
        case 1: h[i] = x > 0 ? x : 0; if (d) d[i] = x > 0 ? 1 : 0; break;
        case 2: { double t = tanh(x); h[i] = t; if (d) d[i] = 1 - t * t; break; }
        case 3: { double s = vk_sigmoid(x); h[i] = x * s; if (d) d[i] = s * (1 + x * (1 - s)); break; }
        default: h[i] = vk_softplus(x); if (d) d[i] = vk_sigmoid(x); break;
        }
    }
}

vk_net *vk_net_create(int nf, int width, int nhid, int act, int exp_out, int raw, const double *W0,
                      const double *c0, const float *const *W, const double *const *c, const double *wout,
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
    for (int i = 0; i < W_; i++) {
        const double *row = s->W0 + (size_t) i * nf;
        double a = s->c0[i];
        for (int j = 0; j < nf; j++) a += row[j] * s->f[j];
        z[i] = a;
    }
    for (int l = 0; l < L; l++) {
        vk_act(s->act, z + (size_t) l * W_, h + (size_t) l * W_, der ? d + (size_t) l * W_ : NULL, W_);
        if (l + 1 < L) {
            const float *M = s->W[l];
            const double *hl = h + (size_t) l * W_, *cl = s->c[l];
            for (int j = 0; j < W_; j++) s->h32[j] = (float) hl[j];
            double *zn = z + (size_t) (l + 1) * W_;
            for (int i = 0; i < W_; i++) {
                const float *row = M + (size_t) i * W_;
                float a = 0.0f;
                #pragma omp simd reduction(+:a)
                for (int j = 0; j < W_; j++) a += row[j] * s->h32[j];
                zn[i] = (double) a + cl[i];
            }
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
    for (int i = 0; i < W_; i++) g[i] = s->wout[i] * dphi * s->scale;
    for (int l = L - 1; l > 0; l--) {
        const double *dl = d + (size_t) l * W_;
        for (int i = 0; i < W_; i++) s->z32[i] = (float) (g[i] * dl[i]);
        const float *M = s->W[l - 1];
        for (int j = 0; j < W_; j++) s->h32[j] = 0.0f;
        for (int i = 0; i < W_; i++) {
            const float *row = M + (size_t) i * W_;
            const float gi = s->z32[i];
            #pragma omp simd
            for (int j = 0; j < W_; j++) s->h32[j] += gi * row[j];
        }
        for (int j = 0; j < W_; j++) g[j] = (double) s->h32[j];
    }
    for (int i = 0; i < W_; i++) g[i] *= d[i];
    for (int j = 0; j < nf; j++) s->g0[j] = 0.0;
    for (int i = 0; i < W_; i++) {
        const double *row = s->W0 + (size_t) i * nf;
        for (int j = 0; j < nf; j++) s->g0[j] += g[i] * row[j];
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
"""


def _features_source(features: dict) -> tuple[str, str]:
    """(CasADi-generated C of the features and their Jacobian, the function's C name); empty for raw."""
    if features["kind"] == "raw":
        return "", ""
    import casadi as ca

    x = ca.SX.sym("x", N_INPUTS)
    F = casadi_features(x, features)
    fun = ca.Function("vk_kernel_features", [x], [F, ca.densify(ca.jacobian(F, x))])
    cg = ca.CodeGenerator("vk_kernel_features.c", {"with_header": False, "casadi_int": "long long"})
    cg.add(fun)
    return cg.dump(), "vk_kernel_features"


class CompiledNetwork:
    """phi and dphi/dx of one kernel at one point (15,) in one C call; same interface as ``Float32Network``.

    Also :meth:`terminal`: the terminal constraint h (and dh/dx) at a state in a box, the chain of
    :class:`vk.control.terminal.KernelTerminal` in the same call.  Not thread-safe (shared buffers).
    Raises OSError / CalledProcessError when the C cannot be built, ValueError for an
    unsupported activation (the caller falls back, with a warning).
    """

    def __init__(self, kernel):
        act = kernel.arch.activation
        if act not in SUPPORTED_ACTIVATIONS:
            raise ValueError(f"no compiled evaluator for activation {act!r}")
        self.kernel = kernel
        self.arch, self.meta, self.features = kernel.arch, kernel.meta, kernel.features
        feat_src, feat_name = _features_source(kernel.features)
        raw = not feat_src
        src = feat_src + "\n#define VK_FEATURES " + (feat_name or "(void)") + "\n" + _NET_SRC
        if raw:
            src = src.replace("VK_FEATURES(s->farg, s->fres, (void *) s->fiw, s->fw, 0);", "")
        flags = ["-O3", "-fPIC", "-shared", "-fopenmp-simd", *(["-mavx2", "-mfma"] if cpu_has_avx2() else [])]
        so, _ = compile_library(src, "vk_kernel_net", flags=flags, libs=["-lm"])
        self._dll = dll = ctypes.CDLL(str(so))
        fiw_n = fw_n = 0
        if not raw:
            n_iw, n_w = ctypes.c_longlong(), ctypes.c_longlong()
            arg, res = ctypes.c_longlong(), ctypes.c_longlong()
            work = getattr(dll, f"{feat_name}_work")
            work.argtypes = [ctypes.POINTER(ctypes.c_longlong)] * 4
            work(ctypes.byref(arg), ctypes.byref(res), ctypes.byref(n_iw), ctypes.byref(n_w))
            fiw_n, fw_n = n_iw.value, n_w.value
        # the weights, kept alive here: the C holds pointers to them
        self._W0 = np.ascontiguousarray(kernel._W0s, np.float64)
        self._c0 = np.ascontiguousarray(kernel._c0s, np.float64)
        hidden = kernel.layers[1:-1]
        self._W = [np.ascontiguousarray(W, np.float32) for W, _ in hidden]
        self._c = [np.ascontiguousarray(c, np.float64).reshape(-1) for _, c in hidden]
        w_out, c_out = kernel.layers[-1]
        self._wout = np.ascontiguousarray(np.asarray(w_out).reshape(-1), np.float64)
        nf, width = self._W0.shape[1], self._W0.shape[0]
        n_hid = len(hidden) + 1
        self._Wp = (ctypes.c_void_p * max(1, len(self._W)))(*[w.ctypes.data for w in self._W])
        self._cp = (ctypes.c_void_p * max(1, len(self._c)))(*[c.ctypes.data for c in self._c])
        p, i, dbl = ctypes.c_void_p, ctypes.c_int, ctypes.c_double
        dll.vk_net_create.restype = p
        dll.vk_net_create.argtypes = [
            i,
            i,
            i,
            i,
            i,
            i,
            p,
            p,
            p,
            p,
            p,
            dbl,
            dbl,
            dbl,
            ctypes.c_longlong,
            ctypes.c_longlong,
        ]
        dll.vk_net_eval.restype = dbl
        dll.vk_net_eval.argtypes = [p, p, p]
        dll.vk_terminal.restype = dbl
        dll.vk_terminal.argtypes = [p, p, p, p, dbl, dbl, dbl, i, p]
        dll.vk_net_free.argtypes = [p]
        self._h = dll.vk_net_create(
            nf, width, n_hid, SUPPORTED_ACTIVATIONS[act], int(kernel.arch.output == "exp"), int(raw),
            self._W0.ctypes.data, self._c0.ctypes.data, ctypes.cast(self._Wp, p), ctypes.cast(self._cp, p),
            self._wout.ctypes.data, float(np.asarray(c_out).reshape(-1)[0]), float(kernel.out_scale),
            float(kernel.out_shift), fiw_n, fw_n,
        )  # fmt: skip
        if not self._h:
            raise MemoryError("the compiled kernel's buffers could not be allocated")
        self._x = np.zeros(N_INPUTS)
        self._grad = np.zeros(N_INPUTS)
        self._xs, self._lo, self._hi, self._g12 = np.zeros(12), np.zeros(3), np.zeros(3), np.zeros(12)
        self._eval, self._term = dll.vk_net_eval, dll.vk_terminal
        self._px, self._pg = self._x.ctypes.data, self._grad.ctypes.data
        self._pxs, self._plo, self._phigh, self._pg12 = (
            self._xs.ctypes.data, self._lo.ctypes.data, self._hi.ctypes.data, self._g12.ctypes.data,
        )  # fmt: skip

    def _load(self, x) -> None:
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.shape != (N_INPUTS,):
            raise ValueError(f"kernel inputs must have {N_INPUTS} entries, got {x.shape}")
        self._x[:] = x

    def __call__(self, x) -> float:
        """phi at one point x (15,)."""
        self._load(x)
        return self._eval(self._h, self._px, None)

    def value_and_grad(self, x) -> tuple[float, np.ndarray]:
        """phi and dphi/dx (15,) at one point x (15,); the gradient is a fresh array."""
        self._load(x)
        phi = self._eval(self._h, self._px, self._pg)
        return phi, self._grad.copy()

    def terminal(
        self, x: np.ndarray, lo: np.ndarray, hi: np.ndarray, alpha: float, eps: float, b_max: float, mode: int
    ) -> tuple[float, np.ndarray | None]:
        """h at state x (12) in [lo, hi]: mode 0 smooth-norm value, 1 value and dh/dx (a fresh array), 2 the exact
        margin (see the module docstring)."""
        self._xs[:] = x
        self._lo[:] = lo
        self._hi[:] = hi
        v = self._term(self._h, self._pxs, self._plo, self._phigh, alpha, eps, b_max, mode, self._pg12)
        return (v, self._g12.copy()) if mode == 1 else (v, None)

    def __del__(self):
        h, self._h = getattr(self, "_h", None), None
        if h:
            self._dll.vk_net_free(h)
