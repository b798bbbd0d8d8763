"""Artifact formats: one module per format with its schema, reader and writer, used by producer and consumer."""
