"""Artifact formats: one module per format holding its schema, reader and writer, used by producer and consumer."""
