"""The wet restitution against the Stokes number: the literature's form
eps_wet = e_dry (1 - St_c / St) fitted to measured or simulated rebounds.

The form is linear in (e_dry, e_dry St_c) over 1 / St, so the fit is linear least squares,
exact and instant. It is the exact law of lubrication alone (`closed_forms.critical_stokes`);
gravity and the bridge's pull bend the model's curve away from it near the threshold, and the
reported errors then measure that misfit (the points of a simulation carry no noise).
"""

from __future__ import annotations

import math

import equinox as eqx
import numpy as np


class WetRestitutionFit(eqx.Module):
    """The fit of eps_wet = e_dry (1 - St_c / St) (`fit_wet_restitution`).

    - `e_dry`, `St_c`: the fitted values (`e_dry` as given, if it was held).
    - `stderr`: their standard errors (0 for a held `e_dry`), from the scatter about the form
      (no `sigma`) or from `sigma`.
    - `correlation`: between e_dry and St_c (0 when e_dry is held).
    - `rms`: the root-mean-square residual; `num_points`: the rebounds fitted (points with
      eps_wet = 0, captures, say only that St_c lies above their St, and are left out).
    """

    e_dry: float
    St_c: float
    stderr: dict
    correlation: float
    rms: float
    num_points: int
    held_e_dry: bool

    def __call__(self, St):
        """The fitted form at Stokes numbers St (0 below St_c: no rebound)."""
        St = np.asarray(St, dtype=float)
        return np.maximum(self.e_dry * (1.0 - self.St_c / St), 0.0)

    def __str__(self) -> str:
        e = "held" if self.held_e_dry else f"+- {self.stderr['e_dry']:.2g}"
        return (
            f"eps_wet = e_dry (1 - St_c / St) over {self.num_points} rebounds: "
            f"St_c = {self.St_c:.4g} +- {self.stderr['St_c']:.2g}, e_dry = {self.e_dry:.4g} "
            f"({e}), correlation {self.correlation:+.2f}, rms residual {self.rms:.2g}"
        )


def fit_wet_restitution(St, eps_wet, *, e_dry: float | None = None, sigma=None):
    """Fit eps_wet = e_dry (1 - St_c / St) to rebounds at Stokes numbers St.

    **Arguments:**

    - `St`: Stokes numbers m v / (6 pi eta R^2) (`closed_forms.stokes_number`), > 0.
    - `eps_wet`: the wet restitution v_out / v_in at each, >= 0 (0: captured, left out).
    - `e_dry`: hold the dry restitution at this value (None: fit it too).
    - `sigma`: standard deviations of eps_wet (None: estimated from the residuals).

    **Returns:** a `WetRestitutionFit`.
    """
    St = np.asarray(St, dtype=float)
    eps_wet = np.asarray(eps_wet, dtype=float)
    if St.ndim != 1 or St.shape != eps_wet.shape:
        raise ValueError(
            f"St and eps_wet must be 1-D of one length, got shapes {St.shape} and {eps_wet.shape}"
        )
    if not (np.all(np.isfinite(St)) and np.all(St > 0)):
        raise ValueError("St must be finite and positive")
    if not (np.all(np.isfinite(eps_wet)) and np.all(eps_wet >= 0)):
        raise ValueError("eps_wet must be finite and >= 0 (0 for a capture)")
    if e_dry is not None and not (0 < e_dry <= 1):
        raise ValueError(f"e_dry must lie in (0, 1], got {e_dry!r}")
    if sigma is not None:
        sigma = np.broadcast_to(np.asarray(sigma, dtype=float), St.shape)
        if not (np.all(np.isfinite(sigma)) and np.all(sigma > 0)):
            raise ValueError("sigma must be finite and positive")
    rebound = eps_wet > 0
    free = 1 if e_dry is not None else 2
    if rebound.sum() <= free:
        raise ValueError(
            f"{int(rebound.sum())} rebound(s) (eps_wet > 0): the fit needs more than {free}"
        )
    x, y = 1.0 / St[rebound], eps_wet[rebound]
    w = np.ones_like(x) if sigma is None else 1.0 / sigma[rebound]
    if e_dry is None:
        design = np.column_stack([np.ones_like(x), -x])  # y = a - b x, a = e_dry, b = a St_c
        target = y
    else:
        design = -x[:, None]
        target = y - e_dry
    coef, *_ = np.linalg.lstsq(design * w[:, None], target * w, rcond=None)
    residual = target - design @ coef
    dof = len(x) - free
    scale = np.sum((residual * w) ** 2) / dof if sigma is None else 1.0
    cov = scale * np.linalg.inv((design * w[:, None]).T @ (design * w[:, None]))
    if e_dry is None:
        a, b = coef
        jac = np.array([[1.0, 0.0], [-b / a**2, 1.0 / a]])  # (e_dry, St_c) from (a, b)
        cov_out = jac @ cov @ jac.T
        errors = np.sqrt(np.diag(cov_out))
        corr = float(cov_out[0, 1] / (errors[0] * errors[1])) if np.all(errors > 0) else 0.0
        stderr = {"e_dry": float(errors[0]), "St_c": float(errors[1])}
    else:
        a, b = e_dry, coef[0]
        stderr = {"e_dry": 0.0, "St_c": float(math.sqrt(cov[0, 0]) / a)}
        corr = 0.0
    return WetRestitutionFit(
        e_dry=float(a),
        St_c=float(b / a),
        stderr=stderr,
        correlation=corr,
        rms=float(np.sqrt(np.mean(residual**2))),
        num_points=int(len(x)),
        held_e_dry=e_dry is not None,
    )
