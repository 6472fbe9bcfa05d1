r"""PGPE, the paper's variant: one ask/tell class, numpy only, maximizing.

Policy Gradients with Parameter-based Exploration (Sehnke et al., 2010) searches with a separable
Gaussian hyper-policy :math:`\nu_\phi = \mathcal N(\mu, \operatorname{diag}\sigma^2)` over a
vector :math:`x` — a latent code ("Latent PGPE") or raw policy weights ("Parameter PGPE").
One generation, with :math:`n` = popsize / 2 symmetric pairs:

.. math::

    \varepsilon_k \sim \mathcal N(0, I), \qquad
    x_k^\pm = \mu \pm \sigma \odot \varepsilon_k, \qquad
    f_k^\pm = \text{fitness}(x_k^\pm)

Fitnesses are normalised over the population (:math:`f \leftarrow (f - \bar f) / \operatorname{std} f`,
``normalize_fitness``), and :math:`b` is their mean (0 once normalised). The gradient estimates are

.. math::

    g_\mu = \frac1n \sum_k \frac{f_k^+ - f_k^-}{2}\, \frac{\varepsilon_k}{\sigma}, \qquad
    g_{\log\sigma} = \frac1n \sum_k \Big(\frac{f_k^+ + f_k^-}{2} - b\Big)\,(\varepsilon_k^2 - 1)

(the centre gradient uses the pair's *difference*, the spread gradient the pair's *mean*: with the
difference there, the spread gradient would have zero mean and :math:`\sigma` would never learn).
With ``natural_gradient`` both are preconditioned by the inverse Fisher information of the
Gaussian, :math:`g_\mu \leftarrow \sigma^2 g_\mu`, :math:`g_{\log\sigma} \leftarrow g_{\log\sigma} / 2`
(Adam rescales each coordinate of the centre's step, so there the preconditioning matters only
as :math:`\sigma` changes over time; the spread's step is halved).

Updates: the centre takes an Adam ascent step (:math:`\beta_1 = 0.2` by default, the paper's
"momentum 0.2") with a learning rate annealed linearly from ``center_lr`` to
``center_lr * center_lr_final`` over ``generations``; the log standard deviation takes a plain
gradient-ascent step, :math:`\log\sigma \leftarrow \log\sigma + \eta_\sigma\, g_{\log\sigma}`.

Example::

    es = PGPE(np.zeros(2), **PAPER_SETTINGS["mountaincar"], seed=0)
    for _ in range(es.generations):
        x = es.ask()                       # (popsize, 2)
        es.tell([fitness(xi) for xi in x])
    es.center, es.std
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike


class PGPE:
    """Ask/tell PGPE with symmetric sampling (see the module docstring for the equations).

    Args:
        center: the initial mean :math:`\\mu` (its length is the search dimension).
        popsize: solutions per generation (even: symmetric pairs).
        std_init: initial :math:`\\sigma` (a scalar or one per dimension).
        center_lr: Adam learning rate of the centre.
        std_lr: gradient-ascent rate of :math:`\\log\\sigma`.
        generations: the planned number of generations (the annealing horizon).
        center_lr_final: the fraction of ``center_lr`` reached at the last generation (1: constant).
        beta1, beta2, epsilon: Adam's.
        natural_gradient: precondition by the inverse Fisher information.
        normalize_fitness: standardise each generation's fitnesses.
        seed: seed of the perturbations.
    """

    def __init__(self, center: ArrayLike, *, popsize: int, std_init: float | ArrayLike, center_lr: float,
                 std_lr: float = 0.1, generations: int = 100, center_lr_final: float = 1.0, beta1: float = 0.2,
                 beta2: float = 0.999, epsilon: float = 1e-8, natural_gradient: bool = False,
                 normalize_fitness: bool = True, seed: int | None = None) -> None:
        mu = np.array(center, dtype=np.float64)
        if mu.ndim != 1 or mu.size == 0 or not np.isfinite(mu).all():
            raise ValueError(f"center must be a finite 1-D vector, got shape {mu.shape}")
        if not isinstance(popsize, (int, np.integer)) or popsize < 2 or popsize % 2:
            raise ValueError(f"popsize must be an even integer >= 2 (symmetric pairs), got {popsize!r}")
        std = np.broadcast_to(np.asarray(std_init, dtype=np.float64), mu.shape).copy()
        if not (np.isfinite(std).all() and (std > 0).all()):
            raise ValueError(f"std_init must be positive and finite, got {std_init!r}")
        if not generations >= 1:
            raise ValueError(f"generations must be >= 1, got {generations!r}")
        self.center, self.log_std = mu, np.log(std)
        self.popsize, self.generations = int(popsize), int(generations)
        self.center_lr, self.std_lr, self.center_lr_final = float(center_lr), float(std_lr), float(center_lr_final)
        self.beta1, self.beta2, self.epsilon = beta1, beta2, epsilon
        self.natural_gradient, self.normalize_fitness = natural_gradient, normalize_fitness
        self.generation = 0  #: generations told so far
        self.best_solution: np.ndarray | None = None  #: the fittest solution told so far
        self.best_fitness = -np.inf
        self._rng = np.random.default_rng(seed)
        self._m, self._v = np.zeros_like(mu), np.zeros_like(mu)
        self._eps: np.ndarray | None = None

    @property
    def std(self) -> np.ndarray:
        """The current :math:`\\sigma`."""
        return np.exp(self.log_std)

    @property
    def lr(self) -> float:
        """The centre learning rate of the current generation."""
        progress = min(self.generation / max(self.generations - 1, 1), 1.0)
        return self.center_lr * (1.0 + (self.center_lr_final - 1.0) * progress)

    def ask(self) -> np.ndarray:
        """``(popsize, d)`` solutions: ``mu + sigma * eps_k`` for the first half, ``mu - sigma * eps_k``
        for the second."""
        self._eps = self._rng.standard_normal((self.popsize // 2, self.center.size))
        delta = self.std * self._eps
        return np.concatenate([self.center + delta, self.center - delta])

    def tell(self, fitness: ArrayLike) -> None:
        """Update the centre and spread from the fitnesses (higher is better) of :meth:`ask`'s solutions."""
        if self._eps is None:
            raise RuntimeError("tell() needs the solutions of a preceding ask()")
        f = np.asarray(fitness, dtype=np.float64).reshape(-1)
        if f.shape != (self.popsize,) or not np.isfinite(f).all():
            raise ValueError(f"fitness must be {self.popsize} finite numbers, got {np.asarray(fitness)!r}")
        eps, n = self._eps, self.popsize // 2
        best = int(np.argmax(f))
        if f[best] > self.best_fitness:
            sign = 1.0 if best < n else -1.0
            self.best_fitness, self.best_solution = float(f[best]), self.center + sign * self.std * eps[best % n]
        if self.normalize_fitness:
            f = (f - f.mean()) / (f.std() + 1e-12)
        plus, minus = f[:n], f[n:]
        baseline = f.mean()
        grad_mu = ((plus - minus) / 2) @ eps / n / self.std
        grad_log_std = ((plus + minus) / 2 - baseline) @ (eps**2 - 1) / n
        if self.natural_gradient:
            grad_mu, grad_log_std = grad_mu * self.std**2, grad_log_std / 2
        t = self.generation + 1  # Adam, as an ascent step
        self._m = self.beta1 * self._m + (1 - self.beta1) * grad_mu
        self._v = self.beta2 * self._v + (1 - self.beta2) * grad_mu**2
        m_hat, v_hat = self._m / (1 - self.beta1**t), self._v / (1 - self.beta2**t)
        self.center = self.center + self.lr * m_hat / (np.sqrt(v_hat) + self.epsilon)
        self.log_std = self.log_std + self.std_lr * grad_log_std
        self.generation, self._eps = t, None

    def __repr__(self) -> str:
        return (f"PGPE(d={self.center.size}, popsize={self.popsize}, generation={self.generation}/{self.generations}, "
                f"mean std={self.std.mean():.3g})")
