"""Exact lazy Adam for the one-hot layer: dense Adam's result at row-sparse cost.

Under dense Adam (``optax.adam``) every row of the one-hot layer moves on every
step, but a row outside the minibatch has gradient 0, so its motion is a fixed
function of its own moments and of the number of steps since it was last
updated. With the row last brought up to date at step ``t0`` with moments
``(m, v)``, the ``k`` zero-gradient steps ``t0+1 … t0+k`` give

    m ← β1^k m,    v ← β2^k v,
    w ← w − lr · m · Σ_{j=1..k} a_j / (ε + b_j √v),
    a_j = β1^j / (1 − β1^(t0+j)),   b_j = √β2^j / √(1 − β2^(t0+j)),

where ``1 − β^(t0+j)`` are Adam's bias corrections. This module applies that
catch-up whenever a row is read (acting, the minibatch) or updated, and to every
row whenever the full parameters are handed out (:meth:`LazyAdam.materialize`).

**The sum over skipped steps.** For a fixed row the sum is ``∫ dμ(b) / (ε + b √v)``
over the discrete measure ``μ = Σ_j a_j δ(b_j)``, whose atoms cluster in a narrow
interval (``b ∈ [0.90, 1.04]`` with the default betas once ``t0 ≥ 1000``). A
two-node Gauss quadrature of ``μ`` integrates ``1 / (ε + b s)`` to a relative
error below 2e-8 for every ``s ≥ 0`` and every ``k`` (checked in float64 when the
optimiser is built), so each element costs one square root and one division, for
any ``k``. The atoms past ``j = J`` (``(β1/√β2)^J < 1e-10``) are dropped.

**Three phases, by the global step count ``c`` before the update.**

* ``c < dense_until`` (1000 with the default betas): the bias corrections spread
  the atoms too widely for two nodes, so the layer takes ordinary dense Adam steps
  (optax's arithmetic) and every row stays current. A row no minibatch has drawn yet
  has zero moments and a zero gradient, so dense Adam leaves it as it is, bit for bit;
  given a bound on the rows drawn so far (``rows_bound``), the step updates only the
  drawn rows (:class:`DrawnRows`), not all ``S``: on a CPU the dense step streams the
  whole table and both moments through memory, and two processes doing so at once
  slowed each other down (docs/benchmarks.md, "Both cores").
* ``dense_until ≤ c ≤ bias_until`` (18 013): row-sparse steps; the quadrature of
  each row's own measure is computed from its ``J`` atoms (the bias corrections
  come from a table over steps).
* ``c > bias_until``: ``1 − β2^s`` rounds to 1 in float32, so the measure depends
  on ``k`` alone and its nodes and weights are read from a table built once in
  float64. At ``c = bias_until`` every row is brought up to date once, so that no
  later catch-up reaches back into the bias-corrected steps.

Every other parameter (the input bias and the output layer) gets ``optax.adam``, on
one vector that ``jax.flatten_util.ravel_pytree`` concatenates from those leaves (its
moments are stored so): the same arithmetic, and on this CPU about 3x faster than on the
``[500, 12]`` kernel. Why: XLA's CPU loops vectorise along the innermost axis, and the
output kernel's is its 12 actions (``bench/layout_cost.py``); a reshape does not help (XLA
moves it back), a concatenation is a real copy into the flat layout.

**Branches under vmap.** The phase is a ``lax.switch`` on the step count. Under a
vmap over seeds the state's count is a batched value and the switch would run every
branch; pass ``phase_count`` (the same count as an unbatched value, which the trainer
derives from its step number) to keep it a real branch.
"""

from __future__ import annotations

import functools
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.flatten_util import ravel_pytree

from train.optim.rows import sum_duplicate_rows

#: Relative size of the dropped tail of skipped-step terms, ``(β1/√β2)^J``.
TAIL_TOLERANCE = 1e-10
#: Largest relative error of the two-node quadrature accepted when the optimiser is built.
QUADRATURE_TOLERANCE = 1e-7

KERNEL_PATH = ("params", "input", "kernel")
#: Static phases code can be compiled for (``None``: branch at run time); see phase_starts.
PHASES = ("dense", "middle", "steady", None)
#: Drawn rows the dense phase updates per loop iteration (a multiple of the SIMD width).
DRAWN_BLOCK = 64


