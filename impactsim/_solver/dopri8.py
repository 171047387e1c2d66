"""The Dopri8 step (diffrax's Prince-Dormand 8(7) tableau), its dense output and the
step-size controller: what the fused integrators (`integrator`, the impact's phase machine)
take one step with."""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float


class _Tableau:
    """diffrax's Dopri8 tableau as numpy arrays, read on first use: importing diffrax costs
    a new process ~1 s, which a process that loads its programs (`aot`) never needs."""

    def __init__(self):
        import diffrax

        tableau = diffrax.Dopri8.tableau
        self.A = [np.asarray(a, dtype=np.float64) for a in tableau.a_lower]
        self.B = np.asarray(tableau.b_sol, dtype=np.float64)
        self.B_ERR = np.asarray(tableau.b_error, dtype=np.float64)
        # Bogacki-Shampine dense output, as diffrax ships it: (14 stages, 6 coefficients)
        self.DENSE = np.asarray(diffrax.Dopri8.interpolation_cls.eval_coeffs, dtype=np.float64)
        # the stages as one matrix: row i combines k_0 .. k_13 into stage i + 1's argument
        self.STAGE_MATRIX = np.zeros((len(self.A), len(self.A) + 1))
        for i, row in enumerate(self.A):
            self.STAGE_MATRIX[i, : len(row)] = row


@functools.cache
def _tableau() -> _Tableau:
    return _Tableau()


_SAFETY, _FACTOR_MIN, _FACTOR_MAX = 0.9, 0.2, 10.0


def _combine(coefficients, ks):
    total = None
    for c, k in zip(coefficients, ks):
        if c != 0.0:
            total = c * k if total is None else total + c * k
    return total


def _read_set(reads, n):
    """`reads` as a set of the component indices of a state of n (negative ones from the
    end; out of range an IndexError), or None where it names every component."""
    chosen = frozenset(range(n)[i] for i in reads)
    return None if len(chosen) == n else chosen


def _runs(indices, n):
    """`indices` of a state of n components as runs `(start, stop, read)` covering 0..n."""
    runs, start = [], 0
    for i in range(1, n + 1):
        if i == n or ((i in indices) != (start in indices)):
            runs.append((start, i, start in indices))
            start = i
    return runs


def _gather(x, runs, read):
    """The components of x in the runs marked `read` (or not), as one array."""
    parts = [x[..., start:stop] for start, stop, r in runs if r == read]
    if not parts:  # a field that reads nothing, or (the other side) everything
        return x[..., :0]
    return parts[0] if len(parts) == 1 else jnp.concatenate(parts, axis=-1)


def _scatter(read_part, other_part, runs):
    """The inverse of `_gather`: the full state from its read and other components."""
    parts, at = [], {True: 0, False: 0}
    for start, stop, read in runs:
        source = read_part if read else other_part
        parts.append(source[..., at[read] : at[read] + stop - start])
        at[read] += stop - start
    return parts[0] if len(parts) == 1 else jnp.concatenate(parts, axis=-1)


def _stages_unrolled(rhs, y, h, k0, args, reads=None):
    if reads is not None:  # a scalar state, or all of it read: the plain stages
        reads = _read_set(reads, y.shape[-1]) if jnp.ndim(y) > 0 else None
    if reads is None:
        ks = [k0]
        for a_row in _tableau().A:
            ks.append(rhs(y + h * _combine(a_row, ks), args))
        return ks
    # Only the components that the field reads are summed into its stage arguments. Why: a
    # state that carries quadratures (the impact's losses, 4 of its 7 components) integrates
    # components that its field never reads, and XLA formed their stage sums all the same.
    # The field's values are held apart (a barrier): XLA would otherwise fuse each stage's
    # field into every later stage that reads a part of it (the machine's step loop 4x
    # slower). The components apart take y's own value in the stage arguments.
    runs = _runs(reads, y.shape[-1])
    z, others = _gather(y, runs, True), _gather(y, runs, False)
    ks, kz = [k0], [_gather(k0, runs, True)]
    for a_row in _tableau().A:
        k = rhs(_scatter(z + h * _combine(a_row, kz), others, runs), args)
        k = jax.lax.optimization_barrier(k)
        ks.append(k)
        kz.append(_gather(k, runs, True))
    return ks


def _stages_looped(rhs, y, h, k0, args):
    matrix = jnp.asarray(_tableau().STAGE_MATRIX, y.dtype)
    ks = jnp.zeros((matrix.shape[1],) + y.shape, y.dtype).at[0].set(k0)

    def stage(i, ks):
        combined = jnp.sum(matrix[i].reshape((-1,) + (1,) * y.ndim) * ks, axis=0)
        return ks.at[i + 1].set(rhs(y + h * combined, args))

    return jax.lax.fori_loop(0, matrix.shape[0], stage, ks)


