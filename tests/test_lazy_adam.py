"""The exact lazy Adam is dense Adam: against optax in float32 and a float64 reference."""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from jax.flatten_util import ravel_pytree

from train.optim.lazy_adam import LazyAdam, gauss2
from train.optim.schedule import Phase
from train.optim.sparse_adam import SparseAdam

NUM_ROWS, WIDTH, BATCH = 300, 16, 10
LR, B1, B2, EPS = 1e-3, 0.9, 0.999, 1e-8


def make_stream(num_steps: int, seed: int = 0):
    """Row-sparse gradients ``rows [T, B]``, ``grads [T, B, H]`` covering the hard cases.

    Rows are drawn from a Zipf-like popularity (repeats within a batch are common);
    four rows are forced: row 299 only at steps 3 and 21 000, row 298 only at step 2
    (then untouched to the end), row 297 at 1 100 and 12 500 (a gap of 11 400 steps in
    the bias-corrected phase), row 296 at 17 500 and 23 000 (across its end). Magnitudes
    are log-uniform over 1e-12 … 10 and 10 % of the elements are scaled by a further
    1e-9, so that √v lands near ε.
    """
    rng = np.random.default_rng(seed)
    popularity = 1.0 / np.arange(1, NUM_ROWS - 3) ** 1.1
    rows = rng.choice(NUM_ROWS - 4, size=(num_steps, BATCH), p=popularity / popularity.sum())
    forced = ((299, (3, 21_000)), (298, (2,)), (297, (1_100, 12_500)), (296, (17_500, 23_000)))
    for row, steps in forced:
        for step in steps:
            rows[step - 1, 0] = row
    rows[::97, 1] = rows[::97, 2]  # explicit repeats
    magnitude = 10.0 ** rng.uniform(-12, 1, size=(num_steps, BATCH, 1))
    grads = magnitude * rng.standard_normal((num_steps, BATCH, WIDTH))
    grads *= np.where(rng.random(grads.shape) < 0.1, 1e-9, 1.0)
    return rows.astype(np.int32), grads


def reference_float64(rows, grads, kernel0):
    """Dense Adam in float64 numpy, optax's formulas."""
    w, m, v = kernel0.astype(np.float64), np.zeros(kernel0.shape), np.zeros(kernel0.shape)
    for t in range(1, rows.shape[0] + 1):
        g = np.zeros_like(w)
        np.add.at(g, rows[t - 1], grads[t - 1])
        m = (1 - B1) * g + B1 * m
        v = (1 - B2) * g * g + B2 * v
        w = w - LR * (m / (1 - B1**t)) / (np.sqrt(v / (1 - B2**t)) + EPS)
    return w, m, v


def params_of(kernel):
    return {
        "params": {
            "input": {"kernel": kernel, "bias": jnp.zeros(WIDTH)},
            "output": {"kernel": jnp.ones((WIDTH, 3)), "bias": jnp.zeros(3)},
        }
    }


def zero_head_grads(kernel):
    return jax.tree.map(jnp.zeros_like, params_of(kernel))


def run_dense(rows, grads, kernel0):
    opt = optax.adam(LR, b1=B1, b2=B2, eps=EPS)

    def body(carry, xs):
        kernel, state = carry
        r, g = xs
        dense = jnp.zeros_like(kernel).at[r].add(g)
        update, state = opt.update(dense, state, kernel)
        return (optax.apply_updates(kernel, update), state), None

    kernel = jnp.asarray(kernel0)
    (kernel, state), _ = jax.jit(lambda c, x: jax.lax.scan(body, c, x))(
        (kernel, opt.init(kernel)), (jnp.asarray(rows), jnp.asarray(grads, jnp.float32))
    )
    return np.asarray(kernel), np.asarray(state[0].mu), np.asarray(state[0].nu)


