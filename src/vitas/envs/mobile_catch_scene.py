"""The Mobile Catch scene (``vitas.envs.mobile_catch``): a mobile base, an xArm7 and an Inspire
right hand built from robosuite 1.5.2's MJCF assets with ``MjSpec`` + ``attach``, the five thrown
objects of Catch It!, the hand's tactile pads and their place in the 32x32 canvas.

Robot (world frame: z up, the thrower stands at +y, the robot starts at the origin facing +y):
* base ``mc_base``: robosuite's Omron mobile base (its visual meshes, drawn as convex hulls, and
  the two support cylinders) on two slide joints ``base_x`` / ``base_y`` along the base's side
  (world x) and forward (world y) axes; no yaw joint (Catch It! commands base x/y velocities only).
  Velocity servos (kv ``BASE_KV``, force limit ``BASE_FORCE``) on a ``BASE_MASS`` body.
* arm: robosuite's xArm7 (``robots/xarm7/robot.xml``), mounted on the Omron support top
  (``ARM_MOUNT`` in the base frame, the arm's x axis forward); joint position servos
  (``ARM_KP``, ``ARM_KV``, torque limit ``ARM_TORQUE``, the xArm motors' 80 N m), gravity
  compensated.
* hand: robosuite's Inspire right hand (``grippers/inspire_right_hand.xml``, 12 joints) attached at
  the arm's ``right_hand`` body as robosuite mounts it; its own actuators are replaced by joint
  position servos (``HAND_KP``, ``HAND_KV``, ``HAND_TORQUE``) driven through 6 synergies (the real
  Inspire RH56's 6 motors: the four fingers' flexion, thumb flexion, thumb rotation), see
  ``SYNERGIES``. Gravity compensated.
Every robot geom collides only with the thrown object (no self-collision, no floor contact: the
base slides), so contacts appear only when the object touches something.

Meshes are drawn and collided as their convex hulls (MuJoCo collides any mesh as its hull
anyway; drawing the hulls keeps a 64x64 software-rendered frame cheap: the Inspire hand's
visual meshes alone have 112k triangles).

Tactile pads (``PadConfig``, 3x3 taxels, ``pad32``): one per segment on the palmar face of the
segment (found from the segment's hull: the pad's sensing face lies ``PAD_LIFT`` outside the
hull over the whole pad), plus one on the palm. The Inspire index / middle / ring / little
fingers have two links (proximal; distal = the fused middle + distal phalanx with the tip): pads
``proximal`` (proximal link), ``distal`` and ``tip`` (both on the distal link, its proximal and
its fingertip part); their ``middle`` slot stays zero. The thumb has three links past its
rotation link: ``proximal`` (proximal_2), ``middle``, ``distal`` and ``tip`` (both on the distal
link; the metacarpal's pad on its palm-side face, the phalanges' on their pulp). The tip pads
face the rounded fingertip (turned ``TIP_TILT`` toward the tip). 17 pads in all;
``TACTILE_BLOCKS`` gives each pad's 3x3 block in the canvas.
"""

from __future__ import annotations

import functools
import importlib.util
import math
import os
import struct
from typing import Any

import numpy as np

from vitas.envs.tactile import PadConfig, add_pads