def rk_stages(rhs, y, h, k0, args, looped=False, reads=None):
    """The 14 stages of a Dopri8 step: a list (unrolled; XLA copied a stack of them in
    every event location), or stacked (14, n) when looped. FSAL: the last is rhs(y1).

    `looped`: the stages in a `fori_loop`, one copy of the field in the program instead
    of 13 (trace, lowering and XLA compile shrink), but several times slower per step
    under `vmap` (the loop blocks XLA's fusion). Even the two steps of event location,
    taken once per phase, cost an impact batch 20-50 % more run time looped (measured:
    benchmarks/README.md), so only scalar problems whose run time does not matter loop.
    """
    if looped:
        return _stages_looped(rhs, y, h, k0, args)
    return _stages_unrolled(rhs, y, h, k0, args, reads)


def rk_step(rhs, y, h, k0, args, looped=False, reads=None):
    """One Dopri8 step of size h from y (k0 = rhs(y)): (y1, error estimate, rhs(y1)).

    `reads`: the components of y that `rhs` reads (all by default); the others are only
    integrated, and their stage sums are skipped (`_stages_unrolled`; a looped step sums
    them all)."""
    ks = rk_stages(rhs, y, h, k0, args, looped, reads)
    # elementwise sums, not a matrix product: under vmap a small dot is several times slower
    y1 = y + h * _combine(_tableau().B, ks)
    err = h * _combine(_tableau().B_ERR, ks)
    return y1, err, ks[-1]


class Interpolant(eqx.Module):
    """diffrax's Dopri8 interpolant of one step, y(t + theta h), as a polynomial in theta.

    About h^6 accurate (rtol 1e-10 steps: ~1e-7), against h^9 for the step map, so it
    only finds the event time to start Newton. Its coefficients are formed once from the
    step's 14 stages; each evaluation is then a Horner sum (event location evaluates it
    tens of times). `components`: the state components to keep (all by default).
    """

    y: Float[Array, " n"]
    h: Float[Array, ""]
    coefficients: list[Float[Array, " n"]]  # highest power first, as `jnp.polyval`

    def __init__(self, y, h, ks, components=None):
        stages = list(ks)  # a list of stages, or their stack
        if components is not None:
            kept = jnp.asarray(components)
            y, stages = y[kept], [k[kept] for k in stages]
        self.y, self.h = y, h
        self.coefficients = [_combine(column, stages) for column in _tableau().DENSE.T]

    def __call__(self, theta):
        total = self.coefficients[0]
        for c in self.coefficients[1:]:
            total = total * theta + c
        return self.y + self.h * theta * total


# Up to this many components the error norm's sum is written out as additions (the states
# integrated here have 6 or 7; a long sum would only grow the program); on jax < 0.11 only
_SUM_WRITTEN_OUT = 16 if jax.__version_info__ < (0, 11) else 0


def _mean_of(squares: Float[Array, "*shape"]) -> Float[Array, ""]:
    """The mean of a state's few components. Why written out: under `vmap`, XLA's CPU
    backend hands a reduction over each member's components to a library kernel (YNNPACK),
    which took a fifth of the machine's step loop (a profile of 4096 impacts: 148 us a step,
    5 ns an element); additions fuse with the error estimate that feeds them: the forward
    pass 14 % faster on jax 0.10. On jax 0.12 the same additions made XLA run the machine's
    whole loop as one kernel on one thread: no faster, and its Jacobians 1.8x slower
    (`benchmarks/README.md`), so there the mean stays a reduction."""
    if squares.ndim != 1 or squares.shape[0] > _SUM_WRITTEN_OUT:
        return jnp.mean(squares)
    n = squares.shape[0]
    total = squares[0]
    for i in range(1, n):
        total = total + squares[i]
    return total / n


def control_step(y, y1, err, h, rejected, rtol, atol):
    """The I-controller: `(accept, next step size)` for a trial step y -> y1 of size h."""
    scale = atol + rtol * jnp.maximum(jnp.abs(y), jnp.abs(y1))
    error = jnp.sqrt(_mean_of((err / scale) ** 2))
    error = jnp.where(jnp.isfinite(error), error, jnp.inf)
    # error^(-1/8) (the step's order is 8) as three square roots: XLA's pow (exp and log in
    # float64) took 6 % of the machine's step loop, as much as an evaluation of its field
    factor = _SAFETY / jnp.sqrt(jnp.sqrt(jnp.sqrt(jnp.where(error > 0, error, 1e-10))))
    factor_max = jnp.where(rejected, 1.0, _FACTOR_MAX)
    h_next = h * jnp.clip(jax.lax.stop_gradient(factor), _FACTOR_MIN, factor_max)
    return error <= 1.0, h_next
