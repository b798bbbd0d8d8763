# The paper's motion ablation (Table: w/o DMP, w/o DMP w/ MLP, ours) on the demo scene, with the default
# OpenCV 2D tracks, then the same three with oracle (projected ground-truth) tracks. Run: .venv/bin/python bench/ablation.py
name: ablation
profile: cpu
until: evaluate
scenes: [demo]
variants:
  "w/o DMP (direct)": [dmp_fit.motion=direct]
  "w/o DMP, w/ MLP": [dmp_fit.motion=mlp]
  "Ours (DMP)": [dmp_fit.motion=dmp]
  "w/o DMP (direct), oracle tracks": [dmp_fit.motion=direct, tracks.provider=oracle]
  "w/o DMP, w/ MLP, oracle tracks": [dmp_fit.motion=mlp, tracks.provider=oracle]
  "Ours (DMP), oracle tracks": [dmp_fit.motion=dmp, tracks.provider=oracle]
