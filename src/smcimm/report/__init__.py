"""REPRODUCTION.md: the paper's claims against the sweep's results table (:mod:`.reproduction`), and its
section on where the paper's 20% modelling error sits (:mod:`.readings`)."""
