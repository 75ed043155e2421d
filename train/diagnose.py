"""``python -m train.diagnose RUN``: what a saved DQN's Q-values say about its policy.

Per seed and agent, two plays from the reset: greedy (ε = 0) and ε-greedy at the
schedule's value at the run's last episode (``--epsilon`` sets another). Each play runs
``episode_length + horizon`` steps **without** the time-limit reset, because the trainer
bootstraps through truncation: its Q estimates the discounted return of play that goes
on, and ``horizon`` steps make that return's truncated tail negligible (``γ^horizon ≤
1e-3``; γ = 1 plays ten more episodes). Over the episode's ``episode_length`` steps it
reports

* ``q_over_return``: the mean of ``Q(s_t, a_t)`` over the mean realised discounted return
  ``G_t = Σ_k γ^k r_{t+k}`` (1 for a Q that has converged to its policy's value), and
  ``q_return_correlation`` between them;
* ``action_gap_median``: the median of ``max_a Q(s_t, a) − second max``, beside
  ``td_error_rms``, the root mean square of ``Q(s_t, a_t) − r_t − γ max_a Q(s_{t+1}, a)``
  with the saved (online) network as its own target: a gap below the TD error's RMS is one
  that the next updates' noise can flip;
* greedy play only, ``settled``: the observation and action at the episode's last step,
  the share of the episode's second half spent repeating that pair, whether the action
  left the agent's observation unchanged (a no-op: a move into the wall, a "+" at the top
  level), and ``visits_per_episode_in_epsilon_play``: how often ε-play stands in that
  observation.

From the metrics, ``target_period``: the team reward's profile over the target-copy
period (episodes after the first 10 % of the run), as a fraction of the relaxed optimum:
the mean of the first ``k`` episodes after each copy minus the last ``k`` before the next
(``k = min(10, period // 2)``), and the share of periods where that difference is > 0.

The rewards are those the agent stores (``train.algos.team``: its own, a team-spirit mix or the
team's for VDN), without shaping. ``python -m figures.diagnosis OUT.json`` draws it.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jaxuav
from train.algos import team
from train.algos.dqn import epsilon as dqn_epsilon
from train.algos.dqn import epsilon_greedy, make_env, make_network
from train.evaluate import EVALUATION_SEED, load_params
from train.run import io, metrics_log
from train.run.errors import fail, file_errors_as_one_line

#: Points of (Q, G) per agent and play kept in the JSON for the figure.
SCATTER_POINTS = 400


def return_horizon(discount: float, episode_length: int) -> int:
    """Steps played past the episode so that ``γ^horizon ≤ 1e-3`` (γ = 1: ten episodes)."""
    if discount >= 1.0:
        return 10 * episode_length
    if discount <= 0.0:
        return 1
    return min(10 * episode_length, math.ceil(math.log(1e-3) / math.log(discount)))


def discounted_returns(rewards: jax.Array, discount: float) -> jax.Array:
    """``G_t = Σ_{k ≥ 0} γ^k r_{t+k}`` over the given steps, ``rewards [T, ...]``."""

    def back(following, r):
        value = r + discount * following
        return value, value

    _, returns = jax.lax.scan(back, jnp.zeros_like(rewards[0]), rewards, reverse=True)
    return returns


def play(config, env, env_params, params, key, num_steps: int, eps) -> dict:
    """One seed's play from the reset, ``num_steps`` steps without the time-limit reset.

    Returns ``obs [T + 1, A, ...]``, ``q [T + 1, A, actions]``, ``action [T, A]``,
    ``reward [T, A]`` (as stored, :mod:`train.algos.team`) and ``team_reward [T]``.
    """
    network = make_network(config, env)
    q_of = jax.vmap(network.apply)
    stored = team.make_team(config).stored_reward
    obs, state = env.reset(key, env_params)

    def body(carry, key_t):
        obs, state = carry
        key_explore, key_random = jax.random.split(key_t)
        q = q_of(params, obs)
        action = epsilon_greedy(key_explore, key_random, q, eps)
        next_obs, state, reward, _, info = jaxuav.env.step_env(
            key_t, state, action, env_params, env.cfg
        )
        out = {"obs": obs, "q": q, "action": action}
        out["reward"] = stored(reward.astype(jnp.float32), info)
        out["team_reward"] = info["team_reward"]
        return (next_obs, state), out

    (last_obs, _), trace = jax.lax.scan(body, (obs, state), jax.random.split(key, num_steps))
    trace["obs"] = jnp.concatenate([trace["obs"], last_obs[None]])
    trace["q"] = jnp.concatenate([trace["q"], q_of(params, last_obs)[None]])
    return trace


def value_terms(trace: dict, discount: float, length: int) -> dict:
    """Per agent, over the first ``length`` steps: Q taken, G, the action gap, the TD error."""
    q, action, reward = trace["q"], trace["action"], trace["reward"]
    q_taken = jnp.take_along_axis(q[:-1], action[..., None], axis=-1)[..., 0]  # [T, A]
    returns = discounted_returns(reward, discount)
    top2 = jax.lax.top_k(q[:-1], 2)[0]
    td = q_taken - (reward + discount * jnp.max(q[1:], axis=-1))
    return {
        "q_taken": q_taken[:length],
        "return": returns[:length],
        "gap": (top2[..., 0] - top2[..., 1])[:length],
        "td": td[:length],
    }


def _correlation(x: np.ndarray, y: np.ndarray) -> float | None:
    """Pearson's r, ``None`` where either side is constant (a policy that never moves)."""
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    dx, dy = x - x.mean(), y - y.mean()
    norm = np.sqrt(np.sum(dx * dx) * np.sum(dy * dy))
    if not norm > 1e-12 * max(1.0, np.abs(x).max() * np.abs(y).max()) * len(x):
        return None
    return float(np.sum(dx * dy) / norm)


