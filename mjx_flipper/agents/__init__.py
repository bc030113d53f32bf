"""Agents that act and learn in the task (`mjx_flipper.core.task`): a small protocol and a registry.

An agent is a frozen (hashable) object, a static argument of the jitted training tick, with
pure functions over its own state, a pytree the trainer carries and checkpoints without
looking inside:

  state = agent.init(key, n_states, n_actions)  # (..., n_envs) where `per_env_state`
  actions = agent.act(state, obs, key, episodes, greedy, shard)      # (n,) int32
  state = agent.learn(state, s, a, transition, episodes, shard)      # one tick's batch

and what it deploys, one of two: a table agent has
  table = agent.table(state)      # the exported policy: (n_states, n_actions) action values
  state = agent.with_table(state, table)                             # a transfer start
and any other agent (`ppo.PPO`)
  arrays = agent.export(state)     # its policy's arrays, of `mjx_flipper.evaluation.policy.KINDS`[
                                   # agent.policy_kind] (e.g. a network and its normalizer)
  state = agent.with_envs(state, n_envs)       # its networks for another batch (a probe)

`obs` is the task's `Observation` (continuous features and the state index, leading axis n);
`transition` the task's `Transition` (its `obs`, reward, terminal, learn mask); `s`, `a` the
state index and action at each env's last decision. `episodes` (int32) drives schedules.
Evaluation, drive and the Gym env run what it exports through `mjx_flipper.evaluation.policy`.

A new agent is a module here with a class like `tabular.QLearning` (or `ppo.PPO`) and one
`register` line.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

from mjx_flipper.agents import population, ppo, tabular

# name -> (agent class, its config dataclass). The config is what config.json records.
REGISTRY: dict[str, tuple[Callable, type]] = {}


def register(name: str, agent_cls, config_cls) -> None:
  REGISTRY[name] = (agent_cls, config_cls)


register(tabular.QLearning.name, tabular.QLearning, tabular.QConfig)
register(tabular.ExpectedSarsa.name, tabular.ExpectedSarsa, tabular.QConfig)
register(ppo.PPO.name, ppo.PPO, ppo.PPOConfig)

DEFAULT = tabular.QLearning.name
# Named settings of the table agents' config (`train --agent`) and its choices.
PRESETS = tabular.PRESETS
DUPLICATES = tabular.DUPLICATES


def names() -> tuple[str, ...]:
  return tuple(REGISTRY)


def make(name: str = DEFAULT, config=None):
  """The agent `name` with `config` (its config dataclass; default: its defaults)."""
  if name not in REGISTRY:
    raise ValueError(f"unknown agent {name!r}; choose one of {', '.join(REGISTRY)}")
  agent_cls, config_cls = REGISTRY[name]
  return agent_cls(config if config is not None else config_cls())


def with_population(agent, size: int, temperatures=None):
  """`agent` itself (size 1) or a population of `size` of it (`population.Population`), each
  member at its own Boltzmann T of `temperatures` (default: the agent's)."""
  if size == 1:
    if temperatures:
      raise ValueError("member temperatures need a population of 2 or more")
    return agent
  if not isinstance(agent, tabular.QLearning):
    raise ValueError(f"a population needs a table agent ({', '.join(REGISTRY)}), not "
                     f"{agent.name!r}")
  return population.Population(agent, size,
                               tuple(float(t) for t in temperatures) if temperatures else None)


def init_state(agent, key, n_states: int, n_actions: int, n_envs: int):
  """`agent.init`, given the number of envs where the agent keeps per-env state (PPO's
  rollout: `per_env_state = True`)."""
  if getattr(agent, "per_env_state", False):
    return agent.init(key, n_states, n_actions, n_envs)
  return agent.init(key, n_states, n_actions)


def config_class(name: str) -> type:
  return REGISTRY[name][1]


def as_dict(agent) -> dict:
  """config.json's `agent` section: the agent's name and its config."""
  return {"name": agent.name, "config": dataclasses.asdict(agent.config)}
