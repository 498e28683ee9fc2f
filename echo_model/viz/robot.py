"""The robot as a mesh-free link drawing: every URDF joint is a segment parent link → child link.

Positions come from the robots area's batched FK (``RobotModel.fk`` with every link); the
Foxglove export also needs each link's orientation, so ``link_matrices`` runs the same
pytorch-kinematics chain on the same kinematic-only URDF and keeps full 4x4 transforms.

Placement: the robot stands where the person it replaces stands (the ``person`` of its
JointTargets), turned the way that person faces, feet (lowest link) on the floor.
"""

from __future__ import annotations

import logging
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from protocol.layouts import J

log = logging.getLogger("echo_model.viz.robot")


@dataclass
class RobotFigure:
    """FK-driven link drawing of one robot."""

    name: str
    joint_names: tuple[str, ...]
    links: tuple[str, ...]  # every link of the kinematic URDF, root first
    edges: tuple[tuple[int, int], ...]  # (parent, child) link indices, one per URDF joint
    parent_of: dict[str, tuple[str, str]]  # child link -> (parent link, joint name)
    semantic: tuple[int, ...]  # indices of torso, head, L sh/el/wr, R sh/el/wr in `links`
    root_to_body: np.ndarray  # (3, 3) URDF root → body frame (x left, y up, z forward)
    model: object = field(repr=False)
    floor_lift: float = 0.0  # metres to raise the body frame so the lowest link is on y = 0

    @classmethod
    def load(cls, name: str, search_path=None) -> "RobotFigure":
        from echo_model.robots.registry import get_robot
        from echo_model.robots.urdf import kinematic_urdf_text

        model = get_robot(name, search_path)
        root = ET.fromstring(kinematic_urdf_text(Path(model.urdf_path)))
        children = {}
        for joint in root.findall("joint"):
            parent = joint.find("parent").get("link")
            child = joint.find("child").get("link")
            children[child] = (parent, joint.get("name"))
        link_names = [l.get("name") for l in root.findall("link")]
        ordered = [model.root_link] + [l for l in link_names if l != model.root_link and l in children]
        index = {n: i for i, n in enumerate(ordered)}
        edges = tuple((index[p], index[c]) for c, (p, _) in children.items() if p in index and c in index)
        semantic = tuple(index[l] for l in model.semantic_links)
        fig = cls(
            name=name, joint_names=tuple(model.joint_names), links=tuple(ordered), edges=edges, parent_of=children,
            semantic=semantic, root_to_body=np.asarray(model.root_to_body, dtype=np.float64), model=model,
        )
        rest = fig.body_points(np.zeros((1, len(fig.joint_names)), dtype=np.float32))[0]
        fig.floor_lift = float(-rest[:, 1].min())
        return fig

    def body_points(self, q: np.ndarray) -> np.ndarray:
        """(B, J) joint vectors → (B, L, 3) link origins in the body frame (x left, y up, z fwd)."""
        import torch

        q = np.asarray(q, dtype=np.float32)
        if q.ndim == 1:
            q = q[None]
        if q.shape[1] != len(self.joint_names):
            raise ValueError(f"robot {self.name}: joint vector has {q.shape[1]} values, expected {len(self.joint_names)}")
        with torch.no_grad():
            p = self.model.fk(torch.as_tensor(q), links=self.links).numpy().astype(np.float64)
        return p @ self.root_to_body.T

    def link_matrices(self, q: np.ndarray) -> np.ndarray:
        """(B, J) → (B, L, 4, 4) link poses in the URDF root frame (same chain as RobotModel.fk)."""
        import pytorch_kinematics as pk
        import torch

        from echo_model.robots.urdf import kinematic_urdf_text

        q = np.asarray(q, dtype=np.float32)
        if q.ndim == 1:
            q = q[None]
        if not hasattr(self, "_chain"):
            chain = pk.build_chain_from_urdf(kinematic_urdf_text(Path(self.model.urdf_path)))
            params = chain.get_joint_parameter_names()
            fixed = getattr(self.model, "fixed_positions", {})
            self._chain = (chain, params, {n: i for i, n in enumerate(params)}, fixed)
        chain, params, pindex, fixed = self._chain
        th = torch.tensor([[fixed.get(p, 0.0) for p in params]] * q.shape[0], dtype=torch.float32)
        th[:, [pindex[j] for j in self.joint_names]] = torch.as_tensor(q)
        with torch.no_grad():
            tf = chain.forward_kinematics(th)
        eye = np.broadcast_to(np.eye(4), (q.shape[0], 4, 4))
        return np.stack([tf[l].get_matrix().numpy() if l in tf else eye for l in self.links], axis=1).astype(np.float64)