class RowState(NamedTuple):
    """Adam state of the one-hot kernel ``[S, H]``, kept lazily per row."""

    mu: jax.Array  # [S, H] first moments, as of each row's ``last`` step
    nu: jax.Array  # [S, H] second moments, as of each row's ``last`` step
    last: jax.Array  # [S] int32 step count at which the row's weights and moments are current


class DrawnRows(NamedTuple):
    """The rows of the one-hot kernel some minibatch has drawn, in the order first drawn.

    Only the dense phase reads it: its other rows have zero moments, which dense Adam
    keeps. Rows drawn while a step is disabled (``enabled`` False) are not recorded.
    """

    order: jax.Array  # [S] int32 the drawn rows in order; S (no row) past ``count``
    count: jax.Array  # [] int32 rows drawn
    drawn: jax.Array  # [S] bool whether each row is among them


class LazyAdamState(NamedTuple):
    count: jax.Array  # [] int32 Adam steps applied (optax's count)
    rows: RowState
    head: Any  # optax.adam state of every other leaf, raveled into one vector (ravel_pytree)
    drawn: DrawnRows


class Rows(NamedTuple):
    """Rows of the kernel and their moments, brought up to date to the current count."""

    kernel: jax.Array  # [R, H]
    mu: jax.Array  # [R, H]
    nu: jax.Array  # [R, H]


def gauss2(weights, nodes, xp=jnp):
    """Two-node Gauss quadrature of the discrete measure ``Σ_j weights_j δ(nodes_j)``.

    Reduces over the last axis. Returns ``(quad_nodes [..., 2], quad_weights [..., 2])``
    with ``Σ quad_weights f(quad_nodes)`` exact for polynomials ``f`` of degree ≤ 3.
    Written for any array module ``xp`` (numpy float64 builds the tables, jax.numpy
    float32 runs in the step). From the Jacobi matrix ``[[c, σ], [σ, c + m3/σ²]]``
    with mean ``c``, variance ``σ²`` and third central moment ``m3``: nodes
    ``c + δ ± r``, weights ``μ0 (r ∓ δ) / 2r`` with ``δ = m3 / 2σ²``, ``r = √(δ² + σ²)``.
    A measure with no mass gets zero weights; one atom gets one node.
    """
    mass = xp.sum(weights, axis=-1)
    safe_mass = xp.where(mass > 0, mass, 1.0)
    mean = xp.sum(weights * nodes, axis=-1) / safe_mass
    dev = nodes - mean[..., None]
    var = xp.sum(weights * dev * dev, axis=-1) / safe_mass
    m3 = xp.sum(weights * dev * dev * dev, axis=-1) / safe_mass
    spread = var > 1e-30
    safe_var = xp.where(spread, var, 1.0)
    delta = xp.where(spread, m3 / (2.0 * safe_var), 0.0)
    r = xp.where(spread, xp.sqrt(delta * delta + safe_var), 1.0)
    hi = xp.where(spread, mean + delta + r, mean)
    lo = mean + delta - r
    w_hi = xp.where(spread, mass * (r - delta) / (2.0 * r), mass)
    w_lo = xp.where(spread, mass * (r + delta) / (2.0 * r), 0.0)
    has_mass = mass > 0
    quad_nodes = xp.stack([xp.where(has_mass, hi, 1.0), xp.where(spread, lo, 1.0)], axis=-1)
    quad_weights = xp.stack([xp.where(has_mass, w_hi, 0.0), w_lo], axis=-1)
    return quad_nodes, quad_weights


def _skipped_sum(quad_nodes, quad_weights, sqrt_nu, eps):
    """``Σ_i W_i / (ε + B_i √v)`` for two nodes, as one division (all terms are positive)."""
    d0 = eps + quad_nodes[..., 0:1] * sqrt_nu
    d1 = eps + quad_nodes[..., 1:2] * sqrt_nu
    return (quad_weights[..., 0:1] * d1 + quad_weights[..., 1:2] * d0) / (d0 * d1)


