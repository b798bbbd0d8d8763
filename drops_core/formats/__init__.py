"""Artifact formats: one module per file format drops writes, holding its schema, writer and reader together."""