# ---------------------------------------------------------------------------------------------
# Robot constants
# ---------------------------------------------------------------------------------------------
BASE_MASS = 60.0  # kg (the Omron base and its column; Catch It!'s Ranger Mini body: 100 kg)
BASE_KV = 600.0  # N s/m: velocity servo gain (time constant ~ mass / kv ~ 0.12 s)
BASE_FORCE = 400.0  # N: servo force limit (~5.5 m/s^2 with the arm on board)
BASE_RANGE = 3.0  # m: slide range from the start (both axes)
ARM_MOUNT = (0.0, 0.0, 0.70)  # arm base in the base frame: the Omron support top (robosuite)
ARM_KP = np.array([800.0, 800.0, 600.0, 600.0, 300.0, 300.0, 150.0])  # N m / rad
ARM_KV = np.array([60.0, 60.0, 40.0, 40.0, 15.0, 15.0, 6.0])  # N m s / rad
ARM_TORQUE = 80.0  # N m (the xArm7 XML's motor range)
ARM_ARMATURE = 0.05
HAND_MOUNT_QUAT = (-0.5, 0.5, 0.5, -0.5)  # robosuite's Inspire mount (PandaDexRH gripper_mount_quat_offset)
HAND_KP = 3.0  # N m / rad
HAND_KV = 0.08
HAND_TORQUE = 0.6  # N m
HAND_DAMPING = 0.02  # joint damping (the XML's 1.0 makes the fingers close in ~0.5 s)
HAND_ARMATURE = 0.001
ARM_JOINTS = tuple(f"arm_joint{i}" for i in range(1, 8))
HAND_JOINTS = (
    "hand_joint_r_index_proximal", "hand_joint_r_index_distal",
    "hand_joint_r_middle_proximal", "hand_joint_r_middle_distal",
    "hand_joint_r_ring_proximal", "hand_joint_r_ring_distal",
    "hand_joint_r_pinky_proximal", "hand_joint_r_pinky_distal",
    "hand_joint_r_thumb_proximal_1", "hand_joint_r_thumb_proximal_2",
    "hand_joint_r_thumb_middle", "hand_joint_r_thumb_distal",
)  # fmt: skip
# synergy -> the joints it drives (each from 0 to its upper limit as the synergy goes 0 -> 1)
SYNERGIES = (
    ("index", ("hand_joint_r_index_proximal", "hand_joint_r_index_distal")),
    ("middle", ("hand_joint_r_middle_proximal", "hand_joint_r_middle_distal")),
    ("ring", ("hand_joint_r_ring_proximal", "hand_joint_r_ring_distal")),
    ("pinky", ("hand_joint_r_pinky_proximal", "hand_joint_r_pinky_distal")),
    ("thumb_flex", ("hand_joint_r_thumb_proximal_2", "hand_joint_r_thumb_middle",
                    "hand_joint_r_thumb_distal")),
    ("thumb_rot", ("hand_joint_r_thumb_proximal_1",)),
)  # fmt: skip
PALM_BODY = "hand_r_palm"
# palm centre (the catch point) and palm normal in the palm frame: fingers along -y, the palm
# face at x = -0.023 (normal -x), thumb toward -z
PALM_SITE_POS = (-0.035, -0.06, 0.002)
PALM_NORMAL = (-1.0, 0.0, 0.0)

# ---------------------------------------------------------------------------------------------
# Objects (Catch It!'s training objects; half sizes = the middle of its size ranges)
# ---------------------------------------------------------------------------------------------
OBJECT_SHAPES = ("box", "cylinder", "sphere", "ellipsoid", "capsule")
OBJECT_SIZES = {  # MuJoCo geom size (half extents / radius, half length), m
    "box": (0.03, 0.03, 0.03),
    "cylinder": (0.03, 0.03),
    "sphere": (0.04,),
    "ellipsoid": (0.03, 0.045, 0.045),
    "capsule": (0.03, 0.0325),
}
OBJECT_FRICTION = (0.95, 0.3, 0.1)  # Catch It!'s object friction (condim 4)
OBJECT_MASS = 0.05  # kg at compile; reset draws U(OBJECT_MASS_RANGE) and scales the inertia
PARK = np.array([0.0, -6.0, 0.5])  # where the inactive objects wait (x spaced 0.3 m)
HIDDEN_GROUP = 3  # geom group the camera does not draw
HULL_VERTS = 64  # vertices of each mesh's convex hull (drawn and collided)
ARM_PIECES = 6  # convex pieces per xArm7 link mesh (its links are bent: one hull is a blob)

# ---------------------------------------------------------------------------------------------
# Collision bits: the object collides with everything, nothing else collides with anything
# ---------------------------------------------------------------------------------------------
OBJ_BITS = (1, 1)  # (contype, conaffinity)
WORLD_BITS = (2, 1)

