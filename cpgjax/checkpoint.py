"""Orbax checkpoints of a whole batch state (any pytree of arrays) plus a JSON metadata record.

Layout: ``DIR/<step>/state`` (the pytree's leaves, saved by orbax's StandardCheckpointHandler as a
flat dict ``{"leaf_00000": array, ...}``) and ``DIR/<step>/meta`` (JSON). Leaves are stored flat
and rebuilt with the caller's template tree, so custom pytree nodes (mjx.Data) need no orbax
support, and a checkpoint of a different structure is refused by shape/dtype instead of being
half-restored.

Atomicity and retention are orbax's: a step is written to a temporary directory
(``DIR/<step>.orbax-checkpoint-tmp``) and renamed when complete, so a process killed mid-save
leaves the previous checkpoint as the latest; `keep` (default 3) newest steps are kept. Saves are
synchronous: the host loop continues only once the checkpoint is on disk.

Errors are one line each. A save the filesystem refuses (full or read-only disk, no permission,
file size limit) is an OSError naming the directory, the step and the errno's message, raised after
what orbax wrote of that step is removed (its temporary directory is otherwise left, holding disk
space, until the step is saved again). A checkpoint that cannot be read is a `CheckpointError`
naming it and the step directory to delete to resume from the one before.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import shutil
import sys
import time
from pathlib import Path

import jax
import numpy as np

TMP_SUFFIX = ".orbax-checkpoint-tmp"  # orbax's name for a step being written: DIR/<step><TMP_SUFFIX>


class CheckpointError(ValueError):
    """A checkpoint that is missing, unreadable, or does not match the expected state."""


def _manager(directory, keep: int = 3, create: bool = True):
    import orbax.checkpoint as ocp

    opts = ocp.CheckpointManagerOptions(max_to_keep=keep, create=create, enable_async_checkpointing=False)
    return ocp.CheckpointManager(Path(directory).resolve(), options=opts, item_names=("state", "meta"))


def _flat(tree) -> dict[str, np.ndarray]:
    """Non-empty leaves by index (orbax refuses zero-size arrays; those come from the template)."""
    return {f"leaf_{i:05d}": np.asarray(x) for i, x in enumerate(jax.tree.leaves(tree)) if np.size(x) > 0}


def _errno(exc: BaseException) -> int | None:
    """The OS error code behind `exc`: an OSError's, or the one tensorstore writes into its message."""
    if isinstance(exc, OSError) and exc.errno:
        return exc.errno
    m = re.search(r"os_error_code='?(\d+)", str(exc))
    return int(m.group(1)) if m else None


def _one_line(exc: BaseException) -> str:
    """`exc` as one line of at most 300 characters, without tensorstore's spec dump."""
    text = str(exc).split(" [tensorstore_spec=")[0]
    return " ".join(f"{type(exc).__name__}: {text}".split())[:300]


def _steps(d: Path) -> list[int]:
    """The complete steps in `d` (its directories named by a number), by listing; [] if unreadable."""
    try:
        return sorted(int(p.name) for p in d.iterdir() if p.name.isdigit() and p.is_dir())
    except OSError:
        return []


