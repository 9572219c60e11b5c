"""The IPOPT options of every vk NLP (the VBOC labels, the MPC's reference solve, the abort OCP).

    {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
     "ipopt.tol": tol, "ipopt.max_iter": max_iter, "ipopt.<key>": value, ...}

IPOPT silent (no banner, no iteration log, no timing table), stopping at the overall
tolerance ``tol`` or after ``max_iter`` iterations; further IPOPT options by keyword
(``mu_strategy="adaptive"`` becomes ``"ipopt.mu_strategy": "adaptive"``).
"""

from __future__ import annotations

from typing import Any

__all__ = ["ipopt_options"]


def ipopt_options(tol: float, max_iter: int, **ipopt: Any) -> dict[str, Any]:
    """Options for ``casadi.nlpsol(..., "ipopt", ..., opts)`` (see the module docstring)."""
    return {
        "ipopt.print_level": 0,
        "print_time": False,
        "ipopt.sb": "yes",
        "ipopt.tol": tol,
        "ipopt.max_iter": max_iter,
        **{f"ipopt.{k}": v for k, v in ipopt.items()},
    }
