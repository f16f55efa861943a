"""The PyBullet world: CLOVER on a terrain map, with no Gym and no sockets in it.

The Gymnasium env (trainer) and the ``ppmc-sim`` process both wrap this object, so training,
evaluation and the closed loop drive the same physics through the same four calls:
``reset`` / ``command`` / ``step`` / ``state``.

Between a command and the joints sits the motor model (``SimSettings.motors``,
:class:`~sim_vehicle.motors.MotorModel`: latency and lag, per physics step). With a sensor suite
(``sensors``) the world also samples the rover's sensors as it steps, every
``SensorSuite.sample_period_s`` (the fastest sensor's period, a whole number of physics steps),
with the accelerometer's specific force taken over that interval; :meth:`CloverWorld.readings`
hands over what arrived. The noise is seeded per ``reset`` and drawn independently of the
physics, so a seed gives the same readings of the same truth.
"""

from __future__ import annotations

import math
from dataclasses import fields
from typing import Any

import pybullet as p
from pybullet_utils.bullet_client import BulletClient

from protocols.sensors import SensorReading, ground_scan_points
from protocols.state import VehicleState
from sim_vehicle.motors import MotorModel
from sim_vehicle.sensors import SensorSuite, SensorSuiteSettings, specific_force_body_m_s2
from sim_vehicle.settings import SimSettings
from sim_vehicle.terrain import Terrain, load_terrain

CONFIGURABLE = (
    "total_mass_kg",
    "wheel_mass_kg",
    "com_offset_m",
    "max_wheel_torque_nm",
    "motors",
    "gravity_m_s2",
    "wheel_friction",
)
"""The settings :meth:`CloverWorld.configure` may change between episodes: the world
quantities of ``sim_vehicle.profiles``' perturbations."""

# Joint order = wheel order of VehicleState: front-left, rear-left, front-right, rear-right.
_WHEEL_SIGNS = ((1, 1), (-1, 1), (1, -1), (-1, -1))  # (forward, left) sign of each wheel centre