def run_lazy(rows, grads, kernel0, opt):
    def body(carry, xs):
        params, state = carry
        r, g = xs
        current = opt.read(params, state, r)
        params, state = opt.apply(
            params,
            state,
            r,
            current,
            g,
            zero_head_grads(params["params"]["input"]["kernel"]),
            jnp.bool_(True),
        )
        return (params, state), None

    params = params_of(jnp.asarray(kernel0))

    @jax.jit
    def run(params, xs):
        (params, state), _ = jax.lax.scan(body, (params, opt.init(params)), xs)
        return opt.materialize(params, state)

    params, state = run(params, (jnp.asarray(rows), jnp.asarray(grads, jnp.float32)))
    kernel = params["params"]["input"]["kernel"]
    return np.asarray(kernel), np.asarray(state.rows.mu), np.asarray(state.rows.nu), state


def run_sparse(rows, grads, kernel0):
    opt = SparseAdam(LR, B1, B2, EPS)

    def body(carry, xs):
        params, state = carry
        r, g = xs
        head = zero_head_grads(params["params"]["input"]["kernel"])
        return opt.apply(params, state, r, g, head, jnp.bool_(True)), None

    params = params_of(jnp.asarray(kernel0))
    run = jax.jit(lambda p, xs: jax.lax.scan(body, (p, opt.init(p)), xs)[0])
    params, _ = run(params, (jnp.asarray(rows), jnp.asarray(grads, jnp.float32)))
    return np.asarray(params["params"]["input"]["kernel"])


@pytest.fixture(scope="module")
def trajectories():
    num_steps = 24_000
    rows, grads = make_stream(num_steps)
    kernel0 = np.random.default_rng(1).normal(0, 0.05, (NUM_ROWS, WIDTH)).astype(np.float32)
    opt = LazyAdam(LR, B1, B2, EPS)
    assert opt.dense_until < 1_100 < 12_500 < 17_500 < opt.bias_until < 21_000 < num_steps
    return {
        "f64": reference_float64(rows, grads, kernel0),
        "dense": run_dense(rows, grads, kernel0),
        "lazy": run_lazy(rows, grads, kernel0, opt),
        "sparse": run_sparse(rows, grads, kernel0),
        "rows": rows,
    }


def test_lazy_is_as_close_to_float64_as_dense_float32(trajectories):
    ref = trajectories["f64"]
    for i, name in enumerate(("kernel", "mu", "nu")):
        dense = np.max(np.abs(trajectories["dense"][i] - ref[i]))
        lazy = np.max(np.abs(trajectories["lazy"][i] - ref[i]))
        print(f"{name}: max |float32 dense - float64| = {dense:.3e}, lazy = {lazy:.3e}")
        assert lazy <= 2.0 * dense, (name, lazy, dense)
    # Skipped steps matter: the no-catch-up SparseAdam on the same stream is far off.
    sparse = np.max(np.abs(trajectories["sparse"] - ref[0]))
    lazy = np.max(np.abs(trajectories["lazy"][0] - ref[0]))
    print(f"kernel: sparse_adam (no catch-up) = {sparse:.3e}")
    assert sparse > 100 * lazy


def test_forced_rows_follow_dense_adam(trajectories):
    ref = trajectories["f64"][0]
    lazy = trajectories["lazy"][0]
    for row in (296, 297, 298, 299):
        np.testing.assert_allclose(lazy[row], ref[row], rtol=0, atol=1e-6)


def test_count_and_last_steps(trajectories):
    state = trajectories["lazy"][3]
    assert int(state.count) == 24_000
    np.testing.assert_array_equal(np.asarray(state.rows.last), 24_000)


def test_gauss2_is_exact_for_cubics():
    rng = np.random.default_rng(0)
    w, x = rng.random((5, 30)), rng.uniform(0.9, 1.1, (5, 30))
    nodes, weights = gauss2(w, x, np)
    for p in range(4):
        np.testing.assert_allclose(np.sum(weights * nodes**p, -1), np.sum(w * x**p, -1), rtol=1e-12)
    # One atom and no mass are handled.
    nodes, weights = gauss2(
        np.array([[2.0, 0.0], [0.0, 0.0]]), np.array([[1.5, 1.0], [1.0, 1.0]]), np
    )
    np.testing.assert_allclose(np.sum(weights * nodes, -1), [3.0, 0.0])


def test_unsupported_betas_are_refused():
    with pytest.raises(ValueError, match="b1"):
        LazyAdam(1e-3, b1=0.99, b2=0.9)
    with pytest.raises(ValueError, match="adam_dense"):
        LazyAdam(1e-3, b1=0.5, b2=0.9)


