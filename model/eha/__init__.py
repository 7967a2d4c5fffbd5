"""The electrohydrostatic actuator of the paper: ``eha.toml`` (parameters) and
:mod:`model.eha.equations.equations`."""
