"""The reproduction study: metrics of a run, the sliding audit, statistics and REPRODUCTION.md."""
