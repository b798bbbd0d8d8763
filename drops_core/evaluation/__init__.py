"""The evaluate stage's library: a fitted model scored on a scene (:mod:`.evaluate`) against the static and
motion-oracle references of its canonical model (:mod:`.ceilings`). The metric functions themselves are in
drops_core.metrics (a lower layer: the fits use them too); the references need the motion code, so they sit above
it (docs/architecture.md)."""
