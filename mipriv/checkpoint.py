"""Full-state checkpoints: every array of a training state (parameters, optimizer states,
Lagrange state, PRNG key, iteration counter) in one NumPy ``.npz`` (loaded with
``allow_pickle=False``: no pickle anywhere), written atomically.

Layout of ``RUN/checkpoint/``:
  state-ITERATION.npz   the arrays, keyed leaf_00000.. in tree order
  LATEST.json           the completion marker: iteration, file, sha256 of the file, the leaves'
                        tree paths, shapes and dtypes. Written (tmp + rename) only after the
                        .npz is complete on disk, so a checkpoint without a marker that matches
                        it never counts.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import jax
import numpy as np

from mipriv.errors import UserError

CHECKPOINT_DIR = "checkpoint"
MARKER = "LATEST.json"


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_npz_atomic(path: Path, arrays: dict) -> None:
    """``np.savez`` to ``path`` through a fsynced ``.tmp`` file renamed into place (then the folder
    fsynced): a reader sees the old file or the whole new one."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        np.savez(f, **arrays)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    _fsync_dir(path.parent)


def save_checkpoint(run_dir: Path, state, iteration: int, meta: dict | None = None) -> Path:
    """Write ``state`` (a pytree of arrays) as the run's newest checkpoint; drop older ones."""
    ckpt = Path(run_dir) / CHECKPOINT_DIR
    ckpt.mkdir(exist_ok=True)
    leaves_with_paths = jax.tree_util.tree_flatten_with_path(state)[0]
    arrays = {f"leaf_{i:05d}": np.asarray(leaf) for i, (_, leaf) in enumerate(leaves_with_paths)}
    name = f"state-{iteration:09d}.npz"
    write_npz_atomic(ckpt / name, arrays)
    marker = {
        "iteration": int(iteration),
        "file": name,
        "sha256": _sha256(ckpt / name),
        "leaves": [
            {"path": jax.tree_util.keystr(p), "shape": list(np.shape(leaf)), "dtype": str(np.asarray(leaf).dtype)}
            for p, leaf in leaves_with_paths
        ],
        "meta": meta or {},
    }
    tmp_marker = ckpt / (MARKER + ".tmp")
    tmp_marker.write_text(json.dumps(marker))
    with open(tmp_marker, "rb+") as f:
        os.fsync(f.fileno())
    os.replace(tmp_marker, ckpt / MARKER)
    _fsync_dir(ckpt)
    for old in ckpt.glob("state-*.npz*"):
        if old.name != name:
            old.unlink(missing_ok=True)
    return ckpt / name


def checkpoint_iteration(run_dir: Path) -> int | None:
    """Iteration of the run's complete checkpoint, or None when it has none."""
    marker = Path(run_dir) / CHECKPOINT_DIR / MARKER
    if not marker.exists():
        return None
    try:
        return int(json.loads(marker.read_text())["iteration"])
    except (ValueError, KeyError, json.JSONDecodeError):
        raise UserError(f"checkpoint marker {marker} is corrupted") from None


def checkpoint_leaf_paths(run_dir: Path) -> list[str] | None:
    """The leaf paths (``jax.tree_util.keystr``) stored in the run's checkpoint, or None when there
    is no readable marker (load_checkpoint reports which)."""
    marker = Path(run_dir) / CHECKPOINT_DIR / MARKER
    if not marker.exists():
        return None
    try:
        return [leaf["path"] for leaf in json.loads(marker.read_text())["leaves"]]
    except (ValueError, KeyError, TypeError):
        return None


def load_checkpoint_leaf(run_dir: Path, leaf_path: str):
    """One array of the run's checkpoint by its leaf path (``jax.tree_util.keystr``, e.g.
    ``.env_state.first.qpos``), checksum-verified; None when the checkpoint has no such leaf."""
    marker, path = _verified_checkpoint(run_dir, f"{run_dir} has no readable checkpoint")
    paths = [leaf["path"] for leaf in marker["leaves"]]
    if leaf_path not in paths:
        return None
    with np.load(path, allow_pickle=False) as data:
        return np.asarray(data[f"leaf_{paths.index(leaf_path):05d}"])


