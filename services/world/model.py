"""The MJCF of the simulated cell: table, cable with end plugs, two grippers, camera, lights.

World frame (metres): origin at the centre of the table top, z up, table top at z = 0.
x runs along the table's 1.2 m width (the robot's left arm at negative x), y along its
0.75 m depth; the robot stands at the near edge (y = -0.375), which is the bottom edge of
the camera image. The black foam is 1.0 m x 0.75 m (|x| <= 0.5); the cardboard extensions
are the strips 0.5 < |x| <= 0.6. The floor lies 0.75 m below the table top: a cable end that
slides off hangs out of reach and out of view.

Cable stiffness: a Young's modulus of 1e6 Pa, a tenth of SIM-NOTES', so that knots keep their size
(docs/world.md says why).

Cable: a 1D flexcomp of `N_SEG` segments (vertex bodies `cable_0` .. `cable_{N_SEG}`, each
with three slide joints), parameters from ../shared/SIM-NOTES.md. Its rest shape is the
straight line in the XML; `World.reset` sets the knotted shape through qpos. Each end vertex
carries a plug (a heavier, thicker sphere; drawn as a 2 cm capsule by the camera).

Grippers (arm 0 = left, arm 1 = right):
- `hand_{a}`: mocap body, visual only (the gripper the camera sees); pinch equalities
  `pinch_{a}_0/1` (connect, body1 = hand, body2 = a cable vertex chosen at grasp time).
- `cage_{a}`: mocap tube walls (roof and two sides, 2 cm long, 3 mm clearance; drawn only,
  the cage holds the cable through rings, see CAGE_SLICES), and
  `cagefloor_{a}`: its floor plate, a separate mocap body so that it can be slid in flush with
  the table top under the cable while the walls come down from above. Parked far below the
  floor when unused (switching contype at run time does not work in 3.17).
- `lift_{e}`: invisible mocap bodies with connect equalities to the end vertices, used only
  by the initial-state procedure (a person raising the endpoints).
"""
from __future__ import annotations

import numpy as np

import mujoco

# --- dimensions (metres, kilograms) -------------------------------------------------------
from services.robot import TABLE_HALF_X, TABLE_HALF_Y, TABLE_TOP_Z  # noqa: E402  the cell's table, one definition
FOAM_HALF_X = 0.5
# TABLE_HALF_X 0.6: the foam's 1.0 m plus 0.1 m of cardboard on either side; TABLE_HALF_Y 0.375
TABLE_THICK = 0.04
FLOOR_Z = -0.75

CABLE_LENGTH = 2.7
N_SEG = 140
N_VERT = N_SEG + 1
SEG_LEN = CABLE_LENGTH / N_SEG
CABLE_RADIUS = 0.0035
CABLE_MASS = 0.16
YOUNG = 1e6                 # Pa; see the note above

PLUG_RADIUS = 0.006         # physics: a sphere on each end vertex
PLUG_MASS = 0.015
PLUG_LENGTH = 0.02          # drawn as a capsule this long

CAGE_LENGTH = 0.02          # the jaws' width along the cable (the fingers are 2 cm wide)
CAGE_CLEARANCE = 0.003
CAGE_WALL = 0.004           # wall thickness
CAGE_INNER = CABLE_RADIUS + CAGE_CLEARANCE   # half-size of the free square section

# The cage as a ring (world.py, `World._ring_forces`): a closed cage gripper holds the cable
# loosely, so the cable can slide along its axis but cannot leave it. Collidable thin walls
# lost the cable (lifting at 0.3-0.4 m/s left it on the table; the +-0.35 rad, 3 Hz wrist
# motion threw it out within 5-15 cm of pull), so the walls are visual only and the cage
# acts through CAGE_SLICES rings along its length: each physics step, at each ring, the
# point c of the caged strand nearest the ring's centre g is found and, where the centre
# line lies farther than CAGE_CLEARANCE from g, a normal-only spring-damper force pulls it
# back (on the two vertices of c's segment, split by the fraction along it). No axial force:
# the cable slides freely along the cage; when the free end passes a ring, that ring is
# empty. The spring is explicit: CAGE_RING_K and CAGE_RING_C stay inside the stability limit
# of ~1 g vertices at a 2 ms step (k < 4 m / dt^2 with all three rings on one segment).
CAGE_SLICES = (-0.007, 0.0, 0.007)   # ring positions along the cage axis (m)
CAGE_RING_K = 250.0         # N/m per ring, beyond the clearance
CAGE_RING_C = 0.15          # N s/m per ring, on the normal relative velocity
CAGE_RING_WINDOW = 3        # segments either side of the last one searched each step