# ---------------------------------------------------------------------------------------------
# Camera: fixed in the world at the robot's right (+x), seeing the whole robot at its start, the
# catch zone (the base moves up to ~1.5 m) and the throw from its start (y in [2.2, 2.5]) to its
# apex (z up to ~2 m); the object is 1-3 pixels wide at 64x64
# ---------------------------------------------------------------------------------------------
CAMERA_POS = (2.7, 0.0, 1.6)
CAMERA_LOOKAT = (-0.15, 1.0, 0.9)
CAMERA_FOVY = 62.0

# ---------------------------------------------------------------------------------------------
# Tactile pads and canvas layout
# ---------------------------------------------------------------------------------------------
FINGERS = ("thumb", "index", "middle", "ring", "pinky")
SEGMENTS = ("tip", "distal", "middle", "proximal")
PAD_GRID = (3, 3)
PAD_LIFT = 0.0008  # m: the sensing face lies this far outside the segment's hull
FINGER_PAD_HALF = (0.0075, 0.0065)  # along the segment, across it (m): the finger's width
THUMB_TIP_PAD_HALF = (0.0045, 0.0065)
THUMB_PROXIMAL_PAD_HALF = (0.012, 0.0065)  # the long thumb link that lies along the palm
PALM_PAD_HALF = (0.03, 0.03)
# finger pads: name -> (body, segment axes in the body frame, centre along the segment as a fraction
# of its length (0 = the joint), half size, tilt); axes: u along the segment (toward the tip), n the
# palmar normal; each pad is centred across the segment, its face normal is n turned by ``tilt``
# (deg) toward u (the fingertip pads face the rounded tip, where a closing finger meets the object).
_FINGER_LINK = ((0.0, 1.0, 0.0), (-1.0, 0.0, 0.0))  # index..little links: u = +y, n = -x (flexion)
_THUMB_PULP = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0))  # thumb phalanges: u = +x, n = +y (faces the
# fingers in opposition)
_THUMB_THENAR = ((1.0, 0.0, 0.0), (0.0, 0.0, 1.0))  # thumb metacarpal (proximal_2): n = +z, its
# palm-side face (in the palm plane, facing out of the palm, with the thumb at rest)
TIP_TILT = 35.0
PAD_SPECS: dict[str, tuple[str, tuple[tuple[float, ...], ...], float, tuple[float, float], float]]
PAD_SPECS = {}
for _f in ("index", "middle", "ring", "pinky"):
    _b = f"hand_r_{_f}"
    PAD_SPECS[f"{_f}_proximal"] = (f"{_b}_proximal", _FINGER_LINK, 0.5, FINGER_PAD_HALF, 0.0)
    PAD_SPECS[f"{_f}_distal"] = (f"{_b}_distal", _FINGER_LINK, 0.3, FINGER_PAD_HALF, 0.0)
    PAD_SPECS[f"{_f}_tip"] = (f"{_b}_distal", _FINGER_LINK, 0.75, FINGER_PAD_HALF, TIP_TILT)
PAD_SPECS["thumb_proximal"] = ("hand_r_thumb_proximal_2", _THUMB_THENAR, 0.6,
                               THUMB_PROXIMAL_PAD_HALF, 0.0)  # fmt: skip
PAD_SPECS["thumb_middle"] = ("hand_r_thumb_middle", _THUMB_PULP, 0.5, FINGER_PAD_HALF, 0.0)
PAD_SPECS["thumb_distal"] = ("hand_r_thumb_distal", _THUMB_PULP, 0.25, THUMB_TIP_PAD_HALF, 0.0)
PAD_SPECS["thumb_tip"] = ("hand_r_thumb_distal", _THUMB_PULP, 0.7, THUMB_TIP_PAD_HALF, TIP_TILT)
# the palm pad: body, u toward the fingers (-y), n = -x, centre (y, z) on the palm, half size
PALM_PAD = ("hand_r_palm", ((0.0, -1.0, 0.0), (-1.0, 0.0, 0.0)), (-0.06, 0.002), PALM_PAD_HALF)

