"""Design: linearisation and bounds (sympy), tuning, the sliding certificate and the CasADi graphs."""
