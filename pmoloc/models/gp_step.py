"""The GP's one-step prediction at many states at once, in float64 numpy, for trajectories
rolled forward through the GP (the receding-horizon controller's mean trajectory and its
particles, :mod:`pmoloc.controllers.mpc`).

Per output one ``B x N`` kernel (a GEMM for the squared distances' cross term), ``k α`` for
the mean and ``σf² − ‖L⁻¹ k‖²`` for the variance through a cached ``L⁻¹``: one GEMM per step
instead of a triangular solve (torch's small-op path for the same step took ~1.6× as long at
66 states, N = 300). Points appended online extend the Cholesky factor by rows,
``chol(K_all) = [[L, 0], [Wᵀ, S]]``, so ``L⁻¹`` is extended by the same rows,
``[[L⁻¹, 0], [−S⁻¹ Wᵀ L⁻¹, S⁻¹]]``, in ``O(k N²)`` for ``k`` new points (0.07 ms at N = 300)
instead of inverted anew (``O(N³)``, 0.9 ms).
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import solve_triangular
from scipy.linalg.lapack import dtrtri


class GPStep:
    """``step(model, m, u, variances)``: the GP's predictive mean next state (``B x E``,
    physical units) at states ``m`` (``B x E``) under commands ``u`` (``B``), and the
    predictive variances (noise included, physical units²) of the outputs ``variances``
    (``B x len(variances)``). The model's arrays are cached per model and size."""

    def __init__(self) -> None:
        self._cache: dict | None = None

    def __call__(
        self, model, m: np.ndarray, u: np.ndarray, variances: tuple[int, ...]
    ) -> tuple[np.ndarray, np.ndarray]:
        Xs, sq, alpha, sf2, inv_ls, noise, Linv = self._posterior(model, variances)
        Z = model.normalise_inputs(m, np.asarray(u, float)[:, None])  # B x D
        delta = np.empty((len(Z), len(Xs)))
        var = np.empty((len(Z), len(variances)))
        for e in range(len(Xs)):
            Zs = Z * inv_ls[e]
            K = Zs @ Xs[e].T  # B x N: ‖z − x‖² = ‖z‖² + ‖x‖² − 2 z·x
            K *= -2.0
            K += sq[e]
            K += np.einsum("ij,ij->i", Zs, Zs)[:, None]
            np.maximum(K, 0.0, out=K)
            K *= -0.5
            np.exp(K, out=K)
            K *= sf2[e]
            delta[:, e] = K @ alpha[e]
            if e in variances:
                V = K @ Linv[e].T  # B x N, rows (L⁻¹ k)ᵀ
                j = variances.index(e)
                var[:, j] = np.maximum(sf2[e] - np.einsum("ij,ij->i", V, V), 0.0) + noise[e]
        scale = model.x_scale
        return m + delta * scale, var * scale[list(variances)] ** 2

    def _posterior(self, model, variances: tuple[int, ...]):
        """The model's arrays as float64 numpy, with ``L⁻¹`` of the outputs ``variances``
        (extended by rows when points were appended to the same model)."""
        cached = self._cache
        if cached is None or cached["model"] is not model or cached["n"] != model.num_points:
            L = model.chol.numpy()  # (points appended online folded in)
            ls = model.lengthscales.numpy()
            Xs = model.train_inputs.numpy()[None] / ls[:, None, :]  # E x N x D
            old = cached if cached is not None and cached["model"] is model else None
            cached = {
                "model": model,
                "n": model.num_points,
                "L": L,
                "Linv": {},
                "arrays": (
                    Xs,
                    (Xs * Xs).sum(-1),
                    model.alpha.numpy(),
                    model.signal_var.numpy(),
                    1.0 / ls,
                    model.noise_var.numpy(),
                ),
            }
            for e, inv in ({} if old is None else old["Linv"]).items():
                n = len(inv)
                if n < L.shape[-1] and np.array_equal(L[e, :n, :n], old["L"][e]):
                    S_inv = dtrtri(L[e, n:, n:], lower=1)[0]
                    new = np.zeros_like(L[e])
                    new[:n, :n], new[n:, n:] = inv, S_inv
                    new[n:, :n] = -S_inv @ (L[e, n:, :n] @ inv)
                    cached["Linv"][e] = new
            self._cache = cached
        for e in variances:
            if e not in cached["Linv"]:
                inv, info = dtrtri(cached["L"][e], lower=1)
                if info != 0:  # a singular factor: the solve reports what is wrong
                    inv = solve_triangular(cached["L"][e], np.eye(len(inv)), lower=True)
                cached["Linv"][e] = inv
        return (*cached["arrays"], cached["Linv"])
