"""Emit: C text from the graphs and templates, the firmware API, the manifest and the generated tree."""
