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
import subprocess
from importlib import resources

import numpy as np

from vk.compiled import compile_library, cpu_has_avx2
from vk.viability.features import N_INPUTS, casadi_features

__all__ = ["SUPPORTED_ACTIVATIONS", "CompiledNetwork"]

SUPPORTED_ACTIVATIONS = {"gelu": 0, "relu": 1, "tanh": 2, "silu": 3, "softplus": 4}


def _net_source() -> str:
    """The network's C source, the package data file ``vk/viability/compiled_network.c``."""
    return resources.files("vk.viability").joinpath("compiled_network.c").read_text(encoding="utf-8")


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


def _build(src: str):
    """The library: AVX2 + FMA code where the CPU has them (four-row blocked float32 matrix-vector products), and
    the activations' erf / exp through glibc's vector math library (libmvec) where it links; else without it
    (scalar libm, the same values within libm's and libmvec's few ulp)."""
    avx2 = cpu_has_avx2()
    flags = ["-O3", "-fPIC", "-shared", "-fopenmp-simd", *(["-mavx2", "-mfma"] if avx2 else [])]
    if avx2:
        try:
            so, _ = compile_library(src, "vk_kernel_net", flags=[*flags, "-fno-math-errno", "-DVK_MVEC"],
                                    libs=["-lmvec", "-lm"])  # fmt: skip
            return so
        except (OSError, subprocess.CalledProcessError):
            pass
    so, _ = compile_library(src, "vk_kernel_net", flags=flags, libs=["-lm"])
    return so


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
        src = feat_src + "\n#define VK_FEATURES " + (feat_name or "(void)") + "\n" + _net_source()
        if raw:
            src = src.replace("VK_FEATURES(s->farg, s->fres, (void *) s->fiw, s->fw, 0);", "")
        so = _build(src)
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
        self._W0 = np.ascontiguousarray(np.asarray(kernel._W0s, np.float64).T)  # (nf, width): columns contiguous
        self._c0 = np.ascontiguousarray(kernel._c0s, np.float64)
        hidden = kernel.layers[1:-1]
        self._W = [np.ascontiguousarray(W, np.float32) for W, _ in hidden]
        self._c = [np.ascontiguousarray(c, np.float64).reshape(-1) for _, c in hidden]
        w_out, c_out = kernel.layers[-1]
        self._wout = np.ascontiguousarray(np.asarray(w_out).reshape(-1), np.float64)
        nf, width = self._W0.shape[0], self._W0.shape[1]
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