# Timestep and friction cone: SIM-NOTES used 2 ms and pyramidal cones. Elliptic cones cost
# 35-45% less per step here (fewer constraint rows, same Newton iterations) and hold the
# same. 3 and 4 ms kept every knot of tiers 1-2 (seeds 0-5) through the initial-state
# procedure, but tightening an overhand by a two-arm pull then let strands sink up to 3 mm
# into each other at 5 N (3 ms), against under 1 mm at up to 21 N with 2 ms: 2 ms it is.
TIMESTEP = 0.002

# Gripper fingers: two boxes that collide with the cable (not with the table), so a knot's
# loop cannot slide over a pinching gripper. Open, their inner faces are 12 mm from the jaw
# centre; closed on a pinch, 4 mm (the cable's surface is at 3.5 mm).
FINGER_HALF = 0.004
FINGER_OPEN = 0.012 + FINGER_HALF
FINGER_CLOSED = CABLE_RADIUS + 0.0005 + FINGER_HALF

# --- robot layout ---------------------------------------------------------------------
# The arms' reach and speeds are the robot's, in services/robot.
from services.robot import ARM_BASES, ARM_NAMES, ARM_REACH, ARM_Z_MAX, ARM_Z_MIN, GRIPPER_HOME  # noqa: E402,F401
# The grippers' home: above the table's near edge, where the real cell's camera sees them across
# the bottom of its frame. It varies with the world seed (`hand_home`), as a real cell's arm
# poses do between runs, within HOME_JITTER.
HAND_HOME = GRIPPER_HOME
HOME_JITTER = np.array([0.04, 0.03, 0.02])
HAND_CLEAR = np.array([[-0.30, -0.55, 0.50], [0.30, -0.55, 0.50]])  # out of the way while the cable is laid
PARK = np.array([[-1.0, 0.0, -3.0], [1.0, 0.0, -3.0]])             # unused cages
PARK_FLOOR = np.array([[-1.0, 0.5, -3.0], [1.0, 0.5, -3.0]])
LIFT_PARK = np.array([[-2.0, 0.0, -4.0], [2.0, 0.0, -4.0]])

# --- camera (defaults; camera.py may override) -------------------------------------------
# 1.2 m above the table, 0.15 m toward the robot, looking at (0, -0.03, 0): a 6 degree tilt.
# With a 54 degree vertical field of view the frame spans about 1.63 m x 1.22 m of the table
# plane (2.55 mm per pixel at 640x480, the cable about 2.7 px wide; 1.6 mm per pixel at
# 1032x772), the table fills about three quarters of the width and the grippers' home poses
# lie in the bottom margin.
CAM_POS = np.array([0.0, -0.15, 1.20])
CAM_TARGET = np.array([0.0, -0.03, 0.0])
CAM_FOVY = 54.0

CONTACT_SOLREF = "0.002 1"
CONTACT_SOLIMP = "0.95 0.99 0.001"
EDGE_SOLREF = "0.002 1"
EDGE_SOLIMP = "0.99 0.9999 0.001"


def hand_home(seed: int) -> np.ndarray:
    """The grippers' home positions (2 x 3) in the world of `seed`: a pure function of it."""
    rng = np.random.default_rng([int(seed), 7077])
    return HAND_HOME + rng.uniform(-1.0, 1.0, (2, 3)) * HOME_JITTER


