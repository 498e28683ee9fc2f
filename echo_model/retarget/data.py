"""Human training/evaluation poses for the shared space, from any data spec.

Every frame of every person becomes one pose; frames missing a joint the semantics need
(hips, shoulders, elbows, wrists) are dropped, the rest get their derived joints rebuilt
(:func:`canonical_joints`) and are put in the body frame.
"""

from __future__ import annotations

import logging

import numpy as np

from echo_model.retarget.semantics import REQUIRED_JOINTS, canonical_joints, to_body_frame

log = logging.getLogger("echo_model.retarget.data")


def frames_from_sequences(seqs) -> np.ndarray:
    """(N, 22, 3) world poses: all persons, all frames whose required joints are valid."""
    out = []
    for s in seqs:
        joints = s.joints.reshape(-1, 22, 3)
        valid = s.valid.reshape(-1, 22)[:, list(REQUIRED_JOINTS)].all(axis=1)
        valid &= np.isfinite(joints).all(axis=(1, 2))
        out.append(joints[valid])
    if not out:
        return np.zeros((0, 22, 3), dtype=np.float32)
    return np.concatenate(out).astype(np.float32)


def human_poses(spec: str, max_poses: int | None = None, seed: int = 0) -> np.ndarray:
    """Body-frame poses (N, 22, 3) from a data spec (``echo_model.data.spec.load``)."""
    from echo_model.data.spec import SpecError, load

    world = frames_from_sequences(load(spec))
    if len(world) == 0:
        raise SpecError(spec, "no frame with valid hips, shoulders, elbows and wrists")
    if max_poses is not None and len(world) > max_poses:
        idx = np.random.default_rng(seed).choice(len(world), max_poses, replace=False)
        world = world[np.sort(idx)]
    local = to_body_frame(canonical_joints(world))
    log.info("%s: %d human poses", spec, len(local))
    return local
