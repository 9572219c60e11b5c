"""Training the viability kernel in PyTorch: the network, the split, the loop, the metrics.

The torch module :class:`KernelNet` holds the same maths as :class:`vk.viability.kernel.Kernel`
(input normalisation and output transform included, as buffers), and converts to and
from it exactly.  Nothing here knows about MLflow or Ray: :mod:`vk.service.sweeps`
tracks and distributes it.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from vk.config import KernelArchConfig, TrialConfig
from vk.viability.activations import activation
from vk.viability.features import feature_matrix, n_features, physics_features
from vk.viability.kernel import Kernel

__all__ = [
    "ALPHAS",
    "DivergedError",
    "KernelNet",
    "TrainResult",
    "calibration_shift",
    "fit",
    "kernel_metrics",
    "split_ids",
]

ALPHAS = (0.0, 0.02, 0.05, 0.10)  # margins of the over-estimation metric
TRAIN, VAL, TEST = 0, 1, 2


class DivergedError(RuntimeError):
    """The training loss became NaN or infinite."""


class KernelNet(nn.Module):
    """phi(x) for x = [eta, d, b]: normalisation, MLP, output transform (see :mod:`vk.viability.kernel`)."""

    def __init__(self, arch: KernelArchConfig, in_mean, in_std, out_shift: float, out_scale: float, features=None):
        super().__init__()
        self.arch = arch
        self.features = dict(features or {"kind": "raw"})
        if self.features["kind"] != arch.features:
            raise ValueError(
                f"feature parameters {self.features['kind']!r} do not match arch.features {arch.features!r}"
            )
        self.register_buffer("in_mean", torch.as_tensor(np.asarray(in_mean), dtype=torch.float32))
        self.register_buffer("in_std", torch.as_tensor(np.asarray(in_std), dtype=torch.float32))
        # float64 scalars: a calibration shift survives export exactly (0-d tensors do not promote the batch)
        self.register_buffer("out_shift", torch.tensor(float(out_shift), dtype=torch.float64))
        self.register_buffer("out_scale", torch.tensor(float(out_scale), dtype=torch.float64))
        sizes = [n_features(self.features)] + [arch.width] * arch.depth + [1]
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in itertools.pairwise(sizes))
        self.act = activation(arch.activation).torch_module()

    def feature_values(self, x: torch.Tensor) -> torch.Tensor:
        if self.features["kind"] == "raw":
            return x
        return torch.cat([x, torch.stack(physics_features(list(x.unbind(1)), torch, self.features), dim=1)], dim=1)

    def pre_output(self, x: torch.Tensor) -> torch.Tensor:
        """t, the argument of the output transform (log phi for ``output: exp``)."""
        h = (self.feature_values(x) - self.in_mean) / self.in_std
        for layer in self.layers[:-1]:
            h = self.act(layer(h))
        return self.layers[-1](h).squeeze(-1) * self.out_scale + self.out_shift

    def transform(self, t: torch.Tensor) -> torch.Tensor:
        """phi from t: the output transform (exp or softplus)."""
        return torch.exp(t) if self.arch.output == "exp" else activation("softplus").torch_function()(t)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.transform(self.pre_output(x))

    @classmethod
    def for_data(cls, arch: KernelArchConfig, X: np.ndarray, gamma: np.ndarray, features=None) -> KernelNet:
        """A fresh network whose normalisation is fitted to the training inputs (features) and labels."""
        features = dict(features or {"kind": "raw"})
        F = feature_matrix(X, features)
        mean, std = F.mean(axis=0), F.std(axis=0)
        std = np.where(std > 1e-12, std, 1.0)
        target = np.log(gamma) if arch.output == "exp" else gamma
        return cls(arch, mean, std, float(target.mean()), float(target.std() or 1.0), features)

    def to_kernel(self, meta: dict | None = None) -> Kernel:
        sd = {k: v.detach().double().cpu().numpy() for k, v in self.state_dict().items()}
        layers = tuple((sd[f"layers.{i}.weight"], sd[f"layers.{i}.bias"]) for i in range(len(self.layers)))
        return Kernel(
            self.arch,
            layers,
            sd["in_mean"],
            sd["in_std"],
            float(sd["out_shift"]),
            float(sd["out_scale"]),
            meta or {},
            dict(self.features),
        )

    @classmethod
    def from_kernel(cls, kernel: Kernel) -> KernelNet:
        net = cls(kernel.arch, kernel.in_mean, kernel.in_std, kernel.out_shift, kernel.out_scale, kernel.features)
        with torch.no_grad():
            for layer, (W, c) in zip(net.layers, kernel.layers, strict=True):
                layer.weight.copy_(torch.as_tensor(W))
                layer.bias.copy_(torch.as_tensor(c))
        return net

    @torch.no_grad()
    def predict(self, X: np.ndarray, batch: int = 65536) -> np.ndarray:
        """phi for an (n, 15) array, in batches; float64 result."""
        self.eval()
        dtype = next(self.parameters()).dtype
        out = [self(torch.as_tensor(X[i : i + batch], dtype=dtype)) for i in range(0, len(X), batch)]
        return torch.cat(out).double().numpy() if out else np.zeros(0)


def use_threads(n: int) -> str:
    """Train on ``n`` CPU threads; returns the torch version (recorded with every trained kernel)."""
    torch.set_num_threads(n)
    return torch.__version__


def split_ids(problem_ids: np.ndarray, seed: int, val: float, test: float) -> np.ndarray:
    """TRAIN / VAL / TEST (0 / 1 / 2) per problem id, from a hash of (id, seed).

    A problem's split depends only on its id and the seed: stable when a dataset
    grows, and no problem is in two splits.
    """
    with np.errstate(over="ignore"):
        z = np.asarray(problem_ids, dtype=np.uint64) + np.uint64(seed) * np.uint64(0x9E3779B97F4A7C15)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        z = z ^ (z >> np.uint64(31))
    u = (z >> np.uint64(11)).astype(np.float64) / float(1 << 53)
    return np.where(u < test, TEST, np.where(u < test + val, VAL, TRAIN)).astype(np.int8)


def kernel_metrics(phi: np.ndarray, gamma: np.ndarray, alphas=ALPHAS) -> dict[str, float]:
    """Regression and safety metrics of predictions ``phi`` against labels ``gamma``.

    ``overest_<a>`` is the fraction of samples with (1 - a/100) phi > gamma: where the
    MPC's terminal constraint with margin a would accept a state that is not viable.
    """
    phi, gamma = np.asarray(phi, float), np.asarray(gamma, float)
    err = phi - gamma
    rel = np.abs(err) / gamma
    ss_res, ss_tot = float(np.sum(err**2)), float(np.sum((gamma - gamma.mean()) ** 2))
    out = {
        "n": float(len(gamma)),
        "rmse": float(np.sqrt(np.mean(err**2))),
        "mae": float(np.mean(np.abs(err))),
        "rel_err_mean": float(rel.mean()),
        "rel_err_median": float(np.median(rel)),
        "rel_err_p99": float(np.quantile(rel, 0.99)),
        "rel_err_max": float(rel.max()),
        "r2": 1.0 - ss_res / ss_tot if ss_tot > 0 else float("nan"),
    }
    for a in alphas:
        out[f"overest_{round(a * 100)}"] = float(np.mean((1.0 - a) * phi > gamma))
    return out


@dataclass
class TrainResult:
    net: KernelNet
    history: list[dict[str, float]]  # per epoch: epoch, train_loss, val_loss, val_rel_err_mean, lr, seconds
    best_epoch: int
    seconds: float
    calibration_shift: float = 0.0  # subtracted from log phi after training (optim.calibrate)


def _loss(kind: str, phi: torch.Tensor, t: torch.Tensor, gamma: torch.Tensor, w_over: float) -> torch.Tensor:
    if kind == "log":
        r = (torch.log(phi) if t is None else t) - torch.log(gamma)
    elif kind == "relative":
        r = (phi - gamma) / gamma
    else:
        r = phi - gamma
    sq = r * r
    if w_over != 1.0:
        sq = torch.where(phi > gamma, w_over * sq, sq)
    return sq.mean()


def fit(
    trial: TrialConfig,
    X_train: np.ndarray,
    g_train: np.ndarray,
    X_val: np.ndarray,
    g_val: np.ndarray,
    on_epoch: Callable[[dict[str, float]], None] | None = None,
    features: dict | None = None,
) -> TrainResult:
    """Train a :class:`KernelNet` for ``trial``; keeps the weights of the best validation epoch.

    ``features`` are the feature parameters (:func:`vk.viability.kernel.feature_params`) when the trial's
    architecture uses ``features: physics``.  Deterministic for a given trial seed and thread
    count.  Raises :class:`DivergedError` when the loss stops being finite.
    """
    torch.manual_seed(trial.seed)
    o = trial.optim
    if features is None and trial.model.features != "raw":
        raise ValueError(f"trial {trial.name}: features {trial.model.features!r} need feature parameters")
    net = KernelNet.for_data(trial.model, X_train, g_train, features)
    Xt, gt = torch.as_tensor(X_train, dtype=torch.float32), torch.as_tensor(g_train, dtype=torch.float32)
    Xv, gv = torch.as_tensor(X_val, dtype=torch.float32), torch.as_tensor(g_val, dtype=torch.float32)
    opt = torch.optim.Adam(net.parameters(), lr=o.lr, weight_decay=o.weight_decay)
    n = len(Xt)
    steps_per_epoch = max(1, math.ceil(n / o.batch_size))
    total = steps_per_epoch * o.epochs
    sched = None
    if o.lr_schedule == "cosine":
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=total, eta_min=o.lr * 1e-2)
    gen = torch.Generator().manual_seed(trial.seed)
    exp_out = trial.model.output == "exp"
    history: list[dict[str, float]] = []
    best, best_state, best_epoch, stale = math.inf, None, 0, 0
    t_start = time.perf_counter()
    for epoch in range(1, o.epochs + 1):
        t0 = time.perf_counter()
        net.train()
        perm = torch.randperm(n, generator=gen)
        total_loss = 0.0
        for i in range(0, n, o.batch_size):
            idx = perm[i : i + o.batch_size]
            t = net.pre_output(Xt[idx])
            phi = net.transform(t)
            loss = _loss(o.loss, phi, t if exp_out else None, gt[idx], o.overestimate_weight)
            if not torch.isfinite(loss):
                raise DivergedError(f"trial {trial.name}: loss is {loss.item()} at epoch {epoch} (lr {o.lr})")
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            if sched is not None:
                sched.step()
            total_loss += loss.item() * len(idx)
        net.eval()
        with torch.no_grad():
            tv = torch.cat([net.pre_output(Xv[i : i + 65536]) for i in range(0, len(Xv), 65536)])
            phiv = net.transform(tv)
            val_loss = _loss(o.loss, phiv, tv if exp_out else None, gv, o.overestimate_weight).item()
            val_rel = (torch.abs(phiv - gv) / gv).mean().item()
        if not math.isfinite(val_loss):
            raise DivergedError(f"trial {trial.name}: validation loss is {val_loss} at epoch {epoch}")
        row = {
            "epoch": float(epoch),
            "train_loss": total_loss / n,
            "val_loss": val_loss,
            "val_rel_err_mean": val_rel,
            "lr": opt.param_groups[0]["lr"],
            "seconds": time.perf_counter() - t0,
        }
        history.append(row)
        if on_epoch is not None:
            on_epoch(row)
        if val_loss < best:
            best, best_epoch, stale = val_loss, epoch, 0
            best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
        else:
            stale += 1
            if o.patience is not None and stale >= o.patience:
                break
    if best_state is not None:
        net.load_state_dict(best_state)
    net.eval()
    shift = 0.0
    if o.calibrate is not None:
        shift = calibration_shift(net.to_kernel()(X_val), g_val, o.calibrate_alpha, o.calibrate)
        with torch.no_grad():
            net.out_shift -= shift
    return TrainResult(net, history, best_epoch, time.perf_counter() - t_start, shift)


def calibration_shift(phi: np.ndarray, gamma: np.ndarray, alpha: float, rate: float) -> float:
    """The smallest delta >= 0 such that the share of samples with (1 - alpha) phi e^-delta > gamma is <= rate."""
    excess = np.log(phi) + np.log1p(-alpha) - np.log(gamma)  # > 0: over-estimated at margin alpha
    k = int(np.floor(rate * len(excess)))  # at most k samples may stay above
    top = np.sort(excess)[::-1]
    if k >= len(top):
        return 0.0
    return float(max(0.0, top[k] + 1e-9))