def person_frame(joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(floor position (3,), rotation (3, 3) body → world) of an intergen22 pose.

    Body frame columns: left (hip to hip, horizontal), up (+Y), forward = left × up.
    """
    joints = np.asarray(joints, dtype=np.float64)
    left = joints[J["l_hip"]] - joints[J["r_hip"]]
    left[1] = 0.0
    if np.linalg.norm(left) < 1e-6:
        left = np.array([1.0, 0.0, 0.0])
    left /= np.linalg.norm(left)
    up = np.array([0.0, 1.0, 0.0])
    forward = np.cross(left, up)
    pos = joints[J["pelvis"]].copy()
    pos[1] = 0.0
    return pos, np.stack([left, up, forward], axis=1)


def facing(position: np.ndarray, toward: np.ndarray) -> np.ndarray:
    """Body → world rotation of something at `position` looking at `toward` (horizontal)."""
    fwd = np.asarray(toward, dtype=np.float64) - np.asarray(position, dtype=np.float64)
    fwd[1] = 0.0
    if np.linalg.norm(fwd) < 1e-6:
        fwd = np.array([0.0, 0.0, 1.0])
    fwd /= np.linalg.norm(fwd)
    up = np.array([0.0, 1.0, 0.0])
    left = np.cross(up, fwd)
    return np.stack([left, up, fwd], axis=1)


def place(body_points: np.ndarray, position: np.ndarray, rotation: np.ndarray, lift: float) -> np.ndarray:
    """Body-frame points (..., 3) → world, standing at `position` (floor), turned by `rotation`."""
    return body_points @ rotation.T + np.asarray(position) + np.array([0.0, lift, 0.0])


def base_pose(observed: dict[str, np.ndarray], person: str | None, fallback_centre: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(floor position, body → world rotation) of the robot given the poses seen at one instant.

    It stands where `person` stands, turned as they are; without that person it stands 1.2 m
    to the +x side of the others, facing them.
    """
    if person is not None and person in observed:
        return person_frame(observed[person])
    others = [np.asarray(p)[J["pelvis"]] for p in observed.values()]
    centre = np.mean(others, axis=0) if others else np.asarray(fallback_centre, dtype=np.float64)
    pos = np.array([centre[0] + 1.2, 0.0, centre[2]])
    return pos, facing(pos, centre)


BESIDE_M = 0.9  # how far beside the person it replaces the renderer draws the robot


def beside_pose(observed: dict[str, np.ndarray], person: str | None, fallback_centre: np.ndarray,
                gap_m: float = BESIDE_M) -> tuple[np.ndarray, np.ndarray]:
    """Like :func:`base_pose`, but `gap_m` beside the person, on the side away from the others.

    For a video: robot and person side by side, turned the same way, so their poses can be
    compared at a glance instead of one figure hiding the other.
    """
    pos, rot = base_pose(observed, person, fallback_centre)
    if person is None or person not in observed:
        return pos, rot
    others = [np.asarray(p)[J["pelvis"]] for pid, p in observed.items() if pid != person]
    away = pos - np.mean(others, axis=0) if others else rot[:, 0].copy()
    away[1] = 0.0
    if np.linalg.norm(away) < 1e-6:
        away = rot[:, 0].copy()
    return pos + gap_m * away / np.linalg.norm(away), rot
