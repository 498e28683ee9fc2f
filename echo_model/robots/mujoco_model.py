"""A MuJoCo model of a robot built from its real URDF, with position actuators: the simulated robot.

Why a builder instead of loading the URDF as is: MuJoCo reads URDF kinematics and inertias but
not COLLADA meshes, and a robot holding a pose needs actuators that URDF does not describe. So:

* links keep their URDF ``<inertial>`` (a link without one gets a small mass so the body can
  move); visuals are dropped; each collision mesh (STL or COLLADA, loaded with trimesh) becomes
  the box of its bounding box, primitives stay as they are. Contacts are off by default: a fixed
  base arm robot whose boxes overlap would otherwise jam its own joints (``contacts=True`` turns
  them on, e.g. for a scene with objects);
* gravity is compensated per body (MuJoCo ``gravcomp``), as the robots' own controllers do;
* every movable joint gets a position actuator with an effort limit (URDF ``<limit effort>``)
  and a gain from a closed-loop bandwidth: ``kp = M_ii (2 pi f)^2`` with ``M_ii`` the joint's
  diagonal of the mass matrix, critically damped (``kv = 2 sqrt(kp M_ii)``); per-joint ``kp``
  overrides are allowed. Joints outside the robot config's subset hold their neutral position.

Static friction (URDF ``friction``) is left out, as a robot's position controller overcomes it;
joint damping stays, capped at ``MAX_DAMPING_SHARE`` of the effort limit at the velocity limit. The commanded velocity is fed forward (``ctrl = p + (kv + damping) / kp * v``)
so tracking a moving command has no velocity lag; :meth:`SimRobot.hold` drops the feed-forward, as a real controller holds
its last position when commands stop. No zenoh here: :mod:`services.sim` runs it in real time.
"""

from __future__ import annotations

import logging
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

log = logging.getLogger("echo_model.robots.mujoco_model")

DEFAULT_TIMESTEP_S = 0.002
DEFAULT_BANDWIDTH_HZ = 8.0
DEFAULT_ARMATURE = 0.01  # kg m^2 (rotor inertia seen at the joint): keeps light wrist joints stiff-stable
DEFAULT_EFFORT = 100.0  # N m or N where the URDF gives none
_MIN_MASS = 0.01
# Joint damping at most this share of the effort limit at the velocity limit: URDFs written for
# Gazebo carry dampings (TIAGo's arm: 40 N m s/rad against 26 N m) that no effort could overcome.
MAX_DAMPING_SHARE = 0.2


class SimModelError(ValueError):
    """The URDF cannot be turned into a MuJoCo model; the message names the file and the problem."""


@dataclass(frozen=True)
class SimOptions:
    timestep_s: float = DEFAULT_TIMESTEP_S
    bandwidth_hz: float = DEFAULT_BANDWIDTH_HZ
    armature: float = DEFAULT_ARMATURE
    gains: Mapping[str, float] = field(default_factory=dict)  # joint -> kp override
    contacts: bool = False


def _mesh_box(mesh_path: Path, scale: Sequence[float]) -> tuple[np.ndarray, np.ndarray] | None:
    """(centre, half sizes) of a mesh's axis-aligned bounding box in its own frame, or None."""
    import trimesh

    try:
        mesh = trimesh.load(str(mesh_path), force="mesh")
        lo, hi = np.asarray(mesh.bounds, dtype=np.float64) * np.asarray(scale, dtype=np.float64)
    except Exception as exc:  # a mesh that does not load only costs its collision shape
        log.warning("mesh %s: cannot load (%s); link keeps no collision shape", mesh_path, exc)
        return None
    lo, hi = np.minimum(lo, hi), np.maximum(lo, hi)
    return (lo + hi) / 2.0, np.maximum((hi - lo) / 2.0, 1e-3)


def _fmt(v: Sequence[float]) -> str:
    return " ".join(f"{float(x):.9g}" for x in v)


