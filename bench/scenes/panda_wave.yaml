# pybullet_data's Franka Panda arm (franka_panda/panda.urdf) waving: base yaw, shoulder, elbow and wrist swings.
# drops prepare urdf "$(python -c 'import pybullet_data; print(pybullet_data.getDataPath())')/franka_panda/panda.urdf" \
#   --motion bench/scenes/panda_wave.yaml --res 128 --prescan-views 64 --out scenes/panda_wave
fps: 30
frames: 30
joints:
  panda_joint1: {amplitude: 35, period: 2.0, phase: 0}
  panda_joint2: {amplitude: 20, period: 1.5, phase: 90, offset: -10}
  panda_joint4: {amplitude: 30, period: 1.2, phase: 0, offset: -60}
  panda_joint6: {amplitude: 35, period: 1.0, phase: 45, offset: 60}
  panda_finger_joint1: {amplitude: 0.02, period: 1.0, phase: 0, offset: 0.02}
  panda_finger_joint2: {amplitude: 0.02, period: 1.0, phase: 0, offset: 0.02}