def test_phase_thresholds_of_the_paper_betas():
    opt = LazyAdam(1e-4)
    assert opt.dense_until == 1000
    assert 0.999**opt.bias_until < 2.0**-26 < 0.999 ** (opt.bias_until - 1)
    assert (0.9 / math.sqrt(0.999)) ** opt.window < 1e-10
    assert opt.quadrature_error < 1e-7


# -- trainer level: the quick preset with "adam" (lazy) and "adam_dense" (optax) ----------


@functools.cache
def _compiled_quick(optimizer: str, train_every: int = 1):
    from train.algos.dqn import make_chunk
    from train.config import preset

    cfg = preset(
        "quick", num_episodes=1, chunk_episodes=1, optimizer=optimizer, train_every=train_every
    )
    init, run = make_chunk(cfg)
    jitted = jax.jit(jax.vmap(run, in_axes=(0, None, None)), static_argnums=1)
    return cfg, jax.jit(jax.vmap(init)), jitted


def _quick_episode(
    optimizer: str, start_episode: int, perturbation: float = 0.0, train_every: int = 1
):
    """One episode of the quick preset: episode 0, or a later one after episode 0.

    For a later episode the Adam step count jumps to the one that episode has in a real
    run (``continue_at``). ``perturbation`` scales every parameter by
    ``1 + perturbation`` before the measured episode.
    """
    from train.algos.dqn import continue_at, seed_keys

    cfg, init, jitted = _compiled_quick(optimizer, train_every)

    def perturbed(carry):
        return carry.replace(params=jax.tree.map(lambda x: x * (1 + perturbation), carry.params))

    if not start_episode:
        if not perturbation:
            return _first_quick_episode(optimizer, train_every)
        return jitted(perturbed(init(seed_keys(0, 2))), 1, 0)
    carry = continue_at(cfg, _first_quick_episode(optimizer, train_every)[0], start_episode)
    return jitted(perturbed(carry), 1, start_episode)


@functools.cache
def _first_quick_episode(optimizer: str, train_every: int = 1):
    """Episode 0 from the seeds' initial carries, computed once per optimiser for every case."""
    from train.algos.dqn import seed_keys

    _, init, jitted = _compiled_quick(optimizer, train_every)
    return jitted(init(seed_keys(0, 2)), 1, 0)


def _param_distance(a, b):
    """Largest difference of any parameter, relative to its leaf's largest magnitude."""
    return max(
        float(np.max(np.abs(np.asarray(x) - np.asarray(y))) / np.max(np.abs(np.asarray(y))))
        for x, y in zip(jax.tree.leaves(a.params), jax.tree.leaves(b.params), strict=True)
    )


def _assert_same_metrics(lazy, dense):
    for name in ("loss", "team_reward", "episode_reward"):
        np.testing.assert_allclose(lazy[1][name], dense[1][name], rtol=1e-5, err_msg=name)


def _compare(start_episode, train_every: int = 1):
    lazy = _quick_episode("adam", start_episode, train_every=train_every)
    dense = _quick_episode("adam_dense", start_episode, train_every=train_every)
    wobble = _quick_episode("adam_dense", start_episode, 1.2e-7, train_every)
    _assert_same_metrics(lazy, dense)
    distance = _param_distance(lazy[0], dense[0])
    float32_distance = _param_distance(wobble[0], dense[0])
    print(
        f"start {start_episode}: lazy vs dense {distance:.2e}, dense vs 1-ulp dense "
        f"{float32_distance:.2e}"
    )
    return lazy, distance, float32_distance


def test_first_quick_episode_is_dense_adams():
    """The first episode is in the dense phase (optax's Adam on the dense gradient).

    Losses and rewards agree to 1e-5. The parameters agree to 1e-5 where both programs
    round alike; this preset's training amplifies a one-ulp difference (measured beside,
    as ``dense vs 1-ulp dense``), so the bound is the larger of 1e-5 and that.
    """
    _, distance, float32_distance = _compare(0)
    assert distance <= max(1e-5, 2 * float32_distance)