def simplified_urdf(urdf_path: Path) -> str:
    """The URDF with visuals dropped, collision meshes replaced by boxes and every link massive."""
    try:
        root = ET.parse(urdf_path).getroot()
    except (ET.ParseError, OSError) as exc:
        raise SimModelError(f"URDF {urdf_path}: cannot read: {exc}") from None
    base = urdf_path.parent
    boxes = dropped = 0
    for link in root.findall("link"):
        for vis in link.findall("visual"):
            link.remove(vis)
        for col in link.findall("collision"):
            geom = col.find("geometry")
            mesh = geom.find("mesh") if geom is not None else None
            if mesh is None:
                continue
            filename = mesh.get("filename", "").replace("package://", "")
            scale = [float(x) for x in mesh.get("scale", "1 1 1").split()]
            box = _mesh_box(base / filename, scale)
            if box is None:
                link.remove(col)
                dropped += 1
                continue
            centre, half = box
            origin = col.find("origin")
            xyz = np.array([float(x) for x in (origin.get("xyz", "0 0 0") if origin is not None else "0 0 0").split()])
            rpy = np.array([float(x) for x in (origin.get("rpy", "0 0 0") if origin is not None else "0 0 0").split()])
            if origin is None:
                origin = ET.SubElement(col, "origin")
            origin.set("xyz", _fmt(xyz + _rpy_matrix(rpy) @ centre))
            origin.set("rpy", _fmt(rpy))
            geom.remove(mesh)
            ET.SubElement(geom, "box", {"size": _fmt(2.0 * half)})
            boxes += 1
        inertial = link.find("inertial")
        if inertial is not None:
            _sanitise_inertia(inertial)
        else:
            inertial = ET.SubElement(link, "inertial")
            ET.SubElement(inertial, "mass", {"value": str(_MIN_MASS)})
            ET.SubElement(inertial, "inertia", {"ixx": "1e-5", "iyy": "1e-5", "izz": "1e-5",
                                                "ixy": "0", "ixz": "0", "iyz": "0"})
    for tag in ("gazebo", "transmission", "ros2_control"):
        for el in root.findall(tag):
            root.remove(el)
    ET.SubElement(root, "mujoco").append(ET.Element("compiler", {"discardvisual": "true", "fusestatic": "true",
                                                                  "balanceinertia": "true"}))
    log.info("URDF %s: %d collision meshes as boxes, %d dropped", urdf_path, boxes, dropped)
    return ET.tostring(root, encoding="unicode")


def _sanitise_inertia(inertial: ET.Element) -> None:
    """Degenerate URDF inertias (zeros on antennas and sensor mounts) -> a small positive diagonal;
    MuJoCo refuses a tensor without positive eigenvalues."""
    mass = inertial.find("mass")
    if mass is None or not float(mass.get("value", "0")) > 0:
        if mass is None:
            mass = ET.SubElement(inertial, "mass")
        mass.set("value", str(_MIN_MASS))
    el = inertial.find("inertia")
    if el is None:
        el = ET.SubElement(inertial, "inertia")
    get = lambda k: float(el.get(k, "0"))  # noqa: E731
    tensor = np.array([[get("ixx"), get("ixy"), get("ixz")], [get("ixy"), get("iyy"), get("iyz")],
                       [get("ixz"), get("iyz"), get("izz")]])
    eig = np.linalg.eigvalsh(tensor)
    d = np.diag(tensor)
    # positive definite and satisfying the triangle inequality of principal moments
    if eig.min() > 1e-12 and all(eig[i] + eig[j] >= eig[k] for i, j, k in ((0, 1, 2), (0, 2, 1), (1, 2, 0))):
        return
    diag = np.maximum(np.abs(d), 1e-6)
    diag = np.maximum(diag, diag.max() / 2.0)  # triangle inequality
    for k, v in zip(("ixx", "iyy", "izz"), diag):
        el.set(k, f"{v:.9g}")
    for k in ("ixy", "ixz", "iyz"):
        el.set(k, "0")


def _rpy_matrix(rpy: np.ndarray) -> np.ndarray:
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def _urdf_efforts(urdf_path: Path) -> dict[str, float]:
    out = {}
    for joint in ET.parse(urdf_path).getroot().findall("joint"):
        lim = joint.find("limit")
        if lim is not None and lim.get("effort") not in (None, "", "0"):
            out[joint.get("name", "")] = float(lim.get("effort"))
    return out


