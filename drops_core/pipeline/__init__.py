"""The staged pipeline: pipeline.yaml (config), content-hashed artifact store, DAG runner, stage context."""

from drops_core.pipeline.config import PipelineConfig, StageSpec, load_pipeline
from drops_core.pipeline.context import StageContext
from drops_core.pipeline.runner import Runner
from drops_core.pipeline.status import StageStatus
from drops_core.pipeline.store import ArtifactStore

__all__ = ["PipelineConfig", "StageSpec", "load_pipeline", "StageContext", "Runner", "StageStatus", "ArtifactStore"]