class _NoThreadTracebacks(logging.Filter):
    """Drops orbax's log of an exception raised in one of its worker threads (a traceback of ~100
    lines per thread): the same exception reaches `save`'s caller, as one line."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not (record.exc_info and record.pathname.endswith(os.path.join("futures", "future.py")))


class _NoLostWriteErrors(logging.Filter):
    """Drops asyncio's "Task (or Future) exception was never retrieved" of orbax's writes: after a failed
    save, the writes that failed beside the one whose error reaches `save`'s caller (a tensorstore
    spec dump of ~3 kB each). Asyncio logs them when their tasks are collected, which may be long
    after `save` returned, so the filter stays on the asyncio logger once a save has failed."""

    def filter(self, record: logging.LogRecord) -> bool:
        msg = str(record.msg)
        return not (
            msg.startswith(("Task exception was never retrieved", "Future exception was never retrieved"))
            and "orbax" in msg
        )


_LOST_WRITES = _NoLostWriteErrors()


@contextlib.contextmanager
def _quiet_orbax():
    """Orbax's worker-thread tracebacks logged, and the "Event loop is closed" RuntimeErrors of
    writes still in flight when a save failed (their completion callbacks find orbax's event loop
    closed; Python prints each as an unraisable exception), are silenced for the block."""
    filters = ((logging.getLogger("absl"), _NoThreadTracebacks()),)
    prev = sys.unraisablehook

    def hook(u):
        if not (isinstance(u.exc_value, RuntimeError) and str(u.exc_value) == "Event loop is closed"):
            prev(u)

    for log, filt in filters:
        log.addFilter(filt)
    sys.unraisablehook = hook
    try:
        yield
    finally:
        sys.unraisablehook = prev
        for log, filt in filters:
            log.removeFilter(filt)


def _remove(paths: list[Path], quiet_s: float = 1.0, limit_s: float = 10.0) -> None:
    """Remove the directory trees `paths`, and again whatever reappears (writes a failed save had in
    flight land after it returns), until nothing has reappeared for quiet_s seconds or limit_s passed."""
    now = time.monotonic()
    deadline, quiet_until = now + limit_s, now
    while True:
        if any(p.exists() for p in paths):
            for p in paths:
                shutil.rmtree(p, ignore_errors=True)
            quiet_until = time.monotonic() + quiet_s
        if time.monotonic() >= min(quiet_until, deadline):
            return
        time.sleep(0.1)


def save(directory, step: int, state, meta: dict, keep: int = 3) -> None:
    """Write `state` (a pytree of arrays) and `meta` (JSON-able dict) as checkpoint `step`.

    OSError (errno set) naming the directory, the step and the cause when the filesystem refuses
    the write (ENOSPC, EROFS, EACCES, EFBIG, ...). Whatever the failure, what orbax wrote of the
    step is removed first: the previous checkpoint stays the latest, and a rerun resumes from it.
    """
    import orbax.checkpoint as ocp

    d, step = Path(directory).resolve(), int(step)
    existed = (d / str(step)).exists()
    with _quiet_orbax():
        try:
            mngr = _manager(d, keep)
            try:
                mngr.save(
                    step,
                    args=ocp.args.Composite(state=ocp.args.StandardSave(_flat(state)), meta=ocp.args.JsonSave(meta)),
                    force=True,
                )
                mngr.wait_until_finished()
            finally:
                mngr.close()
            return
        except BaseException as exc:
            partial = sorted({d / f"{step}{TMP_SUFFIX}", *d.glob(f"{step}{TMP_SUFFIX}*")})
            partial += [] if existed else [d / str(step)]
            logging.getLogger("asyncio").addFilter(_LOST_WRITES)  # once: a logger holds a filter once
            _remove(partial)
            code = _errno(exc)
            if code is None or not isinstance(exc, Exception):
                raise
    older = _steps(d)
    left = [str(p) for p in partial if p.exists()]
    now = f"the latest checkpoint is still step {older[-1]}" if older else "no checkpoint is saved"
    err = OSError(
        f"{d}: cannot save checkpoint {step}: {os.strerror(code)}; {now}"
        + (f" (remove {', '.join(left)}, which could not be deleted)" if left else "")
    )
    err.errno = code
    raise err from None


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


def read_meta(directory, step: int | None = None) -> tuple[dict, int]:
    """(meta, step) of checkpoint `step` (default: latest), without its arrays. CheckpointError
    as `restore`."""
    import orbax.checkpoint as ocp

    d = Path(directory)
    step = latest_step(d) if step is None else int(step)
    if step is None:
        raise CheckpointError(f"{d}: no checkpoint found")
    mngr = _manager(d, create=False)
    try:
        out = mngr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))
        return dict(out["meta"]), step
    except Exception as exc:  # orbax/tensorstore raise many types for damaged files
        raise CheckpointError(
            f"{d}: checkpoint {step} is unreadable or corrupt ({_one_line(exc)}); delete "
            f"{d / str(step)} to resume from an older one, or start in a new directory"
        ) from None
    finally:
        mngr.close()


def restore(directory, template, step: int | None = None):
    """(state, meta, step) of checkpoint `step` (default: latest), shaped like `template`.

    `template` is a pytree with the expected structure (arrays or jax.ShapeDtypeStruct leaves).
    Raises CheckpointError (a ValueError) naming the directory when there is no checkpoint, when
    it cannot be read (corrupt or truncated files: the message names the step directory to delete
    and the older step a rerun then resumes from), or when its leaves do not match the template.
    """
    import orbax.checkpoint as ocp

    d = Path(directory)
    step = latest_step(d) if step is None else int(step)
    if step is None:
        raise CheckpointError(f"{d}: no checkpoint found")
    leaves, treedef = jax.tree.flatten(template)
    mngr = _manager(d, create=False)
    try:
        out = mngr.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(), meta=ocp.args.JsonRestore()))
        flat, meta = dict(out["state"]), dict(out["meta"])
    except Exception as exc:  # orbax/tensorstore raise many types for damaged files
        older = [s for s in _steps(d) if s < step]
        todo = (
            f"delete {d / str(step)} to resume from checkpoint {older[-1]}"
            if older
            else f"there is no older checkpoint: delete {d / str(step)} to start over"
        )
        raise CheckpointError(
            f"{d}: checkpoint {step} is unreadable or corrupt ({_one_line(exc)}); {todo}, or start in a new directory"
        ) from None
    finally:
        mngr.close()
    want = {f"leaf_{i:05d}" for i, ref in enumerate(leaves) if int(np.prod(ref.shape)) > 0}
    if set(flat) != want:
        raise CheckpointError(
            f"{d}: checkpoint {step} holds {len(flat)} arrays, the state needs "
            f"{len(want)}: it was written by a different program version"
        )
    restored = []
    for i, ref in enumerate(leaves):
        name = f"leaf_{i:05d}"
        arr = np.asarray(flat[name]) if name in flat else np.zeros(ref.shape, ref.dtype)
        if arr.shape != tuple(ref.shape) or arr.dtype != np.dtype(ref.dtype):
            raise CheckpointError(
                f"{d}: checkpoint {step} array {i} is {arr.dtype}{list(arr.shape)}, "
                f"expected {np.dtype(ref.dtype)}{list(ref.shape)}"
            )
        restored.append(arr)
    return jax.tree.unflatten(treedef, restored), meta, step
