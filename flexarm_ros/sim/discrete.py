"""Exact zero-order-hold discretisation of a plant and its two ways to run: per sample and batch.

This module is the only place in the package that discretises or steps a plant. Both runners give
the same samples (up to rounding, ~1e-12 relative):

* :meth:`DiscretePlant.step` — one sample, one fused matrix-vector product (what the simulator node
  and any nonlinear closed loop use);
* :meth:`DiscretePlant.simulate` — a whole input sequence with BLAS matrix products: the system
  is lifted over blocks of 64 samples (block-start states by one small product per block, all
  outputs of all blocks by two large products with the observability and block-Toeplitz
  matrices). No diagonalisation, so rigid-body integrators and lightly damped modes are exact.

Timing convention (as :func:`scipy.signal.dlsim`): ``y[k] = Cd x[k] + Dd u[k]``,
``x[k+1] = Ad x[k] + Bd u[k]``, the input held constant over ``[k T, (k+1) T)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from flexarm_ros.errors import SimulationError
from flexarm_ros.model.plant import Plant, evaluate_state_space

__all__ = [
    "DiscretePlant",
    "zoh_discretise",
]

FloatArray = NDArray[np.float64]


def zoh_discretise(plant: Plant, dt: float) -> tuple[FloatArray, FloatArray]:
    """Exact ZOH discretisation ``Ad = e^{A T}``, ``Bd = ∫_0^T e^{A s} ds B``.

    Computed with one matrix exponential of the augmented matrix ``[[A, B], [0, 0]] T``
    (Van Loan), exact for defective A such as rigid-body double integrators.
    """
    if not (np.isfinite(dt) and dt > 0.0):
        msg = f"Sample time dt must be a positive finite number, got {dt!r}."
        raise SimulationError(msg)
    n, m = plant.n_states, plant.n_inputs
    aug = np.zeros((n + m, n + m))
    aug[:n, :n] = plant.A * dt
    aug[:n, n:] = plant.B * dt
    phi = scipy.linalg.expm(aug)
    return phi[:n, :n].copy(), phi[:n, n:].copy()


@dataclass(frozen=True)
class _BlockOperators:
    """Lifted (block) form of the discrete system over ``L`` samples.

    ``x[b+1] = Phi x[b] + Gamma u_b`` and ``y_b = Obs x[b] + Toep u_b`` where ``u_b`` stacks the
    ``L`` inputs of block ``b`` sample-major and ``y_b`` its ``L`` outputs.
    """

    length: int
    phi: FloatArray  # (n, n)   Ad^L
    gamma_t: FloatArray  # (L*m, n) transposed [Ad^(L-1) Bd, ..., Ad Bd, Bd]
    obs_t: FloatArray  # (n, L*p) transposed [Cd; Cd Ad; ...; Cd Ad^(L-1)]
    toep_t: FloatArray  # (L*m, L*p) transposed block-Toeplitz of Markov parameters


class DiscretePlant:
    """A plant discretised exactly (ZOH) at sample time ``dt``, with its state.

    Parameters
    ----------
    plant : Plant
        Continuous-time model (inputs m, outputs p, states n).
    dt : float
        Sample time [s] (e.g. 2e-4 for the paper's 5 kHz loop).
    x0 : array_like, optional
        Initial state (n,); zero by default.
    """

    def __init__(self, plant: Plant, dt: float, x0: ArrayLike | None = None) -> None:
        self.plant = plant
        self.dt = float(dt)
        self.Ad, self.Bd = zoh_discretise(plant, self.dt)
        self.Cd = np.array(plant.C)
        self.Dd = np.array(plant.D)
        n, m, p = plant.n_states, plant.n_inputs, plant.n_outputs
        self._n, self._m, self._p = n, m, p
        # Fused step matrix: [x_next; y] = [[Ad, Bd], [Cd, Dd]] @ [x; u].
        self._fused = np.block([[self.Ad, self.Bd], [self.Cd, self.Dd]])
        self._z = np.zeros(n + m)
        self._out = np.zeros(n + p)
        self.block_length = 64
        self._block_ops: _BlockOperators | None = None
        self.reset(x0)

    # ------------------------------------------------------------------ state
    @property
    def state(self) -> FloatArray:
        """Current state x[k] (a copy), shape (n,)."""
        return self._z[: self._n].copy()

    def reset(self, x0: ArrayLike | None = None) -> None:
        """Set the state to ``x0`` (zero by default)."""
        if x0 is None:
            self._z[: self._n] = 0.0
            return
        x = np.asarray(x0, dtype=float).ravel()
        if x.shape != (self._n,):
            msg = f"Initial state expected shape ({self._n},) but found {x.shape}."
            raise SimulationError(msg)
        if not np.all(np.isfinite(x)):
            raise SimulationError("Initial state contains NaN or infinite entries.")
        self._z[: self._n] = x

    def output(self, u: ArrayLike | float = 0.0) -> FloatArray:
        """Output ``y[k] = Cd x[k] + Dd u`` at the current state without advancing, shape (p,)."""
        if self._m == 1 and type(u) is float:  # fast path (the simulator node, every sample)
            return self.Cd @ self._z[: self._n] + self.Dd[:, 0] * u
        uu = np.broadcast_to(np.asarray(u, dtype=float), (self._m,))
        return self.Cd @ self._z[: self._n] + self.Dd @ uu

    def step(self, u: ArrayLike | float) -> FloatArray:
        """Return ``y[k] = Cd x[k] + Dd u[k]`` and advance to ``x[k+1]``.

        Parameters
        ----------
        u : float or array_like
            Input held over the sample, shape (m,) (a float for a single input).

        Returns
        -------
        ndarray
            Output y[k], shape (p,) (a view valid until the next call; copy to keep).
        """
        z = self._z
        if self._m == 1 and type(u) is float:  # fast path of the per-sample loop
            z[self._n] = u
        else:  # arrays of shape (m,) (also (1,)) and other scalars broadcast into the slot
            z[self._n :] = u
        np.dot(self._fused, z, out=self._out)
        z[: self._n] = self._out[: self._n]
        return self._out[self._n :]

    # ------------------------------------------------------------------ batch
    def _blocks(self) -> _BlockOperators:
        if self._block_ops is None:
            self._block_ops = _lift(self.Ad, self.Bd, self.Cd, self.Dd, self.block_length)
        return self._block_ops

    def simulate(
        self, u: ArrayLike, x0: ArrayLike | None = None, *, chunk_blocks: int = 2048
    ) -> FloatArray:
        """Simulate a whole input sequence with BLAS block operations; leave the final state.

        Parameters
        ----------
        u : array_like
            Inputs, shape (N,) for a single-input plant or (N, m).
        x0 : array_like, optional
            Initial state; the current state when omitted.
        chunk_blocks : int
            Blocks of ``block_length`` samples processed at once (bounds the memory).

        Returns
        -------
        ndarray
            Outputs, shape (N, p): the same samples as N calls of :meth:`step`.

        Notes
        -----
        The system is lifted over blocks of ``L`` samples: block-start states follow
        ``x[b+1] = A^L x[b] + Gamma u_b`` (one small matrix-vector product per block), and all
        outputs of all blocks come from two matrix products with the observability matrix and
        the block-Toeplitz matrix of Markov parameters. No diagonalisation is involved, so
        lightly damped and rigid-body (integrating) modes are handled exactly; the samples
        differ from :meth:`step` by rounding only.
        """
        uu = np.asarray(u, dtype=float)
        if uu.ndim == 1:
            uu = uu[:, None]
        if uu.ndim != 2 or uu.shape[1] != self._m:
            msg = f"Input sequence expected shape (N, {self._m}) but found {np.shape(u)}."
            raise SimulationError(msg)
        if not np.all(np.isfinite(uu)):
            raise SimulationError("Input sequence contains NaN or infinite samples.")
        if x0 is not None:
            self.reset(x0)
        ops = self._blocks()
        length, n, m, p = ops.length, self._n, self._m, self._p
        n_samples = uu.shape[0]
        n_full = n_samples // length
        y = np.empty((n_samples, p))
        x = self._z[:n].copy()
        phi_t = ops.phi.T
        for b0 in range(0, n_full, chunk_blocks):
            nb = min(chunk_blocks, n_full - b0)
            ublk = uu[b0 * length : (b0 + nb) * length].reshape(nb, length * m)
            drive = ublk @ ops.gamma_t  # (nb, n)
            starts = np.empty((nb, n))
            for b in range(nb):
                starts[b] = x
                x = x @ phi_t + drive[b]
            yblk = starts @ ops.obs_t + ublk @ ops.toep_t  # (nb, L*p)
            y[b0 * length : (b0 + nb) * length] = yblk.reshape(nb * length, p)
        self._z[:n] = x
        for k in range(n_full * length, n_samples):
            y[k] = self.step(uu[k])
        return y

    # -------------------------------------------------------------- responses
    def frequency_response(self, omega: ArrayLike) -> NDArray[np.complex128]:
        """Discrete frequency response ``Cd (e^{jωT} I − Ad)^-1 Bd + Dd``, shape (p, m, k)."""
        w = np.atleast_1d(np.asarray(omega, dtype=float))
        return evaluate_state_space(self.Ad, self.Bd, self.Cd, self.Dd, np.exp(1j * w * self.dt))


def _lift(ad: FloatArray, bd: FloatArray, cd: FloatArray, dd: FloatArray, length: int) -> _BlockOperators:
    """Build the lifted operators of :class:`_BlockOperators` for blocks of ``length`` samples."""
    n, m = bd.shape
    p = cd.shape[0]
    powers = [np.eye(n)]
    for _ in range(length):
        powers.append(powers[-1] @ ad)
    # Markov parameters h_0 = D, h_j = C A^(j-1) B.
    markov = [dd] + [cd @ powers[j - 1] @ bd for j in range(1, length)]
    toep = np.zeros((length * p, length * m))
    for i in range(length):
        for j in range(i + 1):
            toep[i * p : (i + 1) * p, j * m : (j + 1) * m] = markov[i - j]
    gamma = np.hstack([powers[length - 1 - j] @ bd for j in range(length)])  # (n, L*m)
    obs = np.vstack([cd @ powers[i] for i in range(length)])  # (L*p, n)
    return _BlockOperators(
        length=length,
        phi=powers[length],
        gamma_t=np.ascontiguousarray(gamma.T),
        obs_t=np.ascontiguousarray(obs.T),
        toep_t=np.ascontiguousarray(toep.T),
    )
