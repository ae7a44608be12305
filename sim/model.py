"""The MJCF of the vehicle (hull, 8 site-actuated thrusters, 5-function arm, sensors) in a scene.

World frame NED: gravity +z, the floor is a plane facing up (-z). Body frame FRD. MuJoCo
applies neither buoyancy nor added mass (see sim/hydro.py for how both are modelled):
- the hull's MuJoCo mass carries the isotropic part of its added mass; ``gravcomp`` cancels the
  weight of that virtual mass and adds the net buoyancy, so gravity + gravcomp = net buoyancy
  at the centre of mass; the righting moment of the offset centre of buoyancy is applied in
  hydro.py;
- the arm links are neutrally buoyant (gravcomp 1), as real underwater arms are trimmed;
- the hull's added rotational inertia is added to its inertia (rotational dofs are body-frame).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from aquawam_edge.layout import READY_POSE
from sim.params import GRAVITY_M_S2, VehicleParams
from sim.tasks.geometry import GeomData

THRUSTER_SITES = tuple(f"thruster_{i + 1}" for i in range(8))
ARM_JOINTS = ("finger_left", "shoulder", "elbow", "wrist", "base_yaw")  # command order
GRIPPER_JOINTS = ("finger_left", "finger_right")
HULL_BODY = "hull"
#: The pitch joints of the ready pose; the TCP ("gripper") frame is rotated back by their sum so
#: that at the ready pose it is aligned with the hull (x forward, y starboard, z down).
READY_PITCH = READY_POSE[1:4]


@dataclass(frozen=True)
class ObjectSpec:
    """A free, graspable object (its pose is set at reset)."""

    name: str
    shape: str = "box"  # a MuJoCo geom type, sizes as MuJoCo takes them (half extents)
    size_m: tuple[float, ...] = (0.015, 0.04, 0.015)
    rgba: tuple[float, float, float, float] = (0.8, 0.1, 0.1, 1.0)
    mass_kg: float = 0.15
    #: Weight fraction cancelled by buoyancy (1 = neutral; < 1 sinks).
    buoyancy_fraction: float = 0.6
    friction: float = 1.5


#: A fixed piece of scenery (world body), e.g. a pipeline segment or a ship hull.
StaticGeom = GeomData


@dataclass(frozen=True)
class Scene:
    """What surrounds the vehicle: floor, water colour, static geometry and free objects."""

    name: str = "open_water"
    floor_depth_m: float = 12.0
    floor_rgba: tuple[float, float, float, float] = (0.55, 0.50, 0.38, 1.0)
    water_rgb: tuple[float, float, float] = (0.10, 0.30, 0.40)
    statics: tuple[StaticGeom, ...] = ()
    objects: tuple[ObjectSpec, ...] = ()
    extra_xml: str = ""  # further worldbody XML (mocap bodies such as a moving boat)
    assets_xml: str = ""

    def __post_init__(self) -> None:
        if self.floor_depth_m <= 0.5:
            raise ValueError(f"floor_depth_m must exceed 0.5 m, got {self.floor_depth_m}")
        names = [o.name for o in self.objects] + [s.name for s in self.statics]
        if len(set(names)) != len(names):
            raise ValueError(f"scene names must be unique: {names}")


def _v(x) -> str:
    return " ".join(f"{float(a):.6g}" for a in x)


def dvl_offset_m(p: VehicleParams) -> np.ndarray:
    """Where the DVL sits in the hull frame (FRD, from the centre of mass), m: under the hull, on its
    centre line. It reads the velocity of that point, v + ω × r, not the centre of mass's v."""
    return np.array([0.0, 0.0, p.hull.size_m[2] / 2])