def _hand_xml(a: int) -> str:
    p = HAND_HOME[a]
    # visual-only gripper: wrist block above, two fingers reaching down to the grasp point
    return f"""
    <body name="hand_{a}" mocap="true" pos="{p[0]} {p[1]} {p[2]}">
      <geom name="hand_{a}_wrist" type="box" size="0.022 0.030 0.035" pos="0 0 0.085" material="gripper" contype="0" conaffinity="0" group="1"/>
      <geom name="hand_{a}_palm" type="box" size="0.012 0.026 0.012" pos="0 0 0.040" material="gripper_dark" contype="0" conaffinity="0" group="1"/>
      <geom name="hand_{a}_f0" type="box" size="0.010 {FINGER_HALF} 0.016" pos="0 {FINGER_OPEN} 0.014" material="gripper_dark" contype="2" conaffinity="0" condim="3" friction="0.5" group="1"/>
      <geom name="hand_{a}_f1" type="box" size="0.010 {FINGER_HALF} 0.016" pos="0 {-FINGER_OPEN} 0.014" material="gripper_dark" contype="2" conaffinity="0" condim="3" friction="0.5" group="1"/>
    </body>"""


def _cage_xml(a: int) -> str:
    hl, w, t = CAGE_LENGTH / 2, CAGE_INNER, CAGE_WALL / 2
    p, q = PARK[a], PARK_FLOOR[a]
    # visual only: the cage holds the cable through its rings (see CAGE_SLICES)
    g = 'contype="0" conaffinity="0" group="3" rgba="0.6 0.6 0.6 1"'
    return f"""
    <body name="cage_{a}" mocap="true" pos="{p[0]} {p[1]} {p[2]}">
      <geom name="cage_{a}_roof" type="box" size="{hl} {w + 2 * t} {t}" pos="0 0 {w + t}" {g}/>
      <geom name="cage_{a}_side0" type="box" size="{hl} {t} {w + 2 * t}" pos="0 {w + t} 0" {g}/>
      <geom name="cage_{a}_side1" type="box" size="{hl} {t} {w + 2 * t}" pos="0 {-(w + t)} 0" {g}/>
    </body>
    <body name="cagefloor_{a}" mocap="true" pos="{q[0]} {q[1]} {q[2]}">
      <geom name="cagefloor_{a}_plate" type="box" size="{hl} {w + 2 * t} {t}" pos="0 0 {-(w + t)}" {g}/>
    </body>"""


