//! The streaming analysis: a frame consumer that coarse-grains, averages and reports.