@pytest.mark.parametrize(
    "start_episode",
    [5, 90, 100],  # counts 991 (into the row-sparse phase), 17 991 (across the table
    # switch at 18 013) and 19 991 (table only)
)
def test_quick_episode_across_the_lazy_phases_is_dense_adams(start_episode):
    """Losses and rewards agree to 1e-5; parameters as closely as float32 allows.

    Past the first episodes the quick preset's training amplifies rounding: dense Adam
    itself, restarted from parameters scaled by 1 + 1.2e-7 (one float32 ulp), ends the
    episode up to 1e-3 (relative) away from its unperturbed run. Lazy Adam must stay
    within a few times that distance of dense Adam.
    """
    lazy, distance, float32_distance = _compare(start_episode)
    assert distance <= max(1e-5, 4 * float32_distance)
    count = int(np.asarray(lazy[0].opt_state.count).ravel()[0])
    assert count == start_episode * 200 + 200 - 9
    assert count > LazyAdam(1e-3).dense_until


@pytest.mark.parametrize(
    "start_episode",
    [0, 25, 360],  # with K = 4: counts 0 (dense), 1 248 (row-sparse) and 17 998 (across
    # the table switch at 18 013)
)
def test_training_every_fourth_step_keeps_lazy_adam_exact(start_episode):
    """``train_every=4``: the lazy optimiser's phases and row bound follow the sparser count."""
    from train.optim.schedule import learn_count

    lazy, distance, float32_distance = _compare(start_episode, train_every=4)
    assert distance <= max(1e-5, 4 * float32_distance)
    count = int(np.asarray(lazy[0].opt_state.count).ravel()[0])
    assert count == int(learn_count((start_episode + 1) * 200, 10, 4))
    assert count == ((start_episode + 1) * 200 - 9 + 3) // 4


def _gap_stream(num_steps: int):
    """Row 0 in every batch; rows 1..40 once each, at steps spread over every phase."""
    rng = np.random.default_rng(3)
    touches = np.linspace(2, num_steps - 2, 40).astype(int)
    rows = np.zeros((num_steps, BATCH), np.int32)
    grads = np.zeros((num_steps, BATCH, WIDTH))
    grads[:, 0] = rng.standard_normal((num_steps, WIDTH))
    for i, step in enumerate(touches):
        rows[step - 1, 1] = i + 1
        grads[step - 1, 1] = rng.standard_normal(WIDTH)
    return rows, grads, len(touches)


def test_the_catch_up_of_a_skipped_row_is_float32_exact():
    """A row touched once and then skipped is, at the end, float64's to a few ulps.

    From a zero kernel the displacement is all there is, so float32 resolves it to
    ~6e-8 relative. The median relative error is 7e-8 (dense float32: 9e-7, from
    thousands of roundings); an error of 1e-6 injected into the catch-up sum
    (``total * (1 + 1e-6)`` in ``LazyAdam._catch_up``) raises it to 9e-7 and fails.
    """
    rows, grads, touched = _gap_stream(24_000)
    kernel0 = np.zeros((NUM_ROWS, WIDTH), np.float32)
    ref = reference_float64(rows, grads, kernel0)[0][1 : touched + 1]
    lazy = run_lazy(rows, grads, kernel0, LazyAdam(LR, B1, B2, EPS))[0][1 : touched + 1]
    relative = np.abs(lazy - ref) / np.abs(ref)
    assert np.median(relative) <= 3e-7, np.median(relative)


def _dots(fn, *args):
    jaxpr = jax.make_jaxpr(fn)(*args)
    found = []

    def walk(j):
        for eqn in j.eqns:
            if eqn.primitive.name == "dot_general":
                found.append(eqn.params["precision"])
            for value in eqn.params.values():
                inner = getattr(value, "jaxpr", value)
                if hasattr(inner, "eqns"):
                    walk(inner)

    walk(jaxpr.jaxpr)
    return found