def camera_axes(pos, target) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(right, up, forward) unit vectors of a camera at `pos` looking at `target`, image up
    toward +y (the far side of the table), image right toward +x."""
    f = np.asarray(target, float) - np.asarray(pos, float)
    f /= np.linalg.norm(f)
    right = np.cross(f, [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, f)
    return right, up, f


def _xyaxes(pos, target) -> str:
    r, u, _ = camera_axes(pos, target)
    return " ".join(f"{v:.9f}" for v in (*r, *u))


def build_xml() -> str:
    """The cell's MJCF (without the plugs, which `build_model` adds through MjSpec)."""
    n = N_VERT
    hands = "".join(_hand_xml(a) for a in range(2))
    cages = "".join(_cage_xml(a) for a in range(2))
    lifts = "".join(
        f'<body name="lift_{e}" mocap="true" pos="{LIFT_PARK[e][0]} {LIFT_PARK[e][1]} {LIFT_PARK[e][2]}"/>'
        for e in range(2))
    eqs = "".join(
        f'<connect name="pinch_{a}_{k}" body1="hand_{a}" body2="cable_0" anchor="0 0 0" active="false" '
        f'solref="0.004 1" solimp="0.95 0.99 0.001"/>'
        for a in range(2) for k in range(2))
    eqs += "".join(
        f'<connect name="lift_{e}" body1="lift_{e}" body2="cable_{0 if e == 0 else N_SEG}" anchor="0 0 0" '
        f'active="false" solref="0.004 1" solimp="0.95 0.99 0.001"/>'
        for e in range(2))
    cp = CAM_POS
    ext = TABLE_HALF_X - FOAM_HALF_X
    return f"""<mujoco model="sgtm_cell">
  <compiler autolimits="true"/>
  <option timestep="{TIMESTEP}" integrator="discrete" solver="Newton" iterations="50"
          tolerance="1e-7" cone="elliptic"/>
  <size memory="64M"/>
  <statistic extent="2" center="0 0 0"/>
  <visual>
    <global offwidth="1280" offheight="1024" fovy="{CAM_FOVY}"/>
    <quality shadowsize="2048" offsamples="4"/>
    <headlight ambient="0.25 0.25 0.25" diffuse="0.25 0.25 0.25" specular="0 0 0"/>
    <map znear="0.05" zfar="10"/>
  </visual>
  <asset>
    <texture name="foam_tex" type="2d" builtin="flat" rgb1="1 1 1" mark="random" random="0.25"
             markrgb="0.8 0.8 0.8" width="1024" height="1024"/>
    <material name="foam" texture="foam_tex" texrepeat="3 3" rgba="0.16 0.16 0.165 1" specular="0.02" shininess="0.05" reflectance="0"/>
    <material name="cardboard" rgba="0.30 0.28 0.25 1" specular="0.05" shininess="0.1"/>
    <material name="floor" rgba="0.10 0.10 0.10 1" specular="0" shininess="0"/>
    <material name="cable" rgba="0.93 0.93 0.92 1" specular="0.3" shininess="0.3"/>
    <material name="plug" rgba="0.96 0.96 0.96 1" specular="0.5" shininess="0.5"/>
    <material name="gripper" rgba="0.55 0.56 0.58 1" specular="0.3" shininess="0.4"/>
    <material name="gripper_dark" rgba="0.32 0.33 0.35 1" specular="0.3" shininess="0.4"/>
  </asset>
  <worldbody>
    <light name="key" pos="0.3 -0.4 2.0" dir="-0.15 0.2 -1" directional="false" cutoff="60"
           diffuse="0.6 0.6 0.6" specular="0.1 0.1 0.1" castshadow="true"/>
    <light name="fill" pos="-0.6 0.5 1.8" dir="0.3 -0.25 -1" directional="true"
           diffuse="0.25 0.25 0.25" specular="0 0 0" castshadow="false"/>
    <camera name="overhead" pos="{cp[0]} {cp[1]} {cp[2]}" xyaxes="{_xyaxes(CAM_POS, CAM_TARGET)}" fovy="{CAM_FOVY}"/>
    <geom name="floor" type="plane" size="4 4 0.1" pos="0 0 {FLOOR_Z}" material="floor" friction="0.8"/>
    <geom name="table" type="box" size="{FOAM_HALF_X} {TABLE_HALF_Y} {TABLE_THICK / 2}"
          pos="0 0 {TABLE_TOP_Z - TABLE_THICK / 2}" material="foam" friction="0.8" condim="3"
          solref="{CONTACT_SOLREF}" solimp="{CONTACT_SOLIMP}"/>
    <geom name="ext_left" type="box" size="{ext / 2} {TABLE_HALF_Y} {TABLE_THICK / 2}"
          pos="{-(FOAM_HALF_X + ext / 2)} 0 {TABLE_TOP_Z - TABLE_THICK / 2}" material="cardboard"
          friction="0.8" condim="3" solref="{CONTACT_SOLREF}" solimp="{CONTACT_SOLIMP}"/>
    <geom name="ext_right" type="box" size="{ext / 2} {TABLE_HALF_Y} {TABLE_THICK / 2}"
          pos="{FOAM_HALF_X + ext / 2} 0 {TABLE_TOP_Z - TABLE_THICK / 2}" material="cardboard"
          friction="0.8" condim="3" solref="{CONTACT_SOLREF}" solimp="{CONTACT_SOLIMP}"/>
    <geom name="table_leg" type="box" size="0.5 0.3 {(TABLE_TOP_Z - TABLE_THICK - FLOOR_Z) / 2}"
          pos="0 0.0 {(TABLE_TOP_Z - TABLE_THICK + FLOOR_Z) / 2}" rgba="0.07 0.07 0.07 1" contype="0" conaffinity="0"/>
    <flexcomp name="cable" type="grid" count="{n} 1 1" spacing="{SEG_LEN} 1 1"
              pos="0 0 {TABLE_TOP_Z + CABLE_RADIUS}" radius="{CABLE_RADIUS}" dim="1"
              mass="{CABLE_MASS}" material="cable">
      <edge equality="true" solref="{EDGE_SOLREF}" solimp="{EDGE_SOLIMP}"/>
      <elasticity young="{YOUNG}" poisson="0"/>
      <contact selfcollide="auto" contype="1" conaffinity="3" condim="3" friction="0.5"
               solref="{CONTACT_SOLREF}" solimp="{CONTACT_SOLIMP}"/>
    </flexcomp>
    {hands}
    {cages}
    {lifts}
  </worldbody>
  <equality>{eqs}</equality>
</mujoco>"""


