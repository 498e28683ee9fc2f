"""Load a URDF (yourdfpy, for validation and limits) and run batched FK (pytorch-kinematics).

torch and pytorch-kinematics are imported only when FK is first used, so importing the
registry (e.g. for limits in the smoothing service) stays light.

FK is built from a *kinematic-only* copy of the URDF (links and joints, nothing else): meshes,
``package://`` paths, gazebo and ros2_control tags never matter for retargeting and only slow
parsing or fail on machines without the mesh packages.
"""

from __future__ import annotations

import logging
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from echo_model.robots.config import RobotConfig, RobotLinks

log = logging.getLogger("echo_model.robots.urdf")

_KINEMATIC_JOINT_TAGS = {"parent", "child", "origin", "axis", "limit", "mimic"}


class RobotModelError(ValueError):
    """A URDF does not match its robot config (missing joint/link, unusable limits)."""


def kinematic_urdf_text(path: Path) -> str:
    """The URDF reduced to ``<link name>`` and ``<joint>`` elements (origins, axes, limits)."""
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise RobotModelError(f"URDF {path}: not valid XML: {exc}") from None
    if root.tag != "robot":
        raise RobotModelError(f"URDF {path}: root element is <{root.tag}>, expected <robot>")
    out = ET.Element("robot", {"name": root.get("name", "robot")})
    for link in root.findall("link"):
        ET.SubElement(out, "link", {"name": link.get("name", "")})
    for joint in root.findall("joint"):
        j = ET.SubElement(out, "joint", dict(joint.attrib))
        for child in joint:
            if child.tag in _KINEMATIC_JOINT_TAGS:
                j.append(child)
    return ET.tostring(out, encoding="unicode")


@dataclass
class RobotModel:
    """One robot: the retargeting joint subset (fixed order), its limits, and batched FK.

    ``lower``/``upper`` are position limits (rad or m), ``velocity`` the URDF velocity limits;
    all (J,) float64 in ``joint_names`` order. Joints outside the subset are held at
    ``fixed_positions`` (0, or mid-range where 0 is outside the limits).
    """

    name: str
    urdf_path: Path
    joint_names: tuple[str, ...]
    joint_types: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    links: RobotLinks
    root_to_body: np.ndarray
    root_link: str
    fixed_positions: dict[str, float]
    _urdf_text: str = field(repr=False)
    _chains: dict = field(default_factory=dict, repr=False)

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    @property
    def semantic_links(self) -> tuple[str, ...]:
        return self.links.semantic()

    # ----------------------------------------------------------------- limits and sampling
    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """(n, J) joint vectors drawn uniformly inside the position limits."""
        return rng.uniform(self.lower, self.upper, size=(n, self.num_joints))

    def clamp(self, q: np.ndarray) -> tuple[np.ndarray, int]:
        """Clip (..., J) to the position limits; returns the clipped array and how many values moved."""
        q = np.asarray(q, dtype=np.float64)
        if q.shape[-1] != self.num_joints:
            raise ValueError(f"robot {self.name}: joint vector has {q.shape[-1]} values, expected {self.num_joints}")
        out = np.clip(q, self.lower, self.upper)
        return out, int(np.count_nonzero(out != q))

    # ----------------------------------------------------------------- forward kinematics
    def _chain(self, device, dtype):
        key = (str(device), dtype)
        if key not in self._chains:
            import pytorch_kinematics as pk
            import torch

            chain = pk.build_chain_from_urdf(self._urdf_text).to(device=device, dtype=dtype)
            params = chain.get_joint_parameter_names()
            index = {n: i for i, n in enumerate(params)}
            missing = [j for j in self.joint_names if j not in index]
            if missing:
                raise RobotModelError(f"robot {self.name}: FK chain lacks joints {missing}")
            template = torch.tensor([self.fixed_positions.get(p, 0.0) for p in params], device=device, dtype=dtype)
            cols = torch.tensor([index[j] for j in self.joint_names], device=device, dtype=torch.long)
            self._chains[key] = (chain, template, cols, {})
        return self._chains[key]

    def fk(self, q: "torch.Tensor | np.ndarray", links: tuple[str, ...] | None = None) -> "torch.Tensor":
        """Link origins (B, L, 3) in the URDF root frame for joint vectors (B, J).

        Differentiable; runs on ``q``'s device and dtype (numpy input → float32 CPU tensor).
        ``links`` defaults to :attr:`semantic_links`.
        """
        return self.fk_matrices(q, links)[..., :3, 3]

    def fk_matrices(self, q: "torch.Tensor | np.ndarray", links: tuple[str, ...] | None = None) -> "torch.Tensor":
        """As :meth:`fk` but the full link poses (B, L, 4, 4) (orientation too: torso/head axes)."""
        import torch

        if not isinstance(q, torch.Tensor):
            q = torch.as_tensor(np.asarray(q), dtype=torch.float32)
        if q.ndim != 2 or q.shape[1] != self.num_joints:
            raise ValueError(f"robot {self.name}: fk expects (B, {self.num_joints}), got {tuple(q.shape)}")
        links = tuple(links) if links is not None else self.semantic_links
        chain, template, cols, frame_cache = self._chain(q.device, q.dtype)
        if links not in frame_cache:
            names = set(chain.get_frame_names(exclude_fixed=False))
            unknown = [l for l in links if l not in names]
            if unknown:
                raise RobotModelError(f"robot {self.name}: unknown links {unknown} (URDF {self.urdf_path})")
            frame_cache[links] = chain.get_frame_indices(*links)
        th = template.expand(q.shape[0], -1).clone()
        th[:, cols] = q
        tf = chain.forward_kinematics(th, frame_indices=frame_cache[links])
        return torch.stack([tf[l].get_matrix() for l in links], dim=1)

    def fk_body(self, q: "torch.Tensor | np.ndarray", links: tuple[str, ...] | None = None) -> "torch.Tensor":
        """As :meth:`fk`, rotated into the common body frame (x left, y up, z forward)."""
        import torch

        p = self.fk(q, links)
        r = torch.as_tensor(self.root_to_body, dtype=p.dtype, device=p.device)
        return p @ r.T