@pytest.mark.parametrize("phase", ["steady", "middle", None])
def test_the_row_sums_hold_no_reduced_precision_matmul(phase):
    """A GPU runs a default-precision matmul in TF32; the optimisers' row sums have none."""
    rows = jnp.array([3, 3, 5, 7, 3, 1, 1, 0, 9, 2], jnp.int32)
    grads = jnp.ones((BATCH, WIDTH))
    params = params_of(jnp.zeros((NUM_ROWS, WIDTH)))
    lazy = LazyAdam(LR, B1, B2, EPS)
    state = lazy.init(params)

    def apply(params, state, rows, grads):
        current = lazy.read(params, state, rows, phase_count=state.count, phase=phase)
        head = zero_head_grads(params["params"]["input"]["kernel"])
        return lazy.apply(params, state, rows, current, grads, head, True, state.count, phase=phase)

    assert _dots(apply, params, state, rows, grads) == []
    sparse = SparseAdam(LR, B1, B2, EPS)
    head = zero_head_grads(params["params"]["input"]["kernel"])
    sparse_dots = _dots(
        lambda p, s: sparse.apply(p, s, rows, grads, head, jnp.bool_(True)),
        params,
        sparse.init(params),
    )
    assert sparse_dots == []


def test_a_non_finite_gradient_stays_in_its_own_row():
    from train.optim.rows import sum_duplicate_rows

    rows = jnp.array([3, 3, 5, 7, 3, 1, 1, 0, 9, 2], jnp.int32)
    grads = jnp.ones((BATCH, WIDTH)).at[2, 0].set(jnp.inf).at[5, 1].set(jnp.nan)
    summed = np.asarray(sum_duplicate_rows(rows, grads))
    bad = np.isin(np.asarray(rows), [5, 1])
    assert np.isinf(summed[2, 0]) and np.isnan(summed[5:7, 1]).all()
    assert np.isfinite(summed[~bad]).all()
    np.testing.assert_array_equal(summed[[0, 1, 4], 0], 3.0)  # row 3, drawn three times


def test_a_program_compiles_the_phases_its_episodes_reach():
    from train.algos.dqn import episode_plan, make_learner
    from train.config import preset

    def phases(name, **kw):
        cfg = preset(name, **kw)
        return episode_plan(make_learner(cfg), 0, cfg.num_episodes).phases

    # 8 x 50 steps: Adam steps 0..391, all before the row-sparse phase (step 1000).
    assert phases("tiny", num_episodes=8, env_overrides={"episode_length": 50}) == ("dense",)
    # 14 x 150 steps: dense, then row-sparse from Adam step 1000 (in episode 6) on.
    tiny_long = phases("tiny", num_episodes=14, env_overrides={"episode_length": 150})
    assert tiny_long == ("dense", "middle")
    # The paper's first episode (2000 steps) already crosses step 1000; it reaches the table.
    assert phases("paper") == ("dense", "middle", "steady")
    assert phases("tiny", optimizer="adam_dense") == (None,)  # one phase: no branches
    late = episode_plan(make_learner(preset("paper")), 20, 30)  # Adam steps past 39 991
    assert late.phases == ("steady",)