# canvas blocks (top row, left column of each 3x3 block in the [32, 32] map, matrix indexing):
# fingers are block columns (thumb, index, middle, ring, pinky), segments block rows
# (tip, distal, middle, proximal from the top), the palm below the middle finger.
TACTILE_SHAPE = (3, 32, 32)
TACTILE_BLOCKS: dict[str, tuple[int, int]] = {"palm": (26, 14)}
for _i, _f in enumerate(FINGERS):
    for _j, _s in enumerate(SEGMENTS):
        TACTILE_BLOCKS[f"{_f}_{_s}"] = (2 + 6 * _j, 2 + 6 * _i)
PAD_NAMES = tuple(
    n for n in (*(f"{f}_{s}" for f in FINGERS for s in SEGMENTS), "palm")
    if n == "palm" or n in PAD_SPECS
)  # 17 pads in canvas order; the four fingers' "middle" blocks stay zero


def robosuite_assets() -> str:
    """robosuite's ``models/assets`` folder (found without importing robosuite)."""
    spec = importlib.util.find_spec("robosuite")
    if spec is None or not spec.submodule_search_locations:
        raise RuntimeError("mobile-catch loads robosuite's robot assets: pip install robosuite==1.5.2")
    return os.path.join(next(iter(spec.submodule_search_locations)), "models", "assets")


# ---------------------------------------------------------------------------------------------
# Convex hulls of the asset meshes
# ---------------------------------------------------------------------------------------------
def _mesh_vertices(path: str) -> np.ndarray:
    """The vertices [N, 3] of a binary / ASCII STL or an OBJ file (duplicates kept)."""
    with open(path, "rb") as f:
        raw = f.read()
    if path.lower().endswith(".obj") or (raw[:5] == b"solid" and b"facet" in raw[:400]):
        key = b"v " if path.lower().endswith(".obj") else b"vertex"
        rows = b" ".join(ln.split(maxsplit=1)[1] for ln in raw.splitlines()
                         if ln.lstrip().startswith(key))  # fmt: skip
        return np.array(rows.split(), dtype=np.float64).reshape(-1, 3)
    (n,) = struct.unpack_from("<I", raw, 80)
    rec = np.frombuffer(raw, dtype=np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]),
                        count=n, offset=84)  # fmt: skip
    return rec["v"].reshape(-1, 3).astype(np.float64)


def _hull(points: np.ndarray, max_vert: int) -> np.ndarray:
    """Vertices [K, 3] (K <= max_vert) of the convex hull of ``points``, in their coordinates.

    MuJoCo builds the hull (qhull) of a vertex-only mesh at compile; its compiled vertices are
    re-centred and rotated, so the hull's vertices are mapped back with the compiled mesh frame."""
    import mujoco

    s = mujoco.MjSpec()
    mesh = s.add_mesh(name="h")
    mesh.uservert = points.ravel().tolist()
    mesh.maxhullvert = max_vert
    s.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname="h", contype=0, conaffinity=0)
    m = s.compile()
    used = np.unique(m.mesh_face[: m.mesh_facenum[0]]) + m.mesh_vertadr[0]
    return m.mesh_vert[used].astype(np.float64) @ _quat_mat(m.mesh_quat[0]).T + m.mesh_pos[0]


