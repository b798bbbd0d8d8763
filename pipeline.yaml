# drops pipeline: one block per stage. Each stage's code is the module named by `module` (find it in stages/);
# `code` adds library files whose content is part of the stage's code version; `needs` are upstream stages;
# `params` are the defaults (the `cpu` profile's base); `outs` must exist in the artifact after a run;
# `publish` files are copied to outputs/<scene name>/ after every run.
# A stage re-runs when its code, its resolved params, an upstream artifact or the scene's files change.
version: 1

profiles:
  cpu:          # default: small and fast on 2 CPU cores
    device: cpu
    params: {}
  paper:        # the paper's Appendix hyperparameters, on CUDA (gsplat rasteriser)
    device: auto
    params: {}

stages: {}