def _limits(joint, name: str, robot: str) -> tuple[float, float, float]:
    if joint.type == "continuous":
        vel = joint.limit.velocity if joint.limit is not None and joint.limit.velocity else math.inf
        return -math.pi, math.pi, float(vel)
    if joint.limit is None or joint.limit.lower is None or joint.limit.upper is None:
        raise RobotModelError(f"robot {robot}: joint {name} has no position limits in the URDF")
    lo, hi = float(joint.limit.lower), float(joint.limit.upper)
    if not lo < hi:
        raise RobotModelError(f"robot {robot}: joint {name} limits [{lo}, {hi}] are empty")
    vel = float(joint.limit.velocity) if joint.limit.velocity else math.inf
    return lo, hi, vel


def _root_link(urdf) -> str:
    children = {j.child for j in urdf.joint_map.values()}
    roots = [name for name in urdf.link_map if name not in children]
    return roots[0] if roots else ""


def load_robot(config: RobotConfig, urdf_path: Path) -> RobotModel:
    """Validate ``urdf_path`` against ``config`` with yourdfpy and build the model."""
    import yourdfpy

    urdf_path = Path(urdf_path)
    try:  # strict first: yourdfpy recovers from broken XML, then reports "no movable joints"
        ET.parse(urdf_path)
    except ET.ParseError as exc:
        raise RobotModelError(f"robot {config.name}: URDF {urdf_path}: not valid XML: {exc}") from None
    except OSError as exc:
        raise RobotModelError(f"robot {config.name}: URDF {urdf_path}: cannot read: {exc.strerror}") from None
    try:
        urdf = yourdfpy.URDF.load(str(urdf_path), load_meshes=False, build_scene_graph=False,
                                  build_collision_scene_graph=False, load_collision_meshes=False)
    except Exception as exc:  # yourdfpy raises assorted types for malformed files
        raise RobotModelError(f"robot {config.name}: cannot load URDF {urdf_path}: {exc}") from exc
    movable = {n: j for n, j in urdf.joint_map.items() if j.type in ("revolute", "prismatic", "continuous")}
    missing = [j for j in config.joints if j not in movable]
    if missing:
        raise RobotModelError(
            f"robot {config.name}: URDF {urdf_path} has no movable joints {missing} (config {config.source})")
    links_missing = [l for l in config.links.semantic() if l not in urdf.link_map]
    if links_missing:
        raise RobotModelError(f"robot {config.name}: URDF {urdf_path} has no links {links_missing} (config {config.source})")
    lim = np.array([_limits(movable[j], j, config.name) for j in config.joints], dtype=np.float64)
    fixed: dict[str, float] = {}
    for name, joint in movable.items():
        if name in config.joints:
            continue
        try:
            lo, hi, _ = _limits(joint, name, config.name)
        except RobotModelError:
            lo, hi = -math.inf, math.inf
        fixed[name] = 0.0 if lo <= 0.0 <= hi else 0.5 * (lo + hi)
    return RobotModel(
        name=config.name, urdf_path=urdf_path, joint_names=config.joints,
        joint_types=tuple(movable[j].type for j in config.joints),
        lower=lim[:, 0].copy(), upper=lim[:, 1].copy(), velocity=lim[:, 2].copy(),
        links=config.links, root_to_body=config.root_to_body, root_link=_root_link(urdf),
        fixed_positions=fixed, _urdf_text=kinematic_urdf_text(urdf_path),
    )