def _hull_xml(p: VehicleParams) -> str:
    h, t, a = p.hull, p.thrusters, p.arm
    m_iso = p.isotropic_added_mass_kg
    m_mj = h.mass_kg + m_iso
    # Gravity acts on m_mj; gravcomp cancels (m_iso + m_dry) g and adds the net buoyancy, so
    # the vertical force at the CoM is exactly net_buoyancy_n (the arm is compensated itself).
    gravcomp = (m_iso + h.mass_kg + h.net_buoyancy_n / GRAVITY_M_S2) / m_mj
    inertia = np.array(h.inertia_kg_m2) + np.array(h.added_inertia_kg_m2)
    sx, sy, sz = (s / 2 for s in h.size_m)
    sites = "\n".join(
        f'      <site name="{n}" pos="{_v(pos)}" size="0.02" rgba="0.1 0.1 0.1 1" type="cylinder"'
        f' zaxis="{_v(ax)}"/>'
        for n, pos, ax in zip(THRUSTER_SITES, t.positions_m, t.axes)
    )
    al, af, aw = a.upper_link_m, a.fore_link_m, a.wrist_link_m
    lm = a.link_mass_kg
    g = a.jaw_half_gap_m
    link_inertia = lambda m, l: _v((m * 1e-4, m * l * l / 12 + 1e-5, m * l * l / 12 + 1e-5))  # noqa: E731
    return f"""
    <body name="{HULL_BODY}" pos="0 0 5" gravcomp="{gravcomp:.9g}">
      <freejoint name="hull_free"/>
      <inertial pos="0 0 0" mass="{m_mj:.6g}" diaginertia="{_v(inertia)}"/>
      <geom name="hull_frame" type="box" size="{sx} {sy} {sz * 0.8}" rgba="0.15 0.15 0.18 1" mass="0"/>
      <geom name="hull_top" type="box" pos="0 0 {-sz * 0.9}" size="{sx * 0.9} {sy * 0.55} {sz * 0.1}"
            rgba="0.85 0.85 0.8 1" mass="0"/>
      <site name="imu" pos="0 0 0"/>
      <site name="dvl" pos="{_v(dvl_offset_m(p))}"/>
      <site name="pressure" pos="{-sx} 0 0"/>
{sites}
      <camera name="front" pos="{sx + 0.005} 0 0" xyaxes="0 1 0 0 0 -1" fovy="80"/>
      <light name="lamp" pos="{sx} 0 0.05" dir="1 0 0.2" diffuse="0.6 0.6 0.6" cutoff="60" directional="false"/>
      <body name="arm_base" pos="{_v(a.mount_m)}" gravcomp="1">
        <joint name="base_yaw" type="hinge" axis="0 0 1" range="-0.19 0.19" damping="{a.servo_damping}"/>
        <inertial pos="0 0 0.01" mass="{lm[0]}" diaginertia="{link_inertia(lm[0], 0.03)}"/>
        <geom type="cylinder" size="0.02 0.015" rgba="0.2 0.2 0.2 1" mass="0" contype="0" conaffinity="0"/>
        <body name="upper_arm" pos="0 0 0.02" gravcomp="1">
          <joint name="shoulder" type="hinge" axis="0 -1 0" range="-0.3 1.4" damping="{a.servo_damping}"/>
          <inertial pos="{al / 2} 0 0" mass="{lm[1]}" diaginertia="{link_inertia(lm[1], al)}"/>
          <geom type="capsule" fromto="0 0 0 {al} 0 0" size="0.012" rgba="0.3 0.3 0.32 1" mass="0"/>
          <body name="fore_arm" pos="{al} 0 0" gravcomp="1">
            <joint name="elbow" type="hinge" axis="0 -1 0" range="-0.3 1.4" damping="{a.servo_damping}"/>
            <inertial pos="{af / 2} 0 0" mass="{lm[2]}" diaginertia="{link_inertia(lm[2], af)}"/>
            <geom type="capsule" fromto="0 0 0 {af} 0 0" size="0.011" rgba="0.3 0.3 0.32 1" mass="0"/>
            <body name="gripper" pos="{af} 0 0" gravcomp="1">
              <joint name="wrist" type="hinge" axis="0 -1 0" range="-0.3 1.6" damping="{a.servo_damping}"/>
              <inertial pos="{aw / 2} 0 0" mass="{lm[3] * 0.6}" diaginertia="{link_inertia(lm[3] * 0.6, aw)}"/>
              <geom name="palm" type="box" pos="{aw / 2} 0 0" size="{aw / 2} {g + 0.006} 0.012" rgba="0.25 0.25 0.25 1" mass="0"/>
              <camera name="wrist" pos="{aw} 0 -0.016" xyaxes="0 1 0 0 0 -1" fovy="90"/>
              <site name="tcp" pos="{aw + 0.015} 0 0" axisangle="0 1 0 {sum(READY_PITCH)}" size="0.004" rgba="1 0 0 0" group="4"/>
              <body name="finger_left" pos="{aw} {-g} 0" gravcomp="1">
                <joint name="finger_left" type="slide" axis="0 1 0" range="0 {a.finger_travel_m}" damping="2"/>
                <inertial pos="0.02 0 0" mass="{lm[3] * 0.2}" diaginertia="1e-5 1e-5 1e-5"/>
                <geom name="finger_left" type="box" pos="0.022 -0.003 0" size="0.022 0.003 0.01"
                      rgba="0.7 0.7 0.1 1" mass="0" friction="1.5 0.02 0.001" condim="4"/>
              </body>
              <body name="finger_right" pos="{aw} {g} 0" gravcomp="1">
                <joint name="finger_right" type="slide" axis="0 -1 0" range="0 {a.finger_travel_m}" damping="2"/>
                <inertial pos="0.02 0 0" mass="{lm[3] * 0.2}" diaginertia="1e-5 1e-5 1e-5"/>
                <geom name="finger_right" type="box" pos="0.022 0.003 0" size="0.022 0.003 0.01"
                      rgba="0.7 0.7 0.1 1" mass="0" friction="1.5 0.02 0.001" condim="4"/>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>"""


