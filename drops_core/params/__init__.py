"""Every stage's params: ``drops_core/params/<stage>.py`` defines its ``Params`` dataclass, the only place a default
is written (drops_core.pipeline.params explains the rules; ``drops params <stage>`` prints them with their meaning).

Fields without a default are the ones a user tunes; their values are in pipeline.yaml. These modules import nothing
heavy, so the pipeline resolves params without loading torch models.
"""
