"""The model store from Python: ``upload`` and ``download``, through the Rust code of ``lfrl
upload`` and ``lfrl download`` (the crate ``lfrl-cloud``).

A store is a folder (created by the first upload), ``file:///path``, or ``s3://bucket/prefix``
with the ``AWS_*`` variables ``lfrl upload --help`` lists. Each store operation gives up after
15 s. Errors carry the CLI's messages: ``OSError`` for a file that cannot be read or written,
``FileExistsError`` for an output that is kept, ``ValueError`` for a refused model or argument,
:class:`StoreError` for the store's failures (not a store, unreachable, no such generation).
"""

import os
import pathlib

from lfrl import _lfrl

StoreError = _lfrl.StoreError


def _store_address(store):
    return os.fspath(store) if isinstance(store, os.PathLike) else str(store)


def upload(path, store, *, robot=None):
    """Upload the private model file ``path`` (or a list of them) to ``store``.

    Every file is read and checked before anything is written, as ``lfrl upload`` does: it must
    load (every value finite), be a private model (not a shared generation), have the store's
    observation and action specs; ``robot`` records the robot in its lineage (its key does not
    change). Returns a dict, or a list of dicts for a list: ``key`` (``privates/<sha256>.st``),
    ``sha256``, ``new`` (False when the store had it already), ``robot``,
    ``robot_not_recorded``, ``repaired``, ``lifted``, ``file`` and ``store``, the fields of
    ``lfrl upload --json``.
    """
    many = isinstance(path, (list, tuple))
    paths = [os.fspath(p) for p in path] if many else [os.fspath(path)]
    records = _lfrl.upload(paths, _store_address(store), robot=robot)
    return records if many else records[0]


def download(store, generation=None, out=None, *, overwrite=False):
    """Download a shared model of ``store`` to ``out``: generation ``generation`` (1 is 1G), or
    the latest when None, checked as ``lfrl download`` checks it and written as stored (a
    temporary file, then renamed). ``out`` defaults to ``<N>G.st`` (``1G.st``, ..) in the current
    folder; its folder must exist, and an
    existing file is kept (``FileExistsError``) unless ``overwrite=True``.

    Returns a dict: ``out`` (a ``pathlib.Path``), ``generation``, ``key``
    (``shared/<NNNNNN>.st``), ``sha256`` (of its tensors) and ``store``.
    """
    if generation is not None and (isinstance(generation, bool) or not isinstance(generation, int)):
        raise TypeError(f"generation is an int (1 is 1G) or None for the latest, got {generation!r}")
    address = _store_address(store)
    out = None if out is None else os.fspath(out)
    result = _lfrl.download(address, out, generation=generation, overwrite=overwrite)
    result["out"] = pathlib.Path(result["out"])
    return result
