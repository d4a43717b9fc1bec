"""The whole swarm as ONE gymnax environment (a centralised controller), for gymnax's wrappers.

The native env already follows gymnax 1.x's functional API (`reset(key, params)`,
`step(key, state, action, params) -> (obs, state, reward, terminated, truncated,
info)`, auto-reset, `info["final_observation"]`). `GymnaxEnv` adds what gymnax's
wrappers assume on top of it:
- a scalar reward: gymnax's `LogWrapper` and `GymnaxToDmEnvWrapper` start their
  return at a scalar that `lax.scan` carries, and the native reward is one per UAV
  ([N]). The reward here is the team's, the MEAN of the per-UAV rewards (returns stay
  comparable across swarm sizes, and equal a UAV's own when all UAVs get the same);
  the per-UAV rewards are in `info["uav_rewards"]` [N];
- gymnax's `spaces.Box` for `observation_space(params)` / `action_space(params)`
  (`FlattenObservationWrapper` asserts it; the gymnasium wrappers convert only
  gymnax spaces);
- `default_params`, used wherever `params` is None, as in gymnax.

Observations stay [N, D] float32 and actions [N, 2] float32 (a_par, a_perp in
units/s^2 per UAV, clipped to the bounds); terminated (outcomes 1-3) and truncated
(4, timeout) are the native scalars, never both true, also in `info["terminated"]` /
`info["truncated"]` as gymnax's own `step` adds them. gymnax 1.1's wrappers read no
`info["discount"]` (`GymnaxToDmEnvWrapper` computes ``1 - terminated`` itself), so
none is added. The same key gives the same step as the native `env.step`.

gymnax's wrappers that apply (tested): `LogWrapper`, `FlattenObservationWrapper`
(observations [N * D]), `LegacyStepAPIWrapper` (the 0.x five-tuple with
``done = terminated | truncated``), `GymnaxToDmEnvWrapper`, `GymnaxToGymWrapper` and
`GymnaxToVectorGymWrapper`. `StickyActionWrapper` cannot apply: it repeats the previous
DISCRETE action and raises ValueError unless the action space is `spaces.Discrete`,
and the actions here are continuous accelerations. `GymnaxToBraxWrapper` and
`GymnaxToEvoJaxTask` need brax / EvoJAX, which this project does not install; they
are untested.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import jax
import jax.numpy as jnp

from uavdef_jax.env.environment import StepResult, make
from uavdef_jax.env.params import EnvParams
from uavdef_jax.env.spaces import Box
from uavdef_jax.env.state import EnvState

try:
    from gymnax.environments import spaces
except ImportError as error:
    raise ImportError("uavdef_jax.adapters.gymnax needs gymnax>=1.1 "
                      "(pip install 'gymnax>=1.1,<2', or the project's dev extra)") from error


class GymnaxEnv:
    """UAV swarm defense as one gymnax environment (see the module doc).

    Args:
        num_uavs: swarm size N, 1..64.
        **param_overrides: any `EnvParams` field (`uavdef_jax.make`); together they
            make `default_params`.

    Raises:
        ValueError: an invalid `num_uavs` or override (the message names it).
    """

    def __init__(self, num_uavs: int = 5, **param_overrides: Any) -> None:
        self._env, self._default_params = make(num_uavs, **param_overrides)

    @property
    def default_params(self) -> EnvParams:
        """The params this adapter was made with (used when `params` is None)."""
        return self._default_params

    @property
    def name(self) -> str:
        """Environment name."""
        return "UAVDefense"

    @partial(jax.jit, static_argnames=("self",))
    def reset(
        self, key: jax.Array, params: EnvParams | None = None
    ) -> tuple[jax.Array, EnvState]:
        """Start an episode: obs [N, D] float32 and the `EnvState`."""
        return self._env.reset(key, self._params(params))

    @partial(jax.jit, static_argnames=("self",))
    def step(
        self, key: jax.Array, state: EnvState, action: jax.Array,
        params: EnvParams | None = None,
    ) -> StepResult:
        """One step, auto-resetting a finished episode (the native `env.step`).

        Args:
            action: [N, 2] (a_par, a_perp) in units/s^2.

        Returns:
            obs [N, D], state, team reward [] float32 (mean over UAVs), terminated
            [] bool, truncated [] bool, info (native entries plus "uav_rewards" [N],
            "terminated", "truncated").

        Raises:
            ValueError: at trace time, if `action` is not [N, 2].
        """
        obs, state, uav_rewards, terminated, truncated, info = self._env.step(
            key, state, action, self._params(params)
        )
        info = {**info, "uav_rewards": uav_rewards, "terminated": terminated,
                "truncated": truncated}
        return obs, state, jnp.mean(uav_rewards), terminated, truncated, info

    def observation_space(self, params: EnvParams | None = None) -> spaces.Box:
        """float32 [N, D] (D = 10 + 8k, 34 by default), unbounded."""
        return _gymnax_box(self._env.observation_space(self._params(params)))

    def action_space(self, params: EnvParams | None = None) -> spaces.Box:
        """float32 [N, 2], (a_par, a_perp) within +-(2, 1) units/s^2 by default."""
        return _gymnax_box(self._env.action_space(self._params(params)))

    def _params(self, params: EnvParams | None) -> EnvParams:
        return self._default_params if params is None else params


def _gymnax_box(box: Box) -> spaces.Box:
    return spaces.Box(low=box.low, high=box.high, shape=box.shape, dtype=box.dtype)