class LazyAdam:
    """Adam (optax's arithmetic) with the one-hot kernel updated lazily and exactly.

    Attributes:
      learning_rate, b1, b2, eps: as ``optax.adam`` (``eps_root = 0``).
      window: ``J``, skipped-step terms kept per catch-up.
      dense_until: steps taken densely before the row-sparse phase starts.
      bias_until: last step whose bias correction ``1 − β2^s`` is not 1 in float32.
    """

    #: Step the head on one raveled vector (``ravel_pytree``); ``False`` keeps optax's tree of
    #: leaves, the earlier layout (``bench/train_throughput.py``'s ``ours_tree_head``).
    ravel_head = True

    def __init__(self, learning_rate: float, b1: float = 0.9, b2: float = 0.999, eps: float = 1e-8):
        if not (0.0 < b1 < 1.0 and 0.0 < b2 < 1.0 and b1 < math.sqrt(b2)):
            raise ValueError(
                f"b1={b1}, b2={b2} are out of range: lazy Adam needs 0 < b1 < sqrt(b2) < 1 "
                "(otherwise the skipped-step terms do not decay)"
            )
        self.learning_rate, self.b1, self.b2, self.eps = float(learning_rate), b1, b2, eps
        ratio = b1 / math.sqrt(b2)
        self.window = int(math.ceil(math.log(TAIL_TOLERANCE) / math.log(ratio)))
        self.dense_until = int(math.ceil(1.0 / (1.0 - b2)))
        self.bias_until = int(math.ceil(math.log(2.0**-26) / math.log(b2)))
        self._head = optax.adam(learning_rate, b1=b1, b2=b2, eps=eps)
        j = np.arange(1, self.window + 1, dtype=np.float64)
        self._q_pow = (b1**j).astype(np.float32)  # [J] β1^j
        self._u_pow = (math.sqrt(b2) ** j).astype(np.float32)  # [J] √β2^j
        steps = np.arange(self.bias_until + self.window + 2, dtype=np.float64)
        with np.errstate(divide="ignore"):
            self._inv_c1 = np.where(steps > 0, 1.0 / (1.0 - b1**steps), 0.0).astype(np.float32)
            self._inv_sqrt_c2 = np.where(steps > 0, 1.0 / np.sqrt(1.0 - b2**steps), 0.0).astype(
                np.float32
            )
        # Nodes and weights of the bias-free measure Σ_{j ≤ min(k, J)} β1^j δ(√β2^j), per k.
        k = np.arange(self.window + 1)[:, None]
        mask = j[None, :] <= k
        nodes, weights = gauss2(
            np.where(mask, b1**j, 0.0), np.broadcast_to(math.sqrt(b2) ** j, mask.shape), np
        )
        self._table_nodes = nodes.astype(np.float32)
        self._table_weights = weights.astype(np.float32)
        self.quadrature_error = _quadrature_error(
            b1, b2, eps, self.window, self.dense_until, self.bias_until
        )
        if self.quadrature_error > QUADRATURE_TOLERANCE:
            raise ValueError(
                f"b1={b1}, b2={b2}: the two-node catch-up is only accurate to "
                f"{self.quadrature_error:.1e} (allowed {QUADRATURE_TOLERANCE:.0e}); use "
                "optimizer='adam_dense' for these betas"
            )

    # -- the optimiser ----------------------------------------------------------------

    def init(self, params) -> LazyAdamState:
        kernel = _get(params, KERNEL_PATH)
        rows = RowState(
            jnp.zeros_like(kernel),
            jnp.zeros_like(kernel),
            jnp.zeros(kernel.shape[:1], jnp.int32),
        )
        head = _head_of(params)
        head = self._head.init(ravel_pytree(head)[0] if self.ravel_head else head)
        num_rows = kernel.shape[0]
        drawn = DrawnRows(
            jnp.full((num_rows,), num_rows, jnp.int32),
            jnp.zeros((), jnp.int32),
            jnp.zeros((num_rows,), bool),
        )
        return LazyAdamState(jnp.zeros((), jnp.int32), rows, head, drawn)

    def read(self, params, state: LazyAdamState, rows, phase_count=None, phase=None) -> Rows:
        """The kernel rows ``rows [R]`` and their moments as dense Adam has them now.

        ``phase`` (static, one of :data:`PHASES`) promises the phase of the count and
        compiles that phase alone, without branches; ``None`` branches at run time.
        """
        kernel = _get(params, KERNEL_PATH)
        old = Rows(kernel[rows], state.rows.mu[rows], state.rows.nu[rows])
        return self._catch_up(old, state.rows.last[rows], state.count, phase_count, phase)

    def is_steady(self, count) -> bool:
        """Whether every step from Adam step count ``count`` on is in the table phase."""
        return count >= self.bias_until + 2

    def phase_starts(self) -> tuple:
        """``((phase, first count), ...)``: the Adam step counts each phase's code is right for.

        A phase's code is right from its count up to the next phase's. ``"middle"`` runs
        the step at ``bias_until``, after which every row must be brought up to date
        (:meth:`materialize` in that phase's code); the table then holds from
        ``bias_until + 1`` on, where every row was just made current.
        """
        return (("dense", 0), ("middle", self.dense_until), ("steady", self.bias_until + 1))

    def span_phase(self, first_count, last_count):
        """Index into :data:`PHASES` of the steps with counts ``first_count … last_count``.

        ``last_count`` is the count after the last step. Code compiled for one phase has
        no branch over the full kernel: a ``lax.cond`` whose branches return the whole
        kernel and its moments can copy them on every step, which costs as much as
        dense Adam. Spans that cross a phase boundary get index 3 (run-time branches).
        """
        dense = last_count <= self.dense_until
        middle = (first_count >= self.dense_until) & (last_count <= self.bias_until)
        steady = self.is_steady(first_count)
        return jnp.where(dense, 0, jnp.where(middle, 1, jnp.where(steady, 2, 3)))

    def apply(
        self,
        params,
        state: LazyAdamState,
        rows,
        current: Rows,
        row_grads,
        head_grads,
        enabled,
        phase_count=None,
        phase=None,
        kernel_grad=None,
        rows_bound=None,
    ):
        """One Adam step; returns ``(params, state)``, both unchanged where ``enabled`` is False.

        Args:
          params: flax params with the one-hot layer at ``params["params"]["input"]["kernel"]``.
          state: :class:`LazyAdamState`.
          rows: ``[B]`` int row indices of the minibatch (repeats allowed).
          current: :meth:`read` of those rows (what the gradient was taken at).
          row_grads: ``[B, H]`` gradient with respect to ``kernel[rows]``, per sample.
          head_grads: gradient of every other leaf; the kernel entry is ignored.
          enabled: scalar bool, or the Python ``True`` where every step is known to learn
            (the steady phase), which compiles no gate.
          phase_count: the step count as an unbatched value (see the module docstring).
          phase: static; see :meth:`read`.
          kernel_grad: with ``phase="dense"``, the dense ``[S, H]`` gradient of the kernel
            in place of ``row_grads`` (then ``current`` and ``row_grads`` are unused).
          rows_bound: with ``phase="dense"`` and no ``kernel_grad``, an upper bound
            (unbatched under a vmap) on the distinct rows all minibatches so far, this
            one included, have drawn; the step then updates those rows alone (the same
            numbers: every other row keeps zero moments). A bound that is too small
            leaves drawn rows behind.
        """
        count = state.count + (1 if enabled is True else jnp.asarray(enabled, jnp.int32))
        c = state.count if phase_count is None else jnp.asarray(phase_count, jnp.int32)
        head_params = _head_of(params)
        head, head_state = self._head_step(head_params, _head_of(head_grads), state.head)
        head = gated(enabled, head, head_params)
        head_state = gated(enabled, head_state, state.head)
        kernel = _get(params, KERNEL_PATH)
        stored = (kernel, state.rows.mu, state.rows.nu, state.rows.last)

        drawn = state.drawn
        if phase == "dense" and rows_bound is not None and kernel_grad is None:
            drawn = _record_drawn(drawn, rows, enabled)
            step = (rows, row_grads, count, enabled, drawn, rows_bound)
            kernel, mu, nu, last = self._drawn_rows_step(*step, stored)
        else:
            dense = functools.partial(
                self._dense_step, state, stored, rows, row_grads, kernel_grad, count, enabled
            )
            sparse = functools.partial(
                self._sparse_step, stored, rows, current, row_grads, count, enabled
            )
            if phase == "dense":
                kernel, mu, nu, last = dense(None)
            elif phase in ("middle", "steady"):
                kernel, mu, nu, last = sparse(None)
            else:
                kernel, mu, nu, last = jax.lax.cond(c < self.dense_until, dense, sparse, None)
        params = _set(_with_head(params, head), KERNEL_PATH, kernel)
        state = LazyAdamState(count, RowState(mu, nu, last), head_state, drawn)
        if phase is not None:
            # The caller of a static phase brings every row up to date after the step at
            # bias_until (phase_starts): a branch here would copy the kernel on every step.
            return params, state
        # Leaving the bias-corrected steps, bring every row up to date once, so that the
        # table (which assumes no bias correction) never reaches back into them. c is the
        # unbatched count, so this is a real branch; an extra materialize is harmless.
        return jax.lax.cond(
            c == self.bias_until,
            lambda: self.materialize(params, state, c + 1),
            lambda: (params, state),
        )

    def _dense_step(self, state, stored, rows, row_grads, kernel_grad, count, enabled, _):
        """optax's Adam on the dense gradient: ``(kernel, mu, nu, last)``."""
        kernel = stored[0]
        if kernel_grad is not None:
            grad = kernel_grad
        else:
            grad = jnp.zeros_like(kernel).at[rows].add(row_grads)
        moments = optax.ScaleByAdamState(state.count, state.rows.mu, state.rows.nu)
        adam = optax.scale_by_adam(self.b1, self.b2, self.eps)
        update, moments = adam.update(grad, moments)
        new_kernel = optax.apply_updates(kernel, -self.learning_rate * update)
        last = jnp.full_like(state.rows.last, count)
        return gated(enabled, (new_kernel, moments.mu, moments.nu, last), stored)

    def _sparse_step(self, stored, rows, current, row_grads, count, enabled, _):
        """Adam on the minibatch's rows alone: ``(kernel, mu, nu, last)``."""
        summed = sum_duplicate_rows(rows, row_grads)
        new_rows = (*self._row_step(current, summed, count), jnp.full_like(rows, count))
        if enabled is not True:
            # A disabled step keeps what was stored, not the caught-up values.
            new_rows = gated(enabled, new_rows, tuple(x[rows] for x in stored))
        return tuple(x.at[rows].set(r) for x, r in zip(stored, new_rows, strict=True))

    def _drawn_rows_step(self, rows, row_grads, count, enabled, drawn, rows_bound, stored):
        """Dense Adam's step on the drawn rows: ``(kernel, mu, nu, last)``, ``[S, …]`` each.

        The drawn rows are updated in blocks of :data:`DRAWN_BLOCK`, as many blocks as
        ``rows_bound`` needs (an unbatched trip count keeps the loop a loop under vmap,
        updating the table in place). A row's gradient is its summed minibatch gradient,
        or 0; every drawn row takes optax's arithmetic, as under dense Adam.
        """
        num_rows = stored[0].shape[0]
        summed = sum_duplicate_rows(rows, row_grads)  # [B, H]
        bound = jnp.minimum(jnp.asarray(rows_bound, jnp.int32), num_rows)
        num_blocks = (bound + DRAWN_BLOCK - 1) // DRAWN_BLOCK

        def block(i, tables):
            slots = i * DRAWN_BLOCK + jnp.arange(DRAWN_BLOCK, dtype=jnp.int32)
            block_rows = jnp.where(slots < drawn.count, drawn.order[slots], num_rows)  # [K]
            safe = jnp.minimum(block_rows, num_rows - 1)
            old = tuple(t[safe] for t in tables)
            in_batch = block_rows[:, None] == rows[None, :]  # [K, B]
            grad = jnp.where(
                jnp.any(in_batch, axis=1)[:, None], summed[jnp.argmax(in_batch, axis=1)], 0.0
            )
            new = gated(enabled, self._row_step(Rows(*old), grad, count), old)
            # The slots past the drawn rows name row S: their writes are dropped.
            return tuple(
                t.at[block_rows].set(n, mode="drop") for t, n in zip(tables, new, strict=True)
            )

        tables = jax.lax.fori_loop(0, num_blocks, block, tuple(stored[:3]))
        return (*tables, jnp.full_like(stored[3], count))

    def _head_step(self, head_params, head_grads, head_state):
        """optax's Adam step on the head: ``(new head params, new head state)``."""
        if not self.ravel_head:
            update, head_state = self._head.update(head_grads, head_state, head_params)
            return optax.apply_updates(head_params, update), head_state
        flat_params, unravel = ravel_pytree(head_params)
        update, head_state = self._head.update(ravel_pytree(head_grads)[0], head_state, flat_params)
        return unravel(optax.apply_updates(flat_params, update)), head_state

    def materialize(self, params, state: LazyAdamState, phase_count=None, phase=None):
        """Every row brought up to date: the parameters and moments dense Adam would hold."""
        kernel = _get(params, KERNEL_PATH)
        old = Rows(kernel, state.rows.mu, state.rows.nu)
        new = self._catch_up(old, state.rows.last, state.count, phase_count, phase)
        rows = RowState(new.mu, new.nu, jnp.full_like(state.rows.last, state.count))
        return _set(params, KERNEL_PATH, new.kernel), state._replace(rows=rows)

    # -- the arithmetic ---------------------------------------------------------------

    def _row_step(self, current: Rows, grad, count):
        """optax's Adam update of the given rows, at step ``count`` (already incremented)."""
        return adam_step(
            current.kernel, grad, current.mu, current.nu, count,
            self.learning_rate, self.b1, self.b2, self.eps,
        )  # fmt: skip

    def _catch_up(self, old: Rows, last, count, phase_count, phase=None) -> Rows:
        """``old`` rows, current as of steps ``last [R]``, brought to step ``count``."""
        skipped = count - last  # [R] k
        c = count if phase_count is None else jnp.asarray(phase_count, jnp.int32)
        # Up to dense_until every row is current; the table needs every row's last step
        # past bias_until, which holds from bias_until + 2 on (see apply).
        index = jnp.where(c <= self.dense_until, 0, jnp.where(c <= self.bias_until + 1, 1, 2))

        def current(_):
            return old

        def with_nodes(nodes_weights):
            nodes, weights = nodes_weights
            sqrt_nu = jnp.sqrt(old.nu)
            total = _skipped_sum(nodes, weights, sqrt_nu, self.eps)
            kernel = old.kernel - self.learning_rate * (old.mu * total)
            k = skipped.astype(jnp.float32)[:, None]
            mu = old.mu * jnp.exp(k * math.log(self.b1))
            nu = old.nu * jnp.exp(k * math.log(self.b2))
            return Rows(kernel, mu, nu)

        def biased(_):
            return with_nodes(self._row_quadrature(last, skipped))

        def table(_):
            idx = jnp.minimum(skipped, self.window)
            return with_nodes(
                (jnp.asarray(self._table_nodes)[idx], jnp.asarray(self._table_weights)[idx])
            )

        branches = {"dense": current, "middle": biased, "steady": table}
        if phase is not None:
            return branches[phase](None)
        return jax.lax.switch(index, (current, biased, table), None)

    def _row_quadrature(self, last, skipped):
        """Gauss nodes and weights of each row's measure, with its bias corrections."""
        j = jnp.arange(1, self.window + 1, dtype=jnp.int32)
        steps = jnp.minimum(last[:, None] + j, self._inv_c1.shape[0] - 1)  # [R, J]
        keep = j[None, :] <= skipped[:, None]
        weights = jnp.where(keep, self._q_pow * jnp.asarray(self._inv_c1)[steps], 0.0)
        nodes = self._u_pow * jnp.asarray(self._inv_sqrt_c2)[steps]
        return gauss2(weights, nodes)