def test_an_episode_across_the_table_switch_plays_as_the_run_time_branches():
    """Each phase's loop, and every row brought up to date between them, as one branching step.

    Episode 180 of the tiny preset holds Adam steps 17 991 … 18 090, across the switch
    to the table at 18 013. The trainer plays it as one loop per phase; the reference
    plays every step in the code that branches on the count at run time (``phase=None``).
    They agree to float32 rounding.
    """
    from train.algos import dqn as L
    from train.config import preset

    # 21 x 21 lattice points, 1 764 states: most rows are not read in an episode.
    cfg = preset(
        "tiny", num_episodes=182, chunk_episodes=1, env_overrides={"lattice_spacing_m": 25.0}
    )
    learner = L.make_learner(cfg)
    init, run = L.make_chunk(cfg)
    carry = jax.jit(lambda k: run(init(k), 1, 0, episodes=(0, 1))[0])(jax.random.key(3))
    carry = L.continue_at(cfg, carry, 180)
    branch = Phase(learner.optimizer, learner.schedule)  # the run-time branch, phase None
    record = L.record_shape(learner, carry, branch)

    def branching(carry):
        zeros = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), record)
        steps = 180 * 100 + jnp.arange(100, dtype=jnp.int32)
        body = functools.partial(L.accumulate, learner, code=branch)
        (carry, sums), _ = jax.lax.scan(body, (carry, zeros), steps)
        return L.up_to_date(learner, carry, branch.at(181 * 100)), sums

    phased, metrics = jax.jit(lambda c: run(c, 1, 180))(carry)
    reference, sums = jax.jit(branching)(carry)
    plan = L.episode_plan(learner, 180, 181)
    assert plan.phases == ("middle", "steady")
    # Without the chunk's closing materialization: every row current as of the switch.
    episode = functools.partial(L.run_episode, learner, plan=plan, record=record)
    last = np.asarray(jax.jit(episode)(carry, jnp.int32(180))[0].opt_state.rows.last)
    bias_until = LazyAdam(cfg.learning_rate).bias_until
    assert last.min() == bias_until + 1 and (last == bias_until + 1).mean() > 0.5
    np.testing.assert_array_equal(np.asarray(phased.opt_state.rows.last), 18_091)
    np.testing.assert_array_equal(phased.opt_state.count, reference.opt_state.count)
    for a, b in zip(jax.tree.leaves(phased.params), jax.tree.leaves(reference.params), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(metrics["episode_reward"][0], sums["episode_reward"], rtol=1e-5)


def test_the_raveled_head_keeps_the_leaf_order_the_format_2_migration_assumes():
    tree = {"b": jnp.arange(3.0), "a": {"k": jnp.arange(6.0).reshape(2, 3) + 10}}
    flat, unravel = ravel_pytree(tree)
    # jax.tree.leaves order: dict keys sorted, so "a" (the [2, 3] leaf) comes first.
    np.testing.assert_array_equal(flat, [10, 11, 12, 13, 14, 15, 0, 1, 2])
    back = unravel(flat)
    assert jax.tree.all(jax.tree.map(lambda x, y: bool((x == y).all()), tree, back))


class TreeHeadLazyAdam(LazyAdam):
    ravel_head = False  # the earlier layout (bench/train_throughput.py's ours_tree_head)


@pytest.mark.parametrize("opt_class", [LazyAdam, TreeHeadLazyAdam])
def test_the_head_is_stepped_as_optax_adam_steps_it(opt_class):
    # The head (raveled, or as a tree) takes optax's arithmetic: compare one step per
    # leaf with optax.adam on the tree (rounding may differ in the last place, not more).
    kernel = jnp.linspace(-1.0, 1.0, 4 * WIDTH).reshape(4, WIDTH)
    params = params_of(kernel)
    grads = jax.tree.map(
        lambda x: jnp.cos(jnp.arange(x.size, dtype=x.dtype)).reshape(x.shape), params
    )
    opt = opt_class(LR, b1=B1, b2=B2, eps=EPS)
    state = opt.init(params)
    rows = jnp.array([1, 2])
    new, _ = opt.apply(
        params,
        state,
        rows,
        opt.read(params, state, rows),
        grads["params"]["input"]["kernel"][rows],
        grads,
        True,
        phase="dense",
        kernel_grad=grads["params"]["input"]["kernel"],
    )
    tx = optax.adam(LR, b1=B1, b2=B2, eps=EPS)
    updates, _ = tx.update(grads, tx.init(params), params)
    expected = optax.apply_updates(params, updates)
    for leaf in (("input", "bias"), ("output", "kernel"), ("output", "bias")):
        got, want = new["params"][leaf[0]][leaf[1]], expected["params"][leaf[0]][leaf[1]]
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-9, err_msg=str(leaf))


# -- the dense phase on the drawn rows -------------------------------------------------


def _dense_steps(rows, grads, enabled, rows_bound):
    """Dense-phase steps of LazyAdam (``phase="dense"``), with or without a rows bound."""
    opt = LazyAdam(LR, B1, B2, EPS)
    kernel0 = np.random.default_rng(3).normal(0, 0.05, (NUM_ROWS, WIDTH)).astype(np.float32)

    def body(carry, xs):
        params, state = carry
        r, g, on = xs
        count = state.count  # unbatched here: no vmap
        current = opt.read(params, state, r, count, "dense")
        head = zero_head_grads(params["params"]["input"]["kernel"])
        bound = None if rows_bound is None else rows_bound(count)
        params, state = opt.apply(
            params, state, r, current, g, head, on, count, "dense", rows_bound=bound
        )
        return (params, state), None

    params = params_of(jnp.asarray(kernel0))
    xs = (jnp.asarray(rows), jnp.asarray(grads, jnp.float32), jnp.asarray(enabled))
    run = jax.jit(lambda p, xs: jax.lax.scan(body, (p, opt.init(p)), xs)[0])
    params, state = run(params, xs)
    return kernel0, np.asarray(params["params"]["input"]["kernel"]), state


