# A trot of pybullet_data's Unitree A1 quadruped (a1/a1.urdf): diagonal leg pairs in phase, from a standing pose.
# drops prepare urdf "$(python -c 'import pybullet_data; print(pybullet_data.getDataPath())')/a1/a1.urdf" \
#   --motion bench/scenes/a1_trot.yaml --res 128 --prescan-views 64 --out scenes/a1_trot
fps: 30
frames: 30
joints:
  FR_upper_joint: {amplitude: 25, period: 1.0, phase: 0, offset: 45}
  RL_upper_joint: {amplitude: 25, period: 1.0, phase: 0, offset: 45}
  FL_upper_joint: {amplitude: 25, period: 1.0, phase: 180, offset: 45}
  RR_upper_joint: {amplitude: 25, period: 1.0, phase: 180, offset: 45}
  FR_lower_joint: {amplitude: 20, period: 1.0, phase: 90, offset: -90}
  RL_lower_joint: {amplitude: 20, period: 1.0, phase: 90, offset: -90}
  FL_lower_joint: {amplitude: 20, period: 1.0, phase: 270, offset: -90}
  RR_lower_joint: {amplitude: 20, period: 1.0, phase: 270, offset: -90}
  FR_hip_joint: {amplitude: 8, period: 1.0, phase: 0}
  FL_hip_joint: {amplitude: 8, period: 1.0, phase: 180}