def _object_xml(o: ObjectSpec) -> str:
    return f"""
    <body name="{o.name}" pos="0 0 -50" gravcomp="{o.buoyancy_fraction:.6g}">
      <freejoint name="{o.name}_free"/>
      <geom name="{o.name}" type="{o.shape}" size="{_v(o.size_m)}" rgba="{_v(o.rgba)}" mass="{o.mass_kg}"
            friction="{o.friction} 0.02 0.001" condim="4"/>
    </body>"""


def _static_xml(s: StaticGeom) -> str:
    col = "" if s.collide else ' contype="0" conaffinity="0"'
    return (
        f'    <geom name="{s.name}" type="{s.shape}" size="{_v(s.size_m)}" pos="{_v(s.pos_m)}"'
        f' quat="{_v(s.quat)}" rgba="{_v(s.rgba)}"{col}/>'
    )


def build_mjcf(params: VehicleParams, scene: Scene, sim_dt_s: float) -> str:
    """The complete MJCF text of ``scene`` with the vehicle in it."""
    a = params.arm
    w = scene.water_rgb
    actuators = "\n".join(
        f'    <motor name="{n}" site="{n}" gear="0 0 1 0 0 0" ctrlrange="-10 10" ctrllimited="true"/>'
        for n in THRUSTER_SITES
    )
    servos = "\n".join(
        f'    <position name="servo_{j}" joint="{j}" kp="{a.servo_kp}" ctrlrange="-0.3 1.6" ctrllimited="true"/>'
        for j in ("shoulder", "elbow", "wrist", "base_yaw")
    )
    grip = "\n".join(
        f'    <position name="servo_{j}" joint="{j}" kp="{a.gripper_kp * a.gripper_ratio}" gear="{1 / a.gripper_ratio}"'
        f' ctrlrange="0 {a.finger_travel_m / a.gripper_ratio}" ctrllimited="true" forcerange="-30 30" forcelimited="true"/>'
        for j in GRIPPER_JOINTS
    )
    joint_sensors = "\n".join(
        f'    <jointpos name="q_{j}" joint="{j}"/>\n    <jointvel name="qd_{j}" joint="{j}"/>'
        for j in ARM_JOINTS
    )
    return f"""<mujoco model="aquawam_{scene.name}">
  <compiler angle="radian" autolimits="true"/>
  <statistic extent="1" center="0 0 5"/>
  <option timestep="{sim_dt_s}" gravity="0 0 {GRAVITY_M_S2}" integrator="implicitfast" density="0" viscosity="0" noslip_iterations="2"/>
  <visual>
    <global offwidth="640" offheight="480"/>
    <quality shadowsize="0"/>
    <map fogstart="3" fogend="15" znear="0.01" zfar="60"/>
    <rgba fog="{_v(w)} 1" haze="{_v(w)} 1"/>
    <headlight ambient="0.25 0.3 0.32" diffuse="0.5 0.5 0.5" specular="0 0 0"/>
  </visual>
  <asset>
    <texture name="sky" type="skybox" builtin="flat" rgb1="{_v(w)}" rgb2="{_v(w)}" width="32" height="32"/>
    <texture name="sand" type="2d" builtin="checker" rgb1="{_v(scene.floor_rgba[:3])}"
             rgb2="{_v(np.array(scene.floor_rgba[:3]) * 0.85)}" width="256" height="256"/>
    <material name="floor" texture="sand" texrepeat="40 40" reflectance="0"/>
{scene.assets_xml}
  </asset>
  <worldbody>
    <light name="sun" pos="0 0 -30" dir="0 0 1" directional="true" diffuse="0.5 0.55 0.6" castshadow="false"/>
    <geom name="floor" type="plane" size="200 200 0.1" pos="0 0 {scene.floor_depth_m}" quat="0 1 0 0"
          material="floor" friction="1 0.02 0.001"/>
{chr(10).join(_static_xml(s) for s in scene.statics)}
{_hull_xml(params)}
{"".join(_object_xml(o) for o in scene.objects)}
{scene.extra_xml}
  </worldbody>
  <contact>
    <exclude body1="{HULL_BODY}" body2="arm_base"/>
    <exclude body1="{HULL_BODY}" body2="upper_arm"/>
    <exclude body1="finger_left" body2="finger_right"/>
  </contact>
  <actuator>
{actuators}
{servos}
{grip}
  </actuator>
  <sensor>
    <velocimeter name="dvl_velocity" site="dvl"/>
    <rangefinder name="dvl_range" site="dvl"/>
    <gyro name="gyro" site="imu"/>
    <accelerometer name="accel" site="imu"/>
    <framequat name="attitude" objtype="body" objname="{HULL_BODY}"/>
    <framepos name="pressure_pos" objtype="site" objname="pressure"/>
{joint_sensors}
  </sensor>
</mujoco>
"""
