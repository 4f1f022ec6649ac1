"""Gymnasium ids: ``lfrl/<arena>-v0`` for every built-in arena, ``lfrl/arena-v0`` for a file."""

from gymnasium.envs.registration import register, registry

from lfrl._lfrl import ARENAS


def register_envs():
    """Registers the ids (``import lfrl`` does it); registering again does nothing."""
    ids = [(f"lfrl/{name}-v0", {"arena": name}) for name in ARENAS] + [("lfrl/arena-v0", {})]
    for env_id, kwargs in ids:
        if env_id not in registry:
            register(
                id=env_id,
                entry_point="lfrl.env:LfrlEnv",
                vector_entry_point="lfrl.vector:VectorEnv",
                kwargs=kwargs,
                # The environment truncates by itself (its step_limit); no TimeLimit wrapper.
                max_episode_steps=None,
                disable_env_checker=False,
            )