class CloverWorld:
    """One Bullet client (DIRECT) holding the terrain and the rover."""

    def __init__(
        self,
        terrain: Terrain | str | int = "1",
        settings: SimSettings | None = None,
        sensors: SensorSuiteSettings | None = None,
    ):
        self.settings = settings or SimSettings()
        self.terrain = terrain if isinstance(terrain, Terrain) else load_terrain(terrain)
        self._client: Any = BulletClient(connection_mode=p.DIRECT)
        # The per-step calls (command, step, state) pass this id to pybullet themselves: the
        # client's wrapper builds a new partial function on every attribute it is asked for.
        self._id: int = self._client._client
        c = self._client
        c.setPhysicsEngineParameter(
            fixedTimeStep=self.settings.physics_dt_s,
            numSolverIterations=self.settings.solver_iterations,
            solverResidualThreshold=self.settings.solver_residual_threshold,
            deterministicOverlappingPairs=1,
        )
        c.setGravity(0, 0, -self.settings.gravity_m_s2)
        self._ground = self._make_ground()
        self._rover = self._make_rover()
        self.set_wheel_friction(self.settings.wheel_friction)
        self._wheels = list(range(4))
        self._time_s = 0.0
        self._command = (0.0, 0.0)
        self._readings: list[SensorReading] = []
        self._set_models(sensors)
        self.reset()

    def _set_models(self, sensors: SensorSuiteSettings | None) -> None:
        """The motor model, the centre-of-mass offset and the sensor suite of the settings."""
        s = self.settings
        self._motors = (
            None
            if s.motors.ideal
            else MotorModel(s.motors, s.physics_dt_s, s.max_wheel_speed_rad_s)
        )
        self._com = s.com_offset_m if any(s.com_offset_m) else None
        self._sensors = (
            SensorSuite(sensors, ground=self.exact_ground_scan) if sensors is not None else None
        )
        self._sample_steps = 0
        if self._sensors is not None:
            period = self._sensors.sample_period_s or s.physics_dt_s
            self._sample_steps = max(1, round(period / s.physics_dt_s))

    def configure(self, settings: SimSettings, sensors: SensorSuiteSettings | None) -> None:
        """Between episodes, change what domain randomization draws (``CONFIGURABLE``: the
        masses, the centre of mass, the motors' torque and model, gravity, the wheels'
        friction) and the sensor suite; it takes effect at the next :meth:`reset`. Any other
        setting (the robot's shape, the physics step, the terrain's friction) makes another
        world and is refused (ValueError naming it). A change of mass or centre of mass
        rebuilds the rover's body."""
        old = self.settings
        fixed = [
            f.name
            for f in fields(SimSettings)
            if f.name not in CONFIGURABLE and getattr(settings, f.name) != getattr(old, f.name)
        ]
        if fixed:
            raise ValueError(f"configure cannot change {', '.join(fixed)}: make a new world")
        self.settings = settings
        body = ("total_mass_kg", "wheel_mass_kg", "com_offset_m")
        if any(getattr(settings, k) != getattr(old, k) for k in body):
            self._client.removeBody(self._rover)
            self._rover = self._make_rover()
        self._client.setGravity(0, 0, -settings.gravity_m_s2)
        self.set_wheel_friction(settings.wheel_friction)
        self._set_models(sensors)

    # -- construction -------------------------------------------------------------------------

    def _make_ground(self) -> int:
        c, t = self._client, self.terrain
        z = t.heights_m
        shape = c.createCollisionShape(
            p.GEOM_HEIGHTFIELD,
            meshScale=[t.params.cell_m, t.params.cell_m, 1.0],
            heightfieldData=z.ravel().tolist(),
            numHeightfieldRows=t.num_points,
            numHeightfieldColumns=t.num_points,
        )
        # Bullet centres a heightfield on the middle of its height range.
        body = c.createMultiBody(0, shape, basePosition=[0, 0, (z.max() + z.min()) / 2])
        c.changeDynamics(body, -1, lateralFriction=self.settings.ground_friction)
        return int(body)

    def _make_rover(self) -> int:
        c, s = self._client, self.settings
        chassis = c.createCollisionShape(
            p.GEOM_BOX,
            halfExtents=[s.chassis_length_m / 2, s.chassis_width_m / 2, s.chassis_height_m / 2],
        )
        wheel = c.createCollisionShape(p.GEOM_SPHERE, radius=s.wheel_radius_m)
        positions = [[fx * s.wheelbase_m / 2, ly * s.track_m / 2, 0.0] for fx, ly in _WHEEL_SIGNS]
        body = c.createMultiBody(
            baseMass=s.chassis_mass_kg,
            baseCollisionShapeIndex=chassis,
            basePosition=[0, 0, 1],
            baseInertialFramePosition=[s.com_offset_m[0], s.com_offset_m[1], 0.0],
            linkMasses=[s.wheel_mass_kg] * 4,
            linkCollisionShapeIndices=[wheel] * 4,
            linkVisualShapeIndices=[-1] * 4,
            linkPositions=positions,
            linkOrientations=[[0, 0, 0, 1]] * 4,
            linkInertialFramePositions=[[0, 0, 0]] * 4,
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * 4,
            linkParentIndices=[0] * 4,
            linkJointTypes=[p.JOINT_REVOLUTE] * 4,
            linkJointAxis=[[0, 1, 0]] * 4,
        )
        # One setting group per call: PyBullet ignores contact stiffness beside the friction
        # settings, and a call that also sets maxJointVelocity writes lateralFriction to the
        # base instead of the link (PyBullet 3.2.x), which left every wheel at Bullet's 0.5.
        for j in range(4):
            c.changeDynamics(body, j, rollingFriction=0.0, spinningFriction=0.0)
            c.changeDynamics(body, j, maxJointVelocity=10 * s.max_wheel_speed_rad_s)
            c.changeDynamics(
                body,
                j,
                contactStiffness=s.wheel_contact_stiffness_n_m,
                contactDamping=s.wheel_contact_damping_n_s_m,
            )
        c.changeDynamics(body, -1, lateralFriction=0.5)
        return int(body)

    def set_wheel_friction(self, friction: float) -> None:
        """Friction coefficient of the four wheels (settings.wheel_friction until changed); the
        trainer's domain randomization draws one per episode."""
        if not (math.isfinite(friction) and friction > 0):
            raise ValueError(f"wheel friction must be a positive finite number, got {friction!r}")
        for j in range(4):
            self._client.changeDynamics(self._rover, j, lateralFriction=float(friction))
        self._wheel_friction = float(friction)

    @property
    def wheel_friction(self) -> float:
        return self._wheel_friction

    # -- the four calls -----------------------------------------------------------------------

    def reset(
        self, x_m: float = 0.0, y_m: float = 0.0, yaw_rad: float = 0.0, sensor_seed: int = 0
    ) -> VehicleState:
        """Put the rover at rest on the surface at (x, y) facing ``yaw_rad``; time restarts at 0.

        It is dropped from just above the highest point under its wheels and left to settle for
        0.5 s with the motors holding zero speed, so the first state is a rover at rest. The
        motors restart at rest; the sensors restart with ``sensor_seed``'s noise and take their
        first sample of the settled rover at time 0.
        """
        s = self.settings
        if not self.terrain.contains(x_m, y_m, margin_m=1.0):
            raise ValueError(f"start ({x_m}, {y_m}) m is not on map {self.terrain.name!r}")
        c = self._client
        cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
        ground = max(
            self.terrain.height(
                x_m + cy * fx * s.wheelbase_m / 2 - sy * ly * s.track_m / 2,
                y_m + sy * fx * s.wheelbase_m / 2 + cy * ly * s.track_m / 2,
            )
            for fx, ly in _WHEEL_SIGNS
        )
        orientation = c.getQuaternionFromEuler([0.0, 0.0, yaw_rad])
        z_m = ground + s.wheel_radius_m + 0.01
        if self._com is not None:  # Bullet places the base by its centre of mass
            ox, oy = self._com
            x_m, y_m = x_m + cy * ox - sy * oy, y_m + sy * ox + cy * oy
        c.resetBasePositionAndOrientation(self._rover, [x_m, y_m, z_m], orientation)
        c.resetBaseVelocity(self._rover, [0, 0, 0], [0, 0, 0])
        for j in self._wheels:
            c.resetJointState(self._rover, j, 0.0, 0.0)
        if self._motors is not None:
            self._motors.reset()
        self.command(0.0, 0.0)
        self._apply(0.0, 0.0)
        for _ in range(round(0.5 / s.physics_dt_s)):
            c.stepSimulation()
        self._time_s = 0.0
        self._steps_done = 0
        state = self.state()
        self._readings = []
        if self._sensors is not None:
            self._sensors.reset(sensor_seed)
            self._sensed = state
            self._sample(state)
        return state

    def command(self, left_rad_s: float, right_rad_s: float) -> None:
        """Wheel speed targets for the left and right pairs, clipped to the motor's limit; the
        motor model (if not ideal) passes them on to the joints step by step."""
        if not (math.isfinite(left_rad_s) and math.isfinite(right_rad_s)):
            raise ValueError(f"wheel commands must be finite, got ({left_rad_s}, {right_rad_s})")
        limit = self.settings.max_wheel_speed_rad_s
        left = min(max(float(left_rad_s), -limit), limit)
        right = min(max(float(right_rad_s), -limit), limit)
        self._command = (left, right)
        if self._motors is None:
            self._apply(left, right)

    def _apply(self, left: float, right: float) -> None:
        p.setJointMotorControlArray(
            self._rover,
            self._wheels,
            p.VELOCITY_CONTROL,
            targetVelocities=[left, left, right, right],
            forces=[self.settings.max_wheel_torque_nm] * 4,
            physicsClientId=self._id,
        )

    def step(self, physics_steps: int | None = None) -> None:
        """Advance by ``physics_steps`` Bullet steps (default: one control period)."""
        s = self.settings
        n = s.steps_per_control if physics_steps is None else physics_steps
        for _ in range(n):
            if self._motors is not None:
                self._apply(*self._motors.step(*self._command))
            p.stepSimulation(physicsClientId=self._id)
            self._steps_done += 1
            self._time_s = self._steps_done * s.physics_dt_s
            if self._sensors is not None and self._steps_done % self._sample_steps == 0:
                self._sample(self.state())

    def _sample(self, state: VehicleState) -> None:
        """The sensors of ``state``, just read by :meth:`state` (with the wheel angles)."""
        assert self._sensors is not None
        force = specific_force_body_m_s2(state, self._sensed, self.settings.gravity_m_s2)
        self._sensed = state
        reading = self._sensors.sample(state, force, self._angles)
        if reading is not None:
            self._readings.append(reading)

    def exact_ground_scan(self, state: VehicleState) -> list[float]:
        """The terrain's exact ground scan around ``state`` (the ground sensor's truth)."""
        return self.terrain.scan(state.position_m, ground_scan_points(state))

    def readings(self) -> list[SensorReading]:
        """The sensor readings that arrived since the last call (or the reset), oldest first;
        empty without a sensor suite."""
        out, self._readings = self._readings, []
        return out

    @property
    def sensor_counts(self) -> dict[str, int]:
        """The sensor suite's counts (samples skipped, fixes lost); empty without one."""
        return dict(self._sensors.counts) if self._sensors is not None else {}

    def state(self) -> VehicleState:
        cid = self._id
        pos, quat = p.getBasePositionAndOrientation(self._rover, physicsClientId=cid)
        lin, ang = p.getBaseVelocity(self._rover, physicsClientId=cid)
        # Plain floats: numpy's per-call cost on 3-vectors is ~20x the arithmetic, and this runs
        # at every sensor sample. R, body -> world, row-major:
        m0, m1, m2, m3, m4, m5, m6, m7, m8 = p.getMatrixFromQuaternion(quat, physicsClientId=cid)
        wx, wy, wz = ang
        if self._com is not None:  # Bullet reports the centre of mass: back to the chassis
            # arm = R (-cx, -cy, 0); v = v_com + w x arm
            cx, cy = self._com
            ax, ay, az = -m0 * cx - m1 * cy, -m3 * cx - m4 * cy, -m6 * cx - m7 * cy
            pos = (pos[0] + ax, pos[1] + ay, pos[2] + az)
            lin = (
                lin[0] + wy * az - wz * ay,
                lin[1] + wz * ax - wx * az,
                lin[2] + wx * ay - wy * ax,
            )
        vx, vy, vz = lin
        roll, pitch, yaw = p.getEulerFromQuaternion(quat, physicsClientId=cid)
        joints = p.getJointStates(self._rover, self._wheels, physicsClientId=cid)
        self._angles = (joints[0][0], joints[1][0], joints[2][0], joints[3][0])  # encoders'
        return VehicleState(
            time_s=self._time_s,
            position_m=(float(pos[0]), float(pos[1]), float(pos[2])),
            velocity_world_m_s=(float(lin[0]), float(lin[1]), float(lin[2])),
            velocity_body_m_s=(
                m0 * vx + m3 * vy + m6 * vz,
                m1 * vx + m4 * vy + m7 * vz,
                m2 * vx + m5 * vy + m8 * vz,
            ),
            angular_velocity_body_rad_s=(
                m0 * wx + m3 * wy + m6 * wz,
                m1 * wx + m4 * wy + m7 * wz,
                m2 * wx + m5 * wy + m8 * wz,
            ),
            roll_rad=roll,
            pitch_rad=pitch,
            yaw_rad=yaw,
            wheel_speeds_rad_s=(joints[0][1], joints[1][1], joints[2][1], joints[3][1]),
            wheel_torques_nm=(joints[0][3], joints[1][3], joints[2][3], joints[3][3]),
        )

    @property
    def time_s(self) -> float:
        return self._time_s

    @property
    def wheel_command_rad_s(self) -> tuple[float, float]:
        """The latest command (clipped); the joints get the motor model's output of it."""
        return self._command

    def wheel_contact_heights(self) -> list[float]:
        """Height of each wheel's lowest point minus the terrain under it (m); < 0 = sunk in."""
        out = []
        for link in self._client.getLinkStates(self._rover, self._wheels):
            x, y, z = link[0]
            out.append(z - self.settings.wheel_radius_m - self.terrain.height(x, y))
        return out

    def close(self) -> None:
        if self._client is not None:
            self._client.disconnect()
            self._client = None

    def __enter__(self) -> CloverWorld:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