def _clusters(v: np.ndarray, k: int, iters: int = 12) -> list[np.ndarray]:
    """Split points into k spatial clusters (k-means from a farthest-point start, deterministic)."""
    if k <= 1:
        return [v]
    fit = v[:: max(1, len(v) // 6000)]
    centres = [fit[0]]
    for _ in range(k - 1):
        dist = np.min(np.linalg.norm(fit[:, None] - np.asarray(centres)[None], axis=2), axis=1)
        centres.append(fit[int(np.argmax(dist))])
    c = np.asarray(centres)
    for _ in range(iters):
        lab = np.argmin(np.linalg.norm(fit[:, None] - c[None], axis=2), axis=1)
        c = np.stack([fit[lab == j].mean(0) if np.any(lab == j) else c[j] for j in range(k)])
    lab = np.argmin(np.linalg.norm(v[:, None] - c[None], axis=2), axis=1)
    return [v[lab == j] for j in range(k) if np.count_nonzero(lab == j) >= 4]


@functools.lru_cache(maxsize=128)
def hull_pieces(path: str, scale: tuple[float, float, float] = (1.0, 1.0, 1.0),
                pieces: int = 1) -> tuple[np.ndarray, ...]:  # fmt: skip
    """Convex pieces of a mesh file, in the file's coordinates (scaled): the hulls (each at most
    ``HULL_VERTS`` vertices) of ``pieces`` spatial clusters of its vertices (a coarse convex
    decomposition: a bent arm link is not one blob). Cached per process."""
    v = _mesh_vertices(path) * np.asarray(scale)
    return tuple(_hull(c, HULL_VERTS) for c in _clusters(v, pieces))


def _hullify(spec: Any, folder: str, pieces: int = 1) -> None:
    """Replace every file mesh of ``spec`` by convex pieces (vertex-only meshes, same frame);
    a geom of a split mesh gets a twin per extra piece (same body, pose and looks)."""
    meshdir = os.path.join(folder, spec.meshdir or "")
    users: dict[str, list[Any]] = {}
    for geom in spec.geoms:
        if geom.meshname:
            users.setdefault(geom.meshname, []).append(geom)
    for mesh in list(spec.meshes):
        if not mesh.file:
            continue
        path = os.path.join(meshdir, mesh.file)
        hulls = hull_pieces(path, tuple(float(x) for x in mesh.scale), pieces)
        mesh.uservert = hulls[0].ravel().tolist()
        mesh.scale = [1.0, 1.0, 1.0]
        mesh.file = ""
        for j, hv in enumerate(hulls[1:], 1):
            extra = spec.add_mesh(name=f"{mesh.name}_p{j}")
            extra.uservert = hv.ravel().tolist()
            for geom in users.get(mesh.name, []):
                twin = geom.parent.add_geom(
                    type=geom.type, meshname=extra.name, pos=list(geom.pos), quat=list(geom.quat),
                    material=geom.material, rgba=list(geom.rgba), group=geom.group,
                    mass=0.0, contype=geom.contype, conaffinity=geom.conaffinity)  # fmt: skip
                if geom.name:
                    twin.name = f"{geom.name}_p{j}"


def _mat_quat(cols: np.ndarray) -> list[float]:
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(cols, float).reshape(9))
    return q.tolist()


def _quat_mat(q: Any) -> np.ndarray:
    import mujoco

    r = np.zeros(9)
    mujoco.mju_quat2Mat(r, np.asarray(q, float))
    return r.reshape(3, 3)


def _set_bits(geom: Any, bits: tuple[int, int]) -> None:
    geom.contype, geom.conaffinity = bits


# ---------------------------------------------------------------------------------------------
# Robot parts
# ---------------------------------------------------------------------------------------------
def _load(rel: str, pieces: int) -> Any:
    import mujoco

    path = os.path.join(robosuite_assets(), rel)
    spec = mujoco.MjSpec.from_file(path)
    _hullify(spec, os.path.dirname(path), pieces)
    for coll in (spec.actuators, spec.sensors):
        for item in list(coll):
            spec.delete(item)
    return spec


def _add_base(world: Any) -> Any:
    """The base body (turned to face +y) with its two slide joints and its inertia."""
    import mujoco

    slide = mujoco.mjtJoint.mjJNT_SLIDE
    c = math.sqrt(0.5)
    base = world.add_body(name="mc_base", pos=[0, 0, 0], quat=[c, 0, 0, c])
    # in the base frame: x = forward = world +y, y = left = world -x
    base.add_joint(name="base_y", type=slide, axis=[1, 0, 0], range=[-BASE_RANGE, BASE_RANGE])
    base.add_joint(name="base_x", type=slide, axis=[0, -1, 0], range=[-BASE_RANGE, BASE_RANGE])
    base.mass = BASE_MASS
    base.ipos = [0, 0, 0.3]
    base.inertia = [BASE_MASS * 0.1] * 3
    base.explicitinertial = True
    return base


OMRON_PARTS = (  # omron_k.obj: rgba (robosuite's materials)
    (0.63, 0.63, 0.63), (0.10, 0.09, 0.11), (0.73, 0.73, 0.73), (0.50, 0.50, 0.50),
    (0.75, 0.75, 0.75), (0.92, 0.92, 0.92), (0.79, 0.82, 0.93), (0.25, 0.25, 0.25),
)  # fmt: skip


def build_spec(pads: bool = True) -> tuple[Any, list[PadConfig]]:
    """The whole scene as an ``MjSpec`` (not compiled) and its tactile pads."""
    import mujoco

    G = mujoco.mjtGeom
    s = mujoco.MjSpec()
    s.option.timestep = 0.002
    s.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    s.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    s.option.impratio = 5.0
    s.visual.quality.offsamples = 0
    s.visual.headlight.ambient = [0.45, 0.45, 0.45]
    s.visual.headlight.diffuse = [0.45, 0.45, 0.45]
    s.visual.headlight.specular = [0.0, 0.0, 0.0]
    s.visual.map.znear = 0.005
    w = s.worldbody
    w.add_geom(name="floor", type=G.mjGEOM_PLANE, size=[6, 6, 0.5], rgba=[0.42, 0.45, 0.5, 1],
               contype=WORLD_BITS[0], conaffinity=WORLD_BITS[1])  # fmt: skip
    light = w.add_light(name="top", pos=[0.5, 0.5, 4.0], dir=[-0.1, 0.0, -1.0])
    light.castshadow = False
    light.diffuse = [0.5, 0.5, 0.5]
    fwd = np.asarray(CAMERA_LOOKAT) - np.asarray(CAMERA_POS)
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    w.add_camera(name="cam", pos=list(CAMERA_POS), quat=_mat_quat(np.stack([right, up, -fwd], 1)),
                 fovy=CAMERA_FOVY)  # fmt: skip

    # ---- base: robosuite's Omron meshes (drawn), a box and its two support cylinders (collide)
    folder = os.path.join(robosuite_assets(), "bases", "meshes", "omron_mobile_base")
    base = _add_base(w)
    wheel = base.add_body(name="mc_wheeled", pos=[-0.20, 0, 0.192])
    for k, rgb in enumerate(OMRON_PARTS):
        mname = f"omron_{k}"
        mesh = s.add_mesh(name=mname)
        mesh.uservert = hull_pieces(os.path.join(folder, f"{mname}.obj"))[0].ravel().tolist()
        wheel.add_geom(type=G.mjGEOM_MESH, meshname=mname, rgba=[*rgb, 1], group=1, mass=0.0,
                       contype=0, conaffinity=0)  # fmt: skip
    wheel.add_geom(name="base_box", type=G.mjGEOM_BOX, size=[0.35, 0.25, 0.19], group=HIDDEN_GROUP,
                   mass=0.0, rgba=[1, 1, 1, 0], contype=WORLD_BITS[0], conaffinity=WORLD_BITS[1])  # fmt: skip
    for name, r in (("base_col0", 0.12), ("base_col1", 0.1125)):  # robosuite's support column
        base.add_geom(name=name, type=G.mjGEOM_CYLINDER, pos=[-0.05, 0, 0.5], size=[r, 0.2, 0],
                      mass=0.0, rgba=[0.95, 0.95, 0.95, 1], group=1, contype=WORLD_BITS[0],
                      conaffinity=WORLD_BITS[1])  # fmt: skip

    # ---- arm (robosuite xArm7) on the support top, hand (Inspire right) at its right_hand body
    arm = _load("robots/xarm7/robot.xml", ARM_PIECES)
    hand = _load("grippers/inspire_right_hand.xml", 1)
    mount = base.add_frame(pos=list(ARM_MOUNT))
    mount.attach_body(arm.body("base"), "arm_", "")
    hand.body("right_hand").quat = list(HAND_MOUNT_QUAT)
    s.body("arm_right_hand").add_frame().attach_body(hand.body("right_hand"), "hand_", "")
    for body in s.bodies:  # arm and hand: collide with the object only, gravity compensated
        if not body.name.startswith(("arm_", "hand_")):
            continue
        body.gravcomp = 1.0
        for geom in body.geoms:  # the hand's *_vis geoms are drawn, its *_col twins collide
            _set_bits(geom, (0, 0) if geom.name.endswith("_vis") else WORLD_BITS)
            if geom.name.endswith("_col"):
                geom.group = HIDDEN_GROUP
    for j in s.joints:
        if j.name.startswith("hand_joint"):
            j.damping = [HAND_DAMPING, 0.0, 0.0]
            j.armature = HAND_ARMATURE
        elif j.name.startswith("arm_joint"):
            j.armature = ARM_ARMATURE
            j.frictionloss = 0.0
    for k, jn in enumerate(ARM_JOINTS):
        a = s.add_actuator(name=f"act_{jn}", target=jn, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        a.set_to_position(kp=float(ARM_KP[k]), kv=float(ARM_KV[k]))
        a.forcelimited = True
        a.forcerange = [-ARM_TORQUE, ARM_TORQUE]
        a.ctrllimited = False
    for jn in HAND_JOINTS:
        a = s.add_actuator(name=f"act_{jn}", target=jn, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        a.set_to_position(kp=HAND_KP, kv=HAND_KV)
        a.forcelimited = True
        a.forcerange = [-HAND_TORQUE, HAND_TORQUE]
        a.ctrllimited = False
    for jn in ("base_x", "base_y"):
        a = s.add_actuator(name=f"act_{jn}", target=jn, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        a.set_to_velocity(kv=BASE_KV)
        a.forcelimited = True
        a.forcerange = [-BASE_FORCE, BASE_FORCE]
    palm = s.body(PALM_BODY)
    palm.add_site(name="palm_centre", pos=list(PALM_SITE_POS), size=[0.005, 0, 0], group=4)

    # ---- objects: one free body per shape; reset activates one, the others wait parked
    types = {"box": G.mjGEOM_BOX, "cylinder": G.mjGEOM_CYLINDER, "sphere": G.mjGEOM_SPHERE,
             "ellipsoid": G.mjGEOM_ELLIPSOID, "capsule": G.mjGEOM_CAPSULE}  # fmt: skip
    for k, shape in enumerate(OBJECT_SHAPES):
        body = w.add_body(name=f"obj_{shape}", pos=(PARK + [0.3 * k, 0, 0]).tolist(), gravcomp=1.0)
        body.add_freejoint(name=f"obj_{shape}_free")
        size = list(OBJECT_SIZES[shape]) + [0.0] * (3 - len(OBJECT_SIZES[shape]))
        body.add_geom(name=f"obj_{shape}", type=types[shape], size=size, mass=OBJECT_MASS,
                      rgba=[0.9, 0.05, 0.05, 1], friction=list(OBJECT_FRICTION), condim=4,
                      contype=OBJ_BITS[0], conaffinity=OBJ_BITS[1])  # fmt: skip

    pad_cfgs: list[PadConfig] = []
    if pads:
        pad_cfgs = make_pads(s)
        add_pads(s, pad_cfgs)
        for p in pad_cfgs:
            g = s.geom(f"{p.name}_pad")
            _set_bits(g, WORLD_BITS)
            g.rgba = [0.1, 0.35, 0.9, 1.0]
            g.friction = [1.0, 0.05, 0.001]
    return s, pad_cfgs


def _body_hull_points(spec: Any, body_name: str) -> np.ndarray:
    """Hull vertices of the body's collision mesh geoms, in the body frame [K, 3]."""
    body = spec.body(body_name)
    pts = []
    for geom in body.geoms:
        if geom.type != 7 or not geom.name.endswith("_col"):  # mjGEOM_MESH
            continue
        v = np.asarray(spec.mesh(geom.meshname).uservert, float).reshape(-1, 3)
        pts.append(v @ _quat_mat(geom.quat).T + np.asarray(geom.pos))
    if not pts:
        raise RuntimeError(f"body {body_name!r} has no collision mesh")
    return np.concatenate(pts)


def _hull_planes(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Face planes (a, b) of the convex hull of ``points``: inside = {x : a @ x <= b}."""
    import mujoco

    s = mujoco.MjSpec()
    mesh = s.add_mesh(name="h")
    mesh.uservert = points.ravel().tolist()
    s.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname="h", contype=0, conaffinity=0)
    m = s.compile()
    v = m.mesh_vert[: m.mesh_vertnum[0]].astype(np.float64) @ _quat_mat(m.mesh_quat[0]).T
    v += m.mesh_pos[0]
    tri = v[m.mesh_face[: m.mesh_facenum[0]]]
    a = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    a /= np.linalg.norm(a, axis=1, keepdims=True) + 1e-12
    b = np.einsum("ij,ij->i", a, tri[:, 0])
    flip = a @ v.mean(0) > b  # orient every normal outward
    a[flip], b[flip] = -a[flip], -b[flip]
    return a, b


def _pad_on_hull(name: str, body: str, pts: np.ndarray, u: np.ndarray, n: np.ndarray,
                 centre: np.ndarray, half: tuple[float, float]) -> PadConfig:  # fmt: skip
    """A pad centred (along u and across, n x u) at ``centre``, normal n, its sensing face
    ``PAD_LIFT`` outside the segment's hull over the whole pad area (the hull's surface height
    along n is found from its face planes at a 5 x 5 grid of points over the pad)."""
    y = np.cross(n, u)
    a, b = _hull_planes(pts)
    an = a @ n
    heights = []
    for su in np.linspace(-1.0, 1.0, 5):
        for sy in np.linspace(-1.0, 1.0, 5):
            p0 = centre + su * half[0] * u + sy * half[1] * y
            out = an > 1e-9  # the line p0 + t n leaves the hull through these planes
            heights.append(np.min((b[out] - a[out] @ p0) / an[out]))
    pos = centre + (max(heights) + PAD_LIFT) * n
    return PadConfig(name, body, tuple(pos.tolist()), tuple(_mat_quat(np.stack([u, y, n], 1))),
                     half, PAD_GRID, "pad32")  # fmt: skip


def make_pads(spec: Any) -> list[PadConfig]:
    """The 17 pads (``PAD_NAMES`` order) placed on the hand's hulls in ``spec``."""
    out: list[PadConfig] = []
    for name in PAD_NAMES:
        if name == "palm":
            body, (u, n), (cy, cz), half = PALM_PAD
            u, n = np.asarray(u), np.asarray(n)
            centre, tilt = np.array([0.0, cy, cz]), 0.0
        else:
            body, (u, n), frac, half, tilt = PAD_SPECS[name]
            u, n = np.asarray(u), np.asarray(n)
        pts = _body_hull_points(spec, body)
        if name != "palm":
            across = pts @ np.cross(n, u)
            centre = u * (frac * float((pts @ u).max()))
            centre += np.cross(n, u) * (0.5 * (across.min() + across.max()))
        a = math.radians(tilt)
        u, n = u * math.cos(a) - n * math.sin(a), n * math.cos(a) + u * math.sin(a)
        out.append(_pad_on_hull(name, body, pts, u, n, centre, half))
    return out
