"""The reproduction study's measures: metrics of a run (from the logged arrays, or from the sums the
measured C rollout accumulates), the sliding audit, the sweep's per-run row and the statistics over
seeds. The simulation computes them; the report (:mod:`smcimm.report`) writes them up."""
