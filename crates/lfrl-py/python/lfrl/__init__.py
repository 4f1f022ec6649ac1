"""The LFRL arenas (ROBOTIS TurtleBot3 DQN stages, simulated in Rust) as Gymnasium environments.

- ``lfrl.make("env2", seed=0)``: one environment (:class:`LfrlEnv`); any built-in arena name
  (``lfrl.ARENAS``) or an arena TOML file.
- ``gymnasium.make("lfrl/env2-v0")``: the same, registered when ``lfrl`` is imported
  (``gymnasium.make("lfrl:lfrl/env2-v0")`` imports it for you); ``lfrl/arena-v0`` takes
  ``arena="my-arena.toml"``.
- ``lfrl.VectorEnv("env2", num_envs=64, seed=0)``: N environments stepped in one call in Rust,
  a Gymnasium ``VectorEnv`` with next-step autoreset.

- ``lfrl.load_model(path)`` / ``lfrl.save_model(model, path)``: model files as torch modules
  (or numpy, without torch), read and written by the same Rust code as the CLI.
- ``lfrl.upload(path, store)`` / ``lfrl.download(store, generation=None, out=...)``: the model
  store (a folder, ``file://`` or ``s3://``), through the Rust code of ``lfrl upload`` and
  ``lfrl download``.

Observations are the raw 28 values ``lfrl rollout`` prints (24 laser ranges, heading, goal
distance, minimum range, its index); a model file's ``input_scale`` scales them for its network.
"""

from lfrl._lfrl import ARENAS, DT, N_ACTIONS, OBS_DIM
from lfrl.env import LfrlEnv, make
from lfrl.models import NumpyModel, load_model, save_model
from lfrl.registration import register_envs
from lfrl.store import StoreError, download, upload
from lfrl.vector import VectorEnv

__all__ = [
    "ARENAS",
    "DT",
    "N_ACTIONS",
    "OBS_DIM",
    "LfrlEnv",
    "StoreError",
    "NumpyModel",
    "VectorEnv",
    "download",
    "load_model",
    "make",
    "register_envs",
    "save_model",
    "upload",
]

register_envs()
