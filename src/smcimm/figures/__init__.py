"""Figures: the paper's Figures 3-9, the sliding audit's and the readings' figures, and their drawing."""