def test_the_dense_phase_on_the_drawn_rows_is_dense_adam():
    # 400 steps whose batches draw from a growing range of rows (as a filling memory
    # does), repeats and disabled steps included; the bound is the rows drawable so far.
    num_steps = 400
    rng = np.random.default_rng(5)
    rows = np.stack([rng.integers(0, min(NUM_ROWS, 4 + t // 2), BATCH) for t in range(num_steps)])
    rows[::7, 1] = rows[::7, 0]
    scale = 10.0 ** rng.uniform(-6, 0, (num_steps, BATCH, 1))
    grads = scale * rng.standard_normal((num_steps, BATCH, WIDTH))
    enabled = rng.random(num_steps) > 0.1
    kernel0, dense, dense_state = _dense_steps(rows, grads, enabled, None)
    bound = lambda count: jnp.minimum(4 + count, NUM_ROWS)  # noqa: E731  >= rows seen so far
    _, drawn, drawn_state = _dense_steps(rows, grads, enabled, bound)
    seen = np.unique(rows[enabled])
    unseen = np.setdiff1d(np.arange(NUM_ROWS), seen)
    assert len(unseen) > 50  # the test has rows no minibatch drew
    np.testing.assert_array_equal(drawn[unseen], kernel0[unseen])  # untouched, bit for bit
    np.testing.assert_array_equal(dense[unseen], kernel0[unseen])
    # The drawn rows take dense Adam's arithmetic; compiled in other code, a step may
    # round differently in the last place (about 4e-9 at the kernel's scale of 0.05).
    np.testing.assert_allclose(drawn, dense, rtol=1e-6, atol=1e-8)
    assert np.max(np.abs(drawn[seen] - kernel0[seen])) > 1e-2  # and they did move
    for name in ("mu", "nu"):
        got, want = getattr(drawn_state.rows, name), getattr(dense_state.rows, name)
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=0, err_msg=name)
    np.testing.assert_array_equal(drawn_state.rows.last, dense_state.rows.last)
    assert int(drawn_state.count) == int(dense_state.count) == int(enabled.sum())
    # The record: each drawn row once, in the order first drawn, nothing from disabled steps.
    order = np.asarray(drawn_state.drawn.order)
    count = int(drawn_state.drawn.count)
    first_drawn = list(dict.fromkeys(rows[enabled].ravel().tolist()))
    assert order[:count].tolist() == first_drawn
    assert (order[count:] == NUM_ROWS).all()
    np.testing.assert_array_equal(np.flatnonzero(drawn_state.drawn.drawn), np.sort(seen))


def test_a_bound_too_small_leaves_drawn_rows_behind():
    # The bound is a promise the trainer keeps (train.optim.interface.LazyRows.rows_bound);
    # this shows that the drawn-rows step depends on it, so the test above tests it.
    rows = np.tile(np.arange(BATCH * 20).reshape(20, BATCH), (3, 1))
    grads = np.ones((rows.shape[0], BATCH, WIDTH))
    enabled = np.ones(rows.shape[0], bool)
    _, dense, _ = _dense_steps(rows, grads, enabled, None)
    _, short, _ = _dense_steps(rows, grads, enabled, lambda count: jnp.int32(BATCH))
    assert np.max(np.abs(short - dense)) > 1e-4


def test_drawn_rows_are_rebuilt_from_the_moments():
    from train.optim.lazy_adam import drawn_from_moments

    mu = np.zeros((2, 5, 3), np.float32)
    nu = np.zeros((2, 5, 3), np.float32)
    mu[0, 3, 1], nu[0, 1, 2], mu[1, 4, 0] = 1.0, 2.0, -1.0
    order, count, drawn = drawn_from_moments(mu, nu)
    assert count.tolist() == [2, 1]
    assert order.tolist() == [[1, 3, 5, 5, 5], [4, 5, 5, 5, 5]]
    assert drawn.tolist() == [[False, True, False, True, False], [False] * 4 + [True]]