class SimRobot:
    """The compiled model + data of one robot; commands and state in the robot config's joint order."""

    def __init__(self, robot: Any, options: SimOptions | None = None) -> None:
        import mujoco

        self.options = opt = options or SimOptions()
        if not (1e-4 <= opt.timestep_s <= 0.02):
            raise SimModelError(f"timestep_s must be in [0.0001, 0.02] s, got {opt.timestep_s}")
        if not opt.bandwidth_hz > 0:
            raise SimModelError(f"bandwidth_hz must be > 0, got {opt.bandwidth_hz}")
        unknown = sorted(set(opt.gains) - set(robot.joint_names))
        if unknown:
            raise SimModelError(f"gains: {unknown} are not joints of {robot.name} ({list(robot.joint_names)[:6]}...)")
        urdf_path = Path(robot.urdf_path)
        self.name = robot.name
        self.joint_names = tuple(robot.joint_names)
        try:
            spec = mujoco.MjSpec.from_string(simplified_urdf(urdf_path))
            spec.option.timestep = opt.timestep_s
            spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
            if not opt.contacts:
                spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
            for body in spec.bodies:
                body.gravcomp = 1.0
            movable = [j for j in spec.joints if j.type in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE)]
            efforts = _urdf_efforts(urdf_path)
            vmax = dict(zip(robot.joint_names, robot.velocity))
            for j in movable:
                j.armature = opt.armature
                j.frictionloss = 0.0  # a robot's position controller overcomes static friction
                cap = MAX_DAMPING_SHARE * efforts.get(j.name, DEFAULT_EFFORT) / float(vmax.get(j.name, 1.0))
                j.damping = np.minimum(np.asarray(j.damping, dtype=float), cap)
            model = spec.compile()
        except Exception as exc:  # MuJoCo's compiler errors name the element
            raise SimModelError(f"robot {robot.name}: MuJoCo cannot build {urdf_path}: {exc}") from exc
        names = [j.name for j in movable]
        missing = [j for j in self.joint_names if j not in names]
        if missing:
            raise SimModelError(f"robot {robot.name}: MuJoCo model lacks joints {missing}")
        # Gains from the mass matrix at the neutral pose, then actuators on a second compile.
        data = mujoco.MjData(model)
        neutral = {n: robot.fixed_positions.get(n, 0.0) for n in names}
        for n in self.joint_names:
            i = self.joint_names.index(n)
            neutral[n] = float(np.clip(0.0, robot.lower[i], robot.upper[i]))
        for n in names:
            data.qpos[model.joint(n).qposadr[0]] = neutral[n]
        mujoco.mj_forward(model, data)
        full = np.zeros((model.nv, model.nv))
        mujoco.mj_fullM(model, data, full)  # MuJoCo >= 3.3.x signature (model, data, dst)
        w = 2.0 * math.pi * opt.bandwidth_hz
        self.kp = np.zeros(len(names))
        self.kv = np.zeros(len(names))
        for k, (j, n) in enumerate(zip(movable, names)):
            m_ii = float(full[model.joint(n).dofadr[0], model.joint(n).dofadr[0]])
            damping = float(model.dof_damping[model.joint(n).dofadr[0]])
            kp = float(opt.gains.get(n, max(m_ii * w * w, damping * w)))
            kv = 2.0 * math.sqrt(kp * m_ii)
            self.kp[k], self.kv[k] = kp, kv
            effort = efforts.get(n, DEFAULT_EFFORT)
            act = spec.add_actuator()
            act.name, act.target = f"{n}_position", n
            act.trntype = mujoco.mjtTrn.mjTRN_JOINT
            act.set_to_position(kp=kp, kv=kv)
            act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
            act.forcerange = [-effort, effort]
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self._mj = mujoco
        self.all_joints = tuple(names)
        self._qadr = np.array([self.model.joint(n).qposadr[0] for n in self.joint_names])
        self._vadr = np.array([self.model.joint(n).dofadr[0] for n in self.joint_names])
        self._act = np.array([self.model.actuator(f"{n}_position").id for n in self.joint_names])
        damping = np.array([float(self.model.dof_damping[self.model.joint(n).dofadr[0]]) for n in names])
        self._lead = ((self.kv + damping) / self.kp)[[names.index(n) for n in self.joint_names]]
        self.effort_limit = np.array([efforts.get(n, DEFAULT_EFFORT) for n in self.joint_names])
        for n in names:
            self.data.qpos[self.model.joint(n).qposadr[0]] = neutral[n]
            self.data.ctrl[self.model.actuator(f"{n}_position").id] = neutral[n]
        self._mj.mj_forward(self.model, self.data)
        self._held = self.positions()

    @property
    def timestep_s(self) -> float:
        return float(self.model.opt.timestep)

    def reset(self, positions: np.ndarray) -> None:
        """Put the commanded joints at ``positions``, at rest, holding there."""
        self.data.qpos[self._qadr] = positions
        self.data.qvel[:] = 0.0
        self.data.ctrl[self._act] = positions
        self._held = np.asarray(positions, dtype=np.float64).copy()
        self._mj.mj_forward(self.model, self.data)

    def command(self, positions: np.ndarray, velocities: np.ndarray | None = None) -> None:
        """Track ``positions`` (config joint order) with ``velocities`` fed forward."""
        p = np.asarray(positions, dtype=np.float64)
        self._held = p.copy()
        self.data.ctrl[self._act] = p if velocities is None else p + self._lead * np.asarray(velocities, np.float64)

    def hold(self) -> None:
        """Hold the last commanded positions (no feed-forward): what a robot does when commands stop."""
        self.data.ctrl[self._act] = self._held

    def step(self, n: int = 1) -> None:
        self._mj.mj_step(self.model, self.data, nstep=int(n))

    def positions(self) -> np.ndarray:
        return self.data.qpos[self._qadr].copy()

    def velocities(self) -> np.ndarray:
        return self.data.qvel[self._vadr].copy()

    def efforts(self) -> np.ndarray:
        return self.data.actuator_force[self._act].copy()
