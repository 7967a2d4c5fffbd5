"""Files of the runtime: where data lives, the generated tree (matrices, manifest), output paths and
provenance."""
