"""Named, versioned scenarios: the benchmark's ladder of graded difficulty.

A scenario is a swarm size plus `EnvParams` overrides, built only from the model's own
parameters (MODEL.md), and one line that says what makes it hard. Its name ends in a
version (`-v1`): a registered scenario never changes under its name (a test pins every
one's parameters); a change is registered under the next version.

    env, params = uavdef_jax.make("hard-3uav-v1")                 # the scenario
    env, params = uavdef_jax.make("hard-3uav-v1", dt=0.05)        # with overrides on top

`SCENARIOS` lists them from the easiest to the hardest for the intercept heuristic
(`docs/scenarios.md` gives every baseline's success on 10,000 episodes, written by
`python -m uavdef_jax.experiments.scenarios`).
"""

from __future__ import annotations

import dataclasses
import difflib
from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

from uavdef_jax.env.params import EnvParams

# Shots that are hard to land (the paper's: 3 units, at most 0.85): a shot from the edge
# of the 2-unit radius kills with probability 0.6 - 3.777 * (2 / 10)^2 = 0.45.
_HARD_KILL = {"attack_radius": 2.0, "kill_prob_max": 0.6}


@dataclasses.dataclass(frozen=True)
class Scenario:
    """One rung of the ladder.

    Attributes:
        name: ``<what>-<N>uav-v<version>``, unique in `SCENARIOS`.
        num_uavs: swarm size N.
        overrides: `EnvParams` fields that differ from MODEL.md's defaults (read-only).
        hard_because: one line: what makes this scenario hard (or easy).
    """

    name: str
    num_uavs: int
    overrides: Mapping[str, Any]
    hard_because: str

    def make_params(self, num_uavs: int | None = None, **extra: Any) -> EnvParams:
        """Validated `EnvParams` of this scenario, with `extra` overrides on top.

        Args:
            num_uavs: another swarm size (evaluation at other sizes), default the scenario's.
            **extra: any `EnvParams` field; it wins over the scenario's value.

        Raises:
            ValueError: an unknown field or an invalid value, naming the field.
        """
        from uavdef_jax.env.environment import make_params

        size = self.num_uavs if num_uavs is None else num_uavs
        return make_params(size, **{**self.overrides, **extra})


def _scenario(name: str, num_uavs: int, hard_because: str, **overrides: Any) -> Scenario:
    return Scenario(name, num_uavs, MappingProxyType(overrides), hard_because)


_LADDER = (
    _scenario("paper-5uav-v1", 5,
              "the paper's setting: 5 UAVs against an enemy 1.5x their top speed"),
    _scenario("fast-enemy-5uav-v1", 5,
              "the enemy flies 2.5x the UAVs' top speed (17.5 units/s, not 10.5): "
              "fewer cycles inside the attack radius per pass, less time to line up",
              enemy_speed=17.5),
    _scenario("noisy-3uav-v1", 3,
              "3 UAVs whose detections of the enemy are 6x noisier than the paper's "
              "(sigma = distance / 10 per axis)",
              detection_noise_ratio=0.1),
    _scenario("close-spawn-3uav-v1", 3,
              "3 UAVs, and the enemy spawns about 50 units from the target, not about 85 "
              "((50, 50)..(60, 60)): a random swarm's episodes last 3.9 s, not 6.6",
              enemy_spawn_low=(50.0, 50.0), enemy_spawn_high=(60.0, 60.0)),
    _scenario("sparse-kill-30uav-v1", 30,
              "30 UAVs, each hearing 1 neighbour, with shots that kill at most 1 time "
              "in 5 within 1 unit: many tries must be spread along the enemy's path",
              num_neighbours=1, attack_radius=1.0, kill_prob_max=0.2),
    _scenario("hard-3uav-v1", 3,
              "3 UAVs, a 2-unit attack radius and shots that kill with probability at "
              "most 0.6 (configs/hard.yaml)",
              **_HARD_KILL),
    _scenario("hard-2uav-v1", 2,
              "hard-3uav-v1 with 2 UAVs: one miss leaves a single second chance",
              **_HARD_KILL),
    _scenario("low-kill-3uav-v1", 3,
              "3 UAVs whose shots kill with probability at most 0.3 within 2.5 units: "
              "a pass rarely kills, so the UAVs must stay close for many cycles",
              attack_radius=2.5, kill_prob_max=0.3),
    _scenario("lone-1uav-v1", 1,
              "one UAV, a 2-unit attack radius and shots that kill with probability at "
              "most 0.45: no second chance",
              attack_radius=2.0, kill_prob_max=0.45),
)

SCENARIOS: Mapping[str, Scenario] = MappingProxyType({s.name: s for s in _LADDER})


def get_scenario(name: str) -> Scenario:
    """The registered scenario `name`.

    Raises:
        ValueError: no such scenario, naming the closest registered names (or all).
    """
    if not isinstance(name, str) or name not in SCENARIOS:
        close = difflib.get_close_matches(str(name), list(SCENARIOS), n=3)
        hint = f"did you mean {close}?" if close else f"choose from {list(SCENARIOS)}"
        raise ValueError(f"unknown scenario {name!r}: {hint}")
    return SCENARIOS[name]


def make_params(name: str, num_uavs: int | None = None, **overrides: Any) -> EnvParams:
    """Validated `EnvParams` of scenario `name` (`Scenario.make_params`)."""
    return get_scenario(name).make_params(num_uavs, **overrides)


def resolve_params(scenario: str | None, num_uavs: int | None = None,
                   **overrides: Any) -> EnvParams:
    """The env params that a command line's `--scenario`, `--num-uavs` and `--set` name.

    Without a scenario, MODEL.md's model with `num_uavs` UAVs (default 5); with one,
    its swarm size (a `num_uavs` that contradicts it is refused) and its overrides.

    Raises:
        ValueError: an unknown scenario, a contradicting `num_uavs`, or a bad override.
    """
    from uavdef_jax.env.environment import make_params as model_params

    if scenario is None:
        return model_params(5 if num_uavs is None else num_uavs, **overrides)
    chosen = get_scenario(scenario)
    if num_uavs is not None and num_uavs != chosen.num_uavs:
        raise ValueError(f"num_uavs={num_uavs} contradicts scenario {chosen.name!r} "
                         f"({chosen.num_uavs} UAVs): leave it out")
    return chosen.make_params(**overrides)
