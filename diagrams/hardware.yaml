# Named scenarios of the hardware station (soma_drake.station.scenario.Scenario with
# hardware drivers: make_station builds the hardware Diagram for them).
#
# To run on your robot, edit only the addresses, serials and ports below:
#   ur5e.host            the UR controller's IP address (RTDE 30004, script 30003, dashboard 29999)
#   gripper.host / port  the Robotiq URCap socket (the same controller, port 63352)
#   gripper.port / baud  the Dynamixel U2D2's serial port and baud rate (2-DOF gripper)
#   cam_wrist.serial     the RealSense's serial number (`rs-enumerate-devices`)
#   cam_ceiling.port     the still camera's gphoto2 port (`gphoto2 --auto-detect`)
# Run (the closed loop: wrist-camera survey, plan, execute, verify, recover, as in the simulation):
#   python -m soma_drake.hardware --scenario diagrams/hardware.yaml [--scenario_name two_dof] --dry-run
#   python -m soma_drake.hardware --scenario diagrams/hardware.yaml [--scenario_name two_dof]
# (--plan assembly: the open loop from the layout below; --plan trial: a commissioning move.)
# Frames as in sim.yaml: W = table frame T, the UR5e base at the origin, turned 180 deg.

.base: &base
  directives:
  - add_model:
      name: table
      file: package://soma_drake/table/table.sdf
  - add_weld:
      parent: world
      child: table::top
  - add_model:
      name: ur5e
      file: package://soma_drake/ur5e/ur5e.urdf
      # The joints the plan starts from (the robot must be near them: --dry-run checks).
      default_joint_positions:
        shoulder_pan_joint: [-0.65]
        shoulder_lift_joint: [-2.37]
        elbow_joint: [2.14]
        wrist_1_joint: [-1.34]
        wrist_2_joint: [-1.5708]
        wrist_3_joint: [-0.65]
  - add_weld:
      parent: world
      child: ur5e::base
      X_PC:
        rotation: !Rpy { deg: [0, 0, 180] }
  simulator_config:
    target_realtime_rate: 1.0
    publish_every_time_step: false
  # The trajectories are timed under these limits: keep them below the ur5e driver's
  # joint_velocity / joint_acceleration, which refuse anything faster.
  arm_limits:
    joint_velocity: [0.8, 0.8, 0.8, 1.2, 1.2, 1.2]
    joint_acceleration: [8.0, 8.0, 8.0, 8.0, 8.0, 8.0]
    tool_speed: 0.25
    contact_speed: 0.05
  target_shape: cube
  build_area: [0.42, -0.22, 0.0]
  # The blocks' layout the plan starts from: lay the blocks out at the seeded random layout
  # (`python -m soma_drake plan cube --layout random:0` prints it), or list them as `blocks`
  # (piece, orientation label, x, y, yaw in the table frame) with random_blocks: null.
  random_seed: 0
  random_blocks:
    region: [0.20, 0.70, -0.40, 0.40]
  cameras:
    # Intrinsics and mounting of the cameras (the station reports {camera}.X_WC from them).
    cam_wrist:
      name: cam_wrist
      width: 640
      height: 480
      focal: !FovDegrees { y: 58.0 }
      z_near: 0.07
      z_far: 1.5
      clipping_near: 0.05
      clipping_far: 3.0
      X_PB:
        base_frame: gripper::camera_mount
      rgb: true
      depth: true
      # The robot's own pixels, rendered from the measured joints: perception masks them.
      label: true
  visualization:
    publish_period: 0.04
    publish_proximity: false
    publish_contacts: false
    publish_inertia: false
    enable_meshcat_creation: false

.ur5e: &ur5e
  !UrRtdeDriver
  host: 192.168.1.10
  frequency: 500.0
  joint_velocity: [1.0, 1.0, 1.0, 1.5, 1.5, 1.5]  # rad/s, below the UR5e's 3.14 while commissioning
  joint_acceleration: [10.0, 10.0, 10.0, 10.0, 10.0, 10.0]
  workspace: [-0.8, 0.8, -0.8, 0.8, 0.02, 0.9]  # tool0 box, m, robot base frame
  payload: 1.0
  payload_cog: [0.0, 0.0, 0.05]
  tcp_offset: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]

# UR5e + Robotiq 2F-85 (the 1-DOF gripper) + RealSense D405 wrist camera.
default:
  <<: *base
  gripper: 1dof
  model_drivers:
    ur5e: *ur5e
    gripper: !Robotiq2f85Driver
      host: 192.168.1.10
      port: 63352
      speed: 128
      force: 100
    cam_wrist: !RealSenseCamera
      serial: "123456789012"
    cam_ceiling: !GPhoto2Camera
      port: "usb:001,005"

# UR5e + the paper's 2-DOF tilting-finger gripper on two Dynamixel X servos.
two_dof:
  <<: *base
  gripper: 2dof
  model_drivers:
    ur5e: *ur5e
    gripper: !DynamixelGripperDriver
      port: /dev/ttyUSB0
      baud: 57600
      motor_ids: [1, 2]
      finger_ticks: [1024, 3072]
      tilt_zero: 2048
    cam_wrist: !RealSenseCamera
      serial: "123456789012"

# The arm and the Robotiq with recorded wrist-camera frames instead of the RealSense; one
# T block (for `--plan trial` commissioning runs and the replay tests). For the closed loop
# on recorded frames, record them from a simulated closed loop of the same scene
# (`python -m soma_drake.sim --record_wrist recordings/cam_wrist ...`) and play them by the
# camera's pose: `cam_wrist: !ReplayCamera {folder: recordings/cam_wrist, play: pose}`.
replay:
  <<: *base
  gripper: 1dof
  random_blocks: null
  blocks:
  - { piece: T, label: 1, x: 0.45, y: 0.05, yaw: 0.0 }
  model_drivers:
    ur5e: *ur5e
    gripper: !Robotiq2f85Driver
      host: 192.168.1.10
      port: 63352
    cam_wrist: !ReplayCamera
      folder: recordings/cam_wrist