def load_checkpoint_member_part(run_dir: Path, template, prefix: str, member: int = 0):
    """Member ``member`` of the checkpoint's subtree at ``prefix`` (a top-level field's keystr, e.g.
    ``.policy_params``), with the structure, shapes and dtypes of ``template`` (one member's, unstacked):
    what ``train.init_from`` starts a new run with. A missing or corrupted checkpoint, or one whose
    subtree differs from ``template``, raises UserError (one line)."""
    marker, path = _verified_checkpoint(run_dir, f"{run_dir} has no complete checkpoint")
    stored = {leaf["path"]: i for i, leaf in enumerate(marker["leaves"])}
    leaves_with_paths, treedef = jax.tree_util.tree_flatten_with_path(template)
    expected = [prefix + jax.tree_util.keystr(p) for p, _ in leaves_with_paths]
    have = [p for p in stored if p.startswith(prefix)]
    if sorted(have) != sorted(expected):
        raise UserError(f"checkpoint {path} does not match this run's {prefix.lstrip('.')} "
                        f"({structure_difference(have, expected)})")
    leaves = []
    with np.load(path, allow_pickle=False) as data:
        for want, (p, ref) in zip(expected, leaves_with_paths):
            arr = data[f"leaf_{stored[want]:05d}"]
            if arr.ndim == 0 or not 0 <= member < arr.shape[0]:
                raise UserError(f"checkpoint {path} has no member {member} at {want}")
            arr = arr[member]
            if arr.shape != np.shape(ref) or arr.dtype != np.asarray(ref).dtype:
                raise UserError(f"checkpoint {path} does not match this run's configuration at {want} "
                                f"(shape {list(arr.shape)} there, {list(np.shape(ref))} here)")
            leaves.append(arr)
    return jax.tree_util.tree_unflatten(treedef, leaves), int(marker["iteration"]), marker.get("meta", {})


def checkpoint_members(run_dir: Path) -> list[str]:
    """Labels ("LABEL seed S") of the members stacked in the run's checkpoint ("member i" when its
    meta does not name them); UserError when there is no readable checkpoint marker."""
    marker = Path(run_dir) / CHECKPOINT_DIR / MARKER
    if not marker.exists():
        raise UserError(f"{run_dir} has no complete checkpoint")
    try:
        data = json.loads(marker.read_text())
        n = int(data["leaves"][0]["shape"][0])  # every leaf of the train state is stacked by member
    except (ValueError, KeyError, IndexError, TypeError, json.JSONDecodeError):
        raise UserError(f"checkpoint marker {marker} is corrupted") from None
    labels = [f"{m['label']} seed {m['seed']}" for m in data.get("meta", {}).get("members", [])]
    return labels if len(labels) == n else [f"member {i}" for i in range(n)]


def structure_difference(stored: list, expected: list, show: int = 3) -> str:
    """The leaf paths only in the checkpoint and only in this run (the first ``show`` of each), or
    where the order differs: what a structure-mismatch error names."""
    def names(paths):
        return ", ".join(paths[:show]) + (f" (+{len(paths) - show} more)" if len(paths) > show else "")

    in_stored, in_run = set(stored), set(expected)
    only_stored = [p for p in stored if p not in in_run]
    only_run = [p for p in expected if p not in in_stored]
    parts = ([f"only in the checkpoint: {names(only_stored)}"] if only_stored else []) + (
        [f"only in this run: {names(only_run)}"] if only_run else [])
    return "; ".join(parts) or "same leaves in another order"


def _verified_checkpoint(run_dir: Path, missing: str) -> tuple[dict, Path]:
    """(marker, .npz path) of the run's checkpoint once the file matches the marker's checksum;
    UserError ``missing`` without a marker, or naming a corrupted marker or file."""
    ckpt = Path(run_dir) / CHECKPOINT_DIR
    marker_path = ckpt / MARKER
    if not marker_path.exists():
        raise UserError(missing)
    try:
        marker = json.loads(marker_path.read_text())
        path = ckpt / marker["file"]
    except (ValueError, KeyError, TypeError, json.JSONDecodeError):
        raise UserError(f"checkpoint marker {marker_path} is corrupted") from None
    if not path.exists() or _sha256(path) != marker["sha256"]:
        raise UserError(f"checkpoint {path} is missing or corrupted (checksum mismatch)")
    return marker, path


def load_checkpoint(run_dir: Path, template):
    """Restore a state with the structure of ``template``; (state, iteration, meta).

    A missing, truncated, altered or mismatched checkpoint raises UserError (one line).
    """
    marker, path = _verified_checkpoint(run_dir, f"{run_dir} has no complete checkpoint to resume from")
    leaves_with_paths, treedef = jax.tree_util.tree_flatten_with_path(template)
    expected = [jax.tree_util.keystr(p) for p, _ in leaves_with_paths]
    stored = [leaf["path"] for leaf in marker["leaves"]]
    if stored != expected:
        raise UserError(f"checkpoint {path} does not match this run's configuration "
                        f"(different state structure: {structure_difference(stored, expected)})")
    try:
        with np.load(path, allow_pickle=False) as data:
            leaves = [data[f"leaf_{i:05d}"] for i in range(len(expected))]
    except Exception as e:
        raise UserError(f"checkpoint {path} cannot be read: {type(e).__name__}") from None
    for (p, ref), leaf in zip(leaves_with_paths, leaves):
        if np.shape(ref) != leaf.shape or np.asarray(ref).dtype != leaf.dtype:
            raise UserError(
                f"checkpoint {path} does not match this run's configuration at {jax.tree_util.keystr(p)}"
            )
    return jax.tree_util.tree_unflatten(treedef, leaves), int(marker["iteration"]), marker.get("meta", {})
