"""An MJCF model of the exoskeleton's legs built from ``LegConfig``: MuJoCo is the independent
rigid-body reference for the controller's own leg model."""

from exocross.control.config import LegConfig


def _inertial(pos: str, mass_kg: float, inertia_kgm2: float) -> str:
    # Only the sagittal (y) inertia matters to a hinge about y; the others only need to be valid.
    return f'<inertial pos="{pos}" mass="{mass_kg}" diaginertia="{inertia_kgm2} {inertia_kgm2} {inertia_kgm2}"/>'


def _leg_bodies(leg: LegConfig, side: str) -> str:
    # Hip flexion swings the thigh forward (+x): a rotation about -y; knee flexion swings the shank back.
    return f"""
    <body name="{side}_thigh">
      <site name="{side}_hip"/>
      <joint name="{side}_hip" type="hinge" axis="0 -1 0" damping="0" armature="0"/>
      {_inertial(f"0 0 {-leg.thigh_com_m}", leg.thigh_mass_kg, leg.thigh_inertia_kgm2)}
      <body name="{side}_shank" pos="0 0 {-leg.thigh_length_m}">
        <joint name="{side}_knee" type="hinge" axis="0 1 0" damping="0" armature="0"/>
        {_inertial(f"0 0 {-leg.shank_com_m}", leg.shank_mass_kg, leg.shank_inertia_kgm2)}
        <body name="{side}_foot" pos="0 0 {-leg.shank_length_m}">
          {_inertial(f"{leg.foot_com_forward_m} 0 {-leg.foot_com_down_m}", leg.foot_mass_kg, leg.foot_inertia_kgm2)}
          <site name="{side}_ankle" pos="0 0 0"/>
          <site name="{side}_heel" pos="{-leg.ankle_to_heel_m} 0 {-leg.ankle_height_m}"/>
          <site name="{side}_toe" pos="{leg.ankle_to_toe_m} 0 {-leg.ankle_height_m}"/>
        </body>
      </body>
    </body>"""


def legs_mjcf(leg: LegConfig, *, timestep_s: float = 0.001, sides=("left",)) -> str:
    """MJCF text: one leg per side hanging from a fixed pelvis 1 m above the floor, motors on every joint."""
    bodies = "".join(f'<body name="{side}_hip_mount" pos="0 {0.1 if side == "left" else -0.1} 1">'
                     f"{_leg_bodies(leg, side)}</body>" for side in sides)
    motors = "".join(f'<motor name="{side}_{joint}_motor" joint="{side}_{joint}"/>'
                     for side in sides for joint in ("hip", "knee"))
    return f"""<mujoco model="exocross_legs">
  <option timestep="{timestep_s}" gravity="0 0 -9.81" integrator="RK4"/>
  <worldbody>{bodies}</worldbody>
  <actuator>{motors}</actuator>
</mujoco>"""