def agent_summary(terms: dict, agent: int) -> dict:
    """The value measures of one agent (numpy arrays of :func:`value_terms`)."""
    q, g = terms["q_taken"][:, agent], terms["return"][:, agent]
    gap, td = terms["gap"][:, agent], terms["td"][:, agent]
    td_rms = float(np.sqrt(np.mean(td.astype(np.float64) ** 2)))
    every = max(1, len(q) // SCATTER_POINTS)
    return {
        "mean_q_taken": float(np.mean(q)),
        "mean_return": float(np.mean(g)),
        "q_over_return": float(np.mean(q) / np.mean(g)) if np.mean(g) else None,
        "q_return_correlation": _correlation(q, g),
        "action_gap_median": float(np.median(gap)),
        "td_error_rms": td_rms,
        "gap_over_td_rms": float(np.median(gap) / td_rms) if td_rms else None,
        "scatter_q": q[::every].tolist(),
        "scatter_return": g[::every].tolist(),
    }


def settled(trace: dict, agent: int, length: int, epsilon_obs: np.ndarray) -> dict:
    """What greedy play repeats at its episode's end, and how often ε-play stands there."""
    obs, action = trace["obs"][:, agent], trace["action"][:, agent]
    last = length - 1
    flat = obs.reshape(obs.shape[0], -1)
    same_obs = np.all(flat[:length] == flat[last], axis=1)
    repeats = same_obs & (action[:length] == action[last])
    eps_flat = epsilon_obs.reshape(epsilon_obs.shape[0], -1)[:length]
    return {
        "observation": np.asarray(obs[last]).tolist(),
        "action": int(action[last]),
        "repeat_share_of_second_half": float(np.mean(repeats[length // 2 :])),
        "action_is_noop": bool(np.all(flat[last + 1] == flat[last])),
        "visits_per_episode_in_epsilon_play": int(np.sum(np.all(eps_flat == flat[last], axis=1))),
    }


def target_period_profile(team_reward: np.ndarray, config, relaxed: float) -> dict | None:
    """The reward over the target period, from per-episode team rewards ``[S, E]``."""
    length = config.steps_per_episode
    period = config.target_update_every
    if config.target_update_unit == "steps":
        if period % length:
            return None  # not a whole number of episodes
        period //= length
    skip = int(math.ceil(team_reward.shape[1] / 10 / period)) * period
    periods = (team_reward.shape[1] - skip) // period
    if period < 2 or periods < 1:
        return None
    per_step = team_reward[:, skip : skip + periods * period] / length / relaxed
    by_period = per_step.reshape(per_step.shape[0], periods, period)  # [S, P, position]
    k = min(10, period // 2)
    drop = by_period[:, :, :k].mean(axis=2) - by_period[:, :, -k:].mean(axis=2)
    return {
        "period_episodes": period,
        "from_episode": skip,
        "periods": periods,
        "window_episodes": k,
        "profile_fraction_of_relaxed_per_seed": by_period.mean(axis=1).tolist(),
        "first_minus_last_fraction_of_relaxed_per_seed": drop.mean(axis=1).tolist(),
        "share_of_periods_first_above_last_per_seed": (drop > 0).mean(axis=1).tolist(),
    }


def final_epsilon(config, episodes_done: int) -> float:
    """The schedule's ε at the last step of episode ``episodes_done``."""
    step = max(episodes_done * config.steps_per_episode - 1, 0)
    return float(dqn_epsilon(config, jnp.asarray(step, jnp.float32)))


def diagnose(run_dir: Path, epsilon: float | None = None) -> dict:
    """The diagnosis of every seed of a saved run (see the module docstring)."""
    run_dir = Path(run_dir)
    config, manifest, params = load_params(run_dir)
    num_seeds = manifest["num_seeds"]
    done = int(manifest.get("episodes_done", config.num_episodes))
    eps = final_epsilon(config, done) if epsilon is None else epsilon
    env, env_params = make_env(config)
    length = config.steps_per_episode
    steps = length + return_horizon(config.discount, length)
    keys = jax.random.split(jax.random.key(EVALUATION_SEED), num_seeds)

    def both(p, key):
        greedy = play(config, env, env_params, p, key, steps, 0.0)
        explore = play(config, env, env_params, p, key, steps, eps)
        return (
            (greedy, value_terms(greedy, config.discount, length)),
            (explore, value_terms(explore, config.discount, length)),
        )

    out = jax.tree.map(np.asarray, jax.jit(jax.vmap(both))(params, keys))
    bench_file = run_dir / "benchmarks.json"
    bench = io.load_json(bench_file) if bench_file.exists() else {}
    seeds = [_seed_report(out, s, env.num_agents, length, bench) for s in range(num_seeds)]
    result = {
        "run_dir": str(run_dir),
        "episodes_done": done,
        "epsilon_play_epsilon": eps,
        "return_horizon_steps": steps - length,
        "seeds": seeds,
    }
    relaxed = bench.get("relaxed_interference_free_per_step")
    if relaxed:
        team_reward = metrics_log.read(run_dir)["team_reward"][:, :done]
        result["target_period"] = target_period_profile(team_reward, config, relaxed)
    return result


def _seed_report(out, seed: int, num_agents: int, length: int, bench: dict) -> dict:
    (greedy, greedy_terms), (explore, explore_terms) = jax.tree.map(lambda x: x[seed], out)
    agents = []
    for agent in range(num_agents):
        agents.append(
            {
                "greedy": agent_summary(greedy_terms, agent),
                "epsilon": agent_summary(explore_terms, agent),
                "settled": settled(greedy, agent, length, explore["obs"][:, agent]),
            }
        )
    settled_value = float(greedy["team_reward"][length - 1])
    report = {"seed": seed, "greedy_settled_team_reward_per_step": settled_value}
    best = bench.get("exact_lattice_per_step") or bench.get("best_known_feasible_per_step")
    if best:
        report["greedy_settled_fraction_of_best_known"] = settled_value / best
    report["agents"] = agents
    return report


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run_dir", type=Path)
    p.add_argument(
        "--epsilon",
        type=float,
        help="ε of the ε-play (default: the run's schedule at its last episode)",
    )
    p.add_argument("--out", type=Path, help="also write the JSON to this new file (atomically)")
    args = p.parse_args(argv)
    if args.epsilon is not None and not 0.0 <= args.epsilon <= 1.0:
        fail(f"--epsilon {args.epsilon} is out of range: allowed [0, 1]")
    if args.out is not None and (args.out.exists() or not args.out.parent.is_dir()):
        fail(f"--out {args.out}: allowed a new file in an existing directory")
    try:
        load_params(args.run_dir)  # every run file is checked before anything compiles
    except ValueError as err:
        fail(str(err))
    with file_errors_as_one_line():
        result = diagnose(args.run_dir, args.epsilon)
    print(json.dumps(result))
    if args.out is not None:
        io.atomic_write_json(args.out, result)
    return result


if __name__ == "__main__":
    main()