@functools.cache
def _quadrature_error(b1, b2, eps, window, dense_until, bias_until) -> float:
    """Worst relative error of the two-node catch-up against the exact sum (float64)."""
    sqrt_nu = np.concatenate([[0.0], np.logspace(-16, 3, 120)])
    worst = 0.0
    ks = sorted({*range(1, 30), *np.linspace(30, 3 * window, 25).astype(int)})
    for t0 in (dense_until, 2 * dense_until, bias_until, 10 * bias_until):
        for k in ks:
            j = np.arange(1, k + 1, dtype=np.float64)
            s = t0 + j
            a = b1**j / (1.0 - b1**s)
            b = math.sqrt(b2) ** j / np.sqrt(1.0 - b2**s)
            exact = np.sum(a / (eps + b * sqrt_nu[:, None]), axis=1)
            kept = j <= window
            nodes, weights = gauss2(a[kept], b[kept], np)
            approx = np.sum(weights / (eps + nodes * sqrt_nu[:, None]), axis=1)
            worst = max(worst, float(np.max(np.abs(approx - exact) / exact)))
    return worst


def adam_step(param, grad, mu, nu, count, learning_rate, b1, b2, eps):
    """optax's Adam update ``(param, mu, nu)`` at step ``count`` (already incremented).

    The one copy of Adam's arithmetic in this project outside optax itself: the lazy
    optimiser's batch rows and :mod:`train.optim.sparse_adam` both use it.
    """
    mu = (1 - b1) * grad + b1 * mu
    nu = (1 - b2) * (grad * grad) + b2 * nu
    mu_hat = mu / (1 - b1**count).astype(mu.dtype)
    nu_hat = nu / (1 - b2**count).astype(nu.dtype)
    update = mu_hat / (jnp.sqrt(nu_hat) + eps)
    return param + (-learning_rate) * update, mu, nu


