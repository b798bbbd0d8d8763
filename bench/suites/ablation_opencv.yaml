# The paper's motion ablation (Table: w/o DMP, w/o DMP w/ MLP, ours) on the demo scene with the default OpenCV 2D
# tracks only (ablation.yaml adds the oracle-track rows). Run: .venv/bin/python bench/ablation.py --suite <this file>
name: ablation_opencv
profile: cpu
until: evaluate
scenes: [demo]
variants:
  "w/o DMP (direct)": [dmp_fit.motion=direct]
  "w/o DMP, w/ MLP": [dmp_fit.motion=mlp]
  "Ours (DMP)": [dmp_fit.motion=dmp]