def build_model() -> mujoco.MjModel:
    """Compile the cell. Deterministic: the same code gives the same model."""
    spec = mujoco.MjSpec.from_string(build_xml())
    for i in (0, N_SEG):
        b = spec.body(f"cable_{i}")
        g = b.add_geom()
        g.name = f"plug_{0 if i == 0 else 1}"
        g.type = mujoco.mjtGeom.mjGEOM_SPHERE
        g.size = [PLUG_RADIUS, 0, 0]
        g.mass = PLUG_MASS
        g.contype = 1
        g.conaffinity = 3
        g.condim = 3
        g.friction = [0.8, 0.005, 0.0001]
        g.solref = [0.002, 1]
        g.solimp = [0.95, 0.99, 0.001, 0.5, 2]
        g.material = "plug"
        g.group = 3     # the camera draws the plug as a capsule instead
        mv = CABLE_MASS / N_VERT + PLUG_MASS
        b.explicitinertial = True
        b.mass = mv
        b.inertia = [0.4 * mv * PLUG_RADIUS ** 2] * 3
    return spec.compile()


class Ids:
    """Indices into the compiled model that the world needs."""

    def __init__(self, m: mujoco.MjModel):
        name = lambda t, s: mujoco.mj_name2id(m, t, s)
        B, E, G = mujoco.mjtObj.mjOBJ_BODY, mujoco.mjtObj.mjOBJ_EQUALITY, mujoco.mjtObj.mjOBJ_GEOM
        self.vert_body = np.array([name(B, f"cable_{i}") for i in range(N_VERT)])
        self.flex = 0
        self.vert_qadr = np.array([m.jnt_qposadr[m.body_jntadr[b]] for b in self.vert_body])
        self.vert_dadr = np.array([m.jnt_dofadr[m.body_jntadr[b]] for b in self.vert_body])
        self.vert_body0 = m.body_pos[self.vert_body].copy()      # position at qpos = 0
        mocap = lambda s: int(m.body_mocapid[name(B, s)])
        self.hand = [mocap(f"hand_{a}") for a in range(2)]
        self.cage = [mocap(f"cage_{a}") for a in range(2)]
        self.cagefloor = [mocap(f"cagefloor_{a}") for a in range(2)]
        self.lift = [mocap(f"lift_{e}") for e in range(2)]
        self.hand_body = [name(B, f"hand_{a}") for a in range(2)]
        self.fingers = [[name(G, f"hand_{a}_f{k}") for k in range(2)] for a in range(2)]
        self.pinch_eq = [[name(E, f"pinch_{a}_{k}") for k in range(2)] for a in range(2)]
        self.lift_eq = [name(E, f"lift_{e}") for e in range(2)]
        self.plug_geom = [name(G, "plug_0"), name(G, "plug_1")]
        self.cage_geoms = [[g for g in range(m.ngeom) if m.geom_bodyid[g] in
                            (name(B, f"cage_{a}"), name(B, f"cagefloor_{a}"))] for a in range(2)]
        # bending stiffness entries of flex_bending (4 per interior vertex: 3 indices + k?)
        self.bending0 = m.flex_bending.copy()