def _record_drawn(drawn: DrawnRows, rows, enabled) -> DrawnRows:
    """``drawn`` with the rows ``rows [B]`` of an enabled step added, each once."""
    num_rows = drawn.drawn.shape[0]
    b = jnp.arange(rows.shape[0])
    earlier = (rows[:, None] == rows[None, :]) & (b[None, :] < b[:, None])  # [B, B]
    new = ~drawn.drawn[rows] & ~jnp.any(earlier, axis=1) & jnp.asarray(enabled)
    slots = drawn.count + jnp.cumsum(new.astype(jnp.int32)) - 1
    order = drawn.order.at[jnp.where(new, slots, num_rows)].set(rows, mode="drop")
    flags = drawn.drawn.at[jnp.where(new, rows, num_rows)].set(True, mode="drop")
    return DrawnRows(order, drawn.count + jnp.sum(new, dtype=jnp.int32), flags)


def drawn_from_moments(mu, nu) -> DrawnRows:
    """The rows with a nonzero moment, as :class:`DrawnRows` (numpy; any leading axes).

    For a state written without the drawn rows (checkpoint format 3): every row a
    minibatch drew has a nonzero moment, unless all its gradients were 0, and then the
    dense step leaves it as it is either way. ``mu``, ``nu``: ``[..., S, H]``.
    """
    mu, nu = np.asarray(mu), np.asarray(nu)
    drawn = np.any((mu != 0) | (nu != 0), axis=-1)  # [..., S]
    num_rows = drawn.shape[-1]
    count = np.sum(drawn, axis=-1, dtype=np.int32)
    order = np.argsort(~drawn, axis=-1, kind="stable").astype(np.int32)  # drawn rows first
    order = np.where(np.arange(num_rows) < count[..., None], order, num_rows).astype(np.int32)
    return DrawnRows(order, count, drawn)


def gated(enabled, new, old):
    """``new`` where ``enabled``, else ``old``; a Python ``True`` (a static promise) adds no op."""
    if enabled is True:
        return new
    return jax.tree.map(lambda n, o: jnp.where(enabled, n, o), new, old)


def _get(tree, path):
    for key in path:
        tree = tree[key]
    return tree


def _set(tree, path, value):
    if not path:
        return value
    out = dict(tree)
    out[path[0]] = _set(tree.get(path[0], {}), path[1:], value)
    return out


def _head_of(tree):
    """``tree`` without the one-hot kernel (the leaves ordinary Adam updates)."""
    inner = dict(tree["params"])
    inner["input"] = {k: v for k, v in inner["input"].items() if k != "kernel"}
    return dict(tree, params=inner)


def _with_head(params, head):
    kernel = _get(params, KERNEL_PATH)
    return _set(head, KERNEL_PATH, kernel)
