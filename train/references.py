"""The reference values of one configuration: what an agent's reward is measured against.

One place for the relaxed centralized optimum (the paper's benchmark), the exact
optimum of the lattice problem where it can be enumerated, and the non-learning
heuristics, with one enumeration limit and one key rule, for the training CLI and
the sweeps alike (docs/model.md §4).
"""

from __future__ import annotations

import time

import jax

from jaxuav import optimum

#: Exact lattice optima up to this many candidates are computed (about 1 s per 4e6).
EXACT_LIMIT = 2e7


def benchmarks(config, log=None) -> dict:
    """Per-step reference values of a run's configuration, for ``benchmarks.json``.

    The relaxed bound, the exact lattice optimum where it can be enumerated, and the
    best-response heuristic (the best known feasible value where it cannot); the figure
    draws them ``× steps_per_episode``.
    """
    from train.algos.dqn import make_env

    _, env_params = make_env(config)
    return reference_values(
        env_params, config.env, jax.random.key(0), heuristics=("best_response",), log=log
    )


def reference_values(
    params,
    cfg,
    key: jax.Array | None = None,
    heuristics: tuple[str, ...] = ("best_response", "gradient_ascent"),
    log=None,
) -> dict:
    """Per-step reference values of ``(params, cfg)``.

    Keys: ``relaxed_interference_free_per_step`` (the paper's benchmark),
    ``relaxed_full_eq4_per_step`` and ``relaxed_uav_xy_m``; ``exact_lattice_per_step``
    with ``exact_uav_xy_m`` and ``exact_power_level`` (``None`` with
    ``exact_lattice_skipped`` when there are more than :data:`EXACT_LIMIT` candidates);
    when ``key`` is given, ``<name>_per_step`` for each of ``heuristics`` (the key is
    split between them); and ``best_known_feasible_per_step``: the exact optimum, else
    the best heuristic. ``log(message)`` is told before and after every step.
    """
    log = log or (lambda message: None)

    def timed(name, fn):
        log(f"reference values: {name} …")
        start = time.perf_counter()
        out = fn()
        log(f"reference values: {name} done in {time.perf_counter() - start:.1f} s")
        return out

    relaxed = timed(
        "relaxed optimum (DP over user subsets)", lambda: optimum.relaxed_optimum(params, cfg)
    )
    out = {
        "relaxed_interference_free_per_step": relaxed["interference_free_per_step"],
        "relaxed_full_eq4_per_step": relaxed["full_eq4_per_step"],
        "relaxed_uav_xy_m": relaxed["uav_xy_m"].tolist(),
        "exact_lattice_per_step": None,
    }
    candidates = optimum.lattice_candidates(cfg)
    if candidates <= EXACT_LIMIT:
        exact = timed(
            f"exact lattice optimum ({candidates:.2g} candidates)",
            lambda: optimum.exact_lattice_optimum(params, cfg, max_enumeration=EXACT_LIMIT),
        )
        out["exact_lattice_per_step"] = exact["team_reward"]
        out["exact_uav_xy_m"] = exact["uav_xy_m"].tolist()
        out["exact_power_level"] = exact["power_level"].tolist()
    else:  # too many candidates: the heuristics are the feasible values
        out["exact_lattice_skipped"] = (
            f"{candidates:.3g} lattice candidates, more than the limit {EXACT_LIMIT:.0e}"
        )
    feasible = out["exact_lattice_per_step"]
    if key is not None:
        solvers = {
            "best_response": optimum.best_response,
            "gradient_ascent": optimum.gradient_ascent,
        }
        for name, subkey in zip(heuristics, jax.random.split(key, len(heuristics)), strict=True):
            value = timed(
                name.replace("_", " "),
                lambda name=name, subkey=subkey: solvers[name](params, cfg, subkey),
            )
            out[f"{name}_per_step"] = value["team_reward"]
            if out["exact_lattice_per_step"] is None:
                feasible = max(feasible or -1.0, value["team_reward"])
    out["best_known_feasible_per_step"] = feasible
    return out
