"""Orbax checkpoints of a whole batch state (any pytree of arrays) plus a JSON metadata record.

Layout: ``DIR/<step>/state`` (the pytree's leaves, saved by orbax's StandardCheckpointHandler as a
flat dict ``{"leaf_00000": array, ...}``) and ``DIR/<step>/meta`` (JSON). Leaves are stored flat
and rebuilt with the caller's template tree, so custom pytree nodes (mjx.Data) need no orbax
support, and a checkpoint of a different structure is refused by shape/dtype instead of being
half-restored.

Atomicity and retention are orbax's: a step is written to a temporary directory and renamed when
complete, so a process killed mid-save leaves the previous checkpoint as the latest;
`keep` (default 3) newest steps are kept. Saves are synchronous: the host loop continues only once
the checkpoint is on disk.
"""
from __future__ import annotations

from pathlib import Path

import jax
import numpy as np


class CheckpointError(ValueError):
    """A checkpoint that is missing, unreadable, or does not match the expected state."""


def _manager(directory, keep: int = 3, create: bool = True):
    import orbax.checkpoint as ocp
    opts = ocp.CheckpointManagerOptions(max_to_keep=keep, create=create,
                                        enable_async_checkpointing=False)
    return ocp.CheckpointManager(Path(directory).resolve(), options=opts,
                                 item_names=("state", "meta"))


def _flat(tree) -> dict[str, np.ndarray]:
    """Non-empty leaves by index (orbax refuses zero-size arrays; those come from the template)."""
    return {f"leaf_{i:05d}": np.asarray(x) for i, x in enumerate(jax.tree.leaves(tree))
            if np.size(x) > 0}


def save(directory, step: int, state, meta: dict, keep: int = 3) -> None:
    """Write `state` (a pytree of arrays) and `meta` (JSON-able dict) as checkpoint `step`."""
    import orbax.checkpoint as ocp
    mngr = _manager(directory, keep)
    try:
        mngr.save(int(step), args=ocp.args.Composite(state=ocp.args.StandardSave(_flat(state)),
                                                      meta=ocp.args.JsonSave(meta)), force=True)
        mngr.wait_until_finished()
    finally:
        mngr.close()


def latest_step(directory) -> int | None:
    """The newest complete checkpoint step in `directory`, or None if there is none."""
    d = Path(directory)
    if not d.is_dir():
        return None
    mngr = _manager(d, create=False)
    try:
        return mngr.latest_step()
    finally:
        mngr.close()


def restore(directory, template, step: int | None = None):
    """(state, meta, step) of checkpoint `step` (default: latest), shaped like `template`.

    `template` is a pytree with the expected structure (arrays or jax.ShapeDtypeStruct leaves).
    Raises CheckpointError (a ValueError) naming the directory when there is no checkpoint, when
    it cannot be read (corrupt or truncated files), or when its leaves do not match the template.
    """
    import orbax.checkpoint as ocp
    d = Path(directory)
    step = latest_step(d) if step is None else int(step)
    if step is None:
        raise CheckpointError(f"{d}: no checkpoint found")
    leaves, treedef = jax.tree.flatten(template)
    mngr = _manager(d, create=False)
    try:
        out = mngr.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(),
                                                          meta=ocp.args.JsonRestore()))
        flat, meta = dict(out["state"]), dict(out["meta"])
    except Exception as exc:  # orbax/tensorstore raise many types for damaged files
        raise CheckpointError(f"{d}: checkpoint {step} is unreadable or corrupt "
                              f"({type(exc).__name__}: {str(exc)[:300]}); delete {d / str(step)} "
                              "to fall back to an older one, or start in a new directory") from exc
    finally:
        mngr.close()
    want = {f"leaf_{i:05d}" for i, ref in enumerate(leaves) if int(np.prod(ref.shape)) > 0}
    if set(flat) != want:
        raise CheckpointError(f"{d}: checkpoint {step} holds {len(flat)} arrays, the state needs "
                              f"{len(want)}: it was written by a different program version")
    restored = []
    for i, ref in enumerate(leaves):
        name = f"leaf_{i:05d}"
        arr = np.asarray(flat[name]) if name in flat else np.zeros(ref.shape, ref.dtype)
        if arr.shape != tuple(ref.shape) or arr.dtype != np.dtype(ref.dtype):
            raise CheckpointError(f"{d}: checkpoint {step} array {i} is {arr.dtype}{list(arr.shape)}, "
                                  f"expected {np.dtype(ref.dtype)}{list(ref.shape)}")
        restored.append(arr)
    return jax.tree.unflatten(treedef, restored), meta, step
