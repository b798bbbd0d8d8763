"""Stage modules: each has ``run(ctx)``, declared in pipeline.yaml (see docs/stage-interface.md)."""
