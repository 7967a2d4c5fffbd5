"""Files of the runtime: where data lives, the generated tree (matrices, manifest, variant trees),
output paths and provenance."""
